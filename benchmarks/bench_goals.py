"""Own goals in lockstep: circle swaps and random goals over seeds, against a lone agent and straight lines.

For each case (scenarios/swap-circle.toml with N = 8, 16, 32, 64; scenarios/random-goals.toml with
N = 20, 50) and each seed, the whole fleet is flown by `run_lockstep` and scored by `swarm sim`'s metrics:

- success: every agent came within 0.1 m of its own goal and no pair came closer than c;
- makespan: the last arrival after the goals were sent, over the lone-agent time: the longest time any
  agent of the run needs to fly its own start-to-goal line alone (same distance, same direction: each
  component of a step is bounded, so diagonals are faster), measured in the same run with the same
  simulator and planner; no schedule can do better;
- min separation, path length over straight-line length per agent, plan time per solve;
- the straight-line baseline: every agent flying its straight line at the lone agents' median speed,
  with no avoidance; how many pairs would come closer than c, and how close.

A run gets the goals at t = 3 s and lasts until 3 s + TIME_LIMIT x the lone-agent time (so a run slower
than that counts as a failure), or ends a second after every agent has said it arrived. Writes
benchmarks/results/bench_goals.json.

    nice -n 10 python benchmarks/bench_goals.py [--seeds 20] [--jobs 2] [--quick] [--out FILE]

`--quick`: the circle swap of 8 agents, one seed (seconds); its JSON says `"quick": true`.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import signal
import statistics
import time
from pathlib import Path

import numpy as np

from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario, shipped_scenario
from swarm.scoring.metrics import own_goals

CASES = [("swap-circle", 8), ("swap-circle", 16), ("swap-circle", 32), ("random-goals", 20),
         ("swap-circle", 64), ("random-goals", 50)]
QUICK = [("swap-circle", 8)]
TIME_LIMIT = 2.5  # a run lasts until the goals' time + this many lone-agent times
GOAL_T_S = 3.0
MIN_DURATION_S = 20.0
ARRIVE_TOL_M = 0.1


def _scenario(name: str, n: int, duration_s: float | None = None) -> Scenario:
    scn = load_scenario(shipped_scenario(name)).with_agents(n)
    if duration_s is None:
        return scn
    return Scenario.model_validate({**scn.model_dump(), "duration_s": duration_s})


def _goals(scn: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) starts and (N, 2) goals of a run, as the scenario gives them (its one formation event)."""
    ev = next(e for e in scn.events if e.kind == "formation")
    f = scn.formation(ev, seed)
    start = np.array([[a.x0_m, a.y0_m] for a in scn.agents_at(seed)])
    return start, np.array([[x, y] for _, x, y in f.targets])


def lone_time_s(dx_m: float, dy_m: float, params: object) -> float:
    """Time for one agent alone to come within 0.1 m of a goal (dx_m, dy_m) away.

    The direction matters, not only the distance: each component of a step is bounded by h_max, so a
    diagonal flight is faster than one along an axis. Cached on the distance (1 cm) and the bearing
    folded into [0, 45] degrees (0.5 degree), the square box's symmetry.
    """
    dist = math.hypot(dx_m, dy_m)
    fold = math.degrees(math.atan2(abs(dy_m), abs(dx_m)))
    fold = min(fold, 90.0 - fold)
    key = (round(dist, 2), round(2.0 * fold) / 2.0, params.model_dump_json())
    if key not in _LONE:
        _LONE[key] = _lone_flight(key[0], math.radians(key[1]), params)
    return _LONE[key]


_LONE: dict[tuple, float] = {}


def _lone_flight(dist_m: float, bearing_rad: float, params: object) -> float:
    horizon = GOAL_T_S + 10.0 + 3.0 * dist_m
    gx, gy = dist_m * math.cos(bearing_rad), dist_m * math.sin(bearing_rad)
    scn = Scenario.model_validate({
        "name": "lone", "duration_s": horizon, "params": params.model_dump(),
        "agents": {"placement": "list", "list": [{"id": "lone", "x0_m": 0.0, "y0_m": 0.0}]},
        "events": [{"t_s": GOAL_T_S, "kind": "target", "x_m": gx, "y_m": gy, "radius_m": 0.0}],
    })
    res = run_lockstep(scn, seed=0, until=AllArrived())
    tg, pos, _ = res.runlog.grid(0.05, horizon)
    with np.errstate(invalid="ignore"):
        hit = np.flatnonzero((tg >= GOAL_T_S) & (np.hypot(pos[:, 0, 0] - gx, pos[:, 0, 1] - gy) < ARRIVE_TOL_M))
    if not len(hit):
        raise RuntimeError(f"a lone agent did not reach a goal {dist_m} m away in {horizon} s")
    return float(tg[hit[0]] - GOAL_T_S)


def straight_line_baseline(start: np.ndarray, goal: np.ndarray, speed_mps: float, c_m: float) -> dict:
    """Every agent on its straight line at `speed_mps`, all leaving at once, no avoidance: pairs within c."""
    dist = np.hypot(*(goal - start).T)
    t_end = float(dist.max() / speed_mps)
    t = np.linspace(0.0, t_end, max(2, int(t_end / 0.05) + 1))
    frac = np.minimum(1.0, (t[:, None] * speed_mps) / np.maximum(dist, 1e-9)[None, :])  # (T, N)
    p = start[None] + frac[..., None] * (goal - start)[None]  # (T, N, 2)
    iu, ju = np.triu_indices(len(start), 1)
    closest = np.full(len(iu), np.inf)
    for k in range(0, len(t), 200):
        d = np.hypot(*(p[k:k + 200, iu] - p[k:k + 200, ju]).transpose(2, 0, 1))
        closest = np.minimum(closest, d.min(axis=0))
    return {"pairs_within_c": int(np.sum(closest < c_m)), "min_separation_m": round(float(closest.min()), 4)}


class AllArrived:
    """`run_lockstep`'s `until`: every agent has said "arrived" at two successive seconds. Then nothing
    moves any more (arrived agents are at least 2 c apart, outside each other's separation terms), so
    the rest of the run would change no figure."""

    def __init__(self) -> None:
        self.streak = 0

    def __call__(self, cores: list) -> bool:
        self.streak = self.streak + 1 if all(c.mission.goal_status == "arrived" for c in cores) else 0
        return self.streak >= 2


def run_one(task: tuple[str, int, int]) -> dict:
    """One seed of one case: fly it, score it, and measure its lone-agent time and its baseline."""
    name, n, seed = task
    base = _scenario(name, n)
    start, goal = _goals(base, seed)
    dist = np.hypot(*(goal - start).T)
    lone = [lone_time_s(float(dx), float(dy), base.params) for dx, dy in goal - start]
    lone_s = max(lone)  # no schedule can end before the slowest agent alone would arrive
    speed = float(np.median(dist / np.maximum(lone, 1e-9)))
    scn = _scenario(name, n, max(MIN_DURATION_S, GOAL_T_S + TIME_LIMIT * lone_s))
    t0 = time.perf_counter()
    res = run_lockstep(scn, seed=seed, until=AllArrived())
    wall_s = time.perf_counter() - t0
    m = res.metrics
    rec = res.runlog
    tg, pos, _ = rec.grid(0.05, scn.duration_s)
    goals = own_goals(rec)
    ratios = []
    for j, a in enumerate(rec.agents):
        t_goal, gx, gy, _ = goals[a]
        k = np.flatnonzero(tg >= t_goal)
        path = pos[k, j, :2]
        path = path[~np.isnan(path[:, 0])]
        arr = next(r["arrival_s"] for r in m["per_agent"] if r["id"] == a)
        if arr is not None:
            path = path[: int(round(arr / 0.05)) + 1]
        length = float(np.hypot(*np.diff(path, axis=0).T).sum())
        straight = float(np.hypot(gx - path[0, 0], gy - path[0, 1]))
        ratios.append(length / straight if straight > 0.5 else 1.0)
    makespan = m["makespan_s"]
    return {
        "case": f"{name} N={n}",
        "scenario": name,
        "agents": n,
        "seed": seed,
        "success": m["arrived"] == n and m["safety_violations"] == 0,
        "arrived": m["arrived"],
        "makespan_s": makespan,
        "lone_s": round(lone_s, 3),
        "makespan_over_lone": None if makespan is None else round(makespan / lone_s, 3),
        "longest_straight_m": round(float(dist.max()), 3),
        "min_separation_m": m["min_separation_m"],
        "safety_violations": m["safety_violations"],
        "path_over_straight_p50": round(statistics.median(ratios), 3),
        "path_over_straight_max": round(max(ratios), 3),
        "plan_time_us_p50": m["plan_time_us"]["p50"],
        "plan_time_us_p99": m["plan_time_us"]["p99"],
        "not_arrived_status": sorted(r["status"] or "-" for r in m["per_agent"] if r["arrival_s"] is None),
        "baseline": straight_line_baseline(start, goal, speed, scn.params.c_m),
        "wall_s": round(wall_s, 1),
    }


def _pct(xs: list[float], q: float) -> float | None:
    return None if not xs else round(float(np.percentile(np.asarray(xs), q)), 3)


def summarise(runs: list[dict]) -> dict:
    """One row per case: success rate, makespan ratio p50/p95, separation, path ratios, plan time."""
    ratios = [r["makespan_over_lone"] for r in runs if r["makespan_over_lone"] is not None]
    return {
        "case": runs[0]["case"],
        "runs": len(runs),
        "success_rate": round(sum(r["success"] for r in runs) / len(runs), 3),
        "makespan_over_lone_p50": _pct(ratios, 50),
        "makespan_over_lone_p95": _pct(ratios, 95),
        "makespan_s_p50": _pct([r["makespan_s"] for r in runs if r["makespan_s"] is not None], 50),
        "lone_s_p50": _pct([r["lone_s"] for r in runs], 50),
        "min_separation_m": min(r["min_separation_m"] for r in runs),
        "runs_with_violations": sum(r["safety_violations"] > 0 for r in runs),
        "path_over_straight_p50": _pct([r["path_over_straight_p50"] for r in runs], 50),
        "path_over_straight_max": max(r["path_over_straight_max"] for r in runs),
        "plan_time_us_p50": _pct([r["plan_time_us_p50"] for r in runs], 50),
        "plan_time_us_p99_max": max(r["plan_time_us_p99"] for r in runs),
        "baseline_pairs_within_c_mean": round(statistics.mean(r["baseline"]["pairs_within_c"] for r in runs), 1),
        "baseline_min_separation_m": min(r["baseline"]["min_separation_m"] for r in runs),
        "wall_s_total": round(sum(r["wall_s"] for r in runs), 1),
    }


COLS = ["case", "runs", "success_rate", "makespan_over_lone_p50", "makespan_over_lone_p95", "lone_s_p50",
        "min_separation_m", "runs_with_violations", "path_over_straight_p50", "path_over_straight_max",
        "plan_time_us_p50", "baseline_pairs_within_c_mean", "baseline_min_separation_m"]


def launch_swap(n: int, out: Path) -> None:
    """The circle swap of `n` agents with one agent process each over Zenoh on loopback (`swarm launch`)."""
    import os
    import tempfile

    from swarm.run.launch import launch

    scn = _scenario("swap-circle", n)
    start, goal = _goals(scn, scn.seed)
    lone_s = max(lone_time_s(float(dx), float(dy), scn.params) for dx, dy in goal - start)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m, _ = launch(scn, Path(tmp), fleet=f"bench-goals-{os.getpid()}", seed=scn.seed)
        wall_s = time.perf_counter() - t0
    row = {
        "command": f"python benchmarks/bench_goals.py --launch {n}",
        "case": f"swap-circle N={n}, {n} processes over Zenoh",
        "arrived": m["arrived"],
        "agents": n,
        "success": m["arrived"] == n and m["safety_violations"] == 0,
        "makespan_s": m["makespan_s"],
        "lone_s": round(lone_s, 3),
        "makespan_over_lone": None if m["makespan_s"] is None else round(m["makespan_s"] / lone_s, 3),
        "min_separation_m": m["min_separation_m"],
        "safety_violations": m["safety_violations"],
        "deadline_misses": m["deadline_misses"],
        "rejected": m["rejected"],
        "plan_time_us": m["plan_time_us"],
        "per_agent": m["per_agent"],
        "wall_s": round(wall_s, 1),
    }
    print(json.dumps({k: v for k, v in row.items() if k != "per_agent"}, indent=2))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(row, indent=2) + "\n")


def _exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds per case")
    ap.add_argument("--quick", action="store_true", help="a scaled-down run in seconds: circle 8, 1 seed")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes over the runs (spawn)")
    ap.add_argument("--cases", default=None, help="comma-separated subset, e.g. swap-circle:64,random-goals:50")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_goals.json"))
    ap.add_argument("--launch", type=int, default=None, metavar="N",
                    help="instead: the circle swap of N agents as N processes over Zenoh (bench_goals_launch.json)")
    args = ap.parse_args()
    if args.launch:
        launch_swap(args.launch, Path(args.out).with_name("bench_goals_launch.json"))
        return
    cases = QUICK if args.quick else CASES
    if args.cases:
        cases = [(c.split(":")[0], int(c.split(":")[1])) for c in args.cases.split(",")]
    seeds = 1 if args.quick and args.seeds == 20 else args.seeds
    tasks = [(name, n, s) for name, n in cases for s in range(seeds)]
    t0 = time.perf_counter()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/bench_goals.py" + (" --quick" if args.quick else "")
    command += (f" --seeds {args.seeds}" if args.seeds != 20 else "") + (f" --cases {args.cases}" if args.cases else "")
    runs: list[dict] = []

    def write(done: bool) -> list[dict]:
        """Summarise the cases finished so far and write the JSON (after each case, so a long sweep keeps them)."""
        groups = [[r for r in runs if (r["scenario"], r["agents"]) == c] for c in cases]
        rows = [summarise(g) for g in groups if len(g) == seeds]
        out.write_text(json.dumps({
            "command": command, "quick": args.quick, "complete": done, "time_limit_lone_times": TIME_LIMIT,
            "wall_s": round(time.perf_counter() - t0, 1), "summary": rows, "runs": runs,
        }, indent=2) + "\n")
        return rows

    signal.signal(signal.SIGTERM, _exit)  # a SIGTERM ends the workers too (the `finally` below)
    pool = mp.get_context("spawn").Pool(args.jobs) if args.jobs > 1 else None
    try:
        results = pool.imap(run_one, tasks, chunksize=1) if pool else map(run_one, tasks)
        for k, r in enumerate(results, 1):
            runs.append(r)
            if k % seeds == 0:
                write(False)
                print(f"{r['case']}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    finally:
        if pool:
            pool.terminate()
    rows = write(True)
    print(" | ".join(COLS))
    for r in rows:
        print(" | ".join(str(r[c]) for c in COLS))
    failed = [(r["case"], r["seed"], r["arrived"], r["not_arrived_status"], r["safety_violations"])
              for r in runs if not r["success"]]
    for f in failed:
        print("failed:", *f)
    print(f"wrote {out} in {math.ceil(time.perf_counter() - t0)} s")


if __name__ == "__main__":
    main()
