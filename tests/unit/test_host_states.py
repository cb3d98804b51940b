"""A host's shared state subscriptions (`agents.live.host_states`) keep every rule of an agent's own.

Two hosts of the same four agents fly side by side on one in-memory network, in two fleets that
hear the very same samples: one takes its states through the host's subscriptions (one per cell,
one decode per sample, one compiled call per tick), the other through each agent's own
subscriptions. Their neighbour tables, receive counters, rejections and mission memories must
agree after neighbours, garbage, deletions, a forged own id, a state far ahead and cell moves;
with samples taken by callback and by tick.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from agents import handover
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.live.host import BatchStep, host_states_for
from agents.live.receive import shared_state_parser
from agents.live.runtime import AgentRuntime, LinkOptions
from swarm.bus import CONTROL_QOS
from swarm.bus.memory_bus import MemoryNetwork
from swarm.wire import keys
from swarm.wire.messages import encode
from swarm.world.neighbourhood import T_GR, T_GX, T_GY, T_PX, T_PY, T_PZ, T_SENT, T_VX, T_VY, T_VZ
from tests.factories import state_msg


class Host:
    def __init__(self, net: MemoryNetwork, fleet: str, shared: bool, delivery: str, states: str = "cells") -> None:
        cfgs = [
            AgentConfig(id=f"u{i}", fleet=fleet, x0_m=1.5 * i, seed=1, state_delivery=delivery, auto_takeoff=False,
                        state_filter=states)  # fmt: skip
            for i in range(4)
        ]
        self.batch = CoreBatch(cfgs, parallel=False)
        parse = shared_state_parser()
        stop = threading.Event()
        self.agents = [AgentRuntime(c, stop, LinkOptions(), parse, self.batch, i) for i, c in enumerate(cfgs)]
        self.t = net.transport()
        t0 = time.monotonic()
        self.hs = host_states_for(self.agents, self.t, self.batch, t0) if shared else None
        for a in self.agents:
            assert a.start(self.t, True, t0)
        self.step_all = BatchStep(self.batch, self.agents, self.hs)

    def step(self) -> None:
        self.step_all(1)
        for a in self.agents:
            a.flush()


def _tables(h: Host) -> list[tuple]:
    """Each agent's table: its peers, their seqs, positions, velocities, targets, and the outsiders' t_s.

    (The receipt times are each host's own; so are its agents' send times.)
    """
    t = h.batch.tables
    out = []
    cols = [T_PX, T_PY, T_PZ, T_VX, T_VY, T_VZ, T_GX, T_GY, T_GR]
    for i in range(4):
        n = int(t.count[i])
        names = [t.names[k] for k in t.peer[i, :n]]
        sent = [float(t.tf[i, j, T_SENT]) for j in range(n) if names[j].startswith("p")]
        out.append((names, t.seq[i, :n].tolist(), np.nan_to_num(t.tf[i, :n][:, cols], nan=-1.0).tolist(), sent))
    return out


@pytest.mark.parametrize(("delivery", "states"), [("callback", "cells"), ("tick", "cells"), ("callback", "all")])
def test_the_host_path_keeps_the_tables_counts_and_rejections_of_each_agents_own(
    delivery: str, states: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(handover, "GET_TIMEOUT_S", 0.01)  # nobody steps the agents to answer a joiner's gets
    net = MemoryNetwork()
    host, own = Host(net, "ha", True, delivery, states), Host(net, "hb", False, delivery, states)
    assert host.hs is not None and own.hs is None
    assert all(a.host_states is host.hs and not a._state_subs for a in host.agents)
    outsiders = [net.transport() for _ in range(2)]

    def put_both(aid: str, cell: tuple[int, int], payload: bytes | None) -> None:
        for fleet, out in zip(("ha", "hb"), outsiders, strict=True):
            key = keys.state_key(fleet, aid, cell)
            if payload is None:
                out.delete(key, CONTROL_QOS)
            else:
                out.put(key, payload, "x", CONTROL_QOS)

    for k in range(30):
        for p in range(5):  # neighbours in and out of the agents' cells
            x = -4.0 + 3.0 * p
            cell = keys.cell_of(x, 0.0, 2.5)
            put_both(f"p{p}", cell, encode(state_msg(f"p{p}", x, seq=k, t_s=time.time())))
        if k == 5:
            put_both("p9", (0, 0), b"\xc1")  # garbage on a followed cell
            put_both("p9", (0, 0), None)  # a deletion
            put_both("u1", (0, 0), encode(state_msg("u1", 0.5, seq=k, t_s=time.time())))  # a forged own id
        if k == 8:
            put_both("p0", (-2, 0), encode(state_msg("p0", -4.0, seq=10**6, t_s=time.time() + 3600)))  # far ahead
        if k == 15:  # two agents move 20 m away: their cells follow
            for h in (host, own):
                for i in (2, 3):
                    h.batch.xs[i, 0] += 20.0
        host.step()
        own.step()
    host.step_all(1)  # what the last puts brought, taken (a callback counts a sample as it comes, a host at its tick)
    own.step_all(1)
    assert _tables(host) == _tables(own)
    for a, b in zip(host.agents, own.agents, strict=True):
        sa, sb = a.rx.snapshot(), b.rx.snapshot()
        assert sa[:2] == sb[:2] and len(sa[2]) == len(sb[2]), a.cfg.id
        assert a.core.counters.rejected == b.core.counters.rejected
        ma, mb = a.core.memory, b.core.memory
        assert list(ma.last_heard) == list(mb.last_heard)
        assert {k: v.seq for k, v in ma.last_heard.items()} == {k: v.seq for k, v in mb.last_heard.items()}
        assert a.stats_msg().state_subscriptions == b.stats_msg().state_subscriptions
    assert sum(a.core.counters.rejected for a in host.agents) >= 2 * 2  # garbage and deletion, by each follower
    assert [a.core.cell() for a in host.agents] == [a.core.cell() for a in own.agents]
    assert [a._cell for a in host.agents] == [a.core.cell() for a in host.agents]  # the keys its states went under
    assert host.agents[3].core.cell()[0] >= 8  # it moved: the host follows its new cells
    assert host.hs.followed(3) == (9 if states == "cells" else 1) and host.hs.samples > 0
    assert any(n.startswith("u") for names, *_ in _tables(host) for n in names)  # its own agents hear each other
    for h in (host, own):
        for a in h.agents:
            a.close()
    assert host.hs._subs == {}  # the last agent to leave undeclared every cell


def test_the_host_holds_one_liveliness_subscriber_and_one_re_read_for_its_agents(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A host's agents hear joins and departures through the host's one liveliness subscriber, each
    applying them to its own members; the host's one re-read gives each agent the members it lacks
    (and only it counts them as reconciled), never one that left."""
    from agents.live.host_members import HostMembers

    monkeypatch.setattr(handover, "GET_TIMEOUT_S", 0.01)
    net = MemoryNetwork()
    outside = net.transport()
    early = outside.liveliness_token(keys.alive_key("hm", "p0"))  # alive before the host starts
    cfgs = [AgentConfig(id=f"u{i}", fleet="hm", x0_m=1.5 * i, seed=1, auto_takeoff=False) for i in range(3)]
    batch = CoreBatch(cfgs, parallel=False)
    stop = threading.Event()
    agents = [AgentRuntime(c, stop, LinkOptions(), shared_state_parser(), batch, i) for i, c in enumerate(cfgs)]
    t = net.transport()
    t0 = time.monotonic()
    hm = HostMembers(t, "hm", "u0", lambda: time.monotonic() - t0)
    for a in agents:
        a.host_members = hm
        assert a.start(t, True, t0)
    hm.joined(0.0)
    step = BatchStep(batch, agents, host_states_for(agents, t, batch, t0), hm)
    alive_subs = [d for d in net._decls if d.kind == "alive-sub" and d.session == t.id]
    assert len(alive_subs) == 1  # one for the host, not one per agent
    assert all("p0" in batch.member_set(i) for i in range(3))  # known at the join, without a get of its own
    late = outside.liveliness_token(keys.alive_key("hm", "p1"))
    step(1)
    for i in range(3):
        assert batch.member_set(i) == {"p0", "p1"} | {f"u{j}" for j in range(3) if j != i}
    early.undeclare()
    step(1)
    assert all("p0" not in batch.member_set(i) for i in range(3))  # a departure, applied by each
    batch.member_set(1).discard("p1")  # agent u1's subscriber "missed" p1's join
    late_gone = outside.liveliness_token(keys.alive_key("hm", "p2"))
    answered = threading.Event()

    class SlowGet:  # a re-read whose answer comes some ticks after it went out
        def __init__(self, inner) -> None:
            self.replies = inner.wait()

        def poll(self):
            return (self.replies, True) if answered.is_set() else ([], False)

    real_get = t.liveliness_get
    monkeypatch.setattr(t, "liveliness_get", lambda sel, timeout_s: SlowGet(real_get(sel, timeout_s)))
    hm.schedule.next_s = 0.0  # a re-read is due
    step(1)  # it goes out (its answer will name p2)
    late_gone.undeclare()  # p2 leaves after the re-read went out: it must not come back
    step(1)
    step(1)
    assert all("p2" not in batch.member_set(i) for i in range(3))
    answered.set()
    step(1)  # its answer
    step(1)  # taken by the agents
    assert "p1" in batch.member_set(1) and agents[1].reconciled == 1
    assert agents[0].reconciled == 0 and agents[2].reconciled == 0
    assert all("p2" not in batch.member_set(i) for i in range(3))
    assert hm.schedule.next_s > 0.0  # the next one is scheduled
    late.undeclare()
    for a in agents:
        a.close()
    hm.close()
