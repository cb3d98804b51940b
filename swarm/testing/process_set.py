"""Every process a test fleet started, with its log file, and the one teardown that stops them all.

`SwarmFleet` (swarm.testing.harness) starts agents, a router and whatever else a test asks for
through one `ProcessSet`, so that teardown cannot miss one: each process runs in its own process
group, logs to `<name>.log` in the test's directory (`<name>-1.log` for the next of that name), and
`close()` sends SIGTERM to every group at once (SIGCONT too, so that a frozen agent can handle it),
waits one shared grace period and SIGKILLs what is left, warning about each it had to kill.
Stopping is by pid and process group only, never by name.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import warnings
from pathlib import Path

from swarm.run.process_groups import spawn_group, stop_groups
from swarm.testing.agent import LOG_TAIL_LINES, log_tail, read_log
from swarm.testing.wait import wait_until

STOP_GRACE_S = 3.0  # SIGTERM to SIGKILL at teardown; an agent leaves cleanly in well under 1 s


class ProcessSet:
    """The processes of one test fleet, in start order: (name, process, log file) each."""

    def __init__(self, log_dir: Path, owner: str) -> None:
        """Processes logging into `log_dir`; `owner` (the fleet's name) is named in warnings and errors."""
        self.log_dir = Path(log_dir)
        self.owner = owner
        self.closed = False
        self._procs: list[tuple[str, subprocess.Popen[bytes], Path]] = []

    def log_path(self, name: str) -> Path:
        """`<name>.log`, then `<name>-1.log`, ... for the next processes of that name."""
        k = sum(1 for n, _p, _l in self._procs if n == name)
        return self.log_dir / (f"{name}.log" if k == 0 else f"{name}-{k}.log")

    def spawn(self, name: str, cmd: list[str], env: dict[str, str], log: Path | None = None) -> subprocess.Popen[bytes]:
        """Start `cmd` in a process group of its own, logging to `log` (default `log_path(name)`).

        Raises RuntimeError once the set is closed: nothing may outlive the teardown.
        """
        if self.closed:
            raise RuntimeError(f"fleet {self.owner} is closed")
        log = self.log_path(name) if log is None else log
        proc = spawn_group(cmd, log, env=env)
        self._procs.append((name, proc, log))
        return proc

    def start_router(self, endpoint: str, timeout_s: float) -> subprocess.Popen[bytes]:
        """Start a `swarm router` listening on `endpoint` and wait until its log says it listens.

        Raises RuntimeError with its log if it exits first, WaitTimeout if it is not up within `timeout_s`.
        """
        log = self.log_path("router")
        proc = self.spawn("router", [sys.executable, "-m", "swarm.cli", "router", "--listen", endpoint], {}, log)

        def listening() -> bool:
            if proc.poll() is not None:
                raise RuntimeError(f"the router exited with code {proc.returncode}:\n{log_tail(log)}")
            return "listening on" in read_log(log)

        wait_until(listening, timeout_s, f"the router to listen on {endpoint}")
        return proc

    def close(self) -> None:
        """Stop every process (SIGTERM, one shared grace, SIGKILL); warn about each killed. Idempotent."""
        self.closed = True
        killed = set(stop_groups([p for _n, p, _l in self._procs], STOP_GRACE_S, signal.SIGTERM))
        for name, p, log in self._procs:
            if p.pid in killed:
                warnings.warn(
                    f"{name} (pid {p.pid}, fleet {self.owner}) did not exit within {STOP_GRACE_S:g} s of"
                    f" SIGTERM and was killed; see {log}",
                    stacklevel=3,
                )

    def running(self) -> list[int]:
        """Pids of the processes that have not exited (empty after `close`)."""
        return [p.pid for _n, p, _l in self._procs if p.poll() is None]

    def logs(self) -> str:
        """Every log, in start order, each under a header line with its file name."""
        return "\n".join(f"----- {log.name}\n{read_log(log)}" for _n, _p, log in self._procs)

    def log_tails(self, lines: int = LOG_TAIL_LINES) -> list[tuple[str, str]]:
        """(log file name, its last `lines` lines) for every process started, in start order."""
        return [(log.name, log_tail(log, lines)) for _n, _p, log in self._procs]

    def exited(self, lines: int = 10) -> list[str]:
        """For each process that exited: a line with its exit code, then the end of its log, indented."""
        out = []
        for name, proc, log in self._procs:
            if proc.poll() is not None:
                out.append(f"{name} (pid {proc.pid}) exited with code {proc.returncode}; {log.name} ends:")
                out += ["    " + s for s in log_tail(log, lines).splitlines()]
        return out
