"""Every benchmark, scaled down, in parallel lanes: each must exit 0 and write its JSON, in seconds.

    python benchmarks/run_quick.py [--jobs 4] [--only NAME,...] [--timeout 180] [--keep DIR]

Each benchmark of `BENCHMARKS` runs as a child process (in its own process group, stopped by pid
with a grace period after `--timeout` s) as `python benchmarks/<script> --quick --out <dir>/<name>.json`
(a report gets the JSON of the run it reports on, and starts once that run has ended). A benchmark
passes when it exited 0 and wrote a JSON object that says `"quick": true` (at its top or in its
`meta`). The table gives each one's wall time, the CPU seconds it and the children it waited for
used, and its verdict, then the log's tail of each that failed; the exit code is 1 if any failed.

`--jobs N` (default 4) runs up to N benchmarks at once, taken in `BENCHMARKS`' order (the longest
first) as lanes free up: most quick runs wait on real-time flight, not on a core. Lane k of N gives
its child SWARM_PORT_SLICE=k/N (of this process's own slice, if it has one), so that the ports two
lanes' benchmarks pick (`free_port`, every one on loopback) never collide, and NUMBA_NUM_THREADS=1,
as the test lanes plan on one numba thread (a parallel region on two threads waits at its barrier
for a thread another lane holds). `--jobs 1` runs them one after the other with neither set. With a
cold numba cache (a fresh checkout), one child compiles every kernel the agents and lockstep fly
with before the lanes start, so that lanes do not compile the same kernels at once.

What this checks is that every benchmark still runs against the code as it is, never how fast:
no figure of a quick run is compared with anything, and their timings beside each other mean
nothing. The JSON and the logs go to a temporary directory, removed at the end unless `--keep DIR`
names one (the committed results are never written). CI runs this after the test suite (.ci/run).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness import Procs

HERE = Path(__file__).resolve().parent
JOBS = 4  # lanes by default: about what a 2-core host carries of quick runs that mostly wait on flight


@dataclass(frozen=True)
class Bench:
    """One entry: its name (and JSON file's), its script and the arguments before `--quick --out`."""

    name: str
    script: str
    args: tuple[str, ...] = ()
    reads: str | None = None  # the entry whose JSON this one reports on (its first argument)


BENCHMARKS = [  # started in this order as lanes free up: the longest first, a report after the run it reads
    Bench("compare", "compare.py", ("HEAD",)),
    Bench("busy_host", "busy_host.py"),
    Bench("bench_mavlink", "bench_mavlink.py"),
    Bench("bench_fleet", "bench_fleet.py"),
    Bench("scale", "scale.py"),
    Bench("soak", "soak.py"),
    Bench("bench_client_rules", "bench_client_rules.py"),
    Bench("bench_estop", "bench_estop.py"),
    Bench("overload", "overload.py"),
    Bench("bench_testkit", "bench_testkit.py"),
    Bench("flood_observer", "flood_observer.py"),
    Bench("flood_queries", "flood_queries.py"),
    Bench("bench_record", "bench_record.py"),
    Bench("bench_lockstep", "bench_lockstep.py"),
    Bench("bench_planner", "bench_planner.py"),
    Bench("bench_world", "bench_world.py", ("--jobs", "1")),
    Bench("bench_compiled", "bench_compiled.py"),
    Bench("bench_stats", "bench_stats.py"),
    Bench("bench_host", "bench_host.py"),
    Bench("bench_network", "bench_network.py", ("--jobs", "1")),
    Bench("bench_paper", "bench_paper.py"),
    Bench("bench_goals", "bench_goals.py"),
    Bench("bench_sim", "bench_sim.py"),
    Bench("scale_report", "scale_report.py", reads="scale"),
]

FILL_CACHE = "from agents.warmup import warm_every_kernel; warm_every_kernel()"  # as the test suite does


def command(b: Bench, out_dir: Path, script_dir: Path = HERE) -> list[str]:
    """`python benchmarks/<script> [its input] <args> --quick --out <out_dir>/<name>.json`."""
    reads = [str(out_dir / f"{b.reads}.json")] if b.reads else []
    out = ["--out", str(out_dir / f"{b.name}.json")]
    return [sys.executable, str(script_dir / b.script), *reads, *b.args, "--quick", *out]


def lane_env(lane: int, jobs: int) -> dict[str, str]:
    """What lane `lane` of `jobs` adds to its child's environment: a port slice of its own, one numba thread.

    The slice is the `lane`-th of `jobs` of this process's own (`port_slices`: K/N when SWARM_PORT_SLICE
    is K/N here, the whole range's when it is unset).
    """
    from swarm.bus.zenoh_config import PORT_SLICE_ENV, port_slices

    return {} if jobs <= 1 else {PORT_SLICE_ENV: port_slices(jobs)[lane], "NUMBA_NUM_THREADS": "1"}


def verdict(path: Path) -> str | None:
    """None if `path` holds a JSON object of a quick run, else what is wrong with it."""
    try:
        data: Any = json.loads(path.read_text())
    except FileNotFoundError:
        return "no JSON written"
    except ValueError as exc:
        return f"invalid JSON ({exc})"
    if not isinstance(data, dict):
        return "JSON is not an object"
    meta = data.get("meta") if isinstance(data.get("meta"), dict) else {}
    if data.get("quick") is not True and meta.get("quick") is not True:
        return 'JSON does not say "quick": true'
    return None


@dataclass
class Running:
    """A benchmark started in a lane: its child, when it started, and (once reaped) its CPU seconds."""

    bench: Bench
    lane: int
    procs: Procs
    proc: subprocess.Popen[bytes]
    t0: float = field(default_factory=time.monotonic)
    cpu_s: float | None = None

    def reap(self) -> bool:
        """Whether the child has ended; if it has, its exit code and CPU seconds (its own and its children's)."""
        if self.proc.returncode is not None:
            return True
        pid, status, usage = os.wait4(self.proc.pid, os.WNOHANG)
        if pid == 0:
            return False
        self.proc.returncode = os.waitstatus_to_exitcode(status)
        self.cpu_s = usage.ru_utime + usage.ru_stime
        return True


def finish(r: Running, out_dir: Path, timed_out_s: float | None) -> dict[str, Any]:
    """Stop what is left of `r`'s group (a no-op when it ended by itself), and judge its exit code and JSON."""
    r.procs.close(grace_s=10.0)
    wall = time.monotonic() - r.t0
    why = f"timed out after {timed_out_s:g} s" if timed_out_s is not None else None
    if why is None and r.proc.returncode != 0:
        why = f"exit code {r.proc.returncode}"
    why = why or verdict(out_dir / f"{r.bench.name}.json")
    return {"benchmark": r.bench.name, "seconds": round(wall, 1),
            "cpu_s": None if r.cpu_s is None else round(r.cpu_s, 1), "lane": r.lane, "ok": why is None,
            "why": why, "log": str(r.procs.log(0, r.bench.name))}  # fmt: skip


def run_all(
    benches: Sequence[Bench], out_dir: Path, jobs: int, timeout_s: float, script_dir: Path = HERE
) -> list[dict[str, Any]]:
    """Run `benches` in up to `jobs` lanes (module docstring); a row per benchmark, in `benches`' order.

    A benchmark that reads another's JSON starts once that one has ended (if that one is not among
    `benches`, at once). Whatever happens, every child's group is stopped before this returns.
    """
    pending = list(benches)
    names = {b.name for b in benches}
    running: list[Running] = []
    done: dict[str, dict[str, Any]] = {}
    try:
        while pending or running:
            for r in list(running):
                ended = r.reap()
                if ended or time.monotonic() - r.t0 > timeout_s:
                    running.remove(r)
                    row = done[r.bench.name] = finish(r, out_dir, None if ended else timeout_s)
                    verdict_ = "ok" if row["ok"] else row["why"]
                    print(f"{row['benchmark']}: {verdict_} ({row['seconds']:.0f} s)", flush=True)
            free = sorted(set(range(max(1, jobs))) - {r.lane for r in running})
            for b in [b for b in pending if b.reads is None or b.reads not in names or b.reads in done]:
                if not free:
                    break
                pending.remove(b)
                procs = Procs(out_dir)
                lane = free.pop(0)
                print(f"{b.name} ... (lane {lane})", flush=True)
                proc = procs.spawn(command(b, out_dir, script_dir), b.name, env=lane_env(lane, jobs))
                running.append(Running(b, lane, procs, proc))
            time.sleep(0.1)
    finally:
        for r in running:  # an interrupt: the children still running are stopped by pid
            r.procs.close(grace_s=10.0)
    return [done[b.name] for b in benches if b.name in done]


def fill_numba_cache(log: Path) -> float | None:
    """Compile or load the kernels of `FILL_CACHE` in one child unless the cache looks warm; its seconds."""
    from swarm.testing.agent import numba_cache_looks_warm

    if numba_cache_looks_warm():
        return None
    t0 = time.monotonic()
    with log.open("wb") as f:
        res = subprocess.run([sys.executable, "-c", FILL_CACHE], stdout=f, stderr=subprocess.STDOUT, timeout=900)
    if res.returncode != 0:  # the benchmarks compile for themselves and say why
        print(f"numba kernels not compiled ahead of the lanes; see {log}", file=sys.stderr)
    return time.monotonic() - t0


def tail(path: Path, lines: int = 15) -> str:
    """The last `lines` lines of a log, indented."""
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return "    (no log)"
    return "\n".join(f"    {line}" for line in text)


def print_table(rows: list[dict[str, Any]], total_s: float) -> None:
    """benchmark, seconds, CPU seconds, ok (and why not), then the total and each failure's log tail."""
    w = max(len("benchmark"), *(len(r["benchmark"]) for r in rows))
    print(f"\n{'benchmark':<{w}}  {'seconds':>7}  {'cpu s':>6}  ok")
    print(f"{'-' * w}  {'-' * 7}  {'-' * 6}  --")
    for r in rows:
        ok = "yes" if r["ok"] else f"NO: {r['why']}"
        cpu = "-" if r["cpu_s"] is None else f"{r['cpu_s']:.1f}"
        print(f"{r['benchmark']:<{w}}  {r['seconds']:>7.1f}  {cpu:>6}  {ok}")
    cpu_all = sum(r["cpu_s"] or 0.0 for r in rows)
    print(f"{'total':<{w}}  {total_s:>7.1f}  {cpu_all:>6.1f}  {sum(r['ok'] for r in rows)} of {len(rows)} ok")
    for r in rows:
        if not r["ok"]:
            print(f"\n{r['benchmark']} ({r['why']}), the end of {r['log']}:\n{tail(Path(r['log']))}")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks (see the module docstring); 0 if every one passed, else 1."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=JOBS, help=f"benchmarks run at once (default {JOBS})")
    ap.add_argument("--only", default=None, help="comma-separated names, e.g. bench_sim,scale,scale_report")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds each benchmark may take")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the JSON and logs in DIR")
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error("--jobs: at least 1")
    names = [b.name for b in BENCHMARKS]
    chosen = BENCHMARKS if a.only is None else [b for b in BENCHMARKS if b.name in a.only.split(",")]
    unknown = set((a.only or "").split(",")) - set(names) - {""}
    if unknown:
        ap.error(f"unknown benchmark(s) {sorted(unknown)}; known: {', '.join(names)}")
    out_dir = a.keep or Path(tempfile.mkdtemp(prefix="bench-quick-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    try:
        if a.jobs > 1 and (fill_s := fill_numba_cache(out_dir / "fill-numba-cache.log")) is not None:
            print(f"numba kernels compiled or loaded ahead of the lanes in {fill_s:.0f} s", flush=True)
        rows = run_all(chosen, out_dir, a.jobs, a.timeout)
        print_table(rows, time.monotonic() - t0)
    finally:
        if a.keep is None:
            shutil.rmtree(out_dir, ignore_errors=True)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
