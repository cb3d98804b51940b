"""An agent's receive counters and its stats reply (`swarm.wire.messages.StatsMsg`, served on its stats key).

The counters are written by the state callback (Zenoh's thread) and read by the loop when a stats
query comes in, so they have their own lock, held for a few operations at a time.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Sequence

import numpy as np

from agents.core import AgentCore
from swarm.wire.messages import PlanTimes, StatsMsg

LATENCY_KEPT = 1000  # state latencies kept for statistics (the most recent)
PLAN_TIMES_SENT = 2000  # the most recent plan times in a full reply
SORT_BELOW = 256  # fewer values than this are sorted or rounded in Python: numpy's call costs more there


class RxCounters:
    """State samples received (valid or not), their bytes, and the latencies of the valid ones."""

    def __init__(self) -> None:
        """Start at zero."""
        self._lock = threading.Lock()
        self.states = 0
        self.bytes = 0
        self.latency_ms: deque[float] = deque(maxlen=LATENCY_KEPT)  # publication to planner view

    def count(self, n_bytes: int, latency_ms: float | None = None) -> None:
        """One sample of `n_bytes`; with its latency when it was a valid state of another agent."""
        with self._lock:
            self.states += 1
            self.bytes += n_bytes
            if latency_ms is not None:
                self.latency_ms.append(latency_ms)

    def count_many(self, n_states: int, n_bytes: int, latency_ms: list[float]) -> None:
        """`n_states` samples of `n_bytes` in all, with the latencies of the valid ones (a host's tick)."""
        with self._lock:
            self.states += n_states
            self.bytes += n_bytes
            self.latency_ms.extend(latency_ms)

    def snapshot(self) -> tuple[int, int, list[float]]:
        """(states, bytes, latencies) at one instant."""
        with self._lock:
            return self.states, self.bytes, list(self.latency_ms)


def _percentiles(values: Sequence[float], qs: tuple[float, ...]) -> list[float | None]:
    """Each q-quantile of `values` as the q*n-th of them in order (rounded to 0.1), None for none.

    By selection, not a sort: an agent keeps up to 20,000 plan times, which sort in about 2.5 ms, a
    stall of a host's loop when a stats query reaches its hundreds of agents in one period.
    """
    n = len(values)
    if not n:
        return [None for _ in qs]
    at = [min(n - 1, math.floor(q * n)) for q in qs]
    part = sorted(values) if n < SORT_BELOW else np.partition(np.fromiter(values, np.float64, n), at)
    return [round(float(part[i]), 1) for i in at]


def build_stats(
    core: AgentCore,
    rx: RxCounters,
    *,
    ticks: int,
    state_subscriptions: int,
    reconciled: int,
    queries_refused: int = 0,
    brief: bool = False,
) -> StatsMsg:
    """The stats reply of the agent around `core`.

    `brief` leaves out the lists (recent plan times and latencies, members, heard, obstacles) but
    keeps their sizes, so that polling a large fleet while it starts stays cheap.
    """
    rx_states, rx_bytes, latencies = rx.snapshot()
    recent = core.counters.plan_times_us  # the last PLAN_TIMES_KEPT plans
    p50, p99 = _percentiles(recent, (0.5, 0.99))
    fields: dict[str, object] = {
        "id": core.cfg.id,
        "ticks": ticks,
        "plans": core.counters.plans,
        "plan_time_us": PlanTimes(p50=p50, p99=p99),
        "deadline_misses": core.counters.deadline_misses,
        "rejected": core.counters.rejected,
        "state_subscriptions": state_subscriptions,
        "reconciled": reconciled,
        "rx_states": rx_states,
        "rx_bytes": rx_bytes,
        "closest_m": None if math.isinf(core.picture.closest_m) else round(core.picture.closest_m, 4),
        "n_members": len(core.picture.members),
        "n_heard": len(core.picture.table),
        "kept_apart": core.counters.kept_apart,
        "queries_refused": queries_refused,
        "obstacles_refused": core.batch.refused_obstacles[core.row],
        "peers_refused": core.batch.refused_peers[core.row],
    }
    if not brief:
        fields |= {
            "plan_times_us": tuple(float(t) for t in list(recent)[-PLAN_TIMES_SENT:]),
            "obstacles": tuple(sorted(core.picture.obstacles.items)),
            "members": tuple(sorted(core.picture.members)),
            "heard": tuple(sorted(core.picture.table.ids)),
            "latency_ms": tuple(round(x, 3) for x in latencies)
            if len(latencies) < SORT_BELOW
            else tuple(np.round(np.array(latencies, dtype=np.float64), 3).tolist()),
        }
    return StatsMsg.model_validate(fields)
