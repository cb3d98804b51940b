"""Membership reconciliation's pure part: its schedule, what a re-read adds, and its back-off."""

from __future__ import annotations

import math
import random

from agents.live.membership import RECONCILE_MAX_S, RECONCILE_S, Reconciler


def test_nothing_is_due_before_joining_and_the_first_reread_comes_after_about_reconcile_s() -> None:
    m = Reconciler(random.Random(1))
    assert not m.due(1e9)
    m.joined(10.0)
    assert 10.0 + 0.5 * RECONCILE_S <= m.next_s <= 10.0 + 1.5 * RECONCILE_S
    assert not m.due(m.next_s - 1e-6) and m.due(m.next_s)


def test_a_reread_adds_the_missed_members_only_not_the_departed_nor_itself() -> None:
    m = Reconciler(random.Random(1))
    m.joined(0.0)
    m.started()
    assert m.in_flight and m.next_s == math.inf and not m.due(1e9)  # one get at a time
    m.heard(["a", "b"])
    m.left("c")  # left while the get was out: its token may still be in the answer
    m.heard(["c", "self", "d"])
    missed = m.finish(20.0, members={"a"}, own_id="self")
    assert missed == ["b", "d"] and m.found == 2 and not m.in_flight
    assert m.gap_s == RECONCILE_S and 20.0 + 0.75 * RECONCILE_S <= m.next_s <= 20.0 + 1.25 * RECONCILE_S


def test_rereads_that_find_nothing_back_off_and_a_failed_get_is_retried() -> None:
    m = Reconciler(random.Random(2))
    m.joined(0.0)
    gaps = []
    for k in range(6):
        m.started()
        m.heard(["a"])
        assert m.finish(float(k), members={"a"}, own_id="self") == []
        gaps.append(m.gap_s)
    assert gaps == [10.0, 20.0, 40.0, RECONCILE_MAX_S, RECONCILE_MAX_S, RECONCILE_MAX_S]
    m.started()
    m.failed(100.0)
    assert not m.in_flight and 100.0 < m.next_s <= 100.0 + 1.25 * RECONCILE_MAX_S
