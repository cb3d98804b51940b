"""The test kit (swarm.testing): how fast a fleet is ready and gone, and that nothing is left behind.

Two parts, in one invocation on one machine:
  1. ready and teardown: `SwarmFleet.start_fleet(3)` (spawn -> every agent a member and flying) and
     `close()` (SIGTERM to every group -> every process reaped), `--rounds` times with a warm numba
     cache (the cache is filled first, and that one-off warm-up is timed on its own).
  2. leftovers: `--uses` consecutive uses of the `swarm_fleet` fixture by pytest runs of a small user
     project in a temporary folder outside the repository, found through the package's pytest11
     entry point: tests that pass, fail, time out (pytest-timeout) and pytest runs interrupted by
     SIGINT (Ctrl-C) or SIGTERM (a cancelled CI job) once their fleet flies. Every pytest run gets
     a marker in its environment, which every process it starts inherits; after each run the
     processes carrying the marker are counted (and then killed by pid, so that a leftover
     cannot spoil the next run).

Run: python benchmarks/bench_testkit.py [--rounds 5] [--uses 20] [--quick] [--out FILE]
`--quick`: one round and one fixture use (a passing test), in seconds; its JSON says `"quick": true`.
Prints the figures and writes benchmarks/results/bench_testkit.json. Timing on a shared machine is
noisy: medians are reported, with the load average at the start and the end.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
import uuid
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from harness import add_out_option, add_quick_option, invocation, machine, wait_for, write_json

from swarm.run.process_groups import signal_group
from swarm.testing.harness import SwarmFleet, warm_numba_cache

# The user project: every test writes its fleet's name to a file first; `ready` tells the benchmark
# when to interrupt a run of `test_interrupted`.
USER_TESTS = """
import os
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def _note(fleet):
    with open(HERE / "fleets.txt", "a") as f:
        f.write(fleet.fleet_name + "\\n")


def test_passes(swarm_fleet):
    fleet = swarm_fleet(3, ready_timeout_s=90.0)  # a shared machine can be very busy
    _note(fleet)
    assert fleet.client.set_target(0.0, 0.5).ok


def test_fails(swarm_fleet):
    fleet = swarm_fleet(3, ready_timeout_s=90.0)  # a shared machine can be very busy
    _note(fleet)
    assert fleet.states()["uav0"].mode == "landed", "fails on purpose"


@pytest.mark.timeout(15)
def test_times_out(swarm_fleet):
    fleet = swarm_fleet(3, ready_timeout_s=90.0)  # a shared machine can be very busy
    _note(fleet)
    fleet.wait_until(lambda: False, 60.0, "something that never happens")


def test_interrupted(swarm_fleet):
    fleet = swarm_fleet(3, ready_timeout_s=90.0)  # a shared machine can be very busy
    _note(fleet)
    (HERE / "ready").write_text(fleet.fleet_name)
    fleet.wait_until(lambda: False, 120.0, "the interrupt")
"""


def marked_pids(marker: bytes) -> list[int]:
    """Processes whose environment carries `marker` (never this one)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if marker in (d / "environ").read_bytes():
                found.append(int(d.name))
        except OSError:
            continue
    return found


def kill_pids(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def listening_s(fl: SwarmFleet, t0_wall: float) -> float:
    """Call -> the last agent's "listening on" log line (interpreter, imports, kernels, session)."""
    latest = 0.0
    for aid in fl.ids:
        for line in fl.logs(aid).splitlines():
            if "listening on" in line:
                stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
                latest = max(latest, stamp - t0_wall)
                break
    return latest


def ready_and_teardown(rounds: int, base: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    warmed = warm_numba_cache(base / "warm-up.log")
    warm_up_s = time.monotonic() - t0
    ready, listening, teardown, left = [], [], [], 0
    for k in range(rounds):
        fl = SwarmFleet(base / f"round-{k}")
        try:
            t0, t0_wall = time.monotonic(), time.time()
            fl.start_fleet(3, timeout_s=120.0)  # a shared machine can be very busy: measure, do not fail
            ready.append(time.monotonic() - t0)
            listening.append(listening_s(fl, t0_wall))
        finally:
            t1 = time.monotonic()
            fl.close()
            teardown.append(time.monotonic() - t1)
            left += len(fl.running())
        print(
            f"  round {k}: ready {ready[-1]:.2f} s (last agent listening after {listening[-1]:.2f} s),"
            f" teardown {teardown[-1]:.3f} s"
        )
    return {
        "warm_up_s": round(warm_up_s, 3),
        "warm_up_ok": warmed,
        "ready_s": [round(x, 3) for x in ready],
        "ready_s_median": round(statistics.median(ready), 3),
        "ready_within_5_s": sum(r <= 5.0 for r in ready),
        "last_agent_listening_s": [round(x, 3) for x in listening],
        "last_agent_listening_s_median": round(statistics.median(listening), 3),
        "teardown_s": [round(x, 4) for x in teardown],
        "teardown_s_median": round(statistics.median(teardown), 4),
        "teardown_s_max": round(max(teardown), 4),
        "processes_left": left,
    }


def run_pytest(
    project: Path, tests: list[str], marker: str, interrupt: int | None, timeout_s: float = 240.0
) -> dict[str, Any]:
    """One pytest run of the user project; with `interrupt`, that signal once its fleet flies."""
    (project / "ready").unlink(missing_ok=True)
    (project / "fleets.txt").unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_DISABLE_PLUGIN_AUTOLOAD"}
    env["SWARM_TESTKIT_BENCH"] = marker
    basetemp = project / f"bt-{marker[:8]}"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--basetemp={basetemp}"]
    cmd += [f"test_user.py::{t}" for t in tests]
    proc = subprocess.Popen(
        cmd, cwd=project, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True
    )
    t_signal = None
    try:
        if interrupt is not None:
            wait_for(lambda: (project / "ready").exists() or proc.poll() is not None, timeout_s, "a flying fleet")
            if proc.poll() is None:  # else its fleet failed to start: a failed use, reported as such
                proc.send_signal(interrupt)  # to pytest only, as a terminal's Ctrl-C or a CI runner would
                t_signal = time.monotonic()
        out, _ = proc.communicate(timeout=timeout_s)
    except BaseException:
        signal_group(proc, signal.SIGKILL)
        proc.communicate()
        raise
    exit_s = None if t_signal is None else round(time.monotonic() - t_signal, 3)
    left = marked_pids(f"SWARM_TESTKIT_BENCH={marker}".encode())
    kill_pids(left)
    # a use is a call of swarm_fleet, finished or not (a fleet can be interrupted while it starts)
    fleets = [d for d in basetemp.glob("*/fleet-*") if not d.parent.is_symlink()]
    noted = (project / "fleets.txt").read_text().split() if (project / "fleets.txt").exists() else []
    summary = out.decode(errors="replace").strip().splitlines()[-1:] or [""]
    return {
        "tests": tests,
        "signal": None if t_signal is None or interrupt is None else signal.Signals(interrupt).name,
        "returncode": proc.returncode,
        "summary": summary[0],
        "fleet_uses": len(fleets),
        "fleets_ready": len(noted),
        "signal_to_exit_s": exit_s,
        "processes_left": len(left),
    }


def leftovers(uses: int, base: Path) -> dict[str, Any]:
    project = base / "user-project"
    project.mkdir()
    (project / "test_user.py").write_text(textwrap.dedent(USER_TESTS))
    # cycles of: one run with a pass, a failure and a timeout, one run stopped by SIGINT, one by SIGTERM
    plan: list[tuple[list[str], int | None]] = []
    n = 0
    while n < uses:
        for tests, sig in (
            (["test_passes", "test_fails", "test_times_out"], None),
            (["test_interrupted"], signal.SIGINT),
            (["test_interrupted"], signal.SIGTERM),
        ):
            if n < uses:
                tests = tests[: uses - n]
                plan.append((tests, sig))
                n += len(tests)
    runs = []
    for tests, sig in plan:
        r = run_pytest(project, tests, uuid.uuid4().hex, sig)
        runs.append(r)
        print(
            f"  {'+'.join(tests)} {r['signal'] or ''}: exit {r['returncode']}, {r['fleet_uses']} fleet(s)"
            f" ({r['fleets_ready']} ready),"
            f" {r['processes_left']} left; {r['summary']}"
        )
    return {
        "uses": sum(r["fleet_uses"] for r in runs),
        "pytest_runs": len(runs),
        "processes_left": sum(r["processes_left"] for r in runs),
        "interrupt_to_exit_s_median": statistics.median(
            [r["signal_to_exit_s"] for r in runs if r["signal_to_exit_s"] is not None] or [float("nan")]
        ),
        "runs": runs,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5, help="fleets of 3 started and stopped for the timings")
    ap.add_argument("--uses", type=int, default=20, help="fixture uses by pytest runs of the user project")
    add_quick_option(ap, "one round, one fixture use")
    add_out_option(ap, "bench_testkit")
    args = ap.parse_args()
    if args.quick:
        args.rounds, args.uses = 1, 1
    # A process started in the background inherits SIGINT ignored, and so would the pytest runs: with
    # a handler of our own here they start with the default, as from a terminal, and Ctrl-C works.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    out: dict[str, Any] = {"meta": invocation(), "quick": args.quick}
    out["machine"] = {**machine(), "loadavg_start": loadavg()}
    with tempfile.TemporaryDirectory(prefix="bench-testkit-") as tmp:
        base = Path(tmp)
        parts: list[tuple[str, str, Callable[[], dict[str, Any]], str]] = [
            (
                "fleet3",
                f"ready and teardown of swarm_fleet(3), {args.rounds} rounds (load {loadavg()}):",
                lambda: ready_and_teardown(args.rounds, base),
                "  warm-up {warm_up_s:.2f} s once; ready median {ready_s_median:.2f} s,"
                " teardown median {teardown_s_median:.3f} s (max {teardown_s_max:.3f} s)",
            ),
            (
                "leftovers",
                f"{args.uses} fixture uses by pytest runs of a user project:",
                lambda: leftovers(args.uses, base),
                "  {uses} uses in {pytest_runs} pytest runs: {processes_left} processes left;"
                " interrupt -> pytest exit median {interrupt_to_exit_s_median:.2f} s",
            ),
        ]
        for key, title, run, summary in parts:
            print(title)
            out[key] = run()
            print(summary.format(**out[key]))
    out["machine"]["loadavg_end"] = loadavg()
    print(f"wrote {write_json(args.out, out)}")
    return 0 if out["fleet3"]["processes_left"] == 0 and out["leftovers"]["processes_left"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
