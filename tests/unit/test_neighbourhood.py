"""NeighbourTable: swap-remove keeps every slot consistent, the arrays grow, staleness and range hold."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.wire.messages import StateMsg
from swarm.world.neighbourhood import NeighbourTable
from tests.factories import state_msg


def state(aid: str, x_m: float, seq: int = 0, t_s: float = 1.0) -> StateMsg:
    return state_msg(aid, x_m, seq=seq, t_s=t_s)


def held(t: NeighbourTable) -> dict[str, tuple[float, int]]:
    """id -> (x, seq) as the table's arrays hold it, slot by slot."""
    return {aid: (float(t.pos_m[i, 0]), int(t.seq[i])) for i, aid in enumerate(t.ids)}


def test_removing_a_peer_moves_the_last_slot_into_its_place() -> None:
    t = NeighbourTable(capacity=4)
    for i, aid in enumerate("abc"):
        t.update(state(aid, float(i), seq=10 + i), 0.0)
    t.remove("a")
    assert t.ids == ["c", "b"] and len(t) == 2 and "a" not in t
    assert held(t) == {"c": (2.0, 12), "b": (1.0, 11)}
    t.remove("c")  # the last slot: nothing moves
    assert held(t) == {"b": (1.0, 11)}
    t.remove("zz")  # unknown: nothing happens
    assert t.ids == ["b"]


def test_the_arrays_double_when_a_peer_more_comes_and_keep_what_they_held() -> None:
    t = NeighbourTable(capacity=2)
    for i in range(9):
        assert t.update(state(f"p{i}", float(i), seq=i), 0.0)
    assert len(t.rx_s) == 16 and t.pos_m.shape == (16, 3)
    assert held(t) == {f"p{i}": (float(i), i) for i in range(9)}


def test_older_states_are_refused_and_a_restart_needs_a_new_token() -> None:
    t = NeighbourTable()
    assert t.update(state("a", 1.0, seq=5, t_s=2.0), 0.0)
    assert not t.update(state("a", 9.0, seq=4, t_s=1.0), 0.1)  # older in both
    assert not t.update(state("a", 3.0, seq=0, t_s=3.0), 0.2)  # seq from 0, later clock, the same token
    assert held(t) == {"a": (1.0, 5)}
    t.readmit("a")  # it joined again: a new liveliness token
    assert t.update(state("a", 3.0, seq=0, t_s=0.1), 0.3)  # a restart: seq and clock from 0
    assert held(t) == {"a": (3.0, 0)}
    assert not t.update(state("a", 4.0, seq=0, t_s=0.2), 0.4)  # the new token served one restart only
    assert t.update(state("a", 4.0, seq=1, t_s=0.2), 0.4)


def test_a_restart_without_a_new_token_is_taken_once_the_lease_ran_out() -> None:
    t = NeighbourTable()
    assert t.update(state("a", 1.0, seq=500, t_s=50.0), 0.0)
    assert not t.update(state("a", 2.0, seq=0, t_s=0.1), 2.9)  # within the lease (quiet_s, 3 s)
    assert t.update(state("a", 2.0, seq=1, t_s=0.2), 3.1)  # a lease after the last one taken
    assert held(t) == {"a": (2.0, 1)}


def test_a_forged_low_seq_state_neither_resets_nor_freezes_a_live_peer() -> None:
    """A peer that flew for an hour (seq 72,000 at 20 Hz): a forged state with seq 0 and its clock
    a little ahead is refused, and its genuine states go on being taken. Taken, its seq 0 would
    have made every genuine state look 72,000 states ahead (AHEAD) for over a minute."""
    t = NeighbourTable()
    seq0, t0 = 72_000, 3600.0
    for k in range(5):
        assert t.update(state("p1", 1.0, seq=seq0 + k, t_s=t0 + 0.05 * k), 0.05 * k)
    assert not t.update(state("p1", 9.0, seq=0, t_s=t0 + 0.25), 0.25)  # forged
    for k in range(5, 10):
        assert t.update(state("p1", 1.0, seq=seq0 + k, t_s=t0 + 0.05 * k), 0.05 * k)
    assert held(t)["p1"] == (1.0, seq0 + 9)


def test_within_takes_fresh_peers_in_range_only() -> None:
    t = NeighbourTable()
    t.update(state("near", 1.0), 0.0)
    t.update(state("far", 5.0), 0.0)
    t.update(state("stale", 0.5), -1.0)  # received a second before the others
    ids, pos = t.within(0.0, 0.0, 2.0, now_s=0.2, stale_s=0.5)
    assert ids == ["near"] and np.array_equal(pos, [[1.0, 0.0]])
    assert t.any_within(0.0, 0.0, 1.01, 0.2, 0.5) and not t.any_within(0.0, 0.0, 1.0, 0.2, 0.5)  # strict


def test_a_departed_peer_is_held_out_for_hold_s_or_until_readmitted() -> None:
    t = NeighbourTable()
    t.update(state("a", 1.0, seq=1), 0.0)
    t.remove("a", now_s=1.0, hold_s=0.5)
    assert not t.update(state("a", 1.0, seq=2, t_s=2.0), 1.2) and "a" not in t
    assert t.update(state("a", 1.0, seq=3, t_s=3.0), 1.6)  # the hold is over
    t.remove("a", now_s=2.0, hold_s=10.0)
    t.readmit("a")
    assert t.update(state("a", 1.0, seq=4, t_s=4.0), 2.1)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(0, 12)), max_size=60))
def test_any_sequence_of_updates_and_removals_matches_a_dict(ops: list[tuple[bool, int]]) -> None:
    t, model = NeighbourTable(capacity=2), {}
    for seq, (add, k) in enumerate(ops):
        aid = f"p{k}"
        if add:
            t.update(state(aid, float(seq), seq=seq, t_s=float(seq)), float(seq))  # received as sent
            model[aid] = (float(seq), seq)
        else:
            t.remove(aid)
            model.pop(aid, None)
    assert held(t) == model and sorted(t.ids) == sorted(model) and len(t) == len(model)


def test_a_forged_state_far_ahead_is_refused_and_the_genuine_ones_go_on() -> None:
    t = NeighbourTable()
    for k in range(5):  # genuine: 10 Hz, on the sender's own clock (1,000 s off the receiver's)
        assert t.update(state("p1", float(k), seq=k, t_s=1000.0 + 0.1 * k), 0.1 * k)
    assert not t.update(state("p1", 9.0, seq=2**62, t_s=1000.5), 0.5)  # seq far ahead
    assert not t.update(state("p1", 9.0, seq=5, t_s=1000.5 + 1e6), 0.5)  # clock far ahead
    assert t.update(state("p1", 5.0, seq=5, t_s=1000.5), 0.5)  # the next genuine one is taken
    assert held(t)["p1"] == (5.0, 5)
    # within what the time since explains (plus the transit allowed and the margin): taken
    assert t.update(state("p1", 6.0, seq=60, t_s=1000.5 + 2.9), 0.6)


def test_a_forged_first_state_holds_a_peer_back_for_quiet_s_at_most() -> None:
    t = NeighbourTable()
    assert t.update(state("p1", 9.0, seq=2**62, t_s=1e9), 0.0)  # nothing to compare with yet
    assert not t.update(state("p1", 1.0, seq=0, t_s=10.0), 1.0)  # looks older: refused for now
    assert t.update(state("p1", 1.5, seq=30, t_s=13.1), 3.1)  # nothing newer came for 3 s: taken
    assert held(t)["p1"] == (1.5, 30)
    assert t.update(state("p1", 1.6, seq=31, t_s=13.2), 3.2)
