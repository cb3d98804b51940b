"""`agents.plan_times.PlanTimes`: each agent's last plan durations, grown by doubling, then a ring."""

from __future__ import annotations

import numpy as np
import pytest

from agents.plan_times import PlanTimes


def test_each_agent_keeps_its_own_values_in_order_through_growth_and_wrap() -> None:
    pt = PlanTimes(3, kept=10, start=2)
    want: list[list[float]] = [[], [], []]
    for k in range(25):
        rows = np.array([0, 2]) if k % 3 else np.array([1])  # agents plan on different ticks
        pt.add(rows, float(k))
        for r in rows.tolist():
            want[r].append(float(k))
        for i in range(3):
            assert pt.recent(i).tolist() == want[i][-10:], (k, i)
    assert pt.values() == [t for w in want for t in w[-10:]]


def test_no_values_and_bad_bounds() -> None:
    pt = PlanTimes(2)
    pt.add(np.zeros(0, dtype=np.int64), 5.0)  # nobody planned
    assert len(pt) == 2 and pt.recent(0).size == 0 and pt.values() == []
    with pytest.raises(ValueError, match="kept and start"):
        PlanTimes(2, kept=0)
