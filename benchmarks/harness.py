"""What every benchmark shares: child processes, waiting with deadlines, statistics, result JSON.

A benchmark here is a script run as `python benchmarks/<name>.py` from the repository root with the
package installed; Python puts the script's own folder first on `sys.path`, so the scripts import
this module as `harness` and nothing edits `sys.path`. It imports only the standard library and
`swarm.run.process_groups`, so `benchmarks.harness` also imports from the unit tests.

- Processes: `Procs` starts and stops children with `swarm.run.process_groups` (each in its own process
  group, logged to a file), every one by pid, SIGINT first and SIGKILL after a grace period.
- Waiting: `wait_for` polls a predicate until a deadline and raises `TimeoutError` naming what it
  waited for; a `Procs` given to it makes a child that died end the wait at once.
- Statistics: percentiles by rank (`pct`), medians that tolerate missing values, and latency
  statistics per chunk of a window (`window_stats`), whose medians over chunks resist one slow spell
  of a shared machine.
- Results: `write_json` writes atomically (a polling reader never sees half a file);
  `result_path(name)` is `benchmarks/results/<name>.json` (`add_out_option` makes it `--out`'s
  default); `run_meta()` says when, how (`argv`) and on which host (`machine()`) a figure was taken;
  `add_quick_option` is every benchmark's `--quick` (seconds, `"quick": true` in its JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from swarm.run.process_groups import spawn_group, stop_groups

T = TypeVar("T")

ROOT = Path(__file__).resolve().parents[1]  # the repository: paths in results are relative to it
RESULTS_DIR = ROOT / "benchmarks" / "results"
HOST = "127.0.0.1"  # every benchmark listens and connects on loopback only


# ---- processes --------------------------------------------------------------------------------
class Procs:
    """The child processes of one benchmark stage, each in its own process group, logged under `tmp`."""

    def __init__(self, tmp: Path) -> None:
        """Log files go to `tmp` as `<name>-<k>.log`."""
        self.tmp = tmp
        self.procs: list[subprocess.Popen[bytes]] = []
        self.names: list[str] = []

    def spawn(self, cmd: list[str], name: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        """Start `cmd` (stdin closed, output to its log) with `env` added to this process's environment."""
        p = spawn_group(cmd, self.log(len(self.procs), name), env=env or {})
        self.procs.append(p)
        self.names.append(name)
        return p

    def log(self, k: int, name: str) -> Path:
        """The log file of the `k`-th child, named `name`."""
        return self.tmp / f"{name}-{k}.log"

    def spawn_router(self, cmd: list[str], name: str, timeout_s: float = 60.0) -> subprocess.Popen[bytes]:
        """Start `swarm router ...` (`cmd`) and wait until its log says it listens.

        A client agent started before its router listens exits at once ("no router reachable").
        """
        p = self.spawn(cmd, name)
        log = self.log(len(self.procs) - 1, name)
        wait_for(lambda: "listening on" in _text(log), timeout_s, f"{name} to listen", procs=self)
        return p

    def check(self) -> None:
        """Raise `RuntimeError` naming the first child that has exited, with its log's end (the log goes with `tmp`)."""
        for k, (name, p) in enumerate(zip(self.names, self.procs, strict=True)):
            if p.poll() is not None:
                log = self.log(k, name)
                tail = "\n".join(_text(log).splitlines()[-12:]) or "(empty log)"
                raise RuntimeError(f"{name} exited with {p.returncode}; the end of {log}:\n{tail}")

    def close(self, grace_s: float = 15.0) -> None:
        """Stop every child with `swarm.run.process_groups.stop_groups`: SIGINT to every group at once (and
        SIGCONT, so that a stopped child can handle it), one shared `grace_s`, then SIGKILL for the
        groups still running, which are named on stderr. The grace is generous: a probe writes its
        samples when it stops, and on a loaded machine a whole fleet takes seconds to stop."""
        killed = stop_groups(self.procs, grace_s, signal.SIGINT)
        if killed:
            print(f"killed after {grace_s:g} s: pids {killed}", file=sys.stderr)
        self.procs.clear()
        self.names.clear()


# ---- waiting ----------------------------------------------------------------------------------
def _text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:  # not written yet
        return ""


def query_flood(session: Any, selector: str, threads: int, seconds: float) -> Counter[str]:  # noqa: ANN401
    """`threads` gets in parallel on `selector` through a zenoh `session`, each again as soon as it ends.

    For `seconds`; returns how many replies came from each agent (the id in the reply's key,
    `swarm/<fleet>/agent/<id>/stats`).
    """
    got: Counter[str] = Counter()
    lock = threading.Lock()
    deadline = time.monotonic() + seconds

    def loop() -> None:
        while time.monotonic() < deadline:
            names = [str(r.ok.key_expr).split("/")[-2] for r in session.get(selector, timeout=2.0) if r.ok]
            with lock:
                got.update(names)

    workers = [threading.Thread(target=loop, daemon=True) for _ in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=seconds + 10.0)
    return got


def wait_for(
    pred: Callable[[], T | None],
    timeout_s: float,
    what: str,
    period_s: float = 0.05,
    procs: Procs | None = None,
) -> T:
    """Poll `pred` every `period_s` until it returns something truthy, and return that.

    Raises:
        TimeoutError: at the deadline, naming `what`.
        RuntimeError: from `procs.check()` when one of the children it watches has exited.
    """
    deadline = time.monotonic() + timeout_s
    while not (got := pred()):
        if procs is not None:
            procs.check()
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(period_s)
    return got


def wait_file(path: Path, timeout_s: float) -> Any:
    """Wait until the JSON file `path` exists (children write it atomically when they stop) and load it."""
    wait_for(path.exists, timeout_s, path.name)
    return json.loads(path.read_text())


# ---- statistics -------------------------------------------------------------------------------
def pct(xs: Sequence[float], q: float) -> float | None:
    """The `q`-quantile of `xs` by rank (the sample at floor(q * len)), None for no samples."""
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, math.floor(q * len(s)))]


def median(xs: Iterable[float | None], nd: int | None = None) -> float | None:
    """The median of the values that are not None (rounded to `nd` digits if given); None if there are none."""
    v = [x for x in xs if x is not None]
    if not v:
        return None
    m = statistics.median(v)
    return m if nd is None else round(m, nd)


def rnd(x: float | None, nd: int = 2) -> float | None:
    """`round` that passes None through."""
    return None if x is None else round(x, nd)


def ms(x_s: float | None) -> float | None:
    """Seconds to milliseconds, to the microsecond; None passes through."""
    return None if x_s is None else round(x_s * 1e3, 3)


def ratio(a: float | None, b: float | None) -> float | None:
    """a / b to two digits; None when either is missing or `b` is zero."""
    return round(a / b, 2) if a is not None and b else None


def window_stats(rows: Sequence[Sequence[Any]], t0: float, t1: float, chunks: int) -> dict[str, Any]:
    """Latency p50 / p99 in each of `chunks` equal parts of [t0, t1), and their medians over the chunks.

    Args:
        rows: samples `(t_rx, latency_s, ...)`, the receipt time on the same clock as `t0` and `t1`.
        t0: the window's start.
        t1: the window's end (excluded).
        chunks: how many parts the window is cut into.

    Returns:
        `p50_ms`, `p99_ms` (medians over the chunks), `pooled` (p50, p99, max and count over the
        whole window) and `chunks` (each chunk's p50, p99 and count).
    """
    inside = [r for r in rows if t0 <= r[0] < t1]
    width = (t1 - t0) / chunks
    per: list[dict[str, Any]] = []
    for k in range(chunks):
        lat = [r[1] for r in inside if t0 + k * width <= r[0] < t0 + (k + 1) * width]
        per.append({"p50_ms": ms(pct(lat, 0.5)), "p99_ms": ms(pct(lat, 0.99)), "n": len(lat)})
    pooled = [r[1] for r in inside]
    return {
        "p50_ms": median((c["p50_ms"] for c in per), 3),
        "p99_ms": median((c["p99_ms"] for c in per), 3),
        "pooled": {
            "p50_ms": ms(pct(pooled, 0.5)),
            "p99_ms": ms(pct(pooled, 0.99)),
            "max_ms": ms(max(pooled) if pooled else None),
            "n": len(pooled),
        },
        "chunks": per,
    }


def median_fields(runs: Sequence[dict[str, Any]], nd: int = 4) -> dict[str, Any]:
    """Field by field, the median over `runs` of every numeric field (a run may lack some).

    A `phases` field (a dict of times) is reduced the same way, phase by phase, and comes back
    ordered by time.
    """
    keys = sorted({k for r in runs for k, v in r.items() if isinstance(v, int | float)})
    out: dict[str, Any] = {k: median((r.get(k) for r in runs), nd) for k in keys}
    phases = [r["phases"] for r in runs if r.get("phases")]
    if phases:
        names = {k for ph in phases for k in ph}
        ph_med = {k: median((ph.get(k) for ph in phases), nd) for k in names}
        out["phases"] = dict(sorted(ph_med.items(), key=lambda kv: kv[1]))
    return out


# ---- results and the machine ------------------------------------------------------------------
def result_path(name: str) -> Path:
    """Where the benchmark `name` writes its figures: benchmarks/results/<name>.json."""
    return RESULTS_DIR / f"{name}.json"


def add_out_option(ap: argparse.ArgumentParser, name: str) -> None:
    """The `--out` option every benchmark has: where its JSON goes, `result_path(name)` by default.

    A trial run can write elsewhere and leave the committed results as they are.
    """
    ap.add_argument("--out", type=Path, default=result_path(name), help=f"the JSON file (default {name}.json)")


def add_quick_option(ap: argparse.ArgumentParser, what: str) -> None:
    """The `--quick` option every benchmark has: a scaled-down run of a few seconds, `what` it runs.

    It exercises the same code as a full run (so that `benchmarks/run_quick.py` keeps every benchmark
    running), and its JSON says `"quick": true`: its figures are not the benchmark's.
    """
    ap.add_argument("--quick", action="store_true", help=f"a scaled-down run in seconds: {what}")


def write_json(path: Path | str, data: Any, indent: int | None = 1) -> Path:
    """Write `data` as JSON to `path` atomically (through a temporary file and a rename); parents are made.

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent) + ("\n" if indent is not None else ""))
    os.replace(tmp, path)
    return path


def invocation() -> dict[str, Any]:
    """When and how this benchmark was run: the local time and its command line (`argv`)."""
    return {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": list(sys.argv)}


def run_meta() -> dict[str, Any]:
    """`invocation()` and `machine()` in one dict: what a result's `meta` holds."""
    return {**invocation(), **machine()}


def machine() -> dict[str, Any]:
    """The host a figure was taken on: name, CPUs and their model, Python, OS, and the 1-minute load."""
    return {
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "cpu_model": cpu_model(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_1m": round(os.getloadavg()[0], 2),
    }


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (elsewhere what `platform` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def dist_version(name: str) -> str | None:
    """The installed version of the distribution `name`, None if it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None
