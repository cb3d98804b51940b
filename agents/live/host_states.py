"""The states a host's agents hear, taken once for the host: one subscription per cell, one decode per sample.

Agents of one process that share a session (`agents.live.host`) would each subscribe to the 3 x 3
cells around them; neighbours share most of those cells, so every sample would cross into Python
once per agent that follows its cell, to be decoded (or looked up), counted and queued one by one.
Here the host declares each cell once (while any of its agents follows it) and a sample is decoded
once, at the host's tick, with the others in one compiled scan (`agents.state_scan`; the model
decodes what the scan leaves); then its pairs (each agent that follows the sample's cell, with
that state) go into the batch's tables in one compiled call (`CoreBatch.take_states`), and each
agent's receive counters and mission memory take their share in one call. The host's own agents' states do not come
back through Zenoh to be decoded: the subscriptions take other sessions' samples only, and each
state the host puts reaches its other agents from the arrays it was packed from (its row as a
receiver would decode it, `agents.inbox.publication_rows`), at the next tick, as its sample would.

The rules are an agent's own (`agents.live.receive`): every agent that follows a cell counts each
sample on it, refuses a bad one (counted in its own rejections), and never takes its own id; the
tables take each pair by `accept_state`'s rules. An agent that emulates a bad network
(`agents.impair`) keeps subscriptions of its own: its samples are delayed one by one.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from agents.batch import CoreBatch
from agents.inbox import R_PX, R_PY, R_T, R_X, R_Y, PackedState, publication_rows, state_row
from agents.live.stats import RxTable
from agents.state_scan import scan_states
from swarm.bus import Inbox, Sample, Transport
from swarm.wire import keys
from swarm.wire.messages import StateMsg, parse_state

log = logging.getLogger("swarm.agent")

Cell = tuple[int, int] | None  # None: every state of the fleet (state_filter "all")
RING = 1024  # per cell's inbox, as an agent's own


class _Raw:
    """A state sample as it came, with the wall clock when it came: decoded at the tick, with the others."""

    __slots__ = ("data", "key", "wall")

    def __init__(self, key: str, data: bytes, wall: float) -> None:
        self.key, self.data, self.wall = key, data, wall


# (message, cell, received at, transit, bytes, its row or None: decode it); a `_Raw` message: not decoded yet
_Pending = tuple[StateMsg | PackedState | _Raw, Cell, float, float, int, np.ndarray | None]


@functools.lru_cache(maxsize=1 << 16)
def _key_id(key: str, fleet: str) -> tuple[str, bytes] | None:
    """The id a state key of `fleet` names, as text and as bytes; None if it is not one."""
    try:
        key_fleet, _cx, _cy, key_id = keys.parse_state_key(key)
    except ValueError:
        return None
    return (key_id, key_id.encode()) if key_fleet == fleet else None


def cells_around(cell: tuple[int, int]) -> set[tuple[int, int]]:
    """The 3 x 3 cells centred on `cell`: where every neighbour within range_m <= cell_m is."""
    cx, cy = cell
    return {(cx + dx, cy + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)}


class HostStates:
    """The state subscriptions of a host's agents (their rows in `batch`), shared by cell."""

    def __init__(
        self,
        t: Transport,
        fleet: str,
        batch: CoreBatch,
        rx: RxTable,
        now: Callable[[], float],
        by_tick: bool,
    ) -> None:
        """For the agents of `batch` that follow cells here, their receive counters the rows of `rx`, on `t`.

        `now()`: the host's agent clock (s). `by_tick`: samples wait in each cell's inbox for the
        tick; else a callback on Zenoh's thread decodes each as it comes, to be taken at the tick.
        """
        self.t, self.fleet, self.batch, self.rx, self.now, self.by_tick = t, fleet, batch, rx, now, by_tick
        self.configured_tick = by_tick  # as configured; a paced loop takes by tick too (`set_by_tick`)
        self._lock = threading.Lock()  # the subscriptions and followers (agents start side by side)
        self._subs: dict[Cell, Inbox[Sample]] = {}
        self._followers: dict[Cell, set[int]] = {}
        self._rows_of: dict[Cell, np.ndarray] = {}  # the followers as an array, made when first needed
        self._follows: dict[int, set[Cell]] = {}  # row -> the cells it follows
        self._pending: list[_Pending] = []  # by the callback, the tick's drain or `published`
        self._own: list[tuple[PackedState, Cell, float, int, np.ndarray]] = []  # by tick: (.., sent at, ..)
        self.samples = 0  # state samples that reached the host (each once, however many agents follow it)

    # -- following -----------------------------------------------------------------------------------
    def follow(self, row: int, cell: tuple[int, int] | None) -> None:
        """Agent `row` follows the 3 x 3 cells around `cell` (None: every state): new cells first, then the old go."""
        wanted: set[Cell] = {None} if cell is None else set(cells_around(cell))
        with self._lock:
            before = self._follows.get(row, set())
            for c in wanted - before:
                if c not in self._subs:
                    self._subs[c] = self._subscribe(c)
                self._followers.setdefault(c, set()).add(row)
                self._rows_of.pop(c, None)
            self._follows[row] = wanted
            self._drop(row, before - wanted)

    def leave(self, row: int) -> None:
        """Agent `row` follows nothing any more (it closes); a cell nobody follows is undeclared."""
        with self._lock:
            self._drop(row, self._follows.pop(row, set()))

    def followed(self, row: int) -> int:
        """How many subscriptions agent `row` follows (its stats' state_subscriptions)."""
        return len(self._follows.get(row, ()))

    def _drop(self, row: int, cells: set[Cell]) -> None:
        for c in cells:
            rows = self._followers.get(c)
            if rows is None:
                continue
            rows.discard(row)
            self._rows_of.pop(c, None)
            if not rows:
                del self._followers[c]
                sub = self._subs.pop(c, None)
                if sub is not None:
                    try:
                        sub.undeclare()
                    except Exception:  # already gone with the session
                        pass

    def _selector(self, c: Cell) -> str:
        return keys.state_selector(self.fleet) if c is None else keys.state_cell_selector(self.fleet, c)

    def _subscribe(self, c: Cell) -> Inbox[Sample]:
        # Other sessions' samples only: the host's own states reach its agents by `published`.
        if self.by_tick:
            return self.t.subscribe(self._selector(c), None, capacity=RING, remote_only=True)
        return self.t.subscribe(self._selector(c), lambda s, c=c: self._on_sample(s, c), remote_only=True)

    def set_by_tick(self, by_tick: bool) -> None:
        """Take the samples at the tick (a paced loop), or by callback: every subscription is declared anew."""
        if by_tick == self.by_tick:
            return
        with self._lock:
            was_tick, self.by_tick = self.by_tick, by_tick
            for c, old in list(self._subs.items()):
                self._subs[c] = self._subscribe(c)
                if was_tick:  # what the old inbox still holds is not lost
                    for smp in old.drain():
                        self._on_sample(smp, c)
                old.undeclare()

    def close(self) -> None:
        """Undeclare every subscription (before the session closes)."""
        with self._lock:
            for sub in self._subs.values():
                try:
                    sub.undeclare()
                except Exception:
                    pass
            self._subs.clear()
            self._followers.clear()
            self._rows_of.clear()
            self._follows.clear()

    # -- receiving -----------------------------------------------------------------------------------
    def _on_sample(self, sample: Sample, c: Cell) -> None:
        """One sample on cell `c`, kept for the tick to decode with the others; never raises (Zenoh's thread)."""
        key, data = sample
        data = data or b""
        raw = (_Raw(key, data, time.time()), c, self.now(), 0.0, len(data), None)
        with self._lock:
            self._pending.append(raw)

    def published(self, states: Sequence[tuple[int, bytes, tuple[int, int]]], wall_s: float) -> None:
        """The states the host's agents are about to put (row, payload, cell), all sent at `wall_s`.

        Each is taken by the host's other agents that follow its cell at the next tick, with the row
        a receiver would decode from it. One the wire would refuse, or one of a vehicle of its own
        (whose telemetry age a receiver adds), goes through the decoder as a sample would.
        """
        if not states:
            return
        b = self.batch
        idx = np.array([r for r, _p, _c in states], dtype=np.int64)
        rows, ok = publication_rows(b.fs[idx], b.xs[idx], b.ist[idx], wall_s)
        rows[:, R_X], rows[:, R_Y] = rows[:, R_PX], rows[:, R_PY]  # as `state_row` gives them
        now, transit = self.now(), time.time() - wall_s
        every = None in self._followers  # agents that follow every state hear it too (`follow(row, None)`)
        own: list[tuple[PackedState, Cell, int, np.ndarray]] = []
        decode: list[tuple[Sample, Cell]] = []
        for k, (r, payload, cell) in enumerate(states):
            for c in (cell, None) if every else (cell,):
                if not ok[k] or b.vehicle_health[r] is not None:
                    decode.append((Sample(keys.state_key(self.fleet, b.ids[r], cell), payload), c))
                    continue
                msg = PackedState(b.ids[r], int(b.seq[r]) - 1, wall_s, b.cmd_id[r], payload)
                own.append((msg, c, len(payload), rows[k]))
        with self._lock:
            if self.by_tick:  # received when the tick takes them, as a drained sample would be
                self._own.extend((m, c, wall_s, n, row) for m, c, n, row in own)
            else:
                self._pending.extend((m, c, now, transit, n, row) for m, c, n, row in own)
        for smp, cell in decode:
            self._on_sample(smp, cell)

    def _rows(self, c: Cell) -> np.ndarray:
        rows = self._rows_of.get(c)
        if rows is None:
            rows = self._rows_of[c] = np.array(sorted(self._followers.get(c, ())), dtype=np.int64)
        return rows

    def take(self) -> None:
        """Everything heard since the last tick into the tables (before the batch's tick), counted per agent."""
        if self.by_tick:
            with self._lock:
                subs = list(self._subs.items())
            now, wall = self.now(), time.time()  # received when the tick takes them
            drained = [(_Raw(key, data or b"", wall), c, now, 0.0, len(data or b""), None)
                       for c, sub in subs for key, data in sub.drain()]  # fmt: skip
            if drained:
                with self._lock:
                    self._pending.extend(drained)
        with self._lock:
            pend, self._pending = self._pending, []
            if self._own:
                now, wall = self.now(), time.time()
                pend += [(m, c, now, wall - sent, n, row) for m, c, sent, n, row in self._own]
                self._own = []
        self.samples += len(pend)
        pend, bad = self._decoded(pend)
        with self._lock:
            rows_of = [self._rows(p[1]) for p in pend]
            bad_rows = [self._rows(c) for c, _k, _r, _b in bad]
        for (_c, key, reason, n_bytes), rows in zip(bad, bad_rows, strict=True):
            now = self.now()
            for i in rows.tolist():
                self.rx.count(i, n_bytes)
                self.batch.reject(i, now, key, reason)
        if pend:
            self._take(pend, rows_of)

    def _decoded(self, pend: list[_Pending]) -> tuple[list[_Pending], list[tuple[Cell, str, str, int]]]:
        """`pend` with every sample decoded, in its place (`agents.state_scan`, else the model), and those refused.

        A sample the scan vouches for becomes a `PackedState` with its row, once its key's fleet and
        id agree with it; any other goes through `parse_state`, which decodes it or says why not.
        """
        at = [k for k, p in enumerate(pend) if type(p[0]) is _Raw]
        if not at:
            return pend, []
        raws: list[_Raw] = [pend[k][0] for k in at]  # type: ignore[misc]
        rows, seqs, spans = scan_states([r.data for r in raws])
        out: list[_Pending | None] = list(pend)
        bad: list[tuple[Cell, str, str, int]] = []
        for j, (k, r, seq, (i0, n_id, c0, n_cmd), t_s) in enumerate(
            zip(at, raws, seqs.tolist(), spans.tolist(), rows[:, R_T].tolist(), strict=True)
        ):
            _r, c, now, _t, n, _row = pend[k]
            data = r.data
            if seq >= 0:
                who = _key_id(r.key, self.fleet)
                if who is not None and data[i0 : i0 + n_id] == who[1]:
                    cmd = None if c0 < 0 else data[c0 : c0 + n_cmd].decode("ascii")
                    out[k] = (PackedState(who[0], seq, t_s, cmd, data), c, now, r.wall - t_s, n, rows[j])
                    continue
            out[k] = None
            try:
                msg = parse_state(r.key, data, self.fleet)
            except ValueError as exc:
                bad.append((c, r.key, str(exc), n))
                continue
            except Exception:  # a bug here must not end the host's loop
                log.exception("host: unexpected error on a state sample")
                continue
            out[k] = (msg, c, now, r.wall - msg.t_s, n, None)
        return [p for p in out if p is not None], bad

    def _take(
        self,
        pend: Sequence[tuple[StateMsg | PackedState, Cell, float, float, int, np.ndarray | None]],
        rows_of: list[np.ndarray],
    ) -> None:
        msgs = [p[0] for p in pend]
        lens = np.array([len(r) for r in rows_of], dtype=np.int64)
        recv = np.concatenate(rows_of) if rows_of else np.zeros(0, dtype=np.int64)
        which = np.repeat(np.arange(len(pend), dtype=np.int64), lens)
        index = self.batch.index
        own = np.array([index.get(m.id, -1) for m in msgs], dtype=np.int64)
        keep = own[which] != recv  # an agent never hears itself (nor counts a stranger with its id)
        recv, which = recv[keep], which[keep]
        if len(recv) == 0:
            return
        now = np.array([p[2] for p in pend])[which]
        transit = np.array([p[3] for p in pend])[which]
        n_bytes = np.array([p[4] for p in pend], dtype=np.int64)[which]
        order = np.argsort(recv, kind="stable")
        self.rx.count_pairs(recv[order], n_bytes[order], transit[order] * 1e3)  # each receiver's in the order heard
        rows = np.array([state_row(p[0]) if p[5] is None else p[5] for p in pend])  # type: ignore[arg-type]
        self.batch.take_states(msgs, recv, which, now, transit, rows)
