"""The network model (docs/network.md): the [network] table, the seeded lockstep bus, the uncertainty
of late neighbours, health in the state, and the receive-path impairment of real agents."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from agents.config import AgentConfig
from agents.core import AgentCore
from agents.impair import ImpairedInbox, Impairment, parse_impairment
from agents.lockstep import NetworkBus, run_lockstep
from agents.uncertainty import lateness_factor, nearest_possible, peer_lag_s, speed_factor, uncertainty_m
from sim.quadrotor import Quadrotor
from swarm.run.launch import network_impairment
from swarm.scenario import Scenario
from swarm.wire.messages import HealthMsg, decode_state, encode

TWO = {
    "name": "two",
    "duration_s": 6.0,
    "seed": 3,
    "agents": {
        "placement": "list",
        "list": [{"id": "a", "x0_m": 0.0, "y0_m": 0.0}, {"id": "b", "x0_m": 2.0, "y0_m": 0.0}],
    },
    "events": [{"t_s": 1.0, "kind": "target", "x_m": 1.0, "y_m": 1.0, "radius_m": 1.0}],
}


def scenario(**network: object) -> Scenario:
    return Scenario.model_validate({**TWO, "network": network})


def test_the_network_table_and_the_old_top_level_delay() -> None:
    assert scenario(delay_s=0.3, jitter_s=0.05, loss=0.2).net.delay_s == 0.3
    old = Scenario.model_validate({**TWO, "delay_s": 0.2})
    assert old.net.delay_s == 0.2 and old.net.loss == 0.0
    with pytest.raises(ValueError, match="disagree"):
        Scenario.model_validate({**TWO, "delay_s": 0.2, "network": {"delay_s": 0.3}})
    with pytest.raises(ValueError, match="unknown agents"):
        scenario(events=[{"t_s": 1.0, "kind": "partition", "groups": [["a"], ["z"]], "duration_s": 1.0}])
    with pytest.raises(ValueError):
        scenario(loss=1.5)


def test_the_radio_range_is_radio_range_m_and_its_old_key_still_reads(caplog: pytest.LogCaptureFixture) -> None:
    assert scenario(radio_range_m=4.0).net.radio_range_m == 4.0
    with caplog.at_level("WARNING", logger="swarm.scenario"):
        old = scenario(range_m=4.0)
    assert old.net.radio_range_m == 4.0
    assert "range_m is now radio_range_m" in caplog.text
    with pytest.raises(ValueError, match="radio_range_m only"):
        scenario(range_m=4.0, radio_range_m=5.0)


def test_same_seed_same_bytes_and_loss_changes_them() -> None:
    scn = scenario(delay_s=0.1, jitter_s=0.05, loss=0.3)
    r1, r2 = run_lockstep(scn, 5), run_lockstep(scn, 5)
    assert r1.runlog.pos == r2.runlog.pos
    clean = run_lockstep(scenario(delay_s=0.1), 5)
    assert clean.runlog.pos != r1.runlog.pos


def test_a_lossless_fixed_delay_is_the_old_delay_s() -> None:
    a = run_lockstep(Scenario.model_validate({**TWO, "delay_s": 0.2}), 1)
    b = run_lockstep(scenario(delay_s=0.2), 1)
    assert a.runlog.pos == b.runlog.pos


def test_the_bus_loses_per_receiver_and_partitions_cut_groups() -> None:
    spec = scenario(
        loss=0.5, events=[{"t_s": 1.0, "kind": "partition", "groups": [["a"], ["b"]], "duration_s": 1.0}]
    ).net
    bus = NetworkBus(spec, ["a", "b", "c"], 0.02, seed=0)
    heard = np.zeros(3)
    for k in range(40):  # before the partition: about half of the states reach each receiver
        bus.send(k, 0)
        for _sent, _senders, receivers in bus.due(k + 1):
            heard[receivers] += 1
    assert heard[0] == 0 and 8 < heard[1] < 32 and 8 < heard[2] < 32
    got: list[int] = []
    for k in range(50, 100):  # t = 1.0 .. 2.0 s: a hears nothing of b, c (in no group) hears both
        bus.send(k, 1)
        for _sent, _senders, receivers in bus.due(k + 1):
            got += receivers.tolist()
    assert 0 not in got and 2 in got


def test_uncertainty_grows_with_age_and_the_plan_keeps_clear_of_it() -> None:
    r = uncertainty_m(np.array([0.0, 0.1, 0.5, 2.0]), 1.2, 4.0)
    assert r[0] == 0.0 and np.all(np.diff(r) > 0) and r[3] == pytest.approx(2 * 1.2 * 2.0)
    own = np.array([0.0, 0.0])
    p = nearest_possible(own, np.array([[2.0, 0.0], [0.5, 0.0]]), np.array([0.5, 1.0]))
    assert p[0] == pytest.approx([1.5, 0.0]) and p[1] == pytest.approx([0.05, 0.0])
    assert speed_factor(0.3, 0.6, 1.5) == 1.0 and speed_factor(2.0, 0.6, 1.5) == 0.0
    assert 0.0 < speed_factor(1.0, 0.6, 1.5) < 1.0


def test_a_late_close_neighbour_slows_the_agent_and_health_says_so() -> None:
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    t = 0.0
    for _ in range(150):  # take off
        core.tick(t)
        t += core.control_dt_s
    core.peer_joined("uav1")
    st = decode_state(encode(core.state(t)))
    msg = st.model_copy(update={"id": "uav1", "pos_m": (1.2, 0.0, 1.0)})
    core.accept_state(msg, t, transit_s=0.9)  # 0.9 s on its way: it could be 1.6 m from there
    for _ in range(10):
        core.tick(t)
        t += core.control_dt_s
    assert core.picture.health.late == 1 and core.picture.health.speed == 0.0
    back = decode_state(encode(core.state(t)))
    assert back.health is not None and back.health.speed == 0.0 and not back.health.ok


def flying_core() -> tuple[AgentCore, float]:
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    t = 0.0
    for _ in range(150):  # take off
        core.tick(t)
        t += core.control_dt_s
    assert core.flight.mode == "flying"
    return core, t


def plan_a_while(core: AgentCore, t: float, ticks: int = 10) -> float:
    for _ in range(ticks):
        core.tick(t)
        t += core.control_dt_s
    return t


def test_lateness_shortens_the_step_and_ages_what_a_late_peer_says() -> None:
    assert lateness_factor(0.0, 0.1) == 1.0 and lateness_factor(0.1, 0.1) == 1.0
    assert lateness_factor(0.5, 0.1) == pytest.approx(0.2)
    assert peer_lag_s(None, 3.0) == 0.0 and peer_lag_s(HealthMsg(lateness_ms=400.0), 3.0) == pytest.approx(0.4)
    assert peer_lag_s(HealthMsg(lateness_ms=25_000.0), 3.0) == 3.0  # bounded: at most what keep_s allows


def test_a_neighbour_whose_loop_runs_late_is_as_uncertain_as_an_old_state() -> None:
    """Fresh, 1.2 m away, but its loop reports 0.9 s of lateness: it may fly on an old plan that long."""
    for lateness_ms, held in ((0.0, False), (900.0, True)):
        core, t = flying_core()
        core.peer_joined("uav1")
        st = decode_state(encode(core.state(t)))
        health = HealthMsg(lateness_ms=lateness_ms)
        msg = st.model_copy(update={"id": "uav1", "pos_m": (1.2, 0.0, 1.0), "health": health})
        core.accept_state(msg, t)
        plan_a_while(core, t)
        assert (core.picture.health.speed == 0.0) == held and (core.picture.health.late == 1) == held


def test_an_agent_whose_own_loop_runs_late_steps_less_and_says_so() -> None:
    core, t = flying_core()
    core.handle_command("swarm/demo/cmd/target", msgpack.packb({"v": 1, "cmd_id": "c1", "x_m": 5.0, "y_m": 0.0}), t)
    t = plan_a_while(core, t)
    assert core.picture.health.speed == 1.0
    step = np.hypot(*(core.flight.ref_m[:2] - core.vehicle.pos_w[:2]))
    core.late_period(0.5)  # what agents.live.loop reports after a period 0.5 s late
    t = plan_a_while(core, t, 5)
    late_step = np.hypot(*(core.flight.ref_m[:2] - core.vehicle.pos_w[:2]))
    assert core.picture.health.speed == pytest.approx(0.2) and late_step < 0.5 * step
    assert decode_state(encode(core.state(t))).health.speed == pytest.approx(0.2)


def test_a_neighbour_that_left_hearing_is_no_ghost_but_one_silent_nearby_is() -> None:
    """Silence beyond hearing is explained by distance; silence nearby is kept, with its uncertainty."""
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    st = decode_state(encode(core.state(0.0)))
    table = core.picture.table
    # b: last heard 3.1 m away flying away at 1 m/s (it left the cells this agent hears, cell_m = 3 m);
    # c: last heard 2 m away at the same speed; d: 2.9 m away, hovering just inside hearing
    for pid, pos, vel in (("b", 3.1, 1.0), ("c", 2.0, 1.0), ("d", 2.9, 0.0)):
        table.update(st.model_copy(update={"id": pid, "pos_m": (pos, 0.0, 1.0), "vel_mps": (vel, 0.0, 0.0)}), 0.0)
    cfg = core.cfg
    assert table.around(0.0, 0.0, 3.0, 1.5, cfg.keep_s, cfg.peer_speed_mps).ids == ["b", "c", "d"]
    # before stale_s nobody is judged: a state in flight is not silence
    assert len(table.around(0.0, 0.0, 3.0, 0.4, cfg.keep_s, cfg.peer_speed_mps, cfg.stale_s, cfg.hear_m).ids) == 3
    view = table.around(0.0, 0.0, 3.0, 1.5, cfg.keep_s, cfg.peer_speed_mps, stale_s=cfg.stale_s, hear_m=cfg.hear_m)
    assert view.ids == ["c", "d"]  # c and d could be near and would be heard: their silence is a failure
    # b left: that stays so when this agent flies to where b was, until b is heard again
    assert table.around(3.6, 0.0, 3.0, 2.0, cfg.keep_s, cfg.peer_speed_mps, cfg.stale_s, cfg.hear_m).ids == ["c", "d"]
    table.update(st.model_copy(update={"id": "b", "seq": 1, "t_s": 2.0, "pos_m": (3.0, 0.0, 1.0)}), 2.0)
    assert "b" in table.around(3.6, 0.0, 3.0, 2.0, cfg.keep_s, cfg.peer_speed_mps, cfg.stale_s, cfg.hear_m).ids
    everything = AgentConfig(id="uav0", fleet="demo", state_filter="all")
    assert everything.hear_m == float("inf")  # hearing everyone, no silence is explained by distance


def test_an_old_state_without_health_decodes() -> None:
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    data = msgpack.unpackb(encode(core.state(0.0)))
    del data["health"]
    assert decode_state(msgpack.packb(data)).health is None


def test_impair_spec_and_the_receive_path() -> None:
    imp = parse_impairment("delay_s=0.3,jitter_s=0.05,loss=0.2")
    assert imp == Impairment(0.3, 0.05, 0.2) and parse_impairment(imp.spec()) == imp
    assert not parse_impairment("").active
    for bad in ("delay=1", "loss=2", "delay_s=x", "loss"):
        with pytest.raises(ValueError, match="impair"):
            parse_impairment(bad)
    with pytest.raises(ValueError, match="impair"):
        AgentConfig(id="a", impair="loss=7")
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    msg = core.state(0.0)
    box = ImpairedInbox(Impairment(delay_s=0.3, loss=0.5), "uav1")
    for i in range(200):
        box.offer(msg, i * 0.001)
    assert box.due(0.25) == [] and 50 < len(box.due(1.0)) < 150 and 50 < box.dropped < 150
    launched = network_impairment(scenario(delay_s=0.3, jitter_s=0.05, loss=0.2))
    assert parse_impairment(launched) == imp


def test_a_launch_spreads_its_aligned_hosts_over_the_period() -> None:
    from agents.config import AgentConfig
    from swarm.run.launch import spread_ticks

    cfgs = [AgentConfig(id=f"u{i}", align_ticks=True) for i in range(7)]
    got = [c.tick_phase for c in spread_ticks(cfgs, 3)]  # processes of 3, 3 and 1 agents
    assert got == [0.0, 0.0, 0.0, 1 / 3, 1 / 3, 1 / 3, 2 / 3]
    assert [c.tick_phase for c in spread_ticks(cfgs, 1)] == [0.0] * 7  # an agent per process stays aligned
    plain = [AgentConfig(id=f"u{i}") for i in range(3)]  # not aligned: nothing to spread
    assert [c.tick_phase for c in spread_ticks(plain, 1)] == [0.0] * 3
    own = [AgentConfig(id=f"u{i}", align_ticks=True, tick_phase=0.5) for i in range(4)]  # the scenario's own
    assert [c.tick_phase for c in spread_ticks(own, 2)] == [0.5] * 4
