"""The paper's experiments (section 4) in lockstep, over seeds: our planner vs the paper's cost alone.

For each scenario and seed, `swarm sim`'s metrics; for paper-4.4 also with `guard = false` (the
paper's cost exactly, without our separation guard), to show what the guard buys.

    python benchmarks/bench_paper.py [--seeds 20] [--quick] [--out FILE]   # table + benchmarks/results/bench_paper.json

`--quick`: paper-4.4 over 2 seeds (the one-agent experiments as ever, a fraction of a second each).
The JSON is {"meta", "quick", "rows"}, one row per case.
"""

from __future__ import annotations

import argparse
import statistics

from harness import add_out_option, add_quick_option, run_meta, write_json

from agents.lockstep import run_lockstep
from swarm.pso.params import PlannerParams
from swarm.scenario import load_scenario, shipped_scenario


def summarise(name: str, runs: list[dict]) -> dict:
    phases = [p for m in runs for p in m["phases"]]
    settled = [p["settle_time_s"] for p in phases if p["settle_time_s"] is not None]
    pushes = [p for m in runs for p in m["pushes"]]
    seps = [m["min_separation_m"] for m in runs if m["min_separation_m"] is not None]
    clear = [m["min_obstacle_clearance_m"] for m in runs if m["min_obstacle_clearance_m"] is not None]
    return {
        "case": name,
        "runs": len(runs),
        "phases": len(phases),
        "max_formation_error_m": max(p["formation_error_m"] for p in phases),
        "max_target_error_m": max(p["target_error_m"] for p in phases),
        "settle_s_median": statistics.median(settled) if settled else None,
        "settle_s_max": max(settled) if settled else None,
        "unsettled_phases": len(phases) - len(settled),
        "min_separation_m": min(seps) if seps else None,
        "runs_with_violations": sum(m["safety_violations"] > 0 for m in runs),
        "min_obstacle_clearance_m": min(clear) if clear else None,
        "push_peak_excursion_m_max": max((p["peak_excursion_m"] for p in pushes), default=None),
        "push_recovery_s_max": max((p["recovery_time_s"] or float("inf") for p in pushes), default=None),
        "plan_time_us_p50": statistics.median(m["plan_time_us"]["p50"] for m in runs),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds for paper-4.4 (the others are seed-independent)")
    add_quick_option(ap, "paper-4.4 over 2 seeds")
    add_out_option(ap, "bench_paper")
    args = ap.parse_args()
    if args.quick:
        args.seeds = min(args.seeds, 2)
    rows = []
    for name in ("paper-4.1", "paper-4.2a", "paper-4.2b", "paper-4.3"):
        rows.append(summarise(name, [run_lockstep(load_scenario(shipped_scenario(name))).metrics]))
    scn = load_scenario(shipped_scenario("paper-4.4"))
    rows.append(summarise("paper-4.4", [run_lockstep(scn, seed=s).metrics for s in range(args.seeds)]))
    paper_only = scn.model_copy(update={"params": PlannerParams(**{**scn.params.model_dump(), "guard": False})})
    rows.append(
        summarise(
            "paper-4.4, paper cost only (guard off)",
            [run_lockstep(paper_only, seed=s).metrics for s in range(args.seeds)],
        )
    )
    cols = [
        "case",
        "runs",
        "max_formation_error_m",
        "max_target_error_m",
        "settle_s_median",
        "settle_s_max",
        "min_separation_m",
        "runs_with_violations",
        "min_obstacle_clearance_m",
        "push_peak_excursion_m_max",
        "push_recovery_s_max",
    ]
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))
    print(f"wrote {write_json(args.out, {'meta': run_meta(), 'quick': args.quick, 'rows': rows})}")


if __name__ == "__main__":
    main()
