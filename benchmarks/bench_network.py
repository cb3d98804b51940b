"""Safety on a bad network, in lockstep: paper-4.4 and the 16-agent circle swap under delay, jitter and loss.

Each cell flies the scenario with a ``[network]`` model (docs/network.md) over seeds and reports the
runs with a separation below c, the smallest separation, the agents that arrived and the makespan
(median, and its ratio to the same seeds' undelayed, lossless run). Jitter is ``--jitter`` (0.05 s)
whenever the delay is not 0.

    python benchmarks/bench_network.py [--seeds 5] [--swap-seeds N] [--jobs 2] [--quick] [--out FILE]

Writes benchmarks/results/bench_network.json. A swap-circle run takes about 10 s of one core, a
paper-4.4 run about 1 s; ``--jobs`` runs cells in parallel processes. ``--quick``: paper-4.4 alone, one
seed, delays 0 and 0.3 s by losses 0 and 20 % (four runs; its JSON says ``"quick": true``).
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ProcessPoolExecutor

from harness import add_out_option, add_quick_option, run_meta, write_json

from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario, shipped_scenario

DELAYS_S = (0.0, 0.1, 0.3, 0.6)
LOSSES = (0.0, 0.2, 0.5)


def scenario(name: str) -> Scenario:
    """paper-4.4 as shipped; ``swap-circle`` with 16 agents."""
    scn = load_scenario(shipped_scenario(name))
    return scn.with_agents(16) if name == "swap-circle" else scn


def _one_thread() -> None:
    import numba

    numba.set_num_threads(1)


def fly(job: tuple[str, float, float, float, int]) -> dict:
    """One run: (scenario, delay, jitter, loss, seed) -> its figures."""
    name, delay, jitter, loss, seed = job
    scn = scenario(name).with_network(delay_s=delay, jitter_s=jitter, loss=loss)
    m = run_lockstep(scn, seed).metrics
    return {
        "scenario": name,
        "delay_s": delay,
        "loss": loss,
        "seed": seed,
        "violations": m["safety_violations"],
        "min_separation_m": m["min_separation_m"],
        "arrived": m["arrived"],
        "agents": m["agents"],
        "makespan_s": m.get("makespan_s"),
    }


def cell(runs: list[dict], base: dict[int, dict]) -> dict:
    """The figures of one cell; makespan ratios against the undelayed run of the same seed."""
    seps = [r["min_separation_m"] for r in runs if r["min_separation_m"] is not None]
    spans = [r["makespan_s"] for r in runs if r["makespan_s"] is not None]
    ratios = [
        r["makespan_s"] / base[r["seed"]]["makespan_s"]
        for r in runs
        if r["makespan_s"] is not None and base.get(r["seed"], {}).get("makespan_s")
    ]
    return {
        "scenario": runs[0]["scenario"],
        "delay_s": runs[0]["delay_s"],
        "loss": runs[0]["loss"],
        "seeds": len(runs),
        "runs_with_violations": sum(r["violations"] > 0 for r in runs),
        "min_separation_m": min(seps) if seps else None,
        "all_arrived_runs": sum(r["arrived"] == r["agents"] for r in runs),
        "arrived_fraction": round(sum(r["arrived"] for r in runs) / sum(r["agents"] for r in runs), 4),
        "makespan_s_median": statistics.median(spans) if spans else None,
        "makespan_ratio_median": round(statistics.median(ratios), 3) if ratios else None,
        "makespan_ratio_max": round(max(ratios), 3) if ratios else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per cell of paper-4.4")
    ap.add_argument("--swap-seeds", type=int, default=None, help="seeds per cell of the swap (default: --seeds)")
    ap.add_argument("--jitter", type=float, default=0.05, help="delay jitter when the delay is not 0 [s]")
    ap.add_argument("--jobs", type=int, default=2, help="parallel processes")
    add_quick_option(ap, "paper-4.4, 1 seed, delays 0 and 0.3 s, losses 0 and 20 %%")
    add_out_option(ap, "bench_network")
    args = ap.parse_args()
    seeds = {"paper-4.4": args.seeds, "swap-circle": args.swap_seeds if args.swap_seeds is not None else args.seeds}
    delays, losses = DELAYS_S, LOSSES
    if args.quick:
        seeds, delays, losses = {"paper-4.4": 1, "swap-circle": 0}, (0.0, 0.3), (0.0, 0.2)
    jobs = [
        (name, d, args.jitter if d > 0 else 0.0, loss, seed)
        for name, n in seeds.items()
        for d in delays
        for loss in losses
        for seed in range(n)
    ]
    t0 = time.perf_counter()
    # one thread per worker: the lockstep batch's parallel kernels in --jobs processes at once would
    # put more threads than cores behind numba's barriers, which then spin (a sweep ran many times slower)
    with ProcessPoolExecutor(max_workers=args.jobs, initializer=_one_thread) as pool:
        runs = list(pool.map(fly, jobs, chunksize=1))
    cells = []
    for name in seeds:
        base = {r["seed"]: r for r in runs if r["scenario"] == name and r["delay_s"] == 0 and r["loss"] == 0}
        for d in delays:
            for loss in losses:
                rs = [r for r in runs if r["scenario"] == name and r["delay_s"] == d and r["loss"] == loss]
                if rs:
                    cells.append(cell(rs, base))
    print(
        f"{'scenario':12} {'delay':>5} {'loss':>4} {'seeds':>5} {'viol':>4} {'min sep':>7} {'all arr':>7} "
        f"{'arrived':>7} {'makespan':>8} {'x undelayed':>11}"
    )
    for c in cells:
        ratio = "-" if c["makespan_ratio_median"] is None else f"{c['makespan_ratio_median']:.2f}"
        sep = "-" if c["min_separation_m"] is None else f"{c['min_separation_m']:.3f}"
        span = "-" if c["makespan_s_median"] is None else f"{c['makespan_s_median']:.1f}"
        print(
            f"{c['scenario']:12} {c['delay_s']:5.2f} {c['loss']:4.2f} {c['seeds']:5d} {c['runs_with_violations']:4d} "
            f"{sep:>7} {c['all_arrived_runs']:7d} {c['arrived_fraction']:7.2f} {span:>8} {ratio:>11}"
        )
    out = write_json(
        args.out,
        {
            "meta": run_meta(),
            "quick": args.quick,
            "jitter_s": args.jitter,
            "wall_s": round(time.perf_counter() - t0, 1),
            "cells": cells,
            "runs": runs,
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
