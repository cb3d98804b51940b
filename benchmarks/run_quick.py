"""Every benchmark, scaled down, one after the other: each must exit 0 and write its JSON, in seconds.

    python benchmarks/run_quick.py [--only NAME,...] [--timeout 180] [--keep DIR]

Each benchmark of `BENCHMARKS` runs as a child process (in its own process group, stopped by pid
with a grace period after `--timeout` s) as `python benchmarks/<script> --quick --out <dir>/<name>.json`
(a report gets the JSON of the run it reports on). A benchmark passes when it exited 0 and wrote a
JSON object that says `"quick": true` (at its top or in its `meta`). The table gives each one's
wall time and verdict, and the log's tail of each that failed; the exit code is 1 if any failed.

What this checks is that every benchmark still runs against the code as it is, never how fast:
no figure of a quick run is compared with anything. The JSON and the logs go to a temporary
directory, removed at the end unless `--keep DIR` names one (the committed results are never
written). CI runs this after the test suite (.ci/run).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import Procs

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Bench:
    """One entry: its name (and JSON file's), its script and the arguments before `--quick --out`."""

    name: str
    script: str
    args: tuple[str, ...] = ()
    reads: str | None = None  # the entry whose JSON this one reports on (its first argument)


BENCHMARKS = [  # in lockstep first, then real processes; a report after the run it reads
    Bench("bench_sim", "bench_sim.py"),
    Bench("bench_planner", "bench_planner.py"),
    Bench("bench_lockstep", "bench_lockstep.py"),
    Bench("bench_paper", "bench_paper.py"),
    Bench("bench_goals", "bench_goals.py"),
    Bench("bench_world", "bench_world.py", ("--jobs", "1")),
    Bench("bench_compiled", "bench_compiled.py"),
    Bench("bench_network", "bench_network.py", ("--jobs", "1")),
    Bench("bench_record", "bench_record.py"),
    Bench("bench_fleet", "bench_fleet.py"),
    Bench("bench_client_rules", "bench_client_rules.py"),
    Bench("scale", "scale.py"),
    Bench("scale_report", "scale_report.py", reads="scale"),
    Bench("overload", "overload.py"),
    Bench("busy_host", "busy_host.py"),
    Bench("bench_estop", "bench_estop.py"),
    Bench("bench_mavlink", "bench_mavlink.py"),
    Bench("flood_queries", "flood_queries.py"),
    Bench("flood_observer", "flood_observer.py"),
    Bench("soak", "soak.py"),
    Bench("bench_testkit", "bench_testkit.py"),
    Bench("compare", "compare.py", ("HEAD",)),
]


def command(b: Bench, out_dir: Path) -> list[str]:
    """`python benchmarks/<script> [its input] <args> --quick --out <out_dir>/<name>.json`."""
    reads = [str(out_dir / f"{b.reads}.json")] if b.reads else []
    return [sys.executable, str(HERE / b.script), *reads, *b.args, "--quick", "--out", str(out_dir / f"{b.name}.json")]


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


def run_one(b: Bench, out_dir: Path, timeout_s: float) -> dict[str, Any]:
    """Run `b` to its end or its timeout (then stop its group), and judge its exit code and JSON."""
    procs = Procs(out_dir)
    t0 = time.monotonic()
    why: str | None = None
    try:
        p = procs.spawn(command(b, out_dir), b.name)
        while p.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.1)
        if p.poll() is None:
            why = f"timed out after {timeout_s:g} s"
    finally:
        procs.close(grace_s=10.0)  # a no-op when it ended by itself
    wall = time.monotonic() - t0
    if why is None and p.returncode != 0:
        why = f"exit code {p.returncode}"
    why = why or verdict(out_dir / f"{b.name}.json")
    return {"benchmark": b.name, "seconds": round(wall, 1), "ok": why is None, "why": why,
            "log": str(procs.log(0, b.name))}


def tail(path: Path, lines: int = 15) -> str:
    """The last `lines` lines of a log, indented."""
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return "    (no log)"
    return "\n".join(f"    {line}" for line in text)


def print_table(rows: list[dict[str, Any]], total_s: float) -> None:
    """benchmark, seconds, ok (and why not), then the total and each failure's log tail."""
    w = max(len("benchmark"), *(len(r["benchmark"]) for r in rows))
    print(f"\n{'benchmark':<{w}}  {'seconds':>7}  ok")
    print(f"{'-' * w}  {'-' * 7}  --")
    for r in rows:
        ok = "yes" if r["ok"] else f"NO: {r['why']}"
        print(f"{r['benchmark']:<{w}}  {r['seconds']:>7.1f}  {ok}")
    print(f"{'total':<{w}}  {total_s:>7.1f}  {sum(r['ok'] for r in rows)} of {len(rows)} ok")
    for r in rows:
        if not r["ok"]:
            print(f"\n{r['benchmark']} ({r['why']}), the end of {r['log']}:\n{tail(Path(r['log']))}")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks (see the module docstring); 0 if every one passed, else 1."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="comma-separated names, e.g. bench_sim,scale,scale_report")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds each benchmark may take")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the JSON and logs in DIR")
    a = ap.parse_args(argv)
    names = [b.name for b in BENCHMARKS]
    chosen = BENCHMARKS if a.only is None else [b for b in BENCHMARKS if b.name in a.only.split(",")]
    unknown = set((a.only or "").split(",")) - set(names) - {""}
    if unknown:
        ap.error(f"unknown benchmark(s) {sorted(unknown)}; known: {', '.join(names)}")
    out_dir = a.keep or Path(tempfile.mkdtemp(prefix="bench-quick-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    try:
        for b in chosen:
            print(f"{b.name} ...", flush=True)
            rows.append(run_one(b, out_dir, a.timeout))
        total = time.monotonic() - t0
        print_table(rows, total)
    finally:
        if a.keep is None:
            shutil.rmtree(out_dir, ignore_errors=True)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
