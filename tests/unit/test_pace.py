"""The loop's pace (agents.live.loop.Pace, run_loop): an overloaded agent wakes up less often, keeps time, returns."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest

from agents.config import AgentConfig
from agents.live import loop
from agents.live.loop import Pace, loop_pace, pace_ladder, run_loop

PERIOD_S = 0.02  # 50 Hz, the default control rate


def feed(pace: Pace, t0: float, seconds: float, dt: float, late_every: int = 0, elapsed_s: float = 0.001) -> float:
    """Wake-ups every `dt` from `t0` for `seconds`, every `late_every`-th one late, each taking
    `elapsed_s` from when it was due; the last time."""
    n = round(seconds / dt)
    for i in range(1, n + 1):
        pace.after(t0 + i * dt, bool(late_every) and i % late_every == 0, elapsed_s)
    return t0 + n * dt


def test_the_ladder_is_the_divisors_of_the_periods_per_tau() -> None:
    assert pace_ladder(50.0, 0.1, True) == (1, 5)
    assert pace_ladder(20.0, 0.1, True) == (1, 2)
    assert pace_ladder(100.0, 0.1, True) == (1, 2, 5, 10)
    assert pace_ladder(10.0, 0.1, True) == (1,)  # already once per tau
    assert pace_ladder(33.0, 0.1, True) == (1,)  # no whole number of periods per tau: fixed
    assert pace_ladder(50.0, 0.1, False) == (1,)
    assert max(pace_ladder(50.0, 20.0, True)) <= 500  # HealthMsg.pace's bound
    assert loop_pace(AgentConfig(id="a")).ladder == (1, 5)
    assert loop_pace(AgentConfig(id="a", adaptive_pace=False)).ladder == (1,)
    assert isinstance(loop_pace(AgentConfig(id="a")).load, loop.RunQueueWait)  # its own evidence, by default
    assert loop_pace(AgentConfig(id="a", pace_wait=math.inf)).load is None
    with pytest.raises(ValueError, match="rises from 1"):
        Pace((2, 5))


def test_a_punctual_loop_keeps_its_pace_and_a_few_late_wakeups_do_not_move_it() -> None:
    p = Pace((1, 5))
    feed(p, 0.0, 30.0, PERIOD_S)
    assert p.pace == 1
    feed(p, 30.0, 30.0, PERIOD_S, late_every=10)  # 10 % late: below the fifth
    assert (p.pace, p.changes) == (1, 0)


def test_an_overloaded_loop_slows_then_comes_back_and_a_flapping_host_waits_longer() -> None:
    p = Pace((1, 5), window_s=2.0, calm_s=10.0)
    t = feed(p, 0.0, 2.1, PERIOD_S, late_every=3)  # a third late: one window is enough
    assert p.pace == 5
    t = feed(p, t, 9.0, 5 * PERIOD_S)  # punctual at the slow pace, but not yet for calm_s
    assert p.pace == 5
    t = feed(p, t, 1.5, 5 * PERIOD_S)
    assert p.pace == 1 and p.changes == 2
    t = feed(p, t, 2.1, PERIOD_S, late_every=2)  # the host still cannot keep up: back, and wait longer
    assert p.pace == 5 and p.calm_s == 20.0
    t = feed(p, t, 15.0, 5 * PERIOD_S)
    assert p.pace == 5
    feed(p, t, 6.0, 5 * PERIOD_S)
    assert p.pace == 1


def test_a_paced_loop_without_headroom_stays_paced() -> None:
    # Punctual at 10 Hz, but each wake-up takes 12 ms from when it was due (a long run queue): more
    # than half the 20 ms period it would have at full rate, so it does not come back.
    p = Pace((1, 5), PERIOD_S)
    t = feed(p, 0.0, 2.1, PERIOD_S, late_every=2)
    assert p.pace == 5
    t = feed(p, t, 60.0, 5 * PERIOD_S, elapsed_s=0.012)
    assert (p.pace, p.changes) == (5, 1)
    feed(p, t, 12.0, 5 * PERIOD_S, elapsed_s=0.004)  # the host freed up
    assert p.pace == 1


def test_a_host_whose_run_queue_is_longer_than_its_cores_paces_every_punctual_loop_until_it_frees_up() -> None:
    load = [1.6]
    p = Pace((1, 5), PERIOD_S, load=lambda: load[0], load_high=1.0, load_low=0.7)
    t = feed(p, 0.0, 2.1, PERIOD_S)  # punctual, yet the host has 1.6 runnable per core
    assert p.pace == 5 and "load 1.60" in p.why
    load[0] = 0.9  # headroom, but the load is not below 0.7: stays
    t = feed(p, t, 30.0, 5 * PERIOD_S)
    assert p.pace == 5
    load[0] = 0.5
    feed(p, t, 10.5, 5 * PERIOD_S)
    assert p.pace == 1


def test_the_wait_for_a_core_is_read_from_each_thread_of_the_process(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    def threads(*waited_ns: int) -> None:
        for k, w in enumerate(waited_ns):
            (tmp_path / str(k)).mkdir(exist_ok=True)
            (tmp_path / str(k) / "schedstat").write_text(f"123456 {w} 42\n")

    clock = [100.0]
    monkeypatch.setattr(loop.time, "monotonic", lambda: clock[0])
    wait = loop.RunQueueWait(str(tmp_path))
    threads(1_000_000_000, 500_000_000)
    assert wait() == 0.0  # the first call only starts the count
    clock[0] += 2.0
    threads(2_000_000_000, 1_100_000_000)  # 1.0 s and 0.6 s more in 2 s of wall time
    assert wait() == pytest.approx(0.8)
    (tmp_path / "2").mkdir()  # a thread whose file vanished or is garbled is skipped
    (tmp_path / "2" / "schedstat").write_text("junk")
    clock[0] += 1.0
    assert wait() == pytest.approx(0.0)
    assert loop.RunQueueWait(str(tmp_path / "none"))() == 0.0  # no schedstat: lateness alone decides


def test_the_real_process_wait_is_a_share_of_the_wall_time() -> None:
    wait = loop.RunQueueWait()
    wait()
    sum(i * i for i in range(200_000))  # a little work
    got = wait()
    assert 0.0 <= got < 50.0  # a share per thread, summed over a few threads


def test_the_host_load_is_read_only_when_asked_and_then_the_larger_share_decides(monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr(loop, "host_load", lambda: 3.0)
    cfg = AgentConfig(id="a", pace_load=2.0)
    p = loop_pace(cfg)
    assert p.load() == pytest.approx(1.5) and p.load_high == 1.0  # 3.0 of 2.0: the host's share is larger
    assert loop_pace(AgentConfig(id="a")).load is not loop.host_load


class FakeClock:
    """time.monotonic / time.time / time.sleep of agents.live.loop, in simulated seconds."""

    def __init__(self) -> None:
        self.t = 1000.0

    def monotonic(self) -> float:
        return self.t

    def time(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(0.0, dt)


class FakeCore:
    """What the loop reports to an agent's core (AgentCore's methods of the same names)."""

    def __init__(self) -> None:
        self.counters = SimpleNamespace(deadline_misses=0)
        self.loop = SimpleNamespace(lateness_s=0.0, pace=1)

    def late_period(self, lateness_s: float) -> None:
        self.counters.deadline_misses += 1
        self.loop.lateness_s = max(lateness_s, self.loop.lateness_s)

    def punctual_period(self, fade: float) -> None:
        self.loop.lateness_s *= fade

    def set_pace(self, pace: int) -> None:
        self.loop.pace = pace


@dataclass
class Agent:
    """A stepped agent whose step costs `cost(periods)` seconds of the fake clock; stops at `until`."""

    clock: FakeClock
    stop: threading.Event
    until: float
    cost_s: float
    cfg: SimpleNamespace = field(default_factory=lambda: SimpleNamespace(id="uav0", align_ticks=False, tick_phase=0.0))
    core: FakeCore = field(default_factory=lambda: FakeCore())
    periods: int = 0
    wakeups: int = 0

    def step(self, periods: int) -> None:
        self.periods += periods
        self.wakeups += 1
        self.clock.t += self.cost_s
        if self.clock.t >= self.until:
            self.stop.set()

    def flush(self) -> None:
        pass

    def paced(self, pace: int) -> None:
        self.core.set_pace(pace)


def fly(monkeypatch: pytest.MonkeyPatch, cost_s: float, seconds: float, adaptive: bool) -> Agent:
    clock = FakeClock()
    monkeypatch.setattr(loop, "time", clock)
    monkeypatch.setattr(loop.gc, "freeze", lambda: None)
    stop = threading.Event()
    agent = Agent(clock, stop, clock.t + seconds, cost_s)
    run_loop(stop, PERIOD_S, [agent], Pace(pace_ladder(50.0, 0.1, adaptive), PERIOD_S))
    return agent


def test_a_loop_whose_step_costs_more_than_its_period_slows_to_once_per_tau_and_keeps_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Each wake-up costs 25 ms of a 20 ms period (other processes take the CPU): the fixed loop is
    # late at every wake-up; the paced one goes to 10 Hz and is punctual there.
    fixed = fly(monkeypatch, 0.025, 30.0, adaptive=False)
    paced = fly(monkeypatch, 0.025, 30.0, adaptive=True)
    assert fixed.core.loop.pace == 1 and fixed.core.counters.deadline_misses > 0.9 * fixed.wakeups
    assert paced.core.loop.pace == 5
    # late only until it paced itself: 25 ms per wake-up leaves no headroom for the full rate
    assert paced.core.counters.deadline_misses < 0.1 * fixed.core.counters.deadline_misses
    assert paced.wakeups < 0.6 * fixed.wakeups
    for a in (fixed, paced):  # simulated time stays real time: the periods stepped cover the 30 s
        assert a.periods * PERIOD_S == pytest.approx(30.0, abs=0.2)


@pytest.mark.parametrize("phase", [0.0, 0.45])
def test_a_paced_loop_comes_back_when_its_host_frees_up_and_its_wakeups_sit_on_the_wall_clock_meanwhile(
    monkeypatch: pytest.MonkeyPatch, phase: float
) -> None:
    clock = FakeClock()
    monkeypatch.setattr(loop, "time", clock)
    monkeypatch.setattr(loop.gc, "freeze", lambda: None)
    clock.t += 0.013  # start off the wall clock's grid
    stop = threading.Event()
    agent = Agent(clock, stop, clock.t + 40.0, 0.025)  # 25 ms per step for the first 10 s, then 1 ms
    agent.cfg.align_ticks = True
    agent.cfg.tick_phase = phase  # its wake-ups sit that fraction of a period after the wall clock's multiples
    off = phase * PERIOD_S
    wakeups: list[tuple[float, int]] = []
    step = agent.step

    def step_and_log(periods: int) -> None:
        wakeups.append((clock.t, agent.core.loop.pace))
        if clock.t > agent.until - 30.0:
            agent.cost_s = 0.001
        step(periods)

    monkeypatch.setattr(agent, "step", step_and_log)
    run_loop(stop, PERIOD_S, [agent], Pace(pace_ladder(50.0, 0.1, True), PERIOD_S))
    paces = [k for _, k in wakeups]
    assert 5 in paces and agent.core.loop.pace == 1  # paced, then back
    # align_ticks: once the host kept up, each paced wake-up falls on a multiple of 100 ms (while the
    # steps still overran, the late ones ran at once, off it)
    t_paced = [t for t, k in wakeups if k == 5 and t > agent.until - 29.0]
    on_grid = [abs((t - off) / 0.1 - round((t - off) / 0.1)) < 1e-6 for t in t_paced]
    assert len(on_grid) > 50 and all(on_grid)
    assert agent.periods * PERIOD_S == pytest.approx(40.0, abs=0.05)  # and simulated time kept real time


def test_a_loop_that_keeps_up_never_changes_pace(monkeypatch: pytest.MonkeyPatch) -> None:
    a = fly(monkeypatch, 0.002, 20.0, adaptive=True)
    assert (a.core.loop.pace, a.core.counters.deadline_misses) == (1, 0)
    assert a.periods * PERIOD_S == pytest.approx(20.0, abs=0.05)


def test_the_pace_is_on_the_wire_only_when_the_loop_is_slowed_and_shows_in_the_health() -> None:
    import msgpack

    from swarm.wire.messages import HealthMsg, decode_state, encode
    from tests.factories import state_msg

    plain = encode(state_msg(health=HealthMsg()))
    assert "pace" not in msgpack.unpackb(plain)["health"]  # a punctual agent's state is as before
    assert decode_state(plain).health == HealthMsg()
    slowed = decode_state(encode(state_msg(health=HealthMsg(pace=5))))
    assert slowed.health is not None and slowed.health.pace == 5
    assert slowed.health.ok and slowed.health.summary() == "ok, paced 1/5"
    assert HealthMsg(late=2, pace=5).summary() == "2 late, paced 1/5"
