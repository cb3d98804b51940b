"""A host's receive counters as one table (`agents.live.stats.RxTable`) against each agent's own `RxCounters`."""

from __future__ import annotations

import numpy as np
import pytest

from agents.live.stats import RxCounters, RxTable


def _by_agent(n: int, ticks: list[tuple[np.ndarray, np.ndarray, np.ndarray]], kept: int) -> list[RxCounters]:
    own = [RxCounters() for _ in range(n)]
    for o in own:
        o.latency_ms = type(o.latency_ms)(maxlen=kept)
    for rows, nb, lat in ticks:
        for r, b, x in zip(rows.tolist(), nb.tolist(), lat.tolist(), strict=True):
            own[r].count(b, None if x != x else x)  # NaN: a refused sample, counted without a latency
    return own


@pytest.mark.parametrize("kept", [7, 1000])
def test_a_table_counts_as_each_agent_would(kept: int) -> None:
    rng = np.random.default_rng(3)
    n = 12
    table = RxTable(n, kept=kept)
    ticks = []
    for k in range(40):  # some ticks bring a row more than `kept` pairs at once
        m = int(rng.integers(0, 60 if k % 9 else 400))
        rows = np.sort(rng.integers(0, n - 2, m), kind="stable")  # the last two rows never hear anything
        nb = rng.integers(100, 400, m)
        lat = rng.uniform(0.0, 90.0, m)
        ticks.append((rows, nb, lat))
        table.count_pairs(rows, nb, lat)
        if k % 5 == 0:  # a refused sample: counted, no latency
            table.count(3, 50)
            ticks.append((np.array([3]), np.array([50]), np.array([np.nan])))
    own = _by_agent(n, ticks, kept)
    for r in range(n):
        view = table.view(r)
        assert table.snapshot(r) == own[r].snapshot() == view.snapshot()
        assert (view.states, view.bytes) == own[r].snapshot()[:2]
    assert table.snapshot(n - 1) == (0, 0, [])
    if kept < 100:
        assert len(table.snapshot(0)[2]) == kept  # rings that wrapped, and one call that brought more than a ring


def test_a_row_that_heard_nothing_has_no_latencies() -> None:
    table = RxTable(3, kept=4)
    table.count_pairs(np.array([0, 0, 2]), np.array([10, 20, 30]), np.array([1.0, 2.0, 3.0]))
    assert table.snapshot(1) == (0, 0, [])
    assert table.snapshot(0) == (2, 30, [1.0, 2.0])
    table.count_pairs(np.array([0, 0, 0, 0]), np.array([1, 1, 1, 1]), np.array([4.0, 5.0, 6.0, 7.0]))
    assert table.snapshot(0) == (6, 34, [4.0, 5.0, 6.0, 7.0])  # the ring, oldest first
