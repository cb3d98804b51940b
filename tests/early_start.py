"""Long `swarm launch` runs that start with the session and are checked by their own tests later.

A launch test spends most of its time waiting for wall-clock flight (paper-4.4 flies 46 s) while
its three agents use a fraction of one core. Such a run is declared once (`EarlyLaunch`) and
marked on its test (`@pytest.mark.early_start(RUN)`); the session fixture of tests/conftest.py
starts every marked run of the selected tests when the first test starts, at most `LANES` at a
time, in the order of the tests, while the unit tests (which run first, in one process and on one
core) keep the other core busy. The test then waits for its run, and asserts on its exit code, its
JSON and its output directory exactly as it would on a run it started itself: the processes, the
sessions and the checks are the same, only the start is earlier.

Each launcher runs in its own process group. At its deadline it gets SIGTERM (it stops every agent
it started; a SIGKILL would orphan them), then SIGKILL after a grace period; at the end of the
session every run still going is stopped the same way, and runs not started yet never start.
In a session with early runs, a SIGTERM to pytest (a cancelled CI job) becomes KeyboardInterrupt
until the session ends, as the test kit does while a fleet flies (swarm.testing.plugin), so that
the session's teardown stops them.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from swarm.run.process_groups import stop_group

LANES = 2  # runs at once: each is a launcher and its agents, mostly idle between their control ticks
STOP_GRACE_S = 15.0  # after SIGTERM, for the launcher to stop its agents


@dataclass(eq=False)
class EarlyLaunch:
    """One `python -m swarm.cli launch ...` run, started early, awaited by its test.

    Attributes:
        name: names its directory, `<basetemp>/early-<name><k>/`, whose `run/` is the launch's --out.
        args: the launch arguments after `launch`; `make_args(tmp_dir)` is called instead when
            given (to write a scenario file into the run's own directory first).
        timeout_s: the run's own deadline, from its start.
    """

    name: str
    args: Sequence[str] = ()
    timeout_s: float = 170.0
    make_args: Callable[[Path], Sequence[str]] | None = None
    out: Path | None = None  # <tmp>/<name>/run once started: the launch's --out
    started_s: float | None = None  # time.monotonic() at the start
    wall_s: float | None = None  # from start to exit
    _done: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stopped: bool = False
    _proc: subprocess.Popen[str] | None = None
    _result: subprocess.CompletedProcess[str] | None = None
    _error: BaseException | None = None

    def run(self, tmp_dir: Path) -> None:
        """Start the launcher and wait for it (in a lane's thread); the outcome is kept for `result`."""
        try:
            self.out = tmp_dir / "run"
            args = list(self.make_args(tmp_dir) if self.make_args else self.args)
            cmd = [sys.executable, "-m", "swarm.cli", "launch", *args, "--out", str(self.out), "--json"]
            with self._lock:  # a stop() meanwhile: never start
                if self._stopped:
                    raise RuntimeError("the session ended before this run started")
                self.started_s = time.monotonic()
                self._proc = _spawn(cmd)
            try:
                stdout, stderr = self._proc.communicate(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                stop_group(self._proc, STOP_GRACE_S, signal.SIGTERM)
                stdout, stderr = self._proc.communicate()
                stderr += f"\n[early_start] {self.name}: no exit within {self.timeout_s:g} s: stopped"
            self.wall_s = time.monotonic() - self.started_s
            self._result = subprocess.CompletedProcess(cmd, self._proc.returncode, stdout, stderr)
        except BaseException as exc:  # handed to the test, which raises it
            self._error = exc
        finally:
            self._done.set()

    def result(self, timeout_s: float | None = None) -> subprocess.CompletedProcess[str]:
        """The finished run (exit code, stdout, stderr); waits for it first.

        Raises:
            RuntimeError: the run was never started (its test was not selected at session start),
                it failed to start, or it did not finish within `timeout_s` (default: its own deadline
                plus the stop grace).
        """
        if not self._done.is_set() and self not in _queue:
            raise RuntimeError(f"early run {self.name} was not scheduled: is its test marked early_start?")
        wait_s = timeout_s if timeout_s is not None else self.timeout_s + STOP_GRACE_S + 5.0
        if not self._done.wait(timeout=wait_s):
            raise RuntimeError(f"early run {self.name} did not finish within {wait_s:g} s of its test")
        if self._error is not None:
            raise RuntimeError(f"early run {self.name} could not run: {self._error!r}") from self._error
        assert self._result is not None
        print(f"[early_start] {self.name}: {self.wall_s:.1f} s from its start to its exit")
        return self._result

    def stop(self) -> None:
        """Stop the launcher if it still runs (SIGTERM, then SIGKILL after the grace); never start it after."""
        with self._lock:
            self._stopped = True
            proc = self._proc
        if proc is not None and proc.poll() is None:
            stop_group(proc, STOP_GRACE_S, signal.SIGTERM)


SPAWN_TRIES = 3  # a spawn that fails in the kernel (EFAULT, EAGAIN from a lane's thread) started nothing


def _spawn(cmd: list[str]) -> subprocess.Popen[str]:
    """Start `cmd` in its own session with piped output, trying again when the spawn itself fails.

    A launcher is started from a lane's thread while the session's main thread runs other tests; a
    spawn from such a thread has been seen to fail once in hundreds with OSError (errno 14, Bad address)
    before any child ran. Such a failure starts nothing, so trying again cannot hide a failure of the
    launch; a launch that fails after it started is reported as it is.
    """
    for attempt in range(SPAWN_TRIES):
        try:
            return subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
            )
        except OSError as exc:
            if attempt + 1 == SPAWN_TRIES or isinstance(exc, FileNotFoundError | PermissionError):
                raise
            print(f"[early_start] spawn failed ({exc!r}); trying again", file=sys.stderr)
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")


_queue: list[EarlyLaunch] = []  # every run scheduled in this session, in start order


class EarlyLanes:
    """Runs `runs` in order, `lanes` at a time, each in a thread that waits for its launcher."""

    def __init__(self, runs: Sequence[EarlyLaunch], tmp_dir: Callable[[str], Path], lanes: int = LANES) -> None:
        """Nothing starts before `start()`; `tmp_dir(name)` makes a fresh directory for each run."""
        self.runs = list(runs)
        self._tmp_dir = tmp_dir
        self._next = 0
        self._lock = threading.Lock()
        self._stopping = False
        self._watching = False
        self._threads = [
            threading.Thread(target=self._lane, name=f"early-start-{k}", daemon=True) for k in range(lanes)
        ]

    def start(self) -> None:
        """Start the lanes (each takes the next run not yet taken, until none is left)."""
        _queue.extend(self.runs)
        if self.runs:
            self._watch_sigterm()
        for t in self._threads:
            t.start()

    def _watch_sigterm(self) -> None:
        """SIGTERM -> KeyboardInterrupt until `stop`, unless someone else handles SIGTERM already."""
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            signal.signal(signal.SIGTERM, _interrupt)
            self._watching = True

    def _take(self) -> EarlyLaunch | None:
        with self._lock:
            if self._stopping or self._next >= len(self.runs):
                return None
            run = self.runs[self._next]
            self._next += 1
            return run

    def _lane(self) -> None:
        while (run := self._take()) is not None:
            try:
                tmp_dir = self._tmp_dir(run.name)
            except BaseException as exc:  # the run's test raises it at once, not after its whole deadline
                run._error = exc
                run._done.set()
                continue
            run.run(tmp_dir)

    def stop(self) -> None:
        """No more starts; stop every run still going; runs never started are marked done (not run)."""
        with self._lock:
            self._stopping = True
            never = self.runs[self._next :]
        for run in self.runs:
            run.stop()
        for run in never:
            run._error = RuntimeError("the session ended before this run started")
            run._done.set()
        for t in self._threads:
            t.join(timeout=STOP_GRACE_S + 5.0)
        for run in self.runs:
            if run in _queue:
                _queue.remove(run)
        if self._watching and signal.getsignal(signal.SIGTERM) is _interrupt:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        self._watching = False


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt("SIGTERM while early launches were running")
