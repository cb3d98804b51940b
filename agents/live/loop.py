"""The wall-clock loop that steps the agents of a process, the stop signals, and the interpreter's tuning.

One loop serves every agent of a process (one, or K with `swarm launch --agents-per-process K`):
each period it steps them all, then flushes them all, so their puts leave in one burst.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

from agents.live.footprint import release_compiler_pages

log = logging.getLogger("swarm.agent")

MAX_PACE = 500  # HealthMsg.pace's bound
LOAD_LOW = 0.7  # a paced loop comes back only below this share of its load threshold (pace_wait, pace_load)
LATENESS_FADE = 0.95  # per punctual period: a late period's lateness fades to a tenth in ~45 periods


class _Core(Protocol):
    def late_period(self, lateness_s: float) -> None: ...
    def punctual_period(self, fade: float) -> None: ...


class _Config(Protocol):
    @property
    def id(self) -> str: ...
    @property
    def align_ticks(self) -> bool: ...
    @property
    def tick_phase(self) -> float: ...


class _Params(Protocol):
    @property
    def tau_s(self) -> float: ...


class _PacedConfig(Protocol):
    @property
    def control_rate_hz(self) -> float: ...
    @property
    def adaptive_pace(self) -> bool: ...
    @property
    def pace_load(self) -> float: ...
    @property
    def pace_wait(self) -> float: ...
    @property
    def params(self) -> _Params: ...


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

    def paced(self, pace: int) -> None:
        """The loop steps `pace` control periods per wake-up from now on."""


class Pace:
    """How many control periods each wake-up of the loop steps: 1, or more while the host cannot keep up.

    An agent process on an overloaded host (dozens of agents on a few cores) wakes up late: its
    vehicle and its plans still keep to simulated time (the step catches up), but the wake-ups it
    cannot afford go on costing the CPU the others need. So the wake-ups are counted in windows of
    `window_s`: when more than `late_fraction` of a window's were late, the pace goes up one rung of
    `ladder` (divisors of the control periods per tau, so a wake-up still falls on every plan: at
    50 Hz and tau = 0.1 s, 1 or 5, the large-fleet profile's 10 Hz loop). States follow the pace (one
    per wake-up at most), so the neighbours' receive load falls with it.

    A loop can keep up on a host that cannot: the scheduler favours processes that sleep, so on a
    host whose run queue is longer than its cores some agents stay punctual at the full rate while
    their CPU makes every other agent late. So with `load` (by default `RunQueueWait`: the share of
    the window this process's threads waited for a core), a window also goes up when the load is at
    least `load_high`. That is the process's own evidence: agents that crowd two cores each wait
    most of the time (60 on 2 cores: 0.9 to 1.0 of the wall time, each), while an agent beside
    processes that are not the fleet's (busy loops on every core) waits about 0.06: the scheduler
    runs a sleeper that wakes up before a process that never sleeps, so such load does not slow the
    fleet. (60 agents on 2 cores: paced by lateness alone, 21 stayed at the full rate and the host
    stayed saturated; all paced, the fleet used 1.33 of its 2 cores, benchmarks/overload.py.)

    A paced loop is rarely late (its period is longer), so coming back is judged by headroom: a
    window is calm when at most `calm_fraction` of its wake-ups took (from when they were due to the
    end of their step) more than `headroom` of the lower rung's period, and the load is below
    `load_low`. After `calm_s` of calm windows in a row the pace comes down a rung; a pace that then
    has to go back up doubles `calm_s` (up to `calm_max_s`), so a host at the edge does not flap.
    """

    def __init__(
        self,
        ladder: Sequence[int],
        period_s: float = 0.02,
        *,
        window_s: float = 2.0,
        late_fraction: float = 0.2,
        headroom: float = 0.5,
        calm_fraction: float = 0.05,
        calm_s: float = 10.0,
        calm_max_s: float = 160.0,
        load: Callable[[], float] | None = None,
        load_high: float = 1.0,
        load_low: float = LOAD_LOW,
    ) -> None:
        """`ladder`: the paces allowed, the first 1 (an adaptive loop) or only (1,) (a fixed one)."""
        if not ladder or ladder[0] != 1 or list(ladder) != sorted(set(ladder)):
            raise ValueError(f"a pace ladder rises from 1, not {list(ladder)}")
        self.ladder = tuple(ladder)
        self.period_s = period_s
        self.window_s, self.late_fraction = window_s, late_fraction
        self.headroom, self.calm_fraction = headroom, calm_fraction
        self.calm_s, self.calm_max_s = calm_s, calm_max_s
        self.load, self.load_high, self.load_low = load, load_high, load_low
        self._rung = 0
        self._came_down = False  # the last change was down: going up again doubles calm_s
        self._t0: float | None = None  # start of the current window
        self._wakeups = self._late = self._tight = 0
        self._calm_windows = 0  # calm windows in a row at this pace
        self.changes = 0
        self.why = ""  # what the last window saw (for the log of a change)

    @property
    def pace(self) -> int:
        """Control periods per wake-up now."""
        return self.ladder[self._rung]

    def after(self, now_s: float, late: bool, elapsed_s: float = 0.0) -> int:
        """Count one wake-up ending at `now_s`, `late` or not, `elapsed_s` after it was due; the next pace."""
        if len(self.ladder) == 1:  # a fixed loop: nothing to count, no load to read
            return 1
        if self._t0 is None:
            self._t0 = now_s
        self._wakeups += 1
        self._late += late
        if self._rung > 0:
            self._tight += elapsed_s > self.headroom * self.ladder[self._rung - 1] * self.period_s
        if now_s - self._t0 < self.window_s:
            return self.pace
        n, late = self._wakeups, self._late
        overloaded = late > self.late_fraction * n
        calm = self._rung > 0 and self._tight <= self.calm_fraction * n
        load = self.load() if self.load is not None else None
        if load is not None:
            overloaded = overloaded or load >= self.load_high
            calm = calm and load < self.load_low
        self._t0, self._wakeups, self._late, self._tight = now_s, 0, 0, 0
        self.why = f"{late} of {n} wake-ups late in {self.window_s:g} s" + (
            "" if load is None else f", {getattr(self.load, 'label', 'load')} {load:.2f}"
        )
        if overloaded and self._rung + 1 < len(self.ladder):
            if self._came_down:
                self.calm_s = min(self.calm_max_s, 2.0 * self.calm_s)
            self._rung += 1
            self._came_down, self._calm_windows = False, 0
            self.changes += 1
        elif calm:
            self._calm_windows += 1
            if self._calm_windows * self.window_s >= self.calm_s - 1e-9:
                self._rung -= 1
                self._came_down, self._calm_windows = True, 0
                self.changes += 1
        else:
            self._calm_windows = 0
        return self.pace


def pace_ladder(control_rate_hz: float, tau_s: float, adaptive: bool) -> tuple[int, ...]:
    """The paces a loop at `control_rate_hz` may take: the divisors of its control periods per tau (up to MAX_PACE)."""
    per_tau = round(control_rate_hz * tau_s)
    if not adaptive or per_tau < 2 or not math.isclose(per_tau, control_rate_hz * tau_s, rel_tol=1e-6):
        return (1,)
    return tuple(k for k in range(1, min(per_tau, MAX_PACE) + 1) if per_tau % k == 0)


def host_load() -> float:
    """The host's 1-minute load average per core this process may run on (0 where it cannot be read)."""
    try:
        return os.getloadavg()[0] / max(1, len(os.sched_getaffinity(0)))
    except (OSError, AttributeError):
        return 0.0


host_load.label = "host load per core"  # type: ignore[attr-defined]


class RunQueueWait:
    """The share of the wall time since the last call that this process's threads spent waiting for a core.

    Read from Linux's schedstat of each thread (its second field: nanoseconds runnable but not
    running); summed over the threads, so it can pass 1. 0 where it cannot be read (the first call,
    another system): the loop's lateness alone then decides.
    """

    label = "run-queue wait per wall second"

    def __init__(self, root: str = "/proc/self/task") -> None:
        """Threads of the process under `root`."""
        self.root = root
        self._last: tuple[float, int] | None = None

    def waited_ns(self) -> int | None:
        """Nanoseconds the live threads have waited in all (None if schedstat cannot be read)."""
        try:
            tasks = os.listdir(self.root)
        except OSError:
            return None
        total = 0
        for t in tasks:
            try:
                with open(f"{self.root}/{t}/schedstat", "rb") as f:
                    total += int(f.read().split()[1])
            except (OSError, ValueError, IndexError):  # a thread that ended meanwhile
                continue
        return total

    def __call__(self) -> float:
        """The share of wall time waited since the last call."""
        now, waited = time.monotonic(), self.waited_ns()
        if waited is None:
            return 0.0
        last, self._last = self._last, (now, waited)
        if last is None or now <= last[0]:
            return 0.0
        return max(0, waited - last[1]) * 1e-9 / (now - last[0])


def loop_pace(cfg: _PacedConfig) -> Pace:
    """The pace policy of an agent's loop: `Pace` over `pace_ladder` (fixed at 1 without `adaptive_pace`).

    The load it reads is the process's own wait for a core (`RunQueueWait`, at `pace_wait`), or, if
    `pace_load` is set, the host's load average as well: the larger share of its threshold decides.
    """
    ladder = pace_ladder(cfg.control_rate_hz, cfg.params.tau_s, cfg.adaptive_pace)
    wait = RunQueueWait() if math.isfinite(cfg.pace_wait) else None
    by_host = math.isfinite(cfg.pace_load)
    if wait is None and not by_host:
        return Pace(ladder, 1.0 / cfg.control_rate_hz)
    if not by_host:
        load: Callable[[], float] = wait  # type: ignore[assignment]
        high = cfg.pace_wait
    else:
        high = 1.0

        def load() -> float:  # each as a share of its threshold
            own = wait() / cfg.pace_wait if wait is not None else 0.0
            return max(own, host_load() / cfg.pace_load)

        load.label = "load (share of its threshold)"  # type: ignore[attr-defined]
    return Pace(ladder, 1.0 / cfg.control_rate_hz, load=load, load_high=high, load_low=LOAD_LOW * high)


def run_loop(
    stop: threading.Event,
    period_s: float,
    agents: Sequence[Stepped],
    pace: Pace | None = None,
    step_all: Callable[[int], None] | None = None,
    spare: Callable[[], None] | None = None,
) -> None:
    """Step `agents` every `period_s` (times `pace.pace`) against the wall clock until `stop`.

    `step_all(periods)`, if given, steps them all at once instead of each `step` (a host's batch).
    `spare()`, if given, runs after each step's states are out and its lateness is taken, before the
    loop sleeps: work that must be done now and then, but not within a period (a host's fold of the
    states its agents heard, `agents.heard`). The time it takes counts against the next period.

    A late wake-up counts one deadline miss per agent and the next step catches the vehicles up by the
    periods missed, so simulated time stays real time. With `pace`, a loop that is often late wakes
    up less often and steps several periods each time (`Pace`), and tells the agents (`paced`).
    """
    # Everything made so far (numba's, pydantic's and Zenoh's objects: most of the heap) lives as long
    # as the process; frozen, the cyclic GC stops walking it in every full collection, a visible share
    # of an agent's CPU otherwise.
    gc.freeze()
    pace = pace or Pace((1,))
    k = pace.pace  # control periods per wake-up
    next_t = time.monotonic()  # when the next wake-up is due: each step covers the periods from then
    offset_s = agents[0].cfg.tick_phase * period_s  # after the wall clock's multiples (a launch spreads its processes)
    if agents[0].cfg.align_ticks:  # tick on the wall clock's multiples of the period, like every agent here
        next_t += (offset_s - time.time()) % period_s
        time.sleep(max(0.0, next_t - time.monotonic()))
    periods = k
    while not stop.is_set():
        if step_all is not None:
            step_all(periods)
        else:
            for a in agents:
                a.step(periods)
        for a in agents:
            a.flush()
        due = next_t
        next_t += periods * period_s
        now = time.monotonic()
        lateness = now - next_t
        late = lateness > 0
        if late:  # catch up at once: the next step covers the wake-ups missed, up to the one due next
            missed = 1 + int(lateness // (k * period_s))
            for a in agents:
                a.core.late_period(lateness)
            periods = missed * k
        else:
            periods = k
            for a in agents:  # the health's lateness fades within about a second of punctual periods
                a.core.punctual_period(LATENESS_FADE**k)
        new_k = pace.after(now, late, now - due)
        changed = new_k != k
        if changed:
            log.info(
                "%s: loop at %.0f Hz, states at most as often: %s (%s)",
                ", ".join(a.cfg.id for a in agents),
                1.0 / (new_k * period_s),
                "the host cannot keep up" if new_k > k else "the host keeps up again",
                pace.why,
            )
            for a in agents:
                a.paced(new_k)
            k = new_k
            if not late:
                periods = k
            if agents[0].cfg.align_ticks:  # on the wall clock's periods: the next step ends on a multiple of the pace
                end_wall = time.time() + (next_t + periods * period_s - time.monotonic())
                periods += round(((offset_s - end_wall) % (k * period_s)) / period_s) % k
        if spare is not None:
            spare()
            changed = True  # it took time: read the clock again
        if not late:
            # Not stop.wait: a Condition wait costs more CPU per period than a sleep; a signal handler
            # setting `stop` still ends the loop within one period. Read the clock again: a pace
            # change re-declares the agents' subscriptions, which takes time on a loaded host.
            time.sleep(max(0.0, next_t - time.monotonic()) if changed else -lateness)


def stop_on_signals(stop: threading.Event) -> None:
    """Set `stop` on SIGINT and SIGTERM (the agent then withdraws its token and closes its session)."""

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)


def tune_interpreter() -> None:
    """After warm-up: drop the compiler's pages and bound the GIL hand-off.

    The kernels are loaded, so libllvmlite's clean pages (tens of MiB of RSS) need not stay resident
    (agents/live/footprint.py). The state callback thread needs the GIL as soon as a sample lands; by
    default a running thread keeps it for up to 5 ms, 0.5 ms bounds that wait.
    """
    released = release_compiler_pages()
    log.debug("released %.0f MiB of compiler pages", released / 2**20)
    sys.setswitchinterval(0.0005)
