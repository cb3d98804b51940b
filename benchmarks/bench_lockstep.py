"""Lockstep real-time factor: simulated seconds per wall second from 3 to 10,000 agents.

Every agent runs the whole agent logic (the states a receiver decodes from the wire, taken by every
receiver within hearing, Algorithm 1, PSO, vehicle at 2 ms) in one process, on every core numba
may use (`agents.batch.CoreBatch`). Scenes: paper-4.4 itself (3 agents); agents on a grid 2 m apart
(>= 2 c) flying to a common target with dd_ip = 1 m (paper-4.4 parameters); and
`scenarios/scale-lattice.toml` (25 s of flight) with 1,000 and 10,000 agents.

    python benchmarks/bench_lockstep.py [--quick] [--out FILE]   # table + benchmarks/results/bench_lockstep.json

The 10,000-agent lattice runs once (about a minute). `--quick`: one run of paper-4.4, 30 agents for
5 s, 100 agents for 3 s and a 100-agent lattice (seconds in all). The JSON is {"meta", "quick",
"rows"}, one row per case.
"""

from __future__ import annotations

import argparse
import statistics
import time

from harness import add_out_option, add_quick_option, run_meta, write_json

from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario, shipped_scenario


def grid_scenario(n: int, duration_s: float) -> Scenario:
    side = int(n**0.5 + 0.999)
    return Scenario.model_validate(
        {
            "name": f"grid-{n}",
            "duration_s": duration_s,
            "seed": 1,
            "params": {"dd_ip_m": 1.0},
            "agents": {"placement": "grid", "count": n, "spacing_m": 2.0, "box_m": [-side, side, -side, side]},
            "events": [{"t_s": 2.0, "kind": "target", "x_m": 0.0, "y_m": 0.0, "radius_m": 1.0}],
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    add_quick_option(ap, "one run each of paper-4.4, 30 agents for 5 s and 100 agents for 3 s")
    add_out_option(ap, "bench_lockstep")
    args = ap.parse_args()
    rows = []
    paper = load_scenario(shipped_scenario("paper-4.4"))
    run_lockstep(paper)  # compile / load the numba caches before timing
    lattice = load_scenario(shipped_scenario("scale-lattice"))
    cases = [("paper-4.4", paper), ("grid-30", grid_scenario(30, 20.0)), ("grid-300", grid_scenario(300, 10.0)),
             ("lattice-1000", lattice.with_agents(1000)), ("lattice-10000", lattice.with_agents(10_000))]  # fmt: skip
    if args.quick:
        cases = [("paper-4.4", paper), ("grid-30", grid_scenario(30, 5.0)), ("grid-100", grid_scenario(100, 3.0)),
                 ("lattice-100", lattice.with_agents(100))]  # fmt: skip
    for name, scn in cases:
        walls = []
        for _ in range(1 if args.quick or name == "lattice-10000" else args.repeats):
            t0 = time.perf_counter()
            res = run_lockstep(scn)
            walls.append(time.perf_counter() - t0)
        wall = statistics.median(walls)
        m = res.metrics
        rows.append(
            {
                "case": name,
                "agents": m["agents"],
                "sim_s": scn.duration_s,
                "wall_s": round(wall, 3),
                "real_time_factor": round(scn.duration_s / wall, 2),
                "min_separation_m": m["min_separation_m"],
                "safety_violations": m["safety_violations"],
                "plan_time_us": m["plan_time_us"],
            }
        )
    print(f"{'case':<13} {'agents':>6} {'sim s':>6} {'wall s':>7} {'x real time':>11} {'min sep m':>9} {'viol':>5}")
    for r in rows:
        print(
            f"{r['case']:<13} {r['agents']:>6} {r['sim_s']:>6g} {r['wall_s']:>7.2f} {r['real_time_factor']:>11.2f} "
            f"{r['min_separation_m']!s:>9} {r['safety_violations']:>5}"
        )
    print(f"wrote {write_json(args.out, {'meta': run_meta(), 'quick': args.quick, 'rows': rows})}")


if __name__ == "__main__":
    main()
