"""Keys, messages and the agent's handling of bad input, without a network.

docs/contract.md, "Names", "Keys", "Messages", "Commands", "Obstacles" and "Bad input".
"""

from __future__ import annotations

import math

import msgpack
import pytest

from agents.config import AgentConfig
from agents.core import AgentCore
from sim.quadrotor import Quadrotor
from swarm.wire import keys
from swarm.wire.messages import (
    BadMessage,
    HealthMsg,
    StateMsg,
    TargetCmd,
    decode_command,
    decode_obstacle,
    decode_state,
    encode,
)
from tests.factories import state_msg


def state(**over) -> StateMsg:  # noqa: ANN003
    return state_msg("uav1", **over)


@pytest.mark.parametrize("name", ["a", "uav0", "fleet_1-b", "0" * 32])
def test_good_names(name: str) -> None:
    assert keys.check_name(name) == name


@pytest.mark.parametrize("name", ["", "A", "-x", "a*", "a/b", "a$", "a#", "a?", "x" * 33, "ü"])
def test_bad_names_refused(name: str) -> None:
    with pytest.raises(ValueError, match="not valid"):
        keys.check_name(name)


def test_keys_follow_the_contract() -> None:
    assert keys.state_key("demo", "uav0", (2, -1)) == "swarm/demo/state/2/-1/uav0"
    assert keys.cell_of(-0.1, 6.0, 3.0) == (-1, 2)
    assert keys.parse_state_key("swarm/demo/state/2/-1/uav0") == ("demo", 2, -1, "uav0")
    assert keys.parse_cmd_key("swarm/demo/cmd/target") == ("demo", None, "target")
    assert keys.parse_cmd_key("swarm/demo/agent/uav3/cmd/push") == ("demo", "uav3", "push")
    assert keys.alive_key("demo", "uav0") == "swarm/demo/alive/uav0"
    assert keys.obstacle_key("demo", "wall") == "swarm/demo/obstacle/wall"


def test_state_round_trip() -> None:
    s = state(neighbours=("uav2",), target_m=(1.0, 2.0, 1.0))
    assert decode_state(encode(s)) == s


GOOD = encode(state())
BAD_STATES = {
    "garbage": b"\xc1\xc1\xc1",
    "not a map": msgpack.packb([1, 2, 3]),
    "missing field": msgpack.packb({k: v for k, v in state().model_dump().items() if k != "seq"}),
    "wrong type": msgpack.packb({**state().model_dump(), "seq": "7"}),
    "nan": msgpack.packb({**state().model_dump(), "pos_m": [math.nan, 0.0, 1.0]}),
    "inf": msgpack.packb({**state().model_dump(), "vel_mps": [math.inf, 0.0, 0.0]}),
    "out of range": msgpack.packb({**state().model_dump(), "pos_m": [20_000.0, 0.0, 1.0]}),
    "negative radius": msgpack.packb({**state().model_dump(), "radius_m": -1.0}),
    "oversize": msgpack.packb({**state().model_dump(), "neighbours": ["a" * 30] * 200}),
    "bad id": msgpack.packb({**state().model_dump(), "id": "uav*"}),
    "version 2": msgpack.packb({**state().model_dump(), "v": 2}),
    "no version": msgpack.packb({k: v for k, v in state().model_dump().items() if k != "v"}),
    "bool version": msgpack.packb({**state().model_dump(), "v": True}),
}


def test_the_wire_grows_by_optional_fields_that_older_receivers_ignore() -> None:
    """A newer sender's fields, at the top level and in the health, are ignored; what is known still checks."""
    s = state(health=HealthMsg(late=1))
    newer = {**s.model_dump(), "battery": {"fraction": 0.5}, "since_v9": [1, 2]}
    newer["health"] = {**newer["health"], "wind_mps": 3.0}
    assert decode_state(msgpack.packb(newer)) == s
    cmd = {"v": 1, "cmd_id": "c", "x_m": 1.0, "y_m": 2.0, "speed_mps": 3.0}
    assert decode_command("target", msgpack.packb(cmd)).x_m == 1.0
    with pytest.raises(BadMessage, match="pos_m"):  # a known field out of its range is still refused
        decode_state(msgpack.packb({**newer, "pos_m": [20_000.0, 0.0, 1.0]}))
    with pytest.raises(BadMessage):  # and a key that is not a string is no field at all
        decode_state(msgpack.packb({**newer, 7: 1}))


def test_the_vehicle_fields_of_health_are_on_the_wire_only_for_a_vehicle_of_its_own() -> None:
    """A simulated agent's health is as before 0.3.0; an autopilot's link, battery and refusal travel and decode."""
    plain = HealthMsg(late=1)
    assert set(plain.model_dump()) == {"late", "lost", "uncertainty_m", "speed", "lateness_ms", "impaired"}
    h = HealthMsg(vehicle_link="lost", telemetry_age_ms=1500.0, battery=0.42, vehicle_error="arm refused: GPS")
    s = state(health=h)
    back = decode_state(encode(s)).health
    assert back == h and not back.ok
    assert "vehicle link lost" in back.summary() and "arm refused: GPS" in back.summary()
    with pytest.raises(BadMessage):
        decode_state(msgpack.packb({**s.model_dump(), "health": {**h.model_dump(), "battery": 1.5}}))


@pytest.mark.parametrize("payload", BAD_STATES.values(), ids=BAD_STATES.keys())
def test_bad_state_refused(payload: bytes) -> None:
    with pytest.raises(BadMessage):
        decode_state(payload)


def test_commands_and_obstacles_decode() -> None:
    cmd = decode_command("target", encode(TargetCmd(cmd_id="c1", x_m=1.0, y_m=2.0)))
    assert (cmd.x_m, cmd.y_m, cmd.z_m, cmd.radius_m) == (1.0, 2.0, None, None)
    with pytest.raises(BadMessage, match="x_m"):
        decode_command("target", msgpack.packb({"v": 1, "cmd_id": "c", "x_m": math.nan, "y_m": 0.0}))
    with pytest.raises(BadMessage):
        decode_command("fly", msgpack.packb({"v": 1, "cmd_id": "c"}))
    o = decode_obstacle(msgpack.packb({"v": 1, "kind": "circle", "centre_m": [1, 2], "radius_m": 0.5}))
    assert o.centre_m == (1.0, 2.0)
    with pytest.raises(BadMessage):
        decode_obstacle(msgpack.packb({"v": 1, "kind": "circle", "centre_m": [1, 2], "radius_m": -0.5}))


def make_core(**over) -> AgentCore:
    return AgentCore(AgentConfig(id="uav0", fleet="demo", **over), Quadrotor())


def fly(core: AgentCore, seconds: float, t0: float = 0.0) -> float:
    t = t0
    for _ in range(round(seconds / core.control_dt_s)):
        core.tick(t)
        t += core.control_dt_s
    return t


def test_bad_input_on_every_key_is_counted_and_changes_nothing() -> None:
    core = make_core()
    t = fly(core, 3.0)
    assert core.flight.mode == "flying"
    core.handle_state("swarm/demo/state/0/0/uav1", GOOD, t)
    core.handle_command("swarm/demo/cmd/target", encode(TargetCmd(cmd_id="ok", x_m=1.0, y_m=1.0)), t)
    before = (
        core.mission.target_m,
        core.mission.cmd_id,
        core.picture.table.ids,
        core.flight.mode,
        dict(core.picture.obstacles.items),
    )
    bad = list(BAD_STATES.values())
    for p in bad:
        core.handle_state("swarm/demo/state/0/0/uav1", p, t)
        core.handle_command("swarm/demo/cmd/target", p, t)
        core.handle_obstacle("swarm/demo/obstacle/o1", p, t)
    core.handle_state("swarm/demo/state/0/0/uav9", GOOD, t)  # key disagrees with its id
    core.handle_state("swarm/other/state/0/0/uav1", GOOD, t)  # another fleet
    core.handle_command("swarm/demo/agent/uav7/cmd/target", encode(TargetCmd(cmd_id="x", x_m=0, y_m=0)), t)
    core.handle_command("swarm/demo/cmd/fly", GOOD, t)
    core.handle_obstacle("swarm/demo/obstacle/BAD*", GOOD, t)
    assert core.counters.rejected == 3 * len(bad) + 5
    assert (
        core.mission.target_m,
        core.mission.cmd_id,
        core.picture.table.ids,
        core.flight.mode,
        dict(core.picture.obstacles.items),
    ) == before
    fly(core, 1.0, t)  # keeps flying
    assert core.flight.mode == "flying"
    assert core.state(t).rejected == core.counters.rejected


def test_commands_need_their_version() -> None:
    with pytest.raises(BadMessage, match="v: must be the integer 1"):
        decode_command("land", msgpack.packb({"cmd_id": "x"}))


def test_pushed_out_of_the_wire_ranges_the_agent_keeps_running() -> None:
    core = make_core()
    t = fly(core, 3.0)
    for i in range(2):  # each push is valid; together they leave the state's speed range
        core.handle_command(
            "swarm/demo/agent/uav0/cmd/push",
            msgpack.packb({"v": 1, "cmd_id": f"p{i}", "dvel_mps": [100.0, 0.0, 0.0]}),
            t,
        )
    fly(core, 0.1, t)
    with pytest.raises(BadMessage):  # what it publishes is refused by its peers, and counted there
        decode_state(encode(core.state(t)))


def test_repeated_cmd_id_is_ignored() -> None:
    core = make_core()
    t = fly(core, 3.0)
    core.handle_command("swarm/demo/cmd/target", encode(TargetCmd(cmd_id="c1", x_m=1.0, y_m=1.0)), t)
    core.handle_command("swarm/demo/cmd/target", encode(TargetCmd(cmd_id="c2", x_m=2.0, y_m=2.0)), t)
    core.handle_command("swarm/demo/cmd/target", encode(TargetCmd(cmd_id="c1", x_m=1.0, y_m=1.0)), t)
    assert core.mission.target_m[:2] == (2.0, 2.0) and core.mission.cmd_id == "c2"


def test_takeoff_fly_land() -> None:
    core = make_core(auto_takeoff=False)
    t = fly(core, 1.0)
    assert core.flight.mode == "landed" and core.vehicle.pos_w[2] == 0.0
    core.handle_command(
        "swarm/demo/cmd/takeoff",
        encode(decode_command("takeoff", msgpack.packb({"v": 1, "cmd_id": "t1", "z_m": 1.5}))),
        t,
    )
    t = fly(core, 4.0, t)
    assert core.flight.mode == "flying" and abs(core.vehicle.pos_w[2] - 1.5) < 0.1
    core.handle_command("swarm/demo/cmd/land", msgpack.packb({"v": 1, "cmd_id": "l1"}), t)
    fly(core, 5.0, t)
    assert core.flight.mode == "landed" and core.vehicle.pos_w[2] < 0.05


def test_late_neighbours_are_kept_until_keep_s_and_departed_ones_leave() -> None:
    """A late state is planned with (docs/network.md) and counted in health; past keep_s it is lost.

    A lost peer is still kept clear of (its uncertainty holds this agent) until heard again; one gone
    from liveliness while it flew near is lost too. With a finite lost_s it leaves the table after it.
    """
    core = make_core(lost_s=10.0)
    t = fly(core, 3.0)
    core.peer_joined("uav1")
    core.handle_state("swarm/demo/state/0/0/uav1", encode(state(pos_m=(1.5, 0.0, 1.0))), t)
    t = fly(core, 0.2, t)
    assert core.picture.neighbours == ("uav1",) and core.picture.health.late == 0
    late_s = 0.5 * (core.cfg.stale_s + core.cfg.keep_s)  # older than stale_s, younger than keep_s
    assert core.cfg.stale_s < late_s - 0.2
    t = fly(core, late_s - 0.2, t)  # no new state for longer than stale_s: late, not absent
    assert (
        core.picture.neighbours == ("uav1",)
        and core.picture.health.late == 1
        and core.picture.health.uncertainty_m > 0.5
    )
    t = fly(core, core.cfg.keep_s, t)  # older than keep_s: lost, and said so, but still kept clear of
    assert core.picture.neighbours == () and core.picture.health.lost == 1 and core.picture.health.speed == 0.0
    core.handle_state("swarm/demo/state/0/0/uav1", encode(state(seq=1, t_s=2.0, pos_m=(1.5, 0.0, 1.0))), t)
    t = fly(core, 0.2, t)
    assert core.picture.neighbours == ("uav1",) and core.picture.health.speed == 1.0
    t = fly(core, 1.0, t)  # silent 1 s, then gone from liveliness while flying 1.5 m away: a lease ran out
    core.peer_left("uav1", t)
    t = fly(core, 0.2, t)
    assert core.picture.neighbours == () and "uav1" in core.picture.table and core.picture.health.speed == 0.0
    t = fly(core, core.cfg.lost_s, t)
    assert core.picture.neighbours == () and "uav1" not in core.picture.table and core.picture.health.speed == 1.0
    core.peer_joined("uav1")
    core.handle_state("swarm/demo/state/0/0/uav1", encode(state(seq=2, t_s=20.0, pos_m=(1.5, 0.0, 1.0))), t)
    t = fly(core, 0.2, t)
    core.peer_left("uav1", t)  # gone while its state is fresh: its process ended, it leaves at once
    assert "uav1" not in core.picture.table
    core.handle_state("swarm/demo/state/0/0/uav2", encode(state(id="uav2", pos_m=(2.9, 0.0, 0.0), mode="landed")), t)
    core.peer_left("uav2", t)  # a landed peer leaves at once
    assert "uav2" not in core.picture.table


def test_by_default_a_lost_peer_is_kept_clear_of_until_heard_again() -> None:
    """A frozen host or a long partition: silent for a minute, gone from liveliness, still held for.

    Its vehicle still flies (a frozen agent's vehicle holds its last reference; a cut-off one holds
    too, docs/network.md): dropping it after any fixed time would let this agent fly into it. (Alone
    for a minute, this agent's own link-loss failsafe would land it: off here, tested on its own.)
    """
    core = make_core(link_loss_s=0.0)
    assert core.cfg.lost_s == float("inf")
    t = fly(core, 3.0)
    at = "swarm/demo/state/0/0/uav1"
    core.peer_joined("uav1")
    core.handle_state(at, encode(state(t_s=t, pos_m=(1.5, 0.0, 1.0))), t)  # one host: one clock
    t = fly(core, 1.0, t)
    core.peer_left("uav1", t)  # its states stopped before it left: a lease ran out
    t = fly(core, 60.0, t)
    assert "uav1" in core.picture.table and core.picture.health.lost == 1 and core.picture.health.speed == 0.0
    assert core.picture.neighbours == ()
    core.peer_joined("uav1")  # heard again: a neighbour as before, and the agent flies on
    core.handle_state(at, encode(state(seq=1, t_s=t, pos_m=(1.5, 0.0, 1.0))), t)
    t = fly(core, 0.2, t)
    assert core.picture.neighbours == ("uav1",) and core.picture.health.lost == 0 and core.picture.health.speed == 1.0


def test_an_agent_held_by_a_lost_peer_still_lands_when_told() -> None:
    core = make_core()
    t = fly(core, 3.0)
    core.peer_joined("uav1")
    core.handle_state("swarm/demo/state/0/0/uav1", encode(state(pos_m=(1.5, 0.0, 1.0))), t)
    t = fly(core, 20.0, t)  # silent for 20 s: held
    assert core.picture.health.lost == 1 and core.picture.health.speed == 0.0
    core.handle_command("swarm/demo/cmd/land", msgpack.packb({"v": 1, "cmd_id": "l1"}), t)
    fly(core, 5.0, t)
    assert core.flight.mode == "landed" and core.vehicle.pos_w[2] < 0.05


def test_a_state_that_comes_after_its_peers_departure_does_not_bring_it_back() -> None:
    """A state still in a callback when the DELETE was applied: refused for stale_s, or until a re-join."""
    core = make_core()
    t = fly(core, 3.0)
    at = "swarm/demo/state/0/0/uav1"
    core.peer_joined("uav1")
    core.handle_state(at, encode(state(seq=1, t_s=1.0, pos_m=(1.5, 0.0, 1.0))), t)
    core.peer_left("uav1", t)
    core.handle_state(at, encode(state(seq=2, t_s=1.1, pos_m=(1.5, 0.0, 1.0))), t + 0.01)
    t = fly(core, 0.2, t)
    assert core.picture.neighbours == ()  # kept clear of while lost, but no neighbour
    core.peer_joined("uav1")  # it came back: heard at once
    core.handle_state(at, encode(state(seq=0, t_s=5.0, pos_m=(1.5, 0.0, 1.0))), t)
    t = fly(core, 0.2, t)
    assert core.picture.neighbours == ("uav1",)
    core.peer_left("uav1", t)  # gone again, and its join is missed: heard again once stale_s has passed
    core.handle_state(at, encode(state(seq=1, t_s=6.0, pos_m=(1.5, 0.0, 1.0))), t + core.cfg.stale_s + 0.01)
    fly(core, 0.2, t + core.cfg.stale_s + 0.01)
    assert core.picture.neighbours == ("uav1",)


def test_shared_decoding_returns_one_message_per_payload_and_still_refuses_bad_ones() -> None:
    import agents.live.runtime as rt

    core = AgentCore(AgentConfig(id="a1", fleet="f"), Quadrotor())
    payload = encode(core.state(1.0))
    key = keys.state_key("f", "a1", core.cell())
    parse = rt.shared_state_parser(maxsize=8)
    assert parse(key, payload, "f") is parse(key, payload, "f")  # decoded once
    assert rt.parse_state(key, payload, "f") is not rt.parse_state(key, payload, "f")  # the plain one: each time
    for _ in range(2):  # an error is not cached: every bad sample is refused and counted
        with pytest.raises(BadMessage):
            parse(keys.state_key("f", "a2", core.cell()), payload, "f")


def test_membership_rereads_back_off_while_they_find_nothing() -> None:
    from agents.live.membership import RECONCILE_MAX_S, RECONCILE_S, reconcile_gap_s

    gap, gaps = RECONCILE_S, []
    for _ in range(6):
        gap = reconcile_gap_s(gap, found=0, n_members=20)
        gaps.append(gap)
    assert gaps == [10.0, 20.0, 40.0, RECONCILE_MAX_S, RECONCILE_MAX_S, RECONCILE_MAX_S]
    assert reconcile_gap_s(RECONCILE_MAX_S, found=2, n_members=20) == RECONCILE_S  # a miss: look again soon
    # 1,000 members answer every re-read: the gap grows to N / 10 s, so the fleet's replies stay ~N * 10/s
    assert reconcile_gap_s(RECONCILE_MAX_S, found=0, n_members=1000) == 100.0


def test_the_state_callback_and_the_loop_share_an_agent_without_a_lock_across_the_tick() -> None:
    """A callback thread stores states while the loop ticks, plans and serves stats: nothing breaks
    and nothing is lost (stats once iterated the latency deque as the callback appended to it)."""
    import sys
    import threading

    import agents.live.runtime as rt
    from agents.live.stats import LATENCY_KEPT
    from swarm.bus import Sample

    agent = rt.AgentRuntime(AgentConfig(id="a0", fleet="f"), threading.Event(), rt.LinkOptions())
    agent.core.flight.mode = "flying"
    peers = [AgentCore(AgentConfig(id=f"p{i}", fleet="f", x0_m=1.0 + i, y0_m=0.5), Quadrotor()) for i in range(5)]
    samples = []
    for seq in range(400):
        for p in peers:
            msg = p.state(1.0 + seq * 0.01).model_copy(update={"seq": seq})
            samples.append(Sample(keys.state_key("f", p.cfg.id, p.cell()), encode(msg)))
    samples.append(Sample("swarm/f/state/0/0/p9", b"\xc1garbage"))  # one bad sample, counted

    def feed() -> None:
        for _ in range(rounds):  # repeats are older than what the table holds: counted, not stored
            for smp in samples:
                agent._on_state(smp)

    rounds = 5
    agent.core.tick(0.0)  # warm: the first tick may compile
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # hand the GIL over as often as possible: races show up at once
    try:
        t = threading.Thread(target=feed)
        t.start()
        ticks = 0
        while t.is_alive() or ticks < 5:
            agent.core.tick(ticks * agent.core.control_dt_s)
            for _ in range(20):
                stats = agent.stats()
            ticks += 1
        t.join()
    finally:
        sys.setswitchinterval(switch)
    stats = agent.stats()
    assert stats["rx_states"] == rounds * len(samples) and stats["rejected"] == rounds
    assert sorted(stats["heard"]) == [p.cfg.id for p in peers]
    assert len(stats["latency_ms"]) == LATENCY_KEPT
