"""Benchmark of the PSO planner against pyswarms and a NumPy PSO: time and quality on the same cost.

Every solver is timed in the same process, interleaved in rotating order scene by scene, on random 2-D
scenes of two families: *transit* (goal 1.5-4 m away, q neighbours in the 1-4 m annulus) and *hover* (goal
0.7-1.3 m away, the q nearest sites of a 1.732 m triangular ("hexagonal") lattice, jittered by 0.15 m per
axis), with m obstacle points 0.9-3 m away. Cells: q in {2, 10, 50} x m in {0, 5}. The scenes are fleet
scenes, so dd_ip = 1 m (Table 1, "1 m in the fleet"); dd_ij = 1.732 m.

The solvers all minimise the same cost: the range filtering of Algorithm 1 (neighbours within 3 m,
obstacles within 3 m) is applied once per scene, so "q" is the number of neighbours generated and
"q_eff" the mean number kept. ``swarm.plan`` gets the raw scene and filters itself, as a caller would.

Quality is the gap to f*, the best of a 401 x 401 grid refined by six 21 x 21 zooms around its five best
points and of every solver's answer: gap = (f(h) - f*) / |f*|. The table also gives the share of solves
within 1 % of the achievable improvement f(0) - f* (the stricter measure).

``--sweep`` times the bare kernel (warm, not interleaved) at several budgets (n_particles x n_iters +
n_polish) and scores them the same way: the measurement behind PlannerParams' defaults, summarised in
the docstring of ``swarm.pso.params.PlannerParams``. The timed ``swarm.plan`` includes validation, seeding
and the kernel dispatch; interleaving with pyswarms and the NumPy PSO leaves its caches cold, so it is
slower here than in a warm loop (the sweep's kernel figures are warm).

    python benchmarks/bench_planner.py [--quick | --scenes N] [--sweep] [--out FILE]

`--quick`: 3 scenes per cell (with `--sweep`, per cell and budget), in seconds; the JSON's meta says
`"quick": true` (the sweep's JSON is a plain list of rows).
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from harness import add_quick_option, result_path, run_meta, write_json

from swarm.pso import kernels
from swarm.pso.params import PlannerParams
from swarm.pso.planner import plan

H_MAX = 0.4
W, C1, C2 = 0.7298, 1.49618, 1.49618
# Every solver minimises the same function, the paper's cost (eq. 6), and quality is measured on it:
# our guard (a wall inside c + margin, swarm.pso.params) is off here, or it would be a different problem.
PARAMS = PlannerParams(dd_ip_m=1.0, guard=False)
PARAM_ARRAY = PARAMS.as_array()
CELLS = [(fam, q, m) for fam in ("transit", "hover") for q in (2, 10, 50) for m in (0, 5)]


def _ring(rng: np.random.Generator, n: int, r_lo: float, r_hi: float) -> np.ndarray:
    r = rng.uniform(r_lo, r_hi, n)
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)  # (n, 2)


_LATTICE = np.array(
    [(1.732 * (i + 0.5 * j), 1.732 * (np.sqrt(3) / 2) * j) for i in range(-8, 9) for j in range(-8, 9)
     if (i, j) != (0, 0)]
)
_LATTICE = _LATTICE[np.argsort(np.hypot(_LATTICE[:, 0], _LATTICE[:, 1]), kind="stable")]  # (288, 2)


def make_scene(rng: np.random.Generator, family: str, q: int, m: int) -> dict[str, np.ndarray]:
    """A raw scene (before range filtering) around a random agent position."""
    pos = rng.uniform(-2.0, 2.0, 2)
    if family == "transit":
        target = pos + _ring(rng, 1, 1.5, 4.0)[0]
        nbr = pos + _ring(rng, q, 1.0, 4.0)
    else:
        target = pos + _ring(rng, 1, 0.7, 1.3)[0]
        rot = rng.uniform(0.0, 2.0 * np.pi)
        c, s = np.cos(rot), np.sin(rot)
        sites = _LATTICE[:q] @ np.array([[c, s], [-s, c]])
        nbr = pos + sites + rng.uniform(-0.15, 0.15, (q, 2))
    obs = pos + _ring(rng, m, 0.9, 3.0)
    return {"pos": pos, "target": target, "nbr": np.ascontiguousarray(nbr), "dd": np.full(q, 1.732),
            "obs": np.ascontiguousarray(obs.reshape(m, 2))}


def filter_scene(sc: dict[str, np.ndarray], prm: PlannerParams = PARAMS) -> dict[str, np.ndarray]:
    """Algorithm 1's filtering, once: kept neighbours with their weights a_ij (eq. 3), kept obstacles."""
    d = np.hypot(*(sc["nbr"] - sc["pos"]).T)
    keep = d <= prm.range_m
    dob = np.hypot(*(sc["obs"] - sc["pos"]).T)
    return {"pos": sc["pos"], "target": sc["target"], "nbr": sc["nbr"][keep], "dd": sc["dd"][keep],
            "a": 1.0 + np.exp((prm.c_m - d[keep]) / prm.sigma), "obs": sc["obs"][dob <= prm.d_obs_m]}


def numpy_cost(h: np.ndarray, fs: dict[str, np.ndarray], prm: PlannerParams = PARAMS) -> np.ndarray:
    """Vectorised L_i (eq. 6) for h of shape (n, 2); returns (n,)."""
    x = fs["pos"] + h  # (n, 2)
    f = prm.rho * np.abs(np.hypot(*(fs["target"] - x).T) - prm.dd_ip_m)
    for xj, a, dd in zip(fs["nbr"], fs["a"], fs["dd"], strict=True):
        f += a * np.abs(np.hypot(*(xj - x).T) - dd)
    for xo in fs["obs"]:
        f += np.exp((prm.c_m - np.hypot(*(xo - x).T)) / prm.sigma)
    return f


def grid_optimum(fs: dict[str, np.ndarray], n: int = 401) -> float:
    """Minimum of L_i over an n x n grid of the box, refined by zooming around the five best points."""
    g = np.linspace(-H_MAX, H_MAX, n)
    gx, gy = np.meshgrid(g, g)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    f = numpy_cost(pts, fs)
    best = float(f.min())
    step = g[1] - g[0]
    for idx in np.argsort(f)[:5]:
        c = pts[idx]
        s = step
        for _ in range(6):
            lx = np.clip(np.linspace(c[0] - s, c[0] + s, 21), -H_MAX, H_MAX)
            ly = np.clip(np.linspace(c[1] - s, c[1] + s, 21), -H_MAX, H_MAX)
            zx, zy = np.meshgrid(lx, ly)
            zp = np.stack([zx.ravel(), zy.ravel()], axis=1)
            zf = numpy_cost(zp, fs)
            k = int(np.argmin(zf))
            c = zp[k]
            best = min(best, float(zf[k]))
            s /= 10.0
    return best


def numpy_pso(fs: dict[str, np.ndarray], rng: np.random.Generator, n: int = 40, iters: int = 50) -> np.ndarray:
    """A straightforward vectorised global-best PSO, clipped to the box, constriction coefficients."""
    vmax = 0.5 * 2 * H_MAX
    x = rng.uniform(-H_MAX, H_MAX, (n, 2))
    v = rng.uniform(-vmax, vmax, (n, 2))
    pb = x.copy()
    pf = numpy_cost(x, fs)
    g = pb[np.argmin(pf)].copy()
    for _ in range(iters):
        r1 = rng.random((n, 2))
        r2 = rng.random((n, 2))
        v = np.clip(W * v + C1 * r1 * (pb - x) + C2 * r2 * (g - x), -vmax, vmax)
        x = np.clip(x + v, -H_MAX, H_MAX)
        f = numpy_cost(x, fs)
        better = f < pf
        pb[better] = x[better]
        pf[better] = f[better]
        g = pb[np.argmin(pf)].copy()
    return g


def pyswarms_pso(fs: dict[str, np.ndarray], n: int = 40, iters: int = 50) -> np.ndarray:
    """pyswarms as users write it (default periodic boundary handling)."""
    import pyswarms as ps

    opt = ps.single.GlobalBestPSO(n_particles=n, dimensions=2, options={"c1": C1, "c2": C2, "w": W},
                                  bounds=(np.full(2, -H_MAX), np.full(2, H_MAX)))
    _, best = opt.optimize(numpy_cost, iters, verbose=False, fs=fs)
    return np.asarray(best)


def kernel_pso(sc: dict[str, np.ndarray], n: int, iters: int, seed: int, polish: int = 0) -> np.ndarray:
    """Our kernel called directly (no validation), on the raw scene."""
    h = np.empty(2)
    kernels.pso_solve(sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"], PARAM_ARRAY, n, iters, polish,
                      np.uint64(seed), h, False, h)
    return h


def _solvers(sc: dict, fs: dict, k: int, rng: np.random.Generator) -> dict[str, Callable[[], np.ndarray]]:
    return {
        "swarm.plan": lambda: plan(sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"], PARAMS, k),
        "kernel 40x50": lambda: kernel_pso(sc, 40, 50, k),
        "numpy 40x50": lambda: numpy_pso(fs, rng),
        "pyswarms 40x50": lambda: pyswarms_pso(fs),
    }


def _warm_up() -> None:
    rng = np.random.default_rng(0)
    sc = make_scene(rng, "transit", 3, 2)
    for _ in range(3):
        plan(sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"], PARAMS, 0)
        kernel_pso(sc, 40, 50, 0)
        pyswarms_pso(filter_scene(sc))


def _quality(fs: dict, hs: dict[str, np.ndarray]) -> tuple[float, float, dict[str, float]]:
    f0 = float(numpy_cost(np.zeros((1, 2)), fs)[0])
    fvals = {name: float(numpy_cost(h.reshape(1, 2), fs)[0]) for name, h in hs.items()}
    fstar = min(grid_optimum(fs), *fvals.values())
    return fstar, f0, fvals


def run_cell(family: str, q: int, m: int, n_scenes: int, seed: int) -> dict:
    """Time and score every solver on ``n_scenes`` scenes of one cell."""
    rng = np.random.default_rng([seed, q, m, family == "hover"])
    np.random.seed(seed)  # pyswarms draws from the global NumPy stream
    names = list(_solvers({}, {}, 0, rng))
    times = {n: [] for n in names}
    gaps = {n: [] for n in names}
    impr = {n: [] for n in names}
    q_eff = []
    for s in range(n_scenes):
        sc = make_scene(rng, family, q, m)
        fs = filter_scene(sc)
        q_eff.append(len(fs["dd"]))
        solvers = _solvers(sc, fs, s, rng)
        order = names[s % len(names):] + names[: s % len(names)]
        hs = {}
        for name in order:
            t0 = time.perf_counter_ns()
            hs[name] = solvers[name]()
            times[name].append((time.perf_counter_ns() - t0) / 1e3)
        fstar, f0, fvals = _quality(fs, hs)
        for name in names:
            gaps[name].append((fvals[name] - fstar) / max(abs(fstar), 1e-9))
            impr[name].append((fvals[name] - fstar) / max(f0 - fstar, 1e-9))
    out = {"family": family, "q": q, "m": m, "q_eff": float(np.mean(q_eff)), "scenes": n_scenes, "solvers": {}}
    for name in names:
        t = np.array(times[name])
        g = np.array(gaps[name])
        out["solvers"][name] = {
            "median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "gap_median": float(np.median(g)), "gap_p95": float(np.percentile(g, 95)),
            "within_1pct": float(np.mean(g <= 0.01)),
            "within_1pct_improvement": float(np.mean(np.array(impr[name]) <= 0.01)),
        }
    s = out["solvers"]
    out["pyswarms_over_plan"] = s["pyswarms 40x50"]["median_us"] / s["swarm.plan"]["median_us"]
    out["pyswarms_over_kernel40x50"] = s["pyswarms 40x50"]["median_us"] / s["kernel 40x50"]["median_us"]
    return out


def sweep(n_scenes: int, budgets: list[tuple[int, int, int]], seed: int) -> list[dict]:
    """Quality and time of the kernel for several budgets (n_particles, n_iters), per cell."""
    rows = []
    for family, q, m in CELLS:
        rng = np.random.default_rng([seed, q, m, family == "hover", 7])
        scenes = [make_scene(rng, family, q, m) for _ in range(n_scenes)]
        filt = [filter_scene(sc) for sc in scenes]
        fstars = [grid_optimum(fs) for fs in filt]
        for n, it, pol in budgets:
            t, g, g1 = [], [], []
            for s, (sc, fs, fstar) in enumerate(zip(scenes, filt, fstars, strict=True)):
                t0 = time.perf_counter_ns()
                h = kernel_pso(sc, n, it, s, pol)
                t.append((time.perf_counter_ns() - t0) / 1e3)
                f = float(numpy_cost(h.reshape(1, 2), fs)[0])
                f0 = float(numpy_cost(np.zeros((1, 2)), fs)[0])
                g.append((f - fstar) / max(abs(fstar), 1e-9))
                g1.append((f - fstar) / max(f0 - fstar, 1e-9))
            g = np.array(g)
            rows.append({"family": family, "q": q, "m": m, "n_particles": n, "n_iters": it, "n_polish": pol,
                         "median_us": float(np.median(t)), "gap_median": float(np.median(g)),
                         "gap_p95": float(np.percentile(g, 95)), "gap_max": float(g.max()),
                         "within_1pct": float(np.mean(g <= 0.01)),
                         "within_1pct_improvement": float(np.mean(np.array(g1) <= 0.01))})
            r = rows[-1]
            print(f"{family:7s} q={q:2d} m={m} {n:3d}x{it:3d}+{pol:3d} {r['median_us']:7.1f} us  gap med "
                  f"{r['gap_median']:.2e} p95 {r['gap_p95']:.2e} max {r['gap_max']:.2e} "
                  f"<=1% {r['within_1pct']:.3f} <=1%impr {r['within_1pct_improvement']:.3f}", flush=True)
    return rows


def _print_table(cells: list[dict]) -> None:
    head = (f"{'cell':22s} {'solver':15s} {'median us':>10s} {'p99 us':>9s} {'gap med':>9s} {'gap p95':>9s}"
            f" {'<=1%':>6s} {'<=1%impr':>8s}")
    print(head)
    print("-" * len(head))
    for c in cells:
        label = f"{c['family']} q={c['q']}({c['q_eff']:.1f}) m={c['m']}"
        for name, r in c["solvers"].items():
            print(f"{label:22s} {name:15s} {r['median_us']:10.1f} {r['p99_us']:9.1f} {r['gap_median']:9.1e}"
                  f" {r['gap_p95']:9.1e} {r['within_1pct']:6.3f} {r['within_1pct_improvement']:8.3f}")
            label = ""
        print(f"{'':22s} pyswarms/plan = {c['pyswarms_over_plan']:.1f}x, "
              f"pyswarms/kernel40x50 = {c['pyswarms_over_kernel40x50']:.1f}x")


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark, print the table and write benchmarks/results/bench_planner.json."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_quick_option(ap, "3 scenes per cell instead of 300")
    ap.add_argument("--scenes", type=int, default=None, help="scenes per cell")
    ap.add_argument("--seed", type=int, default=2017)
    ap.add_argument("--sweep", action="store_true", help="sweep the kernel's budget instead")
    ap.add_argument("--out", type=Path, default=None, help="the JSON file (default bench_planner[_sweep].json)")
    args = ap.parse_args(argv)
    n_scenes = args.scenes or (3 if args.quick else 300)
    logging.getLogger("pyswarms").setLevel(logging.ERROR)
    _warm_up()
    if args.sweep:
        budgets = [(10, 10, 80), (12, 12, 100), (16, 16, 100), (20, 20, 0), (40, 50, 0)]
        rows = sweep(n_scenes, budgets, args.seed)
        out = write_json(args.out or result_path("bench_planner_sweep"), rows)
        print(f"wrote {out}")
        return
    cells = [run_cell(fam, q, m, n_scenes, args.seed) for fam, q, m in CELLS]
    _print_table(cells)
    meta = {"params": PARAMS.model_dump(), "scenes_per_cell": n_scenes, "seed": args.seed, "quick": args.quick,
            "numpy": np.__version__, **run_meta()}
    out = write_json(args.out or result_path("bench_planner"), {"meta": meta, "cells": cells})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
