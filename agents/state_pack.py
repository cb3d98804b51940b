"""The states of many agents packed in one compiled call, byte for byte as `swarm.wire.messages.pack_state` packs each.

A host puts a state for each of its agents every period. Packing one (its health as a map, three
msgpack calls, the neighbours' names) cost about 10 us of Python per agent. `pack_states` writes
the contract's map for every agent given, from the batch's arrays: the same keys in the same order,
the same integer and float encodings (kinematics and cost in single precision, the rest in double),
so that a receiver (and a test) cannot tell the two apart. The health's rounded values are made by
Python's `round`, as `BatchStates.health_wire` makes them, and passed in.

An agent whose state this does not pack -- a refusal to report, a vehicle of its own (its link,
telemetry age and errors), a value the wire would refuse -- gets no payload here (its length is
-1); its caller packs it the usual way (`BatchStates.state_payload`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import msgpack
import numpy as np

from agents import tick as tk
from agents.rules import GOAL_NAMES
from agents.state_scan import TOP, packed_table
from swarm.kernels import njit
from swarm.wire.grid import F32_MAX

# the pieces every payload is made of, each packed once: keys, and the values that come from a short list
_TOP = TOP  # the contract's order (agents.state_scan reads them in it)
_HEALTH = ("late", "lost", "uncertainty_m", "speed", "lateness_ms", "impaired", "pace", "failsafe", "battery",
           "battery_low")  # fmt: skip
FAILSAFES = ("estop", "battery", "link_loss")  # 1, 2, 3 in the flags (0: none), as `health_wire` ranks them
_PIECES = [*_TOP, *_HEALTH, *tk.MODE_NAMES, *GOAL_NAMES, *FAILSAFES]
_H0 = len(_TOP)
_M0 = _H0 + len(_HEALTH)
_G0 = _M0 + len(tk.MODE_NAMES)
_F0 = _G0 + len(GOAL_NAMES)
_LITTLE = sys.byteorder == "little"
# health flags (`pack_states`' hflags)
H_IMPAIRED, H_LOW = 1, 2
H_FAILSAFE_SHIFT = 2
KIN = 17  # the columns of `BatchStates.wire_kinematics`


PIECES, PIECE_OFF = packed_table([msgpack.packb(p) for p in _PIECES])


@njit(cache=True, nogil=True)
def _put(out: np.ndarray, p: int, buf: np.ndarray, off: np.ndarray, k: int) -> int:
    a, b = off[k], off[k + 1]
    out[p : p + b - a] = buf[a:b]
    return p + b - a


@njit(cache=True, nogil=True)
def _uint(out: np.ndarray, p: int, v: int) -> int:
    """The shortest msgpack form of the non-negative integer v (as msgpack-python packs it)."""
    if v < 128:
        out[p] = v
        return p + 1
    if v < 256:
        out[p], out[p + 1] = 0xCC, v
        return p + 2
    n, head = (2, 0xCD) if v < 65536 else (4, 0xCE) if v < 4294967296 else (8, 0xCF)
    out[p] = head
    for q in range(n):
        out[p + n - q] = (v >> (8 * q)) & 0xFF
    return p + 1 + n


@njit(cache=True, nogil=True)
def _big_endian(out: np.ndarray, p: int, head: int, t: np.ndarray) -> int:
    """`head`, then the bytes of the scratch value t (a float's) in big-endian order."""
    out[p] = head
    n = len(t)
    for q in range(n):
        out[p + 1 + q] = t[n - 1 - q] if _LITTLE else t[q]
    return p + 1 + n


@njit(cache=True, nogil=True)
def _f64(out: np.ndarray, p: int, x: float, f8: np.ndarray, t8: np.ndarray) -> int:
    f8[0] = x
    return _big_endian(out, p, 0xCB, t8)


@njit(cache=True, nogil=True)
def _f32(out: np.ndarray, p: int, x: float, f4: np.ndarray, t4: np.ndarray) -> int:
    f4[0] = x
    return _big_endian(out, p, 0xCA, t4)


@njit(cache=True, nogil=True)
def _vec(out: np.ndarray, p: int, kin: np.ndarray, a: int, n: int, f4: np.ndarray, t4: np.ndarray) -> int:
    out[p] = 0x90 + n
    p += 1
    for q in range(n):
        p = _f32(out, p, kin[a + q], f4, t4)
    return p


@njit(cache=True, nogil=True)
def _fits(kin: np.ndarray, cost: float) -> bool:
    """Every single-precision value finite within single range (else the usual path, and its checks)."""
    for q in range(KIN):
        x = kin[q]
        if x != x:
            if 13 <= q <= 15:  # the target's NaN: none
                continue
            return False
        if abs(x) > F32_MAX:
            return False
    return cost == cost and abs(cost) <= F32_MAX


@njit(cache=True, nogil=True)
def _pack_all(rows: np.ndarray, seq: np.ndarray, t_s: float, kin: np.ndarray, ist: np.ndarray, cost: np.ndarray,
              nbrs: np.ndarray, ids: np.ndarray, id_off: np.ndarray, names: np.ndarray, name_off: np.ndarray,
              cmds: np.ndarray, cmd_off: np.ndarray, counts: np.ndarray, hf: np.ndarray, hflags: np.ndarray,
              pieces: np.ndarray, piece_off: np.ndarray, out: np.ndarray, starts: np.ndarray,
              lens: np.ndarray) -> None:  # fmt: skip
    t4 = np.zeros(4, dtype=np.uint8)
    t8 = np.zeros(8, dtype=np.uint8)
    f4, f8 = t4.view(np.float32), t8.view(np.float64)
    for j in range(len(rows)):
        i = rows[j]
        p = starts[j]
        lens[j] = -1
        k = kin[j]
        if not _fits(k, cost[j]) or counts[j, 0] < 0 or counts[j, 1] < 0 or seq[i] < 0:
            continue
        out[p], out[p + 1], out[p + 2] = 0xDE, 0, 18
        p += 3
        p = _put(out, p, pieces, piece_off, 0)
        out[p] = 1
        p += 1
        p = _put(out, p, pieces, piece_off, 1)
        p = _put(out, p, ids, id_off, i)
        p = _put(out, p, pieces, piece_off, 2)
        p = _uint(out, p, seq[i])
        seq[i] += 1
        p = _put(out, p, pieces, piece_off, 3)
        p = _f64(out, p, t_s, f8, t8)
        for f, a, n in ((4, 0, 3), (5, 3, 3), (6, 6, 4), (7, 10, 3)):
            p = _put(out, p, pieces, piece_off, f)
            p = _vec(out, p, k, a, n, f4, t4)
        p = _put(out, p, pieces, piece_off, 8)
        if k[13] != k[13]:
            out[p] = 0xC0
            p += 1
        else:
            p = _vec(out, p, k, 13, 3, f4, t4)
        p = _put(out, p, pieces, piece_off, 9)
        p = _f32(out, p, k[16], f4, t4)
        p = _put(out, p, pieces, piece_off, 10)
        p = _put(out, p, pieces, piece_off, _M0 + ist[i, tk.I_MODE])
        p = _put(out, p, pieces, piece_off, 11)
        m = ist[i, tk.I_NNB]
        if m < 16:
            out[p] = 0x90 + m
            p += 1
        else:
            out[p], out[p + 1], out[p + 2] = 0xDC, (m >> 8) & 0xFF, m & 0xFF
            p += 3
        for q in range(m):
            p = _put(out, p, names, name_off, nbrs[i, q])
        p = _put(out, p, pieces, piece_off, 12)
        p = _f32(out, p, cost[j], f4, t4)
        p = _put(out, p, pieces, piece_off, 13)
        p = _put(out, p, cmds, cmd_off, j)
        p = _put(out, p, pieces, piece_off, 14)
        p = _uint(out, p, counts[j, 0])
        p = _put(out, p, pieces, piece_off, 15)
        p = _uint(out, p, counts[j, 1])
        p = _put(out, p, pieces, piece_off, 16)
        p = _put(out, p, pieces, piece_off, _G0 + ist[i, tk.I_GOAL])
        p = _put(out, p, pieces, piece_off, 17)
        # the health: late, lost, uncertainty_m, speed, lateness_ms, impaired, [pace], [failsafe], [battery], [low]
        fl = hflags[j]
        pace, fsafe, battery = counts[j, 2], fl >> H_FAILSAFE_SHIFT, hf[j, 3]
        out[p] = 0x80 + 6 + (pace != 1) + (fsafe != 0) + (battery == battery) + ((fl & H_LOW) != 0)
        p += 1
        p = _put(out, p, pieces, piece_off, _H0)
        p = _uint(out, p, ist[i, tk.I_LATE])
        p = _put(out, p, pieces, piece_off, _H0 + 1)
        p = _uint(out, p, ist[i, tk.I_LOST])
        for q in range(3):
            p = _put(out, p, pieces, piece_off, _H0 + 2 + q)
            p = _f64(out, p, hf[j, q], f8, t8)
        p = _put(out, p, pieces, piece_off, _H0 + 5)
        out[p] = 0xC3 if fl & H_IMPAIRED else 0xC2
        p += 1
        if pace != 1:
            p = _put(out, p, pieces, piece_off, _H0 + 6)
            p = _uint(out, p, pace)
        if fsafe != 0:
            p = _put(out, p, pieces, piece_off, _H0 + 7)
            p = _put(out, p, pieces, piece_off, _F0 + fsafe - 1)
        if battery == battery:
            p = _put(out, p, pieces, piece_off, _H0 + 8)
            p = _f64(out, p, battery, f8, t8)
        if fl & H_LOW:
            p = _put(out, p, pieces, piece_off, _H0 + 9)
            out[p] = 0xC3
            p += 1
        lens[j] = p - starts[j]


def pack_states(
    rows: np.ndarray,
    seq: np.ndarray,
    t_s: float,
    kin: np.ndarray,
    ist: np.ndarray,
    cost: Sequence[float],
    nbrs: np.ndarray,
    ids: tuple[np.ndarray, np.ndarray],
    names: tuple[np.ndarray, np.ndarray],
    cmds: Sequence[bytes],
    counts: np.ndarray,
    health: np.ndarray,
    hflags: np.ndarray,
) -> list[bytes | None]:
    """The payload of each agent in `rows` (None: pack it the usual way); the seq of each packed one goes up by one.

    `kin`: each one's row of `wire_kinematics`; `cost`: each one's cost already in single range;
    `ids`, `names`: the batch's agents' and the peers' packed names (`packed_table`); `cmds`: each
    one's packed cmd_id; `counts`: each one's (rejected, deadline misses, pace); `health`: its
    (uncertainty_m, speed, lateness_ms, battery or NaN) as the health carries them; `hflags`:
    H_IMPAIRED, H_LOW and its failsafe (FAILSAFES' index + 1) << H_FAILSAFE_SHIFT.
    """
    n = len(rows)
    if n == 0:
        return []
    nnb = ist[rows, tk.I_NNB]
    room = 480 + 40 * nnb + np.array([len(c) for c in cmds], dtype=np.int64)
    starts = np.zeros(n, dtype=np.int64)
    starts[1:] = np.cumsum(room)[:-1]
    out = np.empty(int(room.sum()), dtype=np.uint8)
    lens = np.zeros(n, dtype=np.int64)
    cmd_buf, cmd_off = packed_table(cmds)
    _pack_all(rows, seq, t_s, kin, ist, np.asarray(cost, dtype=np.float64), nbrs, ids[0], ids[1], names[0], names[1],
              cmd_buf, cmd_off, counts, health, hflags, PIECES, PIECE_OFF, out, starts, lens)  # fmt: skip
    data = out.tobytes()
    return [None if ln < 0 else data[s : s + ln] for s, ln in zip(starts.tolist(), lens.tolist(), strict=True)]
