"""States into a batch's neighbour tables in compiled calls: a round of publications as rows, taken by every receiver.

A lockstep run publishes every agent's state at once. Encoding each one as msgpack and decoding it
again for its receivers (what `AgentCore.handle_state` does with a state from the wire) costs Python
per message; here a round of publications is one array, `publication_rows`, whose columns are what a
receiver takes from a decoded state (`R_*`): the kinematics on the wire's grids
(`swarm.wire.grid`, so the values are bit for bit those a receiver would decode), the sender's clock
and seq, its target, whether it is landed, and the lateness its health reports. A row the wire would
refuse (a vehicle pushed out of the wire's ranges) is marked so; its caller finds the reason by
encoding and decoding that one state.

`take_round` gives a round to every receiver within hearing (a grid of cells of the hearing radius,
each receiver's candidates in ascending sender order, one thread per receiver row): for each
receiver, the same states in the same order as a bus that delivers publication after publication,
so the tables end bit for bit as `CoreBatch.accept_state` would leave them. `take_listed` gives one
row to a listed set of receivers (a network model's delivery, in its own order).
"""

from __future__ import annotations

import math

import numpy as np

from agents import tick as tk
from swarm.kernels import njit, prange
from swarm.wire.grid import F32_MAX, STATE_GRID
from swarm.wire.messages import MAX_COORD_M, MAX_SPEED_MPS, StateMsg, decode_state
from swarm.world.neighbourhood import FULL, T_LOST, TAKEN, find_slot, update_slot

# a publication row (float64)
R_PX, R_PY, R_PZ = 0, 1, 2  # position on the wire's grid
R_VX, R_VY, R_VZ = 3, 4, 5  # velocity on the grid
R_T = 6  # the sender's clock t_s
R_GX, R_GY, R_GR = 7, 8, 9  # its target x, y and radius on the grid (NaN: none)
R_LANDED = 10  # 1.0: mode "landed"
R_LAT = 11  # the lateness its health reports (ms, as the wire carries it)
R_X, R_Y = 12, 13  # where it was, unrounded (who hears it is judged on this)
NR = 14
_SINGLE_EXACT = float(1 << 24)


def on_grid(a: np.ndarray, per_unit: float) -> np.ndarray:
    """`swarm.wire.grid.on_state_grid` of every element (half to even; beyond the grid: clipped to single range)."""
    y = a * per_unit
    out = np.round(y) / per_unit
    beyond = ~((y > -_SINGLE_EXACT) & (y < _SINGLE_EXACT))
    if beyond.any():
        b = a[beyond]
        out[beyond] = np.where(np.isfinite(b) & (np.abs(b) > F32_MAX), np.copysign(F32_MAX, b), b)
    return out


def publication_rows(fs: np.ndarray, xs: np.ndarray, ist: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The rows (N, NR) of every agent's state published at `t_s`, and (N,) whether the wire would take each.

    `fs`, `xs`, `ist`: a `CoreBatch`'s arrays. What a receiver decodes: pos and vel on their grids,
    the target and radius on theirs when there is a target, the health's lateness rounded to 0.1 ms.
    """
    n = fs.shape[0]
    g = STATE_GRID
    rows = np.empty((n, NR))
    pos = on_grid(xs[:, 0:3], g["pos_m"])
    vel = on_grid(xs[:, 3:6], g["vel_mps"])
    rows[:, R_PX : R_PZ + 1] = pos
    rows[:, R_VX : R_VZ + 1] = vel
    rows[:, R_T] = t_s
    tgt = fs[:, tk.F_TGT : tk.F_TGT + 3]
    has = ~np.isnan(tgt[:, 0])
    tq = on_grid(tgt, g["target_m"])
    rq = on_grid(fs[:, tk.F_RADIUS], g["radius_m"])
    rows[:, R_GX] = np.where(has, tq[:, 0], np.nan)
    rows[:, R_GY] = np.where(has, tq[:, 1], np.nan)
    rows[:, R_GR] = np.where(has, rq, np.nan)
    rows[:, R_LANDED] = ist[:, tk.I_MODE] == tk.M_LANDED
    lat = fs[:, tk.F_LATENESS]
    rows[:, R_LAT] = 0.0
    for i in np.flatnonzero(lat != 0.0):  # rare: as HealthMsg rounds it, one by one
        rows[i, R_LAT] = round(float(lat[i]) * 1e3, 1)
    rows[:, R_X], rows[:, R_Y] = xs[:, 0], xs[:, 1]
    ref = on_grid(fs[:, tk.F_REF : tk.F_REF + 3], g["ref_m"])
    quat = on_grid(xs[:, 6:10], g["quat_wxyz"])
    ok = _coords_ok(pos) & _coords_ok(ref) & (~has | _coords_ok(tq)) & _speeds_ok(vel)
    ok &= np.isfinite(quat).all(axis=1) & np.isfinite(rq) & (rq >= 0.0) & (rq <= MAX_COORD_M)
    unc = fs[:, tk.F_UNC]
    ok &= np.isfinite(np.clip(fs[:, tk.F_COST], -F32_MAX, F32_MAX)) & np.isfinite(unc) & (unc >= 0.0)
    ok &= (fs[:, tk.F_SPEED] >= 0.0) & (fs[:, tk.F_SPEED] <= 1.0) & np.isfinite(lat) & (lat >= 0.0)
    return rows, ok


def _coords_ok(a: np.ndarray) -> np.ndarray:
    return (np.isfinite(a) & (np.abs(a) <= MAX_COORD_M)).all(axis=1)


def _speeds_ok(a: np.ndarray) -> np.ndarray:
    return (np.isfinite(a) & (np.abs(a) <= MAX_SPEED_MPS)).all(axis=1)


@njit(cache=True, nogil=True)
def _take(
    i: int, k: int, row: np.ndarray, seq: int, now_s: float, transit_s: float, cf: np.ndarray,
    max_transit: np.ndarray, count: np.ndarray, peer: np.ndarray, tf: np.ndarray, tseq: np.ndarray,
    flags: np.ndarray, gone: np.ndarray, n_gone: np.ndarray,
) -> int:  # fmt: skip
    """Receiver i takes a row of peer index k (`CoreBatch.accept_state`): update_slot's result.

    `transit_s`: how long it was on its way as the receiver measured it (bounded here to max_transit).
    """
    transit = min(max(transit_s, 0.0), max_transit[i])
    lag = min(row[R_LAT] * 1e-3, cf[i, tk.C_KEEP])
    got = update_slot(count, peer, tf, tseq, flags, gone, n_gone, i, k, now_s, row[R_PX], row[R_PY], row[R_PZ],
                      row[R_VX], row[R_VY], row[R_VZ], row[R_T], seq, row[R_GX], row[R_GY], row[R_GR],
                      row[R_LANDED] == 1.0, transit, lag, max_transit[i], cf[i, tk.C_KEEP],
                      int(cf[i, tk.C_CHECKS]))  # fmt: skip
    if got == TAKEN:
        j = find_slot(count, peer, i, k)
        lost_at = tf[i, j, T_LOST]
        if lost_at == lost_at and now_s - lost_at > cf[i, tk.C_STALE]:  # heard again: it is back
            tf[i, j, T_LOST] = math.nan
    return got


@njit(cache=True, nogil=True)
def take_listed(
    j: int, receivers: np.ndarray, rows: np.ndarray, seqs: np.ndarray, kof: np.ndarray, hear_m2: float,
    now_s: float, fs: np.ndarray, cf: np.ndarray, max_transit: np.ndarray, count: np.ndarray, peer: np.ndarray,
    tf: np.ndarray, tseq: np.ndarray, flags: np.ndarray, gone: np.ndarray, n_gone: np.ndarray,
) -> int:  # fmt: skip
    """Sender j's row to each of `receivers` (in that order) within `hear_m2` of it now; -1 if a table is full."""
    row = rows[j]
    for i in receivers:
        dx = fs[i, tk.F_POS] - row[R_X]
        dy = fs[i, tk.F_POS + 1] - row[R_Y]
        if dx * dx + dy * dy <= hear_m2 and i != j:
            got = _take(i, kof[j], row, seqs[j], now_s, now_s - row[R_T], cf, max_transit, count, peer, tf, tseq,
                        flags, gone, n_gone)  # fmt: skip
            if got == FULL:
                return -1
    return 0


@njit(cache=True, nogil=True)
def _cells(rows: np.ndarray, senders: np.ndarray, cell_m: float) -> tuple:
    """The senders binned by cell of side `cell_m`: (x0, y0, ny, sorted cell keys, senders in that order).

    A cell's key is cx * ny + cy, so the cells cy - 1 .. cy + 1 of one column are one run of keys;
    the sort is stable, so each cell's senders stay ascending. No array is the size of the area.
    """
    x0, y0, y1 = np.inf, np.inf, -np.inf
    for s in senders:
        x0 = min(x0, rows[s, R_X])
        y0, y1 = min(y0, rows[s, R_Y]), max(y1, rows[s, R_Y])
    ny = int(math.floor((y1 - y0) / cell_m)) + 3
    key = np.empty(len(senders), dtype=np.int64)
    for a in range(len(senders)):
        s = senders[a]
        key[a] = int(math.floor((rows[s, R_X] - x0) / cell_m)) * ny + int(math.floor((rows[s, R_Y] - y0) / cell_m))
    at = np.argsort(key, kind="mergesort")
    return x0, y0, ny, key[at], senders[at]


@njit(cache=True, nogil=True)
def _take_near(
    i: int, x0: float, y0: float, ny: int, keys: np.ndarray, order: np.ndarray, cell_m: float,
    rows: np.ndarray, seqs: np.ndarray, kof: np.ndarray, hear_m2: float, now_s: float,
    fs: np.ndarray, cf: np.ndarray, max_transit: np.ndarray, count: np.ndarray, peer: np.ndarray, tf: np.ndarray,
    tseq: np.ndarray, flags: np.ndarray, gone: np.ndarray, n_gone: np.ndarray, full: np.ndarray,
) -> None:  # fmt: skip
    """Receiver i takes the rows of the binned senders (`_cells`) within hearing, in ascending sender order."""
    x, y = fs[i, tk.F_POS], fs[i, tk.F_POS + 1]
    if not (abs(x) < 1e15 and abs(y) < 1e15):
        return  # not finite, or far beyond the wire's ranges, where no sender can be
    cx = int(math.floor((x - x0) / cell_m))
    cy = int(math.floor((y - y0) / cell_m))
    if cy < -1 or cy > ny - 2:
        return
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    m = 0
    for d in range(3):
        ax = cx - 1 + d
        lo[d] = np.searchsorted(keys, ax * ny + max(cy - 1, 0), "left")
        hi[d] = np.searchsorted(keys, ax * ny + min(cy + 1, ny - 1), "right")
        m += max(hi[d] - lo[d], 0)
    cand = np.empty(m, dtype=np.int64)
    m = 0
    for d in range(3):
        for a in range(lo[d], hi[d]):
            cand[m] = order[a]
            m += 1
    cand.sort()
    for j in cand:
        if j == i:
            continue
        row = rows[j]
        dx = x - row[R_X]
        dy = y - row[R_Y]
        if dx * dx + dy * dy <= hear_m2:
            got = _take(i, kof[j], row, seqs[j], now_s, now_s - row[R_T], cf, max_transit, count, peer, tf,
                        tseq, flags, gone, n_gone)  # fmt: skip
            if got == FULL:
                full[i] = 1
                return


@njit(cache=True, nogil=True, parallel=True)
def take_round(
    senders: np.ndarray, rows: np.ndarray, seqs: np.ndarray, kof: np.ndarray, hear_m: float, hear_m2: float,
    now_s: float,
    fs: np.ndarray, cf: np.ndarray, max_transit: np.ndarray, count: np.ndarray, peer: np.ndarray, tf: np.ndarray,
    tseq: np.ndarray, flags: np.ndarray, gone: np.ndarray, n_gone: np.ndarray, full: np.ndarray,
) -> None:  # fmt: skip
    """Every receiver takes the rows of `senders` (ascending) within hearing, in ascending sender order.

    Heard: within `hear_m2` (the square of the hearing radius `hear_m`, compared as a bus would).
    The receivers (the rows of `fs`) are shared out over every core; `take_round_each` is the same
    on one thread, for a few receivers, where waking the cores costs more than the work.

    A receiver whose table fills up stops and is marked in `full` (its caller makes room and gives
    the round again: a row taken once is refused the second time).
    """
    if len(senders) == 0:
        return
    cell_m = max(hear_m, 1e-3) * (1.0 + 1e-9) + 1e-9  # a pair within hear_m is never two cells apart
    x0, y0, ny, keys, order = _cells(rows, senders, cell_m)
    for row_i in prange(fs.shape[0]):
        i = np.int64(row_i)  # prange counts in uint64: the kernels it calls are typed (and cached) for int64
        _take_near(i, x0, y0, ny, keys, order, cell_m, rows, seqs, kof, hear_m2, now_s, fs, cf, max_transit, count,
                   peer, tf, tseq, flags, gone, n_gone, full)  # fmt: skip


@njit(cache=True, nogil=True)
def take_round_each(
    senders: np.ndarray, rows: np.ndarray, seqs: np.ndarray, kof: np.ndarray, hear_m: float, hear_m2: float,
    now_s: float,
    fs: np.ndarray, cf: np.ndarray, max_transit: np.ndarray, count: np.ndarray, peer: np.ndarray, tf: np.ndarray,
    tseq: np.ndarray, flags: np.ndarray, gone: np.ndarray, n_gone: np.ndarray, full: np.ndarray,
) -> None:  # fmt: skip
    """`take_round` on one thread (each receiver takes exactly what it takes there)."""
    if len(senders) == 0:
        return
    cell_m = max(hear_m, 1e-3) * (1.0 + 1e-9) + 1e-9
    x0, y0, ny, keys, order = _cells(rows, senders, cell_m)
    for i in range(fs.shape[0]):
        _take_near(i, x0, y0, ny, keys, order, cell_m, rows, seqs, kof, hear_m2, now_s, fs, cf, max_transit, count,
                   peer, tf, tseq, flags, gone, n_gone, full)  # fmt: skip


class PackedState:
    """A state this process packed itself (an agent of its host), with what a receiver reads of it before decoding.

    It stands in for the decoded `StateMsg` where only these fields are read (the tables take its
    row from the sender's arrays); `decoded()` gives the message, as a receiver would decode it.
    """

    __slots__ = ("cmd_id", "id", "payload", "seq", "t_s")

    def __init__(self, agent_id: str, seq: int, t_s: float, cmd_id: str | None, payload: bytes) -> None:
        """The state of `agent_id` packed as `payload`, with its seq, t_s and cmd_id."""
        self.id, self.seq, self.t_s, self.cmd_id, self.payload = agent_id, seq, t_s, cmd_id, payload

    def decoded(self) -> StateMsg:
        """The message, as the wire gives it."""
        return decode_state(self.payload)


def state_row(msg: StateMsg) -> list[float]:
    """The row (`R_*`) of a state decoded from the wire: what `CoreBatch.accept_state` takes of it."""
    p, v, tgt = msg.pos_m, msg.vel_mps, msg.target_m
    g = (math.nan, math.nan, math.nan) if tgt is None else (tgt[0], tgt[1], msg.radius_m)
    h = msg.health
    lat = 0.0 if h is None else h.lateness_ms + (h.telemetry_age_ms or 0.0)  # as peer_lag_s
    return [p[0], p[1], p[2], v[0], v[1], v[2], msg.t_s, *g, float(msg.mode == "landed"), lat, p[0], p[1]]


@njit(cache=True, nogil=True)
def take_pairs(
    recv: np.ndarray, which: np.ndarray, kof: np.ndarray, rows: np.ndarray, seqs: np.ndarray, now_s: np.ndarray,
    transit_s: np.ndarray, cf: np.ndarray, max_transit: np.ndarray, count: np.ndarray, peer: np.ndarray,
    tf: np.ndarray, tseq: np.ndarray, flags: np.ndarray, gone: np.ndarray, n_gone: np.ndarray, got: np.ndarray,
    start: int,
) -> int:  # fmt: skip
    """Pair p: receiver recv[p] takes row which[p] (peer index kof[p]) received at now_s[p] after transit_s[p].

    From pair `start` on, in pair order; got[p] is update_slot's result. Returns the number of pairs,
    or the pair whose table was full (make room, then go on from it).
    """
    for p in range(start, len(recv)):
        j = which[p]
        r = _take(recv[p], kof[p], rows[j], seqs[j], now_s[p], transit_s[p], cf, max_transit, count, peer, tf, tseq,
                  flags, gone, n_gone)  # fmt: skip
        got[p] = r
        if r == FULL:
            return p
    return len(recv)
