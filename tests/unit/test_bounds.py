"""The bounds on what the network can make an agent hold (docs/contract.md, "Limits"), in process.

Each bound is checked with it on and with it raised out of the way, so that a test that passes
shows the bound did the refusing: obstacles beyond `max_obstacles`, new peers beyond `max_peers`
(in the neighbour table, the names it interns and the restart memory) and queries beyond their
rate. The same bounds over real processes, from an attacker's session: tests/integration/test_bounds.py.
"""

from __future__ import annotations

import pytest

from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.handover import MissionMemory
from agents.ratelog import TokenBucket
from swarm.wire import keys
from swarm.wire.messages import CircleObstacleMsg, encode
from swarm.world.obstacles import ObstacleMap
from tests.factories import state_msg


def _circle(x: float) -> CircleObstacleMsg:
    return CircleObstacleMsg(kind="circle", centre_m=(x, 0.0), radius_m=0.1)


def test_a_full_obstacle_map_refuses_a_new_id_and_still_replaces_a_known_one() -> None:
    m = ObstacleMap(limit=2)
    assert m.put("a", _circle(1.0)) and m.put("b", _circle(2.0))
    assert not m.put("c", _circle(3.0))
    assert m.put("a", _circle(5.0)) and m.items["a"].centre_m == (5.0, 0.0)
    m.delete("b")
    assert m.put("c", _circle(3.0)) and sorted(m.items) == ["a", "c"]


@pytest.mark.parametrize("limit", [3, 1000])
def test_obstacle_puts_beyond_the_bound_are_refused_and_counted(limit: int) -> None:
    b = CoreBatch([AgentConfig(id="a", max_obstacles=limit)])
    for k in range(10):
        b.handle_obstacle(keys.obstacle_key("demo", f"o{k}"), encode(_circle(float(k))), 0.1 * k)
    kept = min(limit, 10)
    assert len(b.obstacles.items) == kept
    assert b.refused_obstacles[0] == b.rejected[0] == 10 - kept


@pytest.mark.parametrize("limit", [5, 1000])
def test_states_of_more_peers_than_the_bound_are_refused_counted_and_not_interned(limit: int) -> None:
    b = CoreBatch([AgentConfig(id="a", max_peers=limit)], capacity=2)
    for k in range(40):
        b.accept_state(0, state_msg(f"p{k}", 1.0, seq=1, t_s=1.0), 0.01 * k)
    kept = min(limit, 40)
    assert int(b.tables.count[0]) == kept
    assert b.refused_peers[0] == b.rejected[0] == 40 - kept
    assert len(b.tables.names) == kept  # a refused id costs no name
    assert len(b.memory[0].last_heard) == kept
    b.accept_state(0, state_msg("p0", 1.0, seq=2, t_s=1.05), 0.5)  # a peer held keeps being heard
    assert b.refused_peers[0] == 40 - kept


def test_a_full_table_lets_a_silent_stranger_go_for_a_new_peer_but_never_a_member() -> None:
    cfg = AgentConfig(id="a", max_peers=3, keep_s=3.0)
    b = CoreBatch([cfg], capacity=2)
    b.peer_joined(0, "m1")  # a member: liveliness says it is alive
    for aid in ("m1", "s1", "s2"):
        b.accept_state(0, state_msg(aid, 1.0, seq=1, t_s=1.0), 0.0)
    b.accept_state(0, state_msg("s3", 1.0, seq=1, t_s=1.0), 1.0)  # full, and nobody silent for keep_s yet
    assert b.refused_peers[0] == 1
    b.accept_state(0, state_msg("s4", 1.0, seq=1, t_s=1.0), 10.0)  # s1 and s2 silent: the longest goes
    b.accept_state(0, state_msg("s5", 1.0, seq=1, t_s=1.0), 10.0)
    ids = set(b.tables.names[k] for k in b.tables.peer[0, : b.tables.count[0]])
    assert ids == {"m1", "s4", "s5"} and b.refused_peers[0] == 1
    assert "s1" not in b.memory[0].last_heard
    assert len(b.tables.names) == 3  # s4 and s5 took the indices s1 and s2 gave back; s3 never got one


@pytest.mark.parametrize("limit", [5, 1000])
def test_a_host_batch_bounds_its_deferred_states_as_one_by_one(limit: int) -> None:
    cfgs = [AgentConfig(id="a", max_peers=limit), AgentConfig(id="b", max_peers=limit)]
    b = CoreBatch(cfgs, capacity=2)
    for k in range(40):
        msg = state_msg(f"p{k}", 1.0, seq=1, t_s=1.0)
        b.defer_state(0, msg, 0.01 * k)
        b.defer_state(1, msg, 0.01 * k)
    b.take_deferred()
    kept = min(limit, 40)
    assert list(b.tables.count) == [kept, kept]
    assert b.refused_peers == [40 - kept, 40 - kept]


def test_the_restart_memory_forgets_the_peer_heard_longest_ago() -> None:
    m = MissionMemory(limit=2)
    m.heard(state_msg("p1"), 0.0)
    m.heard(state_msg("p2"), 0.1)
    m.heard(state_msg("p1", seq=1), 0.2)  # p1 heard again: p2 is now the oldest
    m.heard(state_msg("p3"), 0.3)
    assert list(m.last_heard) == ["p1", "p3"] and set(m.last_heard_sent_s) == {"p1", "p3"}


def test_a_token_bucket_passes_a_burst_then_its_rate() -> None:
    tb = TokenBucket(10.0)  # bursts of 20
    assert sum(tb.take(0.0) for _ in range(50)) == 20
    assert sum(tb.take(1.0) for _ in range(50)) == 10  # a second later: ten more
    assert all(TokenBucket(float("inf")).take(0.0) for _ in range(1000))
