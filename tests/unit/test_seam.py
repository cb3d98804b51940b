"""The agent runtime and `Fleet` on the in-memory bus: the transport seam, without Zenoh.

Each test builds a `MemoryNetwork`, starts real `AgentRuntime`s on sessions of it and drives them
through `Fleet` as an operator would. The network's pump steps the agents whenever a get waits,
so every query is answered in the test's own thread: deterministic, no sleeps, no threads.
"""

from __future__ import annotations

import logging
import threading

import msgpack
import numpy as np
import pytest
from pydantic import ValidationError

from agents.config import AgentConfig
from agents.live.runtime import AgentRuntime, LinkOptions
from swarm.bus import CONTROL_QOS, Sample
from swarm.bus.memory_bus import MemoryNetwork
from swarm.client.fleet import Fleet
from swarm.wire import keys
from swarm.wire.messages import (
    OBSTACLE_ENCODING,
    STATS_ENCODING,
    CircleObstacleMsg,
    decode_stats,
    encode,
    encode_stats,
)

FLEET = "mem"


class Bus:
    """A memory network with agents on it and a pump that steps them all once."""

    def __init__(self) -> None:
        self.net = MemoryNetwork()
        self.agents: list[AgentRuntime] = []
        self.net.pumps.append(self.step)

    def agent(self, aid: str, x0_m: float = 0.0, start: bool = True) -> AgentRuntime:
        a = AgentRuntime(AgentConfig(id=aid, fleet=FLEET, x0_m=x0_m, seed=1), threading.Event(), LinkOptions())
        if start:
            assert a.start(self.net.transport())
            self.agents.append(a)
        return a

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            for a in self.agents:
                a.step(1)
            for a in self.agents:
                a.flush()

    def fleet(self) -> Fleet:
        return Fleet(self.net.transport(), FLEET)


def test_fleet_waits_until_every_member_shows_the_commands_id(bus: Bus) -> None:
    bus.agent("a0")
    bus.agent("a1", x0_m=2.0)
    fl = bus.fleet()
    assert fl.members() == ["a0", "a1"]
    res = fl.set_target(1.0, 1.0, wait_s=10.0)
    assert res.ok and res.accepted == ["a0", "a1"] and res.missing == []
    assert {st.cmd_id for st in fl.states().values()} == {res.cmd_id}  # acceptance is read from the states


def test_a_member_that_never_accepts_is_reported_missing(bus: Bus) -> None:
    bus.agent("a0")
    mute = bus.net.transport()  # a token without an agent behind it: alive, never shows a cmd_id
    mute.liveliness_token(keys.alive_key(FLEET, "ghost"))
    mute.liveliness_token("swarm/mem/alive/NOT-A-NAME")  # refused by Fleet, never expected to accept
    fl = bus.fleet()
    # Long enough for a0's first steps in a fresh worker (the vehicle's compiled code loads then):
    # the wait ends at its deadline anyway, as the ghost never answers.
    res = fl.takeoff(wait_s=3.0)
    assert res.accepted == ["a0"] and res.missing == ["ghost"] and not res.ok
    assert fl.bad_replies == 1


def test_a_taken_id_refuses_to_start_and_a_closed_session_leaves_the_fleet(bus: Bus) -> None:
    first = bus.agent("a0")
    assert not bus.agent("a0", start=False).start(bus.net.transport())
    fl = bus.fleet()
    assert fl.members() == ["a0"]
    first.close()  # its token is withdrawn with its entities
    assert fl.members() == []


def test_obstacles_reach_the_agents_and_are_served_back(bus: Bus) -> None:
    a = bus.agent("a0")
    fl = bus.fleet()
    fl.add_obstacle("o1", CircleObstacleMsg(kind="circle", centre_m=(3.0, 0.0), radius_m=0.5))
    bus.step()
    assert set(a.core.picture.obstacles.items) == {"o1"}
    assert set(fl.obstacles()) == {"o1"}
    fl.remove_obstacle("o1")
    bus.step()
    assert a.core.picture.obstacles.items == {} and fl.obstacles() == {}


def test_stats_are_typed_brief_leaves_out_the_lists_and_bad_replies_are_skipped(
    bus: Bus, caplog: pytest.LogCaptureFixture
) -> None:
    bus.agent("a0")
    bus.agent("a1", x0_m=1.0)
    bus.step(5)
    # A stranger answers stats queries with garbage, and with a valid reply under another id.
    rogue = bus.net.transport()
    qbl = rogue.queryable(keys.stats_key(FLEET, "zz"))
    good = bus.agents[0].stats_msg()

    def answer_rogue() -> None:
        for q in qbl.drain():
            q.reply(keys.stats_key(FLEET, "zz"), b"\xc1garbage", STATS_ENCODING)
            q.finish()

    bus.net.pumps.append(answer_rogue)
    fl = bus.fleet()
    with caplog.at_level(logging.WARNING, logger="swarm.fleet"):
        full = fl.agent_stats()
    assert set(full) == {"a0", "a1"} and fl.bad_replies == 1
    assert "skipped a bad stats reply" in caplog.text and "not msgpack" in caplog.text
    assert full["a0"].members == ("a1",) and full["a0"].ticks >= 5
    brief = fl.stats(brief=True)["a1"]
    assert "members" not in brief and "plan_times_us" not in brief and brief["n_members"] == 1
    assert decode_stats(encode_stats(good)) == good
    assert encode_stats(good) == msgpack.packb(good.wire(), use_bin_type=True)  # the bytes of its plain map


def test_stats_wire_fields_are_the_agents_map() -> None:
    """`Fleet.stats` returns the plain map an agent sends: the field names `swarm` tools print."""
    a = AgentRuntime(AgentConfig(id="a0", fleet=FLEET), threading.Event(), LinkOptions())
    wire = a.stats()
    assert list(wire) == [
        "v",
        "id",
        "ticks",
        "plans",
        "plan_time_us",
        "plan_times_us",
        "deadline_misses",
        "rejected",
        "obstacles",
        "members",
        "heard",
        "state_subscriptions",
        "reconciled",
        "rx_states",
        "rx_bytes",
        "latency_ms",
        "closest_m",
        "n_members",
        "n_heard",
        "kept_apart",
        "queries_refused",  # since 0.3.0: what the bounds refused (docs/contract.md, "Limits")
        "obstacles_refused",
        "peers_refused",
    ]
    assert msgpack.unpackb(encode_stats(a.stats_msg())) == wire


def test_a_stats_reply_is_packed_without_the_model_to_the_same_bytes(bus: Bus) -> None:
    """`stats_payload` (what the stats key serves) packs exactly `encode_stats(stats_msg())`, brief or full.

    With obstacles, members, many plan times and latencies; a value the model refuses takes the
    model's path, which refuses it as before.
    """
    a0 = bus.agent("a0")
    bus.agent("a1", x0_m=1.5)
    bus.agent("a2", x0_m=3.0)
    bus.step(20)
    rock = encode(CircleObstacleMsg(kind="circle", centre_m=(5.0, 5.0), radius_m=0.5))
    bus.net.transport().put(keys.obstacle_key(FLEET, "rock"), rock, OBSTACLE_ENCODING, CONTROL_QOS)
    bus.step(3)

    def same() -> None:
        for brief in (False, True):
            assert a0.stats_payload(brief) == encode_stats(a0.stats_msg(brief)), brief

    assert a0.stats_msg().members == ("a1", "a2") and a0.stats_msg().obstacles == ("rock",)
    same()
    b, i = a0.core.batch, a0.core.row
    b.plan_times.add(np.array([i]), 12.25)
    for k in range(600):
        a0.rx.count(10, 0.001 * k)
    same()
    a0.rx.count(10, float("nan"))  # not a latency the model takes
    with pytest.raises(ValidationError):
        a0.stats_payload(False)


def test_neighbours_states_reach_the_planner_view_and_bad_ones_are_counted(bus: Bus) -> None:
    a0 = bus.agent("a0")
    bus.agent("a1", x0_m=1.5)
    bus.step(10)
    assert a0.core.picture.table.ids == ["a1"] and a0.rx.states > 0
    stranger = bus.net.transport()
    before = a0.core.counters.rejected
    stranger.put(keys.state_key(FLEET, "a9", (0, 0)), b"\xc1", "x", CONTROL_QOS)  # garbage on a followed cell
    stranger.delete(keys.state_key(FLEET, "a9", (0, 0)), CONTROL_QOS)
    stranger.put(keys.fleet_cmd_key(FLEET, "target"), b"\x00", "x", CONTROL_QOS)
    bus.step()
    assert a0.core.counters.rejected == before + 3


def test_reconciliation_adds_a_member_whose_join_the_subscriber_missed(bus: Bus) -> None:
    a0 = bus.agent("a0")
    late = bus.net.transport()
    late.liveliness_token(keys.alive_key(FLEET, "b1"))
    assert a0._io is not None
    assert Sample(keys.alive_key(FLEET, "b1"), b"") in a0._io.members.drain()  # the join is lost
    bus.step()
    assert "b1" not in a0.core.picture.members
    a0.membership.next_s = 0.0  # the re-read is due now
    bus.step(2)  # one tick sends the get, the next takes its answer
    assert "b1" in a0.core.picture.members and a0.reconciled == 1
    late.close()
    bus.step()
    assert "b1" not in a0.core.picture.members  # the DELETE still removes it
