"""Two parts of an agent's stats reply made cheaper than the obvious way, against the obvious way.

The plan-time percentiles (`agents.live.stats._percentiles`): the q*n-th value in order, by one
selection per quantile (from a few thousand values on). The members' list (`SortedOnce`): sorted
again whenever the set changed, also when a member left and another joined (the same size).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.live.stats import SortedOnce, _percentiles


@pytest.mark.parametrize("qs", [(0.5, 0.99), (0.99, 0.5), (0.1, 0.1, 0.9), (0.0, 1.0), (0.99,)])
def test_each_quantile_is_the_value_of_its_rank_in_the_sorted_values(qs: tuple[float, ...]) -> None:
    rng = np.random.default_rng(7)
    for trial in range(300):
        n = int(rng.integers(1, 500)) if trial % 4 else int(rng.integers(4000, 9000))  # both of its ways
        values = [rng.lognormal(3.0, 0.5, n), np.round(rng.normal(0.0, 3.0, n)), np.full(n, 12.5)][trial % 3]
        kept = values.copy()
        ranked = np.sort(values)
        want = [round(float(ranked[min(n - 1, math.floor(q * n))]), 1) for q in qs]
        assert _percentiles(values, qs) == want, (trial, n)
        assert np.array_equal(values, kept)  # the agent's own values are not reordered


def test_no_values_give_none() -> None:
    assert _percentiles(np.zeros(0), (0.5, 0.99)) == [None, None]


def test_the_members_list_follows_every_change_of_the_set() -> None:
    members = {"b", "a", "c"}
    kept = SortedOnce()
    assert kept.of(members) == ("a", "b", "c")
    assert kept.of(members) is kept.of(members)  # unchanged: the same tuple, not sorted again
    members.discard("b")
    members.add("d")  # one left and one joined: the same size
    assert kept.of(members) == ("a", "c", "d")
    members.clear()
    assert kept.of(members) == ()
    members.add("z")
    assert kept.of(members) == ("z",)
