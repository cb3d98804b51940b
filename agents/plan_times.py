"""The recent plan durations of every agent of a batch, in one array: appended by the tick, read by stats.

A batch times one compiled call for all the agents that planned in it (each counts the call's time
over their number), so a tick adds the same value for a set of rows: one array write for all of
them instead of one append per agent. A stats reply reads an agent's values as an array, for its
percentiles (a partition) and its list, without first copying Python floats into one.

Each agent keeps its last `kept` values (a ring once full). The rows grow together, doubling from
`start` columns, so a short run does not hold the long run's memory: at the default 20,000 an agent
holds 156 KiB at most, a fifth of what the same values took as Python floats in a deque.
"""

from __future__ import annotations

import numpy as np

PLAN_TIMES_KEPT = 20_000  # plan durations kept per agent for statistics (a bounded memory)


class PlanTimes:
    """The last `kept` plan durations [us] of each of `n` agents."""

    def __init__(self, n: int, kept: int = PLAN_TIMES_KEPT, start: int = 256) -> None:
        """Room for `start` values per agent at first, at most `kept`."""
        if kept < 1 or start < 1:
            raise ValueError(f"PlanTimes: kept and start must be >= 1, got {kept} and {start}")
        self.kept = kept
        self._buf = np.zeros((n, min(start, kept)))  # (n, width) the ring of each agent, by row
        self._count = np.zeros(n, dtype=np.int64)  # values ever added, per agent

    def add(self, rows: np.ndarray, value_us: float) -> None:
        """Agents `rows` (distinct) each planned once, in `value_us`."""
        if len(rows) == 0:
            return
        width = self._buf.shape[1]
        if width < self.kept and self._count[rows].max() >= width:  # not a ring yet: grow before it wraps
            grown = np.zeros((self._buf.shape[0], min(self.kept, 2 * width)))
            grown[:, :width] = self._buf
            self._buf, width = grown, grown.shape[1]
        self._buf[rows, self._count[rows] % width] = value_us
        self._count[rows] += 1

    def __len__(self) -> int:
        """The number of agents."""
        return self._buf.shape[0]

    def recent(self, i: int) -> np.ndarray:
        """Agent i's kept values, oldest first (a view while it has not wrapped, else a copy)."""
        c, width = int(self._count[i]), self._buf.shape[1]
        if c <= width:
            return self._buf[i, :c]
        k = c % width
        return np.concatenate((self._buf[i, k:], self._buf[i, :k]))

    def values(self) -> list[float]:
        """Every agent's kept values, agent by agent (a lockstep run's timing)."""
        return [t for i in range(len(self)) for t in self.recent(i).tolist()]
