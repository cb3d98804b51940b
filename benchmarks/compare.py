"""A speed guard: the headline figures of a git revision and of the working tree, side by side.

    python benchmarks/compare.py REF [--quick] [--repeats N] [--only KIND,...] [--share-cache] [--out FILE]

REF (any revision git names: a commit, a tag, HEAD~3) is checked out with `git worktree add --detach`
into a temporary directory, removed at the end. Every measurement is a child process run with
PYTHONPATH set to one tree (REF's checkout or this working tree) and its working directory outside
the repository, so the same command measures each tree's code on the same machine. The runs are
interleaved (REF, tree, REF, tree, ...), `--repeats` of each (default 3; 1 under --quick), and each
figure is the median over its runs. Before any figure, each tree's numba kernels are compiled or
loaded from its cache by a child of their own, so no figure counts a compilation; a tree whose
agents fly kernels compiled ahead of time (agents/compiled.py) has them built then, as its tests do.

The figures (each on the scenario file and the code of its own tree):
  1. lockstep 300: wall seconds of `agents.lockstep.run_lockstep` on scenarios/scale-lattice.toml with
     300 agents (25 s of flight), after a warm-up run of 4 agents in the same process; x real time
     (flight seconds / wall seconds) and safety violations.
  2. lockstep 1000: the same with 1000 agents.
  3. plan: median microseconds of one `swarm.plan` call over 200 fixed random scenes (seeded, the
     same for both trees): 10 neighbours 1-2.5 m away, 5 obstacle points 0.9-2 m away, the goal
     1.5-4 m away; warm (a first pass over the scenes is not timed).
  4. fleet of 10: 10 plain `python -m agents` processes on loopback (explicit endpoints, multicast
     off) for a 20 s window once all fly: CPU % of a core per agent, RSS MiB per agent (sampled every
     ~2 s) and USS and PSS MiB per agent (smaps at the window's end), medians over the agents, and
     the state latency p99 seen by a raw Zenoh observer (fleet_observer.py).
  5. host run of 300: `python -m swarm.cli launch scale-lattice.toml --router --agents 300
     --agents-per-process 50 --json`: wall seconds of the whole command, deadline misses, safety
     violations, minimum separation and arrived agents from its metrics.
  6. host wake-up of 250: CPU per wake-up of a host of 250 agents beside another one on an
     in-memory network, in one process (benchmarks/bench_host.py, its median and p90 over 150 wake-ups).

`--only lockstep,plan,fleet,host,hosttick` measures those kinds of figure alone (to chase one ratio with more
repeats). `--quick` (seconds, for benchmarks/run_quick.py): every kind of figure by the same code at tiny sizes,
once per tree, both trees' runs of a figure at the same time (two threads; each tree's children pick
ports from a slice of their own, `port_slices`): lockstep with 30 agents for 4 s of flight, 20
scenes, a fleet of 2 for a 2 s window after 0.5 s of settling, a host run of 2 agents in one process
for 4 s of flight (the scenario file is copied with its duration shortened); its JSON's meta says
"quick": true. Under `--quick` (or with `--share-cache`) the tree's kernels are primed first (under
`--quick`, only if its numba cache does not look warm already), and if REF's packages hold exactly
the tree's sources (REF == HEAD of a clean tree, as in CI) their numba cache is copied into REF's
checkout (`share_numba_cache`) instead of REF compiling them all again.

The table gives each figure for REF and for the tree, their ratio tree / REF and which way is better;
the JSON (default benchmarks/results/compare.json) holds every run as well. A run that fails (a child
exits non-zero or times out) is reported and left out of its figure's median; the exit code is then 1.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet_run import SETTLE_S, start_fleet, wait_observed
from fleet_run import measure as measure_window
from harness import (
    Procs,
    add_out_option,
    add_quick_option,
    median,
    ratio,
    run_meta,
    wait_file,
    window_stats,
    write_json,
)

from swarm.bus.zenoh_config import PORT_SLICE_ENV, port_slices
from swarm.testing.agent import numba_cache_looks_warm

ROOT = Path(__file__).resolve().parents[1]
PICKING_PORTS = threading.Lock()  # free_port in this process, from the threads of sides run at once
SCENARIO = "scenarios/scale-lattice.toml"
MIB = 2**20

# Run in a child with PYTHONPATH = a tree: the imported code is that tree's (checked by `root`).
LOCKSTEP_CHILD = """
import json, sys, time
from pathlib import Path
import agents
from agents.lockstep import run_lockstep
from swarm.scenario import load_scenario
path, n, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
base = load_scenario(path)
run_lockstep(base.with_agents(4))  # numba's kernels loaded before the clock starts
scn = base.with_agents(n)
t0 = time.perf_counter()
m = run_lockstep(scn).metrics
wall = time.perf_counter() - t0
Path(out).write_text(json.dumps({"root": str(Path(agents.__file__).resolve().parents[1]), "wall_s": wall,
    "duration_s": scn.duration_s, "agents": m.get("agents"), "safety_violations": m.get("safety_violations"),
    "min_separation_m": m.get("min_separation_m")}))
"""

PLAN_CHILD = """
import json, sys, time
from pathlib import Path
import numpy as np
import swarm
from swarm import PlannerParams, plan
n_scenes, out = int(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(2017)
def ring(n, lo, hi):
    r = rng.uniform(lo, hi, n)
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
scenes = []
for _ in range(n_scenes):
    pos = rng.uniform(-2.0, 2.0, 2)
    scenes.append((pos, pos + ring(1, 1.5, 4.0)[0], np.ascontiguousarray(pos + ring(10, 1.0, 2.5)),
                   np.full(10, 1.732), np.ascontiguousarray(pos + ring(5, 0.9, 2.0))))
prm = PlannerParams(dd_ip_m=1.0)
for k, sc in enumerate(scenes):  # warm: the first pass is not timed
    plan(*sc, prm, k)
us = []
for k, sc in enumerate(scenes):
    t0 = time.perf_counter_ns()
    plan(*sc, prm, k)
    us.append((time.perf_counter_ns() - t0) / 1e3)
Path(out).write_text(json.dumps({"root": str(Path(swarm.__file__).resolve().parents[1]),
    "plan_us": float(np.median(us)), "scenes": n_scenes}))
"""

PRIME_CHILD = """
import inspect, sys
from agents.config import AgentConfig
from agents.lockstep import run_lockstep
from agents.warmup import warm_up
from swarm.scenario import load_scenario
cfg = AgentConfig(id="prime", fleet="prime")
if "agents" in inspect.signature(warm_up).parameters:  # newer trees: a process of many agents' kernels too
    warm_up(cfg, agents=64)
else:
    warm_up(cfg)
run_lockstep(load_scenario(sys.argv[1]).with_agents(4))
"""


@dataclass(frozen=True)
class Side:
    """One of the two trees measured: its label, its root (PYTHONPATH) and a scratch directory."""

    label: str
    root: Path
    tmp: Path
    ports: str | None = None  # its children's SWARM_PORT_SLICE, when both sides run at once

    def env(self) -> dict[str, str]:
        """What a child's environment adds: this tree first on sys.path (and its own ports, if any)."""
        return {"PYTHONPATH": str(self.root), **({PORT_SLICE_ENV: self.ports} if self.ports else {})}


@dataclass(frozen=True)
class Sizes:
    """The sizes of one run's figures, full or --quick."""

    lockstep: tuple[int, ...]
    flight_s: float | None  # None: the scenario's own duration
    scenes: int
    fleet: int
    window_s: float
    host: int
    per_process: int
    settle_s: float = SETTLE_S  # the fleet's, from all flying to its window
    tick_agents: int = 250  # the in-process host's agents (bench_host.py)
    tick_ticks: int = 150  # and its wake-ups measured


FULL = Sizes(lockstep=(300, 1000), flight_s=None, scenes=200, fleet=10, window_s=20.0, host=300, per_process=50)
QUICK = Sizes(lockstep=(30,), flight_s=4.0, scenes=20, fleet=2, window_s=2.0, host=2, per_process=2, settle_s=0.5,
              tick_agents=10, tick_ticks=10)


# ---- children ---------------------------------------------------------------------------------
def run_child(side: Side, cmd: list[str], name: str, timeout_s: float) -> float:
    """Run `cmd` for `side` to its end (its own process group, stopped by pid); its wall seconds.

    Raises:
        RuntimeError: it exited non-zero or ran past `timeout_s` (the end of its log is quoted).
    """
    procs = Procs(side.tmp)
    t0 = time.monotonic()
    try:
        p = procs.spawn(cmd, name, env=side.env())
        while p.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.05)
        wall = time.monotonic() - t0
        timed_out = p.poll() is None
    finally:
        procs.close(grace_s=10.0)
    if timed_out or p.returncode != 0:
        log = procs.log(0, name).read_text(errors="replace").splitlines()[-12:]
        why = f"timed out after {timeout_s:g} s" if timed_out else f"exit code {p.returncode}"
        raise RuntimeError(f"{name} on {side.label}: {why}; the end of its log:\n" + "\n".join(log))
    return wall


def python_child(side: Side, script: str, args: list[str], name: str, timeout_s: float) -> dict[str, Any]:
    """`python -P -c script args... OUT` for `side`; the JSON it wrote to OUT, checked to be of its tree."""
    out = side.tmp / f"{name}-{uuid.uuid4().hex[:8]}.json"
    run_child(side, [sys.executable, "-P", "-c", script, *args, str(out)], name, timeout_s)
    got = json.loads(out.read_text())
    if Path(got.pop("root")) != side.root.resolve():
        raise RuntimeError(f"{name} on {side.label} imported the code of another tree")
    return got


def scenario_file(side: Side, flight_s: float | None) -> Path:
    """The tree's scale-lattice.toml, or a copy of it in its scratch directory with `flight_s` of flight."""
    src = side.root / SCENARIO
    if flight_s is None:
        return src
    dst = side.tmp / f"scale-lattice-{flight_s:g}s.toml"
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {flight_s}", src.read_text())
    if n != 1:
        raise RuntimeError(f"{src}: no duration_s line to shorten")
    dst.write_text(text)
    return dst


# ---- the figures: each takes one side and returns its numbers for one run ---------------------------
def lockstep(side: Side, sz: Sizes, n: int) -> dict[str, Any]:
    """Figures 1 and 2: one timed `run_lockstep` of `n` agents after a small warm-up in the same process."""
    got = python_child(side, LOCKSTEP_CHILD, [str(scenario_file(side, sz.flight_s)), str(n)], f"lockstep{n}", 3600)
    got["x_real_time"] = got["duration_s"] / got["wall_s"]
    return got


def planner(side: Side, sz: Sizes) -> dict[str, Any]:
    """Figure 3: the median microseconds of a warm `swarm.plan` over the fixed scenes."""
    return python_child(side, PLAN_CHILD, [str(sz.scenes)], "plan", 600)


def fleet(side: Side, sz: Sizes) -> dict[str, Any]:
    """Figure 4: a fleet of plain agents on loopback, measured over a window once every agent flies."""
    procs = Procs(side.tmp)
    name = f"cmp-{uuid.uuid4().hex[:8]}"
    try:
        with PICKING_PORTS:  # this process picks the agents' ports: one side at a time
            lay = start_fleet(procs, name, sz.fleet, side.tmp, 0.1, tree=side.root, raw_pair=False)
        wait_observed(procs, lay, time.time(), timeout_s=120.0)
        time.sleep(sz.settle_s)
        win = measure_window({k: p.pid for k, p in lay.agents.items()}, sz.window_s)
    finally:
        procs.close()
    assert lay.observed is not None
    rows = wait_file(lay.observed, 15.0)["rx"]
    cpu = [100 * (c1.user + c1.system - c0.user - c0.system) / win.elapsed_s
           for c0, c1 in ((win.cpu0[k], win.cpu1[k]) for k in lay.ids)]  # fmt: skip
    rss = [median(win.rss[k]) / MIB for k in lay.ids]
    uss = [win.full[k].uss / MIB for k in lay.ids]
    pss = [win.full[k].pss / MIB for k in lay.ids]
    lat = window_stats(rows, win.w0, win.w1, chunks=5 if sz.window_s >= 10 else 1)
    return {"cpu_pct": median(cpu), "rss_mib": median(rss), "uss_mib": median(uss), "pss_mib": median(pss),
            "latency_p99_ms": lat["p99_ms"], "states": lat["pooled"]["n"]}  # fmt: skip


def host_tick(side: Side, sz: Sizes) -> dict[str, Any]:
    """Figure 6: CPU per wake-up of a host of `sz.tick_agents` beside another, in one process (bench_host.py)."""
    src = (Path(__file__).resolve().parent / "bench_host.py").read_text()
    return python_child(side, src, ["--child", str(sz.tick_agents), str(sz.tick_ticks)], "hosttick", 1800)


def host_run(side: Side, sz: Sizes) -> dict[str, Any]:
    """Figure 5: `swarm launch --router` of the lattice on this host; the command's wall time and metrics."""
    out = side.tmp / f"launch-{uuid.uuid4().hex[:8]}"
    scn = scenario_file(side, sz.flight_s)
    cmd = [sys.executable, "-P", "-m", "swarm.cli", "launch", str(scn), "--router", "--agents", str(sz.host),
           "--agents-per-process", str(sz.per_process), "--json", "--out", str(out)]  # fmt: skip
    wall = run_child(side, cmd, f"launch{sz.host}", 3600)
    m = json.loads((out / "metrics.json").read_text())
    keep = ("deadline_misses", "safety_violations", "min_separation_m", "arrived")
    return {"wall_s": wall, **{k: m.get(k) for k in keep}}


# ---- the comparison ---------------------------------------------------------------------------
# (figure, field in its runs, label, unit, which way is better)
ROWS = {
    "lockstep": [("wall_s", "wall", "s", "lower"), ("x_real_time", "x real time", "", "higher"),
                 ("safety_violations", "safety violations", "", "lower (0)")],
    "plan": [("plan_us", "swarm.plan", "us", "lower")],
    "fleet": [("cpu_pct", "CPU per agent", "% core", "lower"), ("rss_mib", "RSS per agent", "MiB", "lower"),
              ("uss_mib", "USS per agent", "MiB", "lower"), ("pss_mib", "PSS per agent", "MiB", "lower"),
              ("latency_p99_ms", "state latency p99", "ms", "lower")],
    "host": [("wall_s", "wall", "s", "lower"), ("deadline_misses", "deadline misses", "", "lower"),
             ("safety_violations", "safety violations", "", "lower (0)"),
             ("min_separation_m", "min separation", "m", "higher"), ("arrived", "arrived", "", "higher")],
    "hosttick": [("cpu_ms_median", "CPU per wake-up", "ms", "lower"), ("cpu_ms_p90", "CPU per wake-up p90", "ms",
                  "lower")],
}  # fmt: skip


def figures(sz: Sizes) -> list[tuple[str, str, Callable[[Side], dict[str, Any]]]]:
    """(name, kind in ROWS, measure one side) of every figure of a run of these sizes."""
    out: list[tuple[str, str, Callable[[Side], dict[str, Any]]]] = []
    flight = "" if sz.flight_s is None else f" ({sz.flight_s:g} s)"
    for n in sz.lockstep:
        out.append((f"lockstep {n}{flight}", "lockstep", lambda s, n=n: lockstep(s, sz, n)))
    out.append((f"plan ({sz.scenes} scenes)", "plan", lambda s: planner(s, sz)))
    out.append((f"fleet of {sz.fleet} ({sz.window_s:g} s)", "fleet", lambda s: fleet(s, sz)))
    out.append((f"host run of {sz.host}{flight}", "host", lambda s: host_run(s, sz)))
    out.append((f"host wake-up of {sz.tick_agents} (in process)", "hosttick", lambda s: host_tick(s, sz)))
    return out


def attempt(fn: Callable[[Side], dict[str, Any]], side: Side) -> dict[str, Any]:
    """One run of a figure; a run that failed is `{"error": why}` (its fields are then missing)."""
    try:
        return fn(side)
    except (RuntimeError, TimeoutError, OSError, ValueError, KeyError) as exc:
        print(f"  failed: {exc}", flush=True)
        return {"error": str(exc)}


def compare(
    sides: tuple[Side, Side], sz: Sizes, repeats: int, only: set[str] | None = None, at_once: bool = False
) -> list[dict[str, Any]]:
    """Every figure (of the kinds in `only`), REF and tree interleaved `repeats` times; a row per figure and field.

    `at_once` (--quick): each run of a figure on both sides at the same time, in two threads.
    """
    rows: list[dict[str, Any]] = []
    for name, kind, fn in figures(sz):
        if only is not None and kind not in only:
            continue
        runs: dict[str, list[dict[str, Any]]] = {s.label: [] for s in sides}
        for k in range(repeats):
            if at_once:
                both = " and ".join(s.label for s in sides)
                print(f"{name} on {both} at once ({k + 1} of {repeats}) ...", flush=True)
                with ThreadPoolExecutor(len(sides)) as pool:
                    for s, got in zip(sides, pool.map(attempt, [fn] * len(sides), sides), strict=True):
                        runs[s.label].append(got)
                continue
            for s in sides:
                print(f"{name} on {s.label} ({k + 1} of {repeats}) ...", flush=True)
                runs[s.label].append(attempt(fn, s))
        errors = [r["error"] for s in sides for r in runs[s.label] if "error" in r]
        for field, label, unit, better in ROWS[kind]:
            ref, tree = (median(r.get(field) for r in runs[s.label]) for s in sides)
            rows.append({"figure": name, "field": field, "label": label, "unit": unit, "better": better,
                         "ref": ref, "tree": tree, "ratio": ratio(tree, ref),
                         "ref_runs": [r.get(field) for r in runs[sides[0].label]],
                         "tree_runs": [r.get(field) for r in runs[sides[1].label]], "errors": errors})  # fmt: skip
    return rows


def fmt(x: float | None) -> str:
    """A figure to about four significant digits; '-' for none."""
    if x is None:
        return "-"
    return f"{x:.0f}" if abs(x) >= 1000 or float(x).is_integer() else f"{x:.4g}"


def print_table(rows: list[dict[str, Any]], ref_label: str) -> None:
    """figure, REF, tree, tree / REF and which way is better, one line per field."""
    names = [f"{r['figure']}: {r['label']}" + (f" [{r['unit']}]" if r["unit"] else "") for r in rows]
    w = max(len("figure"), *map(len, names))
    rw = max(10, len(ref_label))
    print(f"\n{'figure':<{w}}  {ref_label:>{rw}}  {'tree':>10}  {'tree/REF':>8}  better")
    print(f"{'-' * w}  {'-' * rw}  {'-' * 10}  {'-' * 8}  ------")
    for name, r in zip(names, rows, strict=True):
        q = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        print(f"{name:<{w}}  {fmt(r['ref']):>{rw}}  {fmt(r['tree']):>10}  {q:>8}  {r['better']}")


# ---- the two trees ----------------------------------------------------------------------------
def git(*args: str) -> str:
    """`git -C ROOT args...`'s stdout; SystemExit with git's own message if it fails."""
    p = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise SystemExit(f"compare.py: git {' '.join(args)}: {p.stderr.strip()}")
    return p.stdout.strip()


def share_numba_cache(src: Path, dst: Path) -> list[str]:
    """Copy `src`'s numba cache into the checkout `dst` if `dst`'s code is `src`'s; the packages copied.

    The packages are the top-level folders with an `__init__.py` (but `tests`). Their cache files
    (`__pycache__/*.nbi`, `*.nbc`) are copied only if both trees have the same packages, holding the
    same .py files with the same bytes: numba keys a cached kernel by its own source file's content,
    not by the kernels it inlines from other files, so one file that differs anywhere could leave a
    stale kernel. Then REF loads what it would have compiled (REF == HEAD in CI: its compilation is
    skipped). Otherwise nothing is copied and REF compiles for itself.
    """

    def packages(root: Path) -> list[str]:
        return sorted(p.parent.name for p in root.glob("*/__init__.py") if p.parent.name != "tests")

    def sources(root: Path, pkg: str) -> dict[Path, bytes]:
        return {p.relative_to(root): p.read_bytes() for p in (root / pkg).rglob("*.py")}

    pkgs = packages(src)
    if not pkgs or pkgs != packages(dst) or any(sources(src, pkg) != sources(dst, pkg) for pkg in pkgs):
        return []
    for pkg in pkgs:
        for p in [p for pat in ("*.nbi", "*.nbc") for p in (src / pkg).rglob(f"__pycache__/{pat}")]:
            to = dst / p.relative_to(src)
            to.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, to)
    return pkgs


def prime(side: Side, sz: Sizes) -> None:
    """Compile (a fresh checkout) or load every numba kernel of `side` once, before any figure is timed."""
    print(f"numba kernels of {side.label} (compiled the first time) ...", flush=True)
    scn = scenario_file(side, sz.flight_s)
    wall = run_child(side, [sys.executable, "-P", "-c", PRIME_CHILD, str(scn)], "prime", 1800)
    print(f"  {wall:.1f} s", flush=True)
    if (side.root / "agents" / "compiled.py").exists():  # a tree whose agents fly kernels compiled ahead
        wall = run_child(side, [sys.executable, "-P", "-m", "agents.compiled", "build"], "compiled", 1800)
        print(f"  the agents' kernels compiled ahead (or found): {wall:.1f} s", flush=True)


def main(argv: list[str] | None = None) -> int:
    """Compare REF with the working tree (see the module docstring); 0 if every run of every figure succeeded."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ref", metavar="REF", help="the git revision to compare the working tree with")
    ap.add_argument("--repeats", type=int, default=None, help="runs of each figure per tree (default 3, quick 1)")
    add_quick_option(ap, "lockstep 30 agents for 4 s, 20 scenes, a fleet of 2 for 2 s, 2 hosted for 4 s")
    ap.add_argument("--only", default=None, metavar="KIND,...", help=f"only these kinds: {', '.join(ROWS)}")
    ap.add_argument("--share-cache", action="store_true",
                    help="REF loads the tree's numba cache when its sources are the tree's (always under --quick)")
    add_out_option(ap, "compare")
    a = ap.parse_args(argv)
    only = None if a.only is None else set(a.only.split(","))
    if only is not None and not only <= set(ROWS):
        ap.error(f"--only: unknown kind(s) {', '.join(sorted(only - set(ROWS)))}; known: {', '.join(ROWS)}")
    sz, repeats = (QUICK if a.quick else FULL), a.repeats or (1 if a.quick else 3)
    out_path = a.out.resolve()
    tmp = Path(tempfile.mkdtemp(prefix="swarm-compare-"))
    wt = tmp / "ref"
    t0 = time.monotonic()
    cwd = Path.cwd()
    try:
        git("worktree", "add", "--detach", str(wt), a.ref)
        ref_commit = git("-C", str(wt), "rev-parse", "HEAD")
        head, dirty = git("rev-parse", "HEAD"), bool(git("status", "--porcelain"))
        os.chdir(tmp)  # every child's working directory: outside the repository
        ports = port_slices(2) if a.quick else [None, None]  # at once: each side's children pick their own ports
        sides = (Side(f"REF {a.ref}", wt, tmp / "a", ports[0]), Side("tree", ROOT, tmp / "b", ports[1]))
        for s in sides:
            s.tmp.mkdir()
        shared: list[str] = []
        if a.share_cache or a.quick:
            if not (a.quick and numba_cache_looks_warm()):
                prime(sides[1], sz)  # the tree's kernels first: REF may load them
            if shared := share_numba_cache(ROOT, wt):  # then REF's are the ones the tree's priming left
                print(f"REF's {', '.join(shared)}: the tree's very sources; their numba cache copied", flush=True)
            else:
                prime(sides[0], sz)
        else:
            for s in sides:
                prime(s, sz)
        rows = compare(sides, sz, repeats, only, at_once=a.quick)
    finally:
        os.chdir(cwd)
        if wt.exists():
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=False)
        shutil.rmtree(tmp, ignore_errors=True)
    print_table(rows, sides[0].label)
    meta = {**run_meta(), "quick": a.quick, "ref": a.ref, "ref_commit": ref_commit,
            "tree": str(ROOT), "tree_head": head, "tree_dirty": dirty,
            "repeats": repeats, "only": sorted(only) if only else None, "sizes": sz.__dict__,
            "numba_cache_shared": shared,
            "wall_s": round(time.monotonic() - t0, 1)}  # fmt: skip
    print(f"\nwrote {write_json(out_path, {'meta': meta, 'rows': rows})} ({meta['wall_s']:.0f} s)")
    failed = sorted({r["figure"] for r in rows if r["errors"]})
    if failed:
        print(f"runs failed (their errors are in the JSON): {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
