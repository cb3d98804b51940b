"""Order of the suite, its parallel lanes, and the launches that start with it (tests/early_start.py).

The suite runs in parallel lanes (pytest-xdist workers; `-n auto` in pyproject's addopts, as many
as `pytest_xdist_auto_num_workers` below says; `-n 0` runs it in one process). Most integration
tests wait on wall-clock flight while their agents use a fraction of a core, and most unit tests
burn one core: lanes let one kind fill the other's waits. Tests go to whichever lane is free, one
at a time (`--dist loadgroup`), in the order set here, except that the tests of a module sharing a
module- or class-scoped fixture (a fleet, a wheel, keys) stay together in one lane, so that the
fixture is made once as in a single process. A new test needs nothing for any of this.

In lanes, the order is longest first: the tests marked `@pytest.mark.early_start(RUN)` (each checks
a long `swarm launch` RUN, which starts when its test starts), then the other integration tests
spread among the unit tests, so that no lane is left with a long test at the end. In one process
(`-n 0`) the unit tests run first, then the early_start tests, then the other integration tests
(each group in collection order); the session starts every early run when its first test starts,
so that their flights overlap the unit tests instead of adding to the suite, and each early_start
test waits for its run and asserts on it; the integration tests that start fleets of their own
follow once every early run has ended.

A test that measures time on the host (a rate, a delay with a tight bound) is marked
`@pytest.mark.alone`: in lanes it starts once no other lane runs a test, and no lane starts one
until it has ended (`_host_to_itself`); elsewhere the mark does nothing.

Each test process plans on one numba thread (`_one_numba_thread`). Before the lanes start, one child
process compiles (a fresh checkout) or loads every numba kernel the agents and lockstep fly with
(`_fill_numba_cache`): lanes and the agents they start would otherwise all compile the same kernels
at once on a cold cache, each taking several times as long and racing to write the cache. Then
the one-agent process's kernels are compiled ahead of time into the per-user cache, unless it holds
them for this code (`agents.compiled`), so that the agents the tests start fly with them.
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from tests.early_start import EarlyLanes, EarlyLaunch

LANES_PER_CORE = 2  # xdist workers per core: about half of an integration test's time is waiting


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "early_start(run): the test checks an EarlyLaunch that the session starts with its first test"
    )
    config.addinivalue_line(
        "markers", "alone: the test measures time on the host; in parallel lanes, no other test runs beside it"
    )
    _one_numba_thread()
    if not _in_lanes(config) and (config.getoption("numprocesses", None) or 0) and not config.getoption("collectonly"):
        _fill_numba_cache()


_FILL_CACHE = "from agents.warmup import warm_every_kernel; warm_every_kernel()"


def _fill_numba_cache() -> None:
    """Compile or load the agents' numba kernels once, in a child process, before the lanes start."""
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-c", _FILL_CACHE], capture_output=True, text=True, timeout=900)
    if res.returncode != 0:  # the tests that need the kernels will fail and say why; the order is kept
        print(f"numba kernels not compiled ahead of the lanes:\n{res.stderr[-2000:]}", file=sys.stderr)
    else:
        print(f"numba kernels compiled or loaded ahead of the lanes in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    # The one-agent processes' kernels compiled ahead of time (agents.compiled), unless the cache holds
    # them for this code: else the first agent would build them in the background, beside the tests.
    t0 = time.monotonic()
    build = [sys.executable, "-m", "agents.compiled", "build"]
    res = subprocess.run(build, capture_output=True, text=True, timeout=900)
    if res.returncode != 0:  # the agents fly numba's kernels, as without the module
        print(f"agents' kernels not compiled ahead:\n{(res.stdout + res.stderr)[-2000:]}", file=sys.stderr)
    else:
        print(f"agents' kernels compiled ahead or found in {time.monotonic() - t0:.0f} s", file=sys.stderr)


def _one_numba_thread() -> None:
    """Parallel kernels (lockstep's rounds and plans) on one thread in this process.

    The lanes are the suite's parallelism. A numba parallel region on two threads, with the other
    core busy with another lane or a fleet, waits at its barrier for a thread that is not running:
    paper-4.4 in lockstep took 4x the wall time and 6x the CPU of one thread. The bytes of a run do
    not depend on the thread count (tests/unit/test_lockstep_batch.py checks it at 1 and at 2+).
    """
    import numba

    numba.set_num_threads(1)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """`-n auto`: LANES_PER_CORE lanes per core this process may run on (at least 2)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(2, LANES_PER_CORE * cores)


def _in_lanes(config: pytest.Config) -> bool:
    """Whether this process is an xdist worker (a lane), not a session of its own."""
    return hasattr(config, "workerinput")


def _shared_scope(item: pytest.Item) -> str | None:
    """The node id of the module (or package) whose fixture of a wider scope than a test `item` uses, if any."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for defs in info.name2fixturedefs.values():
        if defs and defs[-1].scope in ("class", "module", "package") and defs[-1].baseid:
            if defs[-1].scope == "package":
                return defs[-1].baseid
            return item.nodeid.split("::", 1)[0]
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The order of the module docstring; in lanes, a group for the tests that share a fixture."""

    def integration(item: pytest.Item) -> bool:
        return "integration" in item.path.parts

    def early(item: pytest.Item) -> bool:
        return item.get_closest_marker("early_start") is not None

    if not _in_lanes(config):
        items.sort(key=lambda item: 0 if not integration(item) else 1 if early(item) else 2)  # stable
        return
    for item in items:
        if scope := _shared_scope(item):
            item.add_marker(pytest.mark.xdist_group(scope))
    first = [i for i in items if integration(i) and early(i)]
    spread = [i for i in items if integration(i) and not early(i)]
    units = [i for i in items if not integration(i)]
    # The k-th of the spread tests goes before the unit test at k/len(spread) of 3/4 of the units:
    # every lane draws from both kinds, and the last quarter is short tests only.
    keyed = [(k / max(len(spread), 1) * 0.75, 0, k, i) for k, i in enumerate(spread)]
    keyed += [(k / max(len(units), 1), 1, k, i) for k, i in enumerate(units)]
    items[:] = first + [i for *_key, i in sorted(keyed, key=lambda t: t[:3])]


@pytest.fixture(scope="session", autouse=True)
def _early_starts(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """In one process: start the early runs of the selected tests, in their order; stop what still runs at the end."""
    if _in_lanes(request.config):  # each lane has every test collected: a run starts with its own test there
        yield
        return
    runs = _early_runs(request.session.items)
    with _lanes_of(runs, tmp_path_factory):
        yield


@pytest.fixture(autouse=True)
def _early_start_here(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """In lanes: an early_start test's run starts when the test starts (the other lanes keep the cores busy)."""
    if not _in_lanes(request.config) or request.node.get_closest_marker("early_start") is None:
        yield
        return
    with _lanes_of(_early_runs([request.node]), tmp_path_factory):
        yield


def _early_runs(items: list[pytest.Item]) -> list[EarlyLaunch]:
    runs: list[EarlyLaunch] = []
    for item in items:
        for mark in item.iter_markers("early_start"):
            run = mark.args[0]
            if not isinstance(run, EarlyLaunch):
                raise TypeError(f"{item.nodeid}: early_start takes an EarlyLaunch, not {run!r}")
            if run not in runs:
                runs.append(run)
    return runs


@contextmanager
def _lanes_of(runs: list[EarlyLaunch], tmp_path_factory: pytest.TempPathFactory) -> Iterator[EarlyLanes]:
    """EarlyLanes for `runs`, started on entry and stopped on exit."""
    # Made here, on the main thread: pytest's temp factory is not thread-safe (two threads creating its
    # base directory at once end with one of them refused as "not a normalized and relative path").
    dirs = {run.name: tmp_path_factory.mktemp(f"early-{run.name}") for run in runs}
    lanes = EarlyLanes(runs, dirs.__getitem__)
    lanes.start()
    try:
        yield lanes
    finally:
        lanes.stop()


@pytest.hookimpl(hookwrapper=True, tryfirst=True)  # outside pytest-timeout's timer: the wait is not the test's
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    """In lanes: every test shares the host with the other lanes' tests, except an `alone` one."""
    if not _in_lanes(item.config):
        yield
        return
    with _host_to_itself(item.config, alone=item.get_closest_marker("alone") is not None):
        yield


@contextmanager
def _host_to_itself(config: pytest.Config, alone: bool) -> Iterator[None]:
    """A shared lock on the run's lanes file for a test, an exclusive one for an `alone` test.

    Both files are in the directory the lanes' temporary directories share. A test passes the gate
    (shared) to take the lanes file shared, and leaves the gate at once; an `alone` test holds the
    gate exclusively while it waits for the lanes file, so that no test starts meanwhile and it
    waits only for the tests already running.
    """
    shared = config._tmp_path_factory.getbasetemp().parent  # type: ignore[attr-defined]
    with open(shared / "lanes.gate", "a+b") as gate, open(shared / "lanes.run", "a+b") as run:
        fcntl.flock(gate, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        fcntl.flock(run, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(run, fcntl.LOCK_UN)
            fcntl.flock(gate, fcntl.LOCK_UN)
