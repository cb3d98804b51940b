"""A host's fleet-wide subscriptions and queryables (`agents.live.host_inputs`) keep every agent's own rules.

Two hosts of the same three agents run side by side on one in-memory network, in two fleets: one
takes the fleet's commands, obstacles and fence, and the commands addressed to each agent, and
answers the fleet-wide queries through the host's one subscription and queryable per key, the
other through each agent's own. Every agent
must take the same inputs and count the same rejections, and a get must hear the same distinct
replies: once from the host, once per agent from the others.
"""

from __future__ import annotations

import threading
import time

import pytest

from agents import handover
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.live.host import BatchStep, host_states_for
from agents.live.host_inputs import QUERYABLES, SUBSCRIPTIONS, HostInputs
from agents.live.receive import shared_state_parser
from agents.live.runtime import AgentRuntime, LinkOptions
from swarm.bus import CONTROL_QOS
from swarm.bus.memory_bus import MemoryNetwork
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    OBSTACLE_ENCODING,
    STATE_ENCODING,
    CircleObstacleMsg,
    TargetCmd,
    decode_stats,
    encode,
)
from tests.factories import state_msg


class Host:
    def __init__(self, net: MemoryNetwork, fleet: str, shared: bool) -> None:
        cfgs = [AgentConfig(id=f"u{i}", fleet=fleet, x0_m=1.5 * i, seed=1, auto_takeoff=False) for i in range(3)]
        self.fleet = fleet
        self.batch = CoreBatch(cfgs, parallel=False)
        stop = threading.Event()
        self.agents = [AgentRuntime(c, stop, LinkOptions(), shared_state_parser(), self.batch, i)
                       for i, c in enumerate(cfgs)]  # fmt: skip
        self.t = net.transport()
        t0 = time.monotonic()
        self.hi = HostInputs(self.t, fleet, len(cfgs)) if shared else None
        for a in self.agents:
            a.host_inputs = self.hi
            assert a.start(self.t, True, t0)
        if self.hi is not None:
            self.hi.open_queryables()
        self.step_all = BatchStep(self.batch, self.agents, host_states_for(self.agents, self.t, self.batch, t0),
                                  None, self.hi)  # fmt: skip

    def step(self) -> None:  # as the host's loop: the step, the puts, then the spare time's answers
        self.step_all(1)
        for a in self.agents:
            a.flush()
        self.step_all.spare()


def _get(net: MemoryNetwork, hosts: list[Host], selector: str) -> list[tuple[str, bytes | None]]:
    """A get from outside, answered while the hosts step (as their loops would)."""
    asker = net.transport()
    pending = asker.get(selector, timeout_s=2.0)
    for h in hosts:
        h.step()
    return sorted((s.key, s.payload) for s in pending.wait())


def test_a_host_takes_and_answers_the_fleet_wide_keys_once_for_all_its_agents(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(handover, "GET_TIMEOUT_S", 0.01)
    net = MemoryNetwork()
    shared, own = Host(net, "hi-a", True), Host(net, "hi-b", False)
    hosts = [shared, own]
    for h, each in ((shared, 1), (own, 3)):  # declarations on the host's session, per fleet-wide key
        for _n, sel, _r in SUBSCRIPTIONS:
            subs = [d for d in net._decls if d.kind == "sub" and d.session == h.t.id and d.key == sel(h.fleet)]
            assert len(subs) == each, (h.fleet, sel(h.fleet))
        for _k, sel, _r in QUERYABLES:
            qbls = [d for d in net._decls if d.kind == "queryable" and d.session == h.t.id and d.key == sel(h.fleet)]
            assert len(qbls) == each, (h.fleet, sel(h.fleet))
    outside = net.transport()
    for h in hosts:
        f = h.fleet
        obstacle = encode(CircleObstacleMsg(kind="circle", centre_m=(30.0, 0.0), radius_m=0.5))
        outside.put(keys.obstacle_key(f, "o1"), obstacle, OBSTACLE_ENCODING, CONTROL_QOS)
        outside.put(keys.obstacle_key(f, "bad"), b"\x01garbage", OBSTACLE_ENCODING, CONTROL_QOS)
        outside.put(keys.fleet_cmd_key(f, "target"), encode(TargetCmd(cmd_id="t1", x_m=5.0, y_m=1.0)), CMD_ENCODING,
                    CONTROL_QOS)  # fmt: skip
        peer = state_msg("p9", x_m=1.0, seq=3, cmd_id="t1")  # a neighbour they hear: the older mission query
        outside.put(keys.state_key(f, "p9", (0, 0)), encode(peer), STATE_ENCODING, CONTROL_QOS)
    for h in hosts:
        h.step()
        h.step()
    for h in hosts:
        for a in h.agents:
            assert set(a.core.picture.obstacles.items) == {"o1"}, a.cfg.id
            assert h.batch.cmd_id[a.core.row] == "t1", a.cfg.id
        assert h.batch.rejected == [1, 1, 1]  # each agent refused the bad obstacle and counted it
    for what in (keys.obstacle_selector, keys.fleet_cmd_selector, lambda f: keys.mission_key(f, "p9")):
        got_shared, got_own = _get(net, hosts, what(shared.fleet)), _get(net, hosts, what(own.fleet))
        assert len(got_shared) == 1, got_shared  # the three agents' replies, each distinct one once
        assert len(got_own) == 3, got_own  # one per agent's own queryable, all alike
        assert {p for _k, p in got_own} == {p for _k, p in got_shared}
    assert shared.hi is not None and shared.hi.answered == 3
    for h in hosts:
        for a in h.agents:
            a.close()
    shared.hi.close()
    assert not [d for d in net._decls if d.session == shared.t.id]  # nothing left declared


def test_a_host_takes_each_agents_own_commands_through_one_subscription(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(handover, "GET_TIMEOUT_S", 0.01)
    net = MemoryNetwork()
    shared, own = Host(net, "hc-a", True), Host(net, "hc-b", False)
    sel = {h.fleet: keys.agents_cmd_selector(h.fleet) for h in (shared, own)}
    mine = [d for d in net._decls if d.kind == "sub" and d.session == shared.t.id and "/agent/" in d.key]
    assert [d.key for d in mine] == [sel[shared.fleet]]  # one for the host, none per agent
    theirs = [d.key for d in net._decls if d.kind == "sub" and d.session == own.t.id and "/agent/" in d.key]
    assert sorted(theirs) == sorted(keys.agent_cmd_selector(own.fleet, f"u{i}") for i in range(3))
    outside = net.transport()
    for h in (shared, own):
        f = h.fleet
        for i, x in ((0, 5.0), (2, 7.0)):
            cmd = encode(TargetCmd(cmd_id=f"c{i}", x_m=x, y_m=1.0))
            outside.put(keys.agent_cmd_key(f, f"u{i}", "target"), cmd, CMD_ENCODING, CONTROL_QOS)
        outside.put(keys.agent_cmd_key(f, "u1", "target"), b"\x01garbage", CMD_ENCODING, CONTROL_QOS)
        outside.put(f"{keys.fleet_prefix(f)}/agent/u2/cmd/bogus", b"", CMD_ENCODING, CONTROL_QOS)  # no such verb
        stranger = encode(TargetCmd(cmd_id="s9", x_m=9.0, y_m=1.0))  # to an agent of no host here
        outside.put(keys.agent_cmd_key(f, "u9", "target"), stranger, CMD_ENCODING, CONTROL_QOS)
    for h in (shared, own):
        h.step()
    for h in (shared, own):
        assert [h.batch.cmd_id[a.core.row] for a in h.agents] == ["c0", None, "c2"], h.fleet
        assert h.batch.rejected == [0, 1, 1], h.fleet  # u1 refused the garbage, u2 the verb, each its own
    for h in (shared, own):
        for a in h.agents:
            a.close()
    assert shared.hi is not None
    shared.hi.close()
    assert not [d for d in net._decls if d.session == shared.t.id]


def test_a_host_answers_stats_queries_once_its_states_are_out() -> None:
    """A `Fleet.stats()` reaches every agent's stats key: a host's agents make and send their replies
    between two wake-ups (`BatchStep.spare`), not inside the wake-up whose states they would delay;
    a one-agent process still answers in its step. The replies tell the ticks of the wake-up just ended."""
    net = MemoryNetwork()
    h = Host(net, "hs-a", True)
    h.step()
    asker = net.transport()
    pending = asker.get(keys.stats_selector(h.fleet), timeout_s=2.0, parameters="brief")
    h.step_all(1)
    for a in h.agents:
        a.flush()
    got, over = pending.poll()
    assert got == [] and not over  # the wake-up's states are out, the replies not yet made
    h.step_all.spare()
    replies = {r.id: r for r in (decode_stats(p or b"") for _k, p in pending.wait())}
    assert sorted(replies) == ["u0", "u1", "u2"]
    assert all(r.ticks == 2 and r.plan_times_us is None for r in replies.values())  # brief, after the 2nd tick
    lone = AgentRuntime(AgentConfig(id="solo", fleet=h.fleet, x0_m=30.0, seed=1, auto_takeoff=False),
                        threading.Event(), LinkOptions())  # fmt: skip
    assert lone.start(net.transport())
    pending = asker.get(keys.stats_key(h.fleet, "solo"), timeout_s=2.0)
    lone.step(1)
    lone.flush()
    assert [decode_stats(p or b"").ticks for _k, p in pending.poll()[0]] == [1]  # answered in its own step
    for a in [*h.agents, lone]:
        a.close()
