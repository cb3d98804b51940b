"""The wall-clock loop that steps the agents of a process, the stop signals, and the interpreter's tuning.

One loop serves every agent of a process (one, or K with `swarm launch --agents-per-process K`):
each period it steps them all, then flushes them all, so their puts leave in one burst.
"""

from __future__ import annotations

import gc
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Protocol

from agents.footprint import release_compiler_pages

log = logging.getLogger("swarm.agent")

LATENESS_FADE = 0.95  # per punctual period: a late period's lateness fades to a tenth in ~45 periods


class _Core(Protocol):
    deadline_misses: int
    lateness_s: float


class _Config(Protocol):
    @property
    def align_ticks(self) -> bool: ...


class Stepped(Protocol):
    """What the loop needs of an agent runtime."""

    @property
    def cfg(self) -> _Config:
        """The agent's configuration (the loop reads `align_ticks`)."""
        ...

    @property
    def core(self) -> _Core:
        """The agent's core (the loop counts its deadline misses)."""
        ...

    def step(self, periods: int) -> None:
        """One control period, or `periods` of them to catch up."""

    def flush(self) -> None:
        """Send what `step` made."""


def run_loop(stop: threading.Event, period_s: float, agents: Sequence[Stepped]) -> None:
    """Step `agents` every `period_s` against the wall clock until `stop`.

    A late period counts one deadline miss per agent and the next step catches the vehicles up by the
    periods missed, so simulated time stays real time.
    """
    # Everything made so far (numba's, pydantic's and Zenoh's objects: most of the heap) lives as long
    # as the process; frozen, the cyclic GC stops walking it in every full collection, a visible share
    # of an agent's CPU otherwise.
    gc.freeze()
    next_t = time.monotonic()
    if agents[0].cfg.align_ticks:  # tick on the wall clock's multiples of the period, like every agent here
        next_t += (-time.time()) % period_s
        time.sleep(max(0.0, next_t - time.monotonic()))
    periods = 1
    while not stop.is_set():
        for a in agents:
            a.step(periods)
        for a in agents:
            a.flush()
        next_t += periods * period_s
        lateness = time.monotonic() - next_t
        if lateness > 0:
            missed = 1 + int(lateness // period_s)
            for a in agents:
                a.core.deadline_misses += 1
                a.core.lateness_s = max(lateness, a.core.lateness_s)
            next_t += (missed - 1) * period_s
            periods = missed
        else:
            periods = 1
            for a in agents:  # the health's lateness fades within about a second of punctual periods
                a.core.lateness_s *= LATENESS_FADE
            # Not stop.wait: a Condition wait costs more CPU per period than a sleep; a signal handler
            # setting `stop` still ends the loop within one period.
            time.sleep(-lateness)


def stop_on_signals(stop: threading.Event) -> None:
    """Set `stop` on SIGINT and SIGTERM (the agent then withdraws its token and closes its session)."""

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)


def tune_interpreter() -> None:
    """After warm-up: drop the compiler's pages and bound the GIL hand-off.

    The kernels are loaded, so libllvmlite's clean pages (tens of MiB of RSS) need not stay resident
    (agents/footprint.py). The state callback thread needs the GIL as soon as a sample lands; by
    default a running thread keeps it for up to 5 ms, 0.5 ms bounds that wait.
    """
    released = release_compiler_pages()
    log.debug("released %.0f MiB of compiler pages", released / 2**20)
    sys.setswitchinterval(0.0005)
