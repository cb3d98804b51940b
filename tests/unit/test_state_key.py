"""An agent's state key follows its cell; the publishers of the cells it left last stay for a return.

An agent that hovers on a cell's border crosses it back and forth. Its state must always go out
under the key of the cell it is in, and a get on a cell must find exactly the agents in it; but
declaring a publisher costs about twenty puts, so the publishers of the last cells left
(KEEP_PUBLISHERS) are kept, unused, and taken again on a return. The queryable moves every time,
at once unless a host's bound on moves per wake-up makes it wait (then it answers only what its new
key matches).
"""

from __future__ import annotations

import threading

from agents.config import AgentConfig
from agents.live.runtime import KEEP_PUBLISHERS, AgentRuntime, LinkOptions
from swarm.bus.memory_bus import MemoryNetwork
from swarm.wire import keys

FLEET = "keyed"
CELL_M = 3.0


def _agent(net: MemoryNetwork) -> tuple[AgentRuntime, list[str]]:
    cfg = AgentConfig(
        id="a1",
        fleet=FLEET,
        x0_m=1.0,
        y0_m=1.0,
        cell_m=CELL_M,
        auto_takeoff=False,
        state_rate_hz=20.0,
        control_rate_hz=20.0,
    )  # a state every tick
    agent = AgentRuntime(cfg, threading.Event(), LinkOptions())
    t = net.transport()
    declared: list[str] = []
    publisher = t.publisher
    t.publisher = lambda key, enc, qos: (declared.append(key), publisher(key, enc, qos))[1]  # type: ignore[method-assign]
    assert agent.start(t)
    return agent, declared


def _fly_to(agent: AgentRuntime, x: float) -> None:
    agent.core.batch.xs[agent.core.row, 0] = x
    agent.step(1)
    agent.flush()


def _mine(net: MemoryNetwork, kind: str) -> list[str]:
    return sorted(d.key for d in net._decls if d.kind == kind and d.key.startswith(f"swarm/{FLEET}/state/"))


def test_a_border_crossed_back_and_forth_declares_each_cell_once_and_keys_each_state_by_its_cell() -> None:
    net = MemoryNetwork()
    heard = net.transport().subscribe(keys.state_selector(FLEET), capacity=256)
    agent, declared = _agent(net)
    asker = net.transport()
    for k in range(12):
        x = CELL_M - 0.01 if k % 2 else CELL_M + 0.01  # the border between cells 0 and 1
        _fly_to(agent, x)
        cell = keys.cell_of(x, 1.0, CELL_M)
        key = keys.state_key(FLEET, "a1", cell)
        assert [k_ for k_, _p in heard.drain()] == [key]  # under the cell it is in
        assert _mine(net, "queryable") == [key]  # a get finds it in its cell only
        other = (1 - cell[0], cell[1])
        found = asker.get(keys.state_cell_selector(FLEET, cell), timeout_s=1.0)
        gone = asker.get(keys.state_cell_selector(FLEET, other), timeout_s=1.0)
        agent.step(1)
        agent.flush()
        heard.drain()
        assert [r.key for r in found.wait()] == [key]
        assert gone.wait() == []
    assert sorted(declared) == sorted({keys.state_key(FLEET, "a1", (c, 0)) for c in (0, 1)})  # once each
    agent.close()
    assert _mine(net, "publisher") == [] and _mine(net, "queryable") == []


def test_an_agent_that_flies_on_keeps_only_the_publishers_of_the_last_cells_it_left() -> None:
    net = MemoryNetwork()
    agent, declared = _agent(net)
    for c in range(8):
        _fly_to(agent, (c + 0.5) * CELL_M)
        assert len(_mine(net, "publisher")) == min(c + 1, 1 + KEEP_PUBLISHERS)
    _fly_to(agent, 0.5 * CELL_M)  # long left: declared again
    assert declared.count(keys.state_key(FLEET, "a1", (0, 0))) == 2
    _fly_to(agent, 7.5 * CELL_M)  # just left: taken again
    assert declared.count(keys.state_key(FLEET, "a1", (7, 0))) == 1
    agent.close()
    assert _mine(net, "publisher") == []


def test_over_a_hosts_bound_on_declarations_the_state_goes_out_under_its_new_key_until_its_turn() -> None:
    net = MemoryNetwork()
    heard = net.transport().subscribe(keys.state_selector(FLEET), capacity=256)
    agent, declared = _agent(net)
    heard.drain()
    turns = [False, False, True]  # the host's budget: spent for two wake-ups, then one declaration left
    agent.may_declare = lambda: turns.pop(0) if turns else False
    new_key = keys.state_key(FLEET, "a1", (1, 0))
    for _ in range(2):
        _fly_to(agent, 1.5 * CELL_M)
        assert [k for k, _p in heard.drain()] == [new_key]  # under the cell it is in, at once
        assert new_key not in declared and _mine(net, "queryable") == [new_key]  # a get finds it there too
    _fly_to(agent, 1.5 * CELL_M)  # its turn: the publisher is declared, and used from now on
    assert [k for k, _p in heard.drain()] == [new_key] and declared.count(new_key) == 1
    _fly_to(agent, 1.5 * CELL_M)
    assert [k for k, _p in heard.drain()] == [new_key] and declared.count(new_key) == 1
    agent.close()
    assert _mine(net, "publisher") == [] and _mine(net, "queryable") == []


def test_over_a_hosts_bound_on_queryable_moves_a_get_finds_the_agent_only_where_its_new_key_matches() -> None:
    net = MemoryNetwork()
    agent, _declared = _agent(net)
    asker = net.transport()
    turns = [False] * 4 + [True]  # the host's bound on moves (one ask per wake-up): spent for four, then one left
    agent.may_move_queryable = lambda: turns.pop(0) if turns else False
    old_key, new_key = (keys.state_key(FLEET, "a1", (c, 0)) for c in (0, 1))
    for _ in range(2):
        _fly_to(agent, 1.5 * CELL_M)
        assert _mine(net, "queryable") == [old_key]  # still on the cell it left
        old_cell = asker.get(keys.state_cell_selector(FLEET, (0, 0)), timeout_s=1.0)
        new_cell = asker.get(keys.state_cell_selector(FLEET, (1, 0)), timeout_s=1.0)
        every = asker.get(keys.state_selector(FLEET), timeout_s=1.0)
        agent.step(1)
        agent.flush()
        assert old_cell.wait() == []  # it is not there any more: no answer under a key it left
        assert new_cell.wait() == []  # not found there before its turn
        assert [r.key for r in every.wait()] == [new_key]  # a get of every state: under the key it is in
    assert agent.core.counters.rejected == 0 and not turns[:-1]  # no refused reply meanwhile; asked once a wake-up
    _fly_to(agent, 1.5 * CELL_M)  # its turn
    assert _mine(net, "queryable") == [new_key] and not turns
    found = asker.get(keys.state_cell_selector(FLEET, (1, 0)), timeout_s=1.0)
    agent.step(1)
    agent.flush()
    assert [r.key for r in found.wait()] == [new_key]
    agent.close()
    assert _mine(net, "queryable") == []


def test_a_queryable_waiting_for_its_turn_stays_put_when_the_agent_comes_back_to_its_cell() -> None:
    net = MemoryNetwork()
    agent, _declared = _agent(net)
    asked: list[bool] = []
    agent.may_move_queryable = lambda: asked.append(False) or False  # the host's bound: always spent
    t = agent._bus
    assert t is not None
    moved: list[str] = []
    queryable = t.queryable
    t.queryable = lambda key, capacity=64: (moved.append(key), queryable(key, capacity))[1]  # type: ignore[method-assign]
    old_key = keys.state_key(FLEET, "a1", (0, 0))
    _fly_to(agent, 1.5 * CELL_M)  # into cell 1: its queryable waits on cell 0
    assert _mine(net, "queryable") == [old_key] and len(asked) == 1
    _fly_to(agent, 0.5 * CELL_M)  # back in cell 0, where its queryable is: nothing to move, no turn asked
    assert _mine(net, "queryable") == [old_key] and moved == [] and len(asked) == 1
    found = net.transport().get(keys.state_cell_selector(FLEET, (0, 0)), timeout_s=1.0)
    agent.step(1)
    agent.flush()
    assert [r.key for r in found.wait()] == [old_key] and len(asked) == 1
    agent.close()
