"""Child processes in their own process groups: started with a log file, stopped by pid, always.

`swarm launch` and the test kit (`swarm.testing`) start agents (and routers) this way. A child in its
own session can be signalled as a group (it and anything it spawned) without touching the parent,
and is stopped with SIGINT or SIGTERM first (an agent withdraws its token and closes its session),
then SIGKILL after a grace period. Never by name.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path


def spawn_group(cmd: list[str], log_path: Path | None, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """Start `cmd` in a new session, stdin closed, stdout and stderr to `log_path` (None: discarded)."""
    with open(log_path or os.devnull, "wb") as log:
        return subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=None if env is None else {**os.environ, **env},
        )


def signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    """Send `sig` to the process group of `proc` (its group id is its pid); gone already is fine."""
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def stop_group(proc: subprocess.Popen[bytes], grace_s: float, sig: int = signal.SIGINT) -> bool:
    """Signal `proc`'s group with `sig`, wait up to `grace_s`, then SIGKILL it; True if it had to be killed."""
    if proc.poll() is not None:
        return False
    signal_group(proc, sig)
    return wait_or_kill(proc, grace_s)


def wait_or_kill(proc: subprocess.Popen[bytes], grace_s: float) -> bool:
    """Wait up to `grace_s` for an already signalled `proc`, then SIGKILL its group; True if killed."""
    try:
        proc.wait(timeout=max(0.0, grace_s))
        return False
    except subprocess.TimeoutExpired:
        signal_group(proc, signal.SIGKILL)
        proc.wait()
        return True


def stop_groups(procs: Iterable[subprocess.Popen[bytes]], grace_s: float, sig: int = signal.SIGTERM) -> list[int]:
    """Signal every live group at once, give them one shared `grace_s`, SIGKILL the rest; pids killed.

    A stopped (SIGSTOPped) group gets SIGCONT after `sig`, so that it can handle it.
    """
    live = [p for p in procs if p.poll() is None]
    for p in live:
        signal_group(p, sig)
        signal_group(p, signal.SIGCONT)
    deadline = time.monotonic() + grace_s
    return [p.pid for p in live if wait_or_kill(p, deadline - time.monotonic())]
