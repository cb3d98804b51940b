"""An agent's receive counters and its stats reply (`swarm.wire.messages.StatsMsg`, served on its stats key).

The counters are written by the state callback (Zenoh's thread) and read by the loop when a stats
query comes in, so they have their own lock, held for a few operations at a time.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Set

import msgpack
import numpy as np

from agents.core import AgentCore
from swarm.wire.messages import StatsMsg, encode_stats

LATENCY_KEPT = 1000  # state latencies kept for statistics (the most recent)
PLAN_TIMES_SENT = 2000  # the most recent plan times in a full reply
SORT_BELOW = 256  # fewer latencies than this are rounded in Python: numpy's call costs more there
SELECT_EACH_FROM = 4096  # above this many plan times, one partition per percentile (`_percentiles`)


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

    def snapshot(self) -> tuple[int, int, list[float]]:
        """(states, bytes, latencies) at one instant."""
        with self._lock:
            return self.states, self.bytes, list(self.latency_ms)


class RxTable:
    """The receive counters of a host's agents, one row each, as arrays: a tick counts all its pairs at once.

    A host's tick hands its agents a few thousand (receiver, state) pairs; counted agent by agent,
    that was 250 Python calls and a list of latencies each, about a twentieth of the host's CPU.
    Here one call adds every pair (`count_pairs`) and each agent keeps its last `kept` latencies in
    a ring of its row; `view(row)` is an agent's `RxCounters`, the same counts and latencies in the
    same order.
    """

    def __init__(self, n_rows: int, kept: int = LATENCY_KEPT) -> None:
        """Counters for rows 0..n_rows-1 at zero."""
        self._lock = threading.Lock()
        self.kept = kept
        self.states = np.zeros(n_rows, dtype=np.int64)
        self.bytes = np.zeros(n_rows, dtype=np.int64)
        self._lat = np.zeros((n_rows, kept))  # ring of each row's latencies [ms]
        self._written = np.zeros(n_rows, dtype=np.int64)  # latencies ever written per row

    def view(self, row: int) -> RxView:
        """Agent `row`'s counters."""
        return RxView(self, row)

    def count_pairs(self, rows: np.ndarray, n_bytes: np.ndarray, latency_ms: np.ndarray) -> None:
        """Pair p: agent rows[p] took a valid state of n_bytes[p] after latency_ms[p].

        `rows` sorted, each row's pairs in the order heard (a stable sort of the tick's pairs).
        """
        if not len(rows):
            return
        n, kept = len(self.states), self.kept
        counts = np.bincount(rows, minlength=n)
        got = np.rint(np.bincount(rows, weights=n_bytes, minlength=n)).astype(np.int64)
        first = np.cumsum(counts) - counts  # each row's first pair
        rank = np.arange(len(rows)) - first[rows]
        newest = rank >= counts[rows] - kept  # more than `kept` in one call: only the newest stay
        r, k = rows[newest], rank[newest]
        with self._lock:
            self._lat[r, (self._written[r] + k) % kept] = latency_ms[newest]
            self._written += counts
            self.states += counts
            self.bytes += got

    def count(self, row: int, n_bytes: int, latency_ms: float | None = None) -> None:
        """One sample of `n_bytes` for agent `row`, with its latency when it was a valid state."""
        with self._lock:
            self.states[row] += 1
            self.bytes[row] += n_bytes
            if latency_ms is not None:
                self._lat[row, self._written[row] % self.kept] = latency_ms
                self._written[row] += 1

    def snapshot(self, row: int) -> tuple[int, int, list[float]]:
        """Agent `row`'s (states, bytes, latencies oldest first) at one instant."""
        with self._lock:
            w, kept = int(self._written[row]), self.kept
            lat = self._lat[row, :w] if w <= kept else np.roll(self._lat[row], -(w % kept))
            return int(self.states[row]), int(self.bytes[row]), lat.tolist()


class RxView:
    """One agent's row of an `RxTable`, with `RxCounters`' face."""

    __slots__ = ("row", "table")

    def __init__(self, table: RxTable, row: int) -> None:
        """Row `row` of `table`."""
        self.table, self.row = table, row

    @property
    def states(self) -> int:
        """State samples received, valid or not."""
        return int(self.table.states[self.row])

    @property
    def bytes(self) -> int:
        """Their bytes."""
        return int(self.table.bytes[self.row])

    def count(self, n_bytes: int, latency_ms: float | None = None) -> None:
        """One sample of `n_bytes`; with its latency when it was a valid state of another agent."""
        self.table.count(self.row, n_bytes, latency_ms)

    def snapshot(self) -> tuple[int, int, list[float]]:
        """(states, bytes, latencies) at one instant."""
        return self.table.snapshot(self.row)


class SortedOnce:
    """A set's members as a sorted tuple, sorted again only when the set changed since the last call.

    A full stats reply lists an agent's members: in a fleet of 1,000, sorting them took about a third
    of the reply, and a host of 250 makes 250 replies for one `Fleet.stats()`. Membership changes
    seldom; comparing the set with the copy kept costs a fraction of a sort.
    """

    __slots__ = ("_seen", "_sorted")

    def __init__(self) -> None:
        """Nothing seen yet."""
        self._seen: frozenset[str] = frozenset()
        self._sorted: tuple[str, ...] = ()

    def of(self, items: Set[str]) -> tuple[str, ...]:
        """`tuple(sorted(items))`."""
        if items != self._seen:
            self._seen = frozenset(items)
            self._sorted = tuple(sorted(self._seen))
        return self._sorted


def _percentiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float | None]:
    """Each q-quantile of `values` as the q*n-th of them in order (rounded to 0.1), None for none.

    By selection, not a sort: an agent keeps up to 20,000 plan times, whose sort is a stall of a host's
    loop when a stats query reaches its hundreds of agents in one period. One selection per quantile,
    each in what lies above the one before: numpy's partition at several positions at once took 8x
    as long as at one (20,000 values: 290 us against 35 us), more than a sort. Up to a few thousand
    values the one call costs less than several.
    """
    n = len(values)
    if not n:
        return [None for _ in qs]
    at = [min(n - 1, math.floor(q * n)) for q in qs]
    if n <= SELECT_EACH_FROM:
        part = np.partition(values, at)
        return [round(float(part[i]), 1) for i in at]
    got: dict[int, float] = {}
    rest, lo = values, 0  # rest holds the values ranked lo..n-1
    for k in sorted(set(at)):
        rest = np.partition(rest, k - lo)
        got[k] = float(rest[k - lo])
        rest, lo = rest[k - lo :], k
    return [round(got[k], 1) for k in at]


def stats_fields(
    core: AgentCore,
    rx: RxCounters | RxView,
    *,
    ticks: int,
    state_subscriptions: int,
    reconciled: int,
    queries_refused: int = 0,
    brief: bool = False,
    members: SortedOnce | None = None,
) -> dict[str, object]:
    """The fields of the stats reply of the agent around `core`, in `StatsMsg`'s order, as plain values.

    `brief` leaves out the lists (recent plan times and latencies, members, heard, obstacles) but
    keeps their sizes, so that polling a large fleet while it starts stays cheap. `members`: the
    agent's own `SortedOnce` of its members, kept from one reply to the next.
    """
    b, i = core.batch, core.row
    rx_states, rx_bytes, latencies = rx.snapshot()
    recent = core.counters.plan_times_us  # the last PLAN_TIMES_KEPT plans, oldest first (agents.plan_times)
    p50, p99 = _percentiles(recent, (0.5, 0.99))
    fields: dict[str, object] = {
        "id": core.cfg.id,
        "ticks": ticks,
        "plans": core.counters.plans,
        "plan_time_us": {"p50": p50, "p99": p99},
    }
    if not brief:
        fields["plan_times_us"] = tuple(recent[-PLAN_TIMES_SENT:].tolist())
    fields |= {"deadline_misses": core.counters.deadline_misses, "rejected": core.counters.rejected}
    if not brief:
        fields |= {
            "obstacles": tuple(sorted(core.picture.obstacles.items)),
            "members": (members or SortedOnce()).of(core.picture.members),
            "heard": tuple(sorted(core.picture.table.ids)),
        }
    fields |= {
        "state_subscriptions": state_subscriptions,
        "reconciled": reconciled,
        "rx_states": rx_states,
        "rx_bytes": rx_bytes,
    }
    if not brief:
        fields["latency_ms"] = (
            tuple(round(x, 3) for x in latencies)
            if len(latencies) < SORT_BELOW
            else tuple(np.round(np.array(latencies, dtype=np.float64), 3).tolist())
        )
    closest = core.picture.closest_m
    fields |= {
        "closest_m": None if math.isinf(closest) else round(closest, 4),
        "n_members": len(core.picture.members),
        "n_heard": len(core.picture.table),
        "kept_apart": core.counters.kept_apart,
        "queries_refused": queries_refused,
        "obstacles_refused": b.refused_obstacles[i],
        "peers_refused": b.refused_peers[i],
    }
    return fields


_COUNTS = ("ticks", "plans", "deadline_misses", "rejected", "state_subscriptions", "reconciled", "rx_states",
           "rx_bytes", "n_members", "n_heard", "kept_apart", "queries_refused", "obstacles_refused", "peers_refused")
_V = StatsMsg.model_fields["v"].default


def _plainly_valid(fields: dict[str, object]) -> bool:
    """Whether `StatsMsg` would take `fields` as they are: counts ints >= 0, every float finite.

    The ids come from the agent's configuration and the wire, each checked where it entered. A sum
    is finite only if each of its terms is (a false "no" just takes the model's path).
    """
    pt = fields["plan_time_us"]
    floats = [pt["p50"] or 0.0, pt["p99"] or 0.0, fields["closest_m"] or 0.0]  # type: ignore[index]
    for name in ("plan_times_us", "latency_ms"):
        got = fields.get(name)
        if got:
            floats.append(sum(got))  # type: ignore[arg-type]
    return all(type(fields[k]) is int and fields[k] >= 0 for k in _COUNTS) and math.isfinite(sum(floats))  # type: ignore[operator]


def pack_stats(fields: dict[str, object]) -> bytes:
    """`encode_stats(StatsMsg.model_validate(fields))` for `stats_fields`' fields: the same bytes, without the model.

    A reply is made for every agent a stats query reaches, and a host of 250 makes 250 of them for one
    `Fleet.stats()`: through the model, a full one of an agent in a fleet of 1,000 costs 0.4-0.8 ms
    (its 1,000 members validated, then dumped again; benchmarks/bench_stats.py). Fields the model
    would refuse take its path, which raises as before.
    """
    if not _plainly_valid(fields):
        return encode_stats(StatsMsg.model_validate(fields))
    return msgpack.packb({"v": _V, **fields}, use_bin_type=True)
