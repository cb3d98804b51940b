"""Walls in lockstep: a wall, a U open away from the goals and a gap a crowd must share, over seeds.

For each case (scenarios/wall.toml with 24 agents, u-trap.toml with 12, corridor.toml with 16) and
each seed, the fleet is flown by `run_lockstep` and scored by `swarm sim`'s metrics:

- success: every agent came within 0.1 m of its goal and no pair came closer than c;
- makespan over the lone time: the lone time is the longest time any agent of the case needs alone,
  along its own route round the walls, flown in the same scenario with the same planner (the agent
  whose route is longest, from `swarm.world.route.plan_route`);
- min separation and min clearance to the walls' surfaces;
- the same case once with routes off (`route_clear_m = 0`, the paper's planner alone): how many arrive.

A fence: the 16-agent circle swap inside a 13 m square fence (`[fence]`), with the goals of 6 agents
(three pairs of antipodes, 37.5 %) moved out to 2.2 times as far, beyond it: over the seeds, how many
targets were refused, how many of the others arrived, pairs closer than c and the largest excursion
beyond the fence (`fence_excursion_m`).

Then the route's own cost: `plan_route` over 200 random maps of 50 obstacles (circles and walls) in a
100 m x 100 m area between random ends, warm, its median, p95 and largest time.

    nice -n 10 python benchmarks/bench_world.py [--seeds 20] [--jobs 2] [--quick] [--out FILE]

`--quick`: the wall with 4 agents, one seed (without routes for 30 s only), one fenced swap, 20 maps
(seconds); its JSON says `"quick": true`.
Writes benchmarks/results/bench_world.json.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import time
from pathlib import Path

import numpy as np
from bench_goals import AllArrived

from agents.config import AgentConfig
from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario, shipped_scenario
from swarm.wire.messages import decode_state
from swarm.world import route
from swarm.world.obstacle_kernels import CIRCLE, SEGMENT
from swarm.world.obstacles import obstacle_row

CASES = [("wall", 24), ("u-trap", 12), ("corridor", 16)]
QUICK = [("wall", 4)]
HERE = Path(__file__).resolve().parent


def _scenario(name: str, n: int, duration_s: float | None = None, **agent: object) -> Scenario:
    scn = load_scenario(shipped_scenario(name)).with_agents(n)
    data = scn.model_dump()
    data["agent"] = {**(data.get("agent") or {}), **agent}
    data["agents"].pop("list", None)
    data["duration_s"] = duration_s or data["duration_s"]
    return Scenario.model_validate(data)


def _walls(scn: Scenario) -> np.ndarray:
    rows = [obstacle_row(e.obstacle()) for e in scn.events if e.kind == "obstacle" and e.shape != "remove"]
    return np.array(rows, dtype=np.float64)


def _route_length(obs: np.ndarray, start: tuple[float, float], goal: tuple[float, float], clear_m: float) -> float:
    pts = np.empty((route.MAX_LEGS, 2))
    n = route.plan_route(obs, len(obs), start[0], start[1], goal[0], goal[1], clear_m, pts)
    legs = np.vstack([np.array(start), pts[:n]])
    return float(np.hypot(*np.diff(legs, axis=0).T).sum())


def lone_time_s(name: str, n: int) -> tuple[float, str, float]:
    """The longest route of the case flown alone: (time from the goals' sending to arrival, agent, route m)."""
    scn = _scenario(name, n)
    ev = next(e for e in scn.events if e.kind == "formation")
    sites = {a: (x, y) for a, x, y in scn.formation(ev).targets}
    starts = {a.id: (a.x0_m, a.y0_m) for a in scn.agents_at(scn.seed)}
    obs = _walls(scn)
    clear = AgentConfig(id="x").route_clear_m
    lengths = {a: _route_length(obs, starts[a], sites[a], clear) for a in starts}
    far = max(lengths, key=lengths.get)
    data = scn.model_dump()
    data["agents"] = {"placement": "list", "list": [{"id": far, "x0_m": starts[far][0], "y0_m": starts[far][1]}]}
    data["events"] = [e for e in data["events"] if e["kind"] == "obstacle"] + [
        {"t_s": ev.t_s, "kind": "target", "x_m": sites[far][0], "y_m": sites[far][1], "radius_m": 0.0}
    ]
    res = run_lockstep(Scenario.model_validate(data), until=AllArrived())
    arr = res.metrics["per_agent"][0]["arrival_s"]
    if arr is None:
        raise RuntimeError(f"{name}: a lone agent ({far}) did not arrive along its {lengths[far]:.1f} m route")
    return float(arr), far, round(lengths[far], 2)


def run_one(task: tuple[str, int, int, float, float | None]) -> dict:
    """One seed of one case (routes off when `clear_m` is 0; the file's duration unless given)."""
    name, n, seed, clear_m, duration_s = task
    scn = _scenario(name, n, duration_s, route_clear_m=clear_m)
    t0 = time.perf_counter()
    m = run_lockstep(scn, seed=seed, until=AllArrived()).metrics
    return {
        "case": f"{name} N={n}", "seed": seed, "route_clear_m": clear_m,
        "success": m["arrived"] == n and m["safety_violations"] == 0, "arrived": m["arrived"],
        "makespan_s": m["makespan_s"], "min_separation_m": m["min_separation_m"],
        "safety_violations": m["safety_violations"], "min_obstacle_clearance_m": m["min_obstacle_clearance_m"],
        "not_arrived_status": sorted(r["status"] or "-" for r in m["per_agent"] if r["arrival_s"] is None),
        "wall_s": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


FENCE = [[-6.5, -6.5], [6.5, -6.5], [6.5, 6.5], [-6.5, 6.5]]
MOVED = (0, 8, 3, 11, 5, 13)  # three pairs of antipodes: no agent's goal is where a refused one holds


def fence_swap(seed: int) -> Scenario:
    """The 16-agent swap with own targets to the antipodes, those of MOVED 2.2 times as far, in a fence."""
    scn = load_scenario(shipped_scenario("swap-circle"))
    d = scn.model_dump()
    d["agents"].pop("list", None)
    starts = [(a.id, a.x0_m, a.y0_m) for a in scn.agents_at(seed)]
    far = [2.2 if k in MOVED else 1.0 for k in range(len(starts))]
    d["events"] = [{"t_s": 3.0, "kind": "target", "agent": a, "x_m": -x * far[k], "y_m": -y * far[k],
                    "radius_m": 0.0} for k, (a, x, y) in enumerate(starts)]  # fmt: skip
    d["fence"] = {"polygon_m": FENCE, "z_max_m": 3.0}
    d["duration_s"] = 45.0
    return Scenario.model_validate(d)


def run_fence(seed: int) -> dict:
    """One seed of the fenced swap: refusals counted from the states as they were published."""
    refused: set[str] = set()

    def tap(t_s: float, key: str, payload: bytes | None) -> None:
        if "/state/" in key and payload:
            st = decode_state(payload)
            if st.refusal is not None:
                refused.add(st.id)

    m = run_lockstep(fence_swap(seed), seed=seed, tap=tap).metrics
    return {"seed": seed, "refused": len(refused), "arrived": m["arrived"], "violations": m["safety_violations"],
            "min_separation_m": m["min_separation_m"], "fence_excursion_m": m["fence_excursion_m"]}  # fmt: skip


def summarise_fence(runs: list[dict]) -> dict:
    """The fenced swap over its seeds."""
    return {
        "case": "swap-circle N=16 in a fence, 6 goals outside", "runs": len(runs),
        "refused_per_run": sorted({r["refused"] for r in runs}),
        "arrived_per_run": sorted({r["arrived"] for r in runs}),
        "runs_with_violations": sum(r["violations"] > 0 for r in runs),
        "min_separation_m": min(r["min_separation_m"] for r in runs),
        "fence_excursion_m_max": max(r["fence_excursion_m"] for r in runs),
    }  # fmt: skip


def random_map(rng: np.random.Generator, m: int = 50, side_m: float = 100.0) -> np.ndarray:
    """`m` obstacles in a square of `side_m`: half circles (0.3-2 m), half walls (up to 11 m, 0.1 m thick)."""
    obs = np.zeros((m, 6))
    h = side_m / 2
    for k in range(m):
        if rng.random() < 0.5:
            obs[k] = [CIRCLE, *rng.uniform(-h, h, 2), 0.0, 0.0, rng.uniform(0.3, 2.0)]
        else:
            a = rng.uniform(-h, h, 2)
            obs[k] = [SEGMENT, *a, *(a + rng.uniform(-8.0, 8.0, 2)), 0.1]
    return obs


def route_cost(maps: int, seed: int = 7) -> dict:
    """`plan_route` on random maps of 50 obstacles: median, p95 and largest time (ms), warm."""
    rng = np.random.default_rng(seed)
    pts = np.empty((route.MAX_LEGS, 2))
    route.plan_route(random_map(rng), 50, -40.0, 0.0, 40.0, 0.0, 0.6, pts)  # compiled before timing
    times, found, legs = [], 0, []
    for _ in range(maps):
        obs = random_map(rng)
        s, g = rng.uniform(-50.0, 50.0, 2), rng.uniform(-50.0, 50.0, 2)
        t0 = time.perf_counter()
        n = route.plan_route(obs, 50, s[0], s[1], g[0], g[1], 0.6, pts)
        times.append((time.perf_counter() - t0) * 1e3)
        found += n > 0
        legs.append(n)
    return {"maps": maps, "obstacles": 50, "area_m": [100.0, 100.0], "found": found,
            "legs_p50": statistics.median(legs), "ms_p50": round(statistics.median(times), 3),
            "ms_p95": round(float(np.percentile(times, 95)), 3), "ms_max": round(max(times), 3)}  # fmt: skip


def summarise(runs: list[dict], lone: tuple[float, str, float]) -> dict:
    """One row per case: success rate, makespan over the lone time (p50, p95), separation, clearance."""
    spans = [r["makespan_s"] for r in runs if r["makespan_s"] is not None]
    p95 = None if not spans else float(np.percentile(spans, 95))
    return {
        "case": runs[0]["case"], "runs": len(runs),
        "success_rate": round(sum(r["success"] for r in runs) / len(runs), 3),
        "lone_s": round(lone[0], 2), "lone_agent": lone[1], "lone_route_m": lone[2],
        "makespan_s_p50": None if not spans else round(statistics.median(spans), 2),
        "makespan_s_p95": None if p95 is None else round(p95, 2),
        "makespan_p95_over_lone": None if p95 is None else round(p95 / lone[0], 3),
        "min_separation_m": min(r["min_separation_m"] for r in runs),
        "runs_with_violations": sum(r["safety_violations"] > 0 for r in runs),
        "min_obstacle_clearance_m": min(r["min_obstacle_clearance_m"] for r in runs),
    }  # fmt: skip


def main() -> None:
    """Fly every case over the seeds (and once without routes), time the route, print and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results" / "bench_world.json"))
    args = ap.parse_args()
    cases, seeds = (QUICK, 1) if args.quick else (CASES, args.seeds)
    clear, off_s = AgentConfig(id="x").route_clear_m, (30.0 if args.quick else None)
    tasks = [(name, n, s, clear, None) for name, n in cases for s in range(seeds)]
    tasks += [(name, n, 0, 0.0, off_s) for name, n in cases]  # routes off: how many the walls trap
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        runs = pool.map(run_one, tasks, chunksize=1)
        lone = dict(zip(cases, pool.starmap(lone_time_s, cases), strict=True))
        fence_runs = pool.map(run_fence, range(1 if args.quick else seeds), chunksize=1)
    rows = []
    for name, n in cases:
        mine = [r for r in runs if r["case"] == f"{name} N={n}"]
        row = summarise([r for r in mine if r["route_clear_m"] > 0], lone[(name, n)])
        off = next(r for r in mine if r["route_clear_m"] == 0)
        row["without_routes_arrived"] = f"{off['arrived']} of {n}"
        rows.append(row)
        print(json.dumps(row))
    fence = summarise_fence(fence_runs)
    print(json.dumps(fence))
    cost = route_cost(20 if args.quick else 200)
    print("route, 50 obstacles in 100 m x 100 m:", json.dumps(cost))
    out = {"quick": args.quick, "seeds": seeds, "cases": rows, "fence": fence, "fence_runs": fence_runs,
           "route_cost": cost, "runs": runs,
           "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} in {out['wall_s']} s")


if __name__ == "__main__":
    main()
