"""State payloads straight into rows, many in one compiled call: no msgpack objects, no model per state.

A host of many agents hears thousands of states a second from other hosts. Decoding each into a
`StateMsg` (msgpack's objects, then the model's checks) cost about 12 us, for the few numbers the
neighbour tables take of it (`agents.inbox.state_row`). `scan_states` reads a batch of payloads as
the msgpack map the contract defines (docs/contract.md, "State"), checks every rule the model
checks (types, finite values, ranges, names, literals, required fields, the size bound, nothing
after the map), and writes each one's row, seq, and where its id and cmd_id are in the payload.

It vouches only for the forms it knows: a map of string keys whose numbers are msgpack floats and
unsigned integers, ASCII strings, no unknown or repeated key, a health without failsafe, vehicle
link or vehicle error, and no refusal (what this code packs, `swarm.wire.messages.pack_state`,
almost always is). Anything else -- another encoding of the same state, a rare field, or a bad
payload -- is left to the model (`swarm.wire.messages.parse_state`), which says whether it is good
and, if not, why. So a payload the scan takes is one the model takes, with the same values
(tests/unit/test_state_scan.py checks it over random and mutated payloads, both ways).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from agents import tick as tk
from agents.inbox import NR, R_GR, R_GX, R_GY, R_LANDED, R_LAT, R_PX, R_T, R_VX, R_X, R_Y
from agents.rules import GOAL_NAMES
from swarm.kernels import njit
from swarm.wire.messages import MAX_COORD_M, MAX_PAYLOAD_B, MAX_SPEED_MPS

TOP = ("v", "id", "seq", "t_s", "pos_m", "vel_mps", "quat_wxyz", "ref_m", "target_m", "radius_m", "mode",
       "neighbours", "cost", "cmd_id", "rejected", "deadline_misses", "goal_status", "health")  # fmt: skip
HEALTH = ("late", "lost", "uncertainty_m", "speed", "lateness_ms", "impaired", "pace", "failsafe", "vehicle_link",
          "telemetry_age_ms", "battery", "vehicle_error", "battery_low")  # fmt: skip
MODES = tk.MODE_NAMES
GOALS = GOAL_NAMES
REQUIRED = (1 << 16) - 1  # v .. deadline_misses: goal_status and health may be left out
CMD_ID_MAX = 64
PACE_MAX = 500
_LITTLE = sys.byteorder == "little"

# scan_states' spans: where a payload's id and cmd_id are (from its start; cmd_id's start -1: none)
S_ID, S_ID_N, S_CMD, S_CMD_N = 0, 1, 2, 3


def packed_table(items: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Byte strings as one buffer and their offsets (item k is buf[off[k]:off[k+1]])."""
    off = np.zeros(len(items) + 1, dtype=np.int64)
    off[1:] = np.cumsum([len(b) for b in items])
    return np.frombuffer(b"".join(items), dtype=np.uint8).copy(), off


# one table of every name: the top-level keys, the health's, the modes, the goal statuses
_NAMES, _NOFFS = packed_table([n.encode("ascii") for n in (*TOP, *HEALTH, *MODES, *GOALS)])
_H0 = len(TOP)
_M0 = _H0 + len(HEALTH)
_G0 = _M0 + len(MODES)
_G1 = _G0 + len(GOALS)


@njit(cache=True, nogil=True)
def _which(buf: np.ndarray, s: int, n: int, names: np.ndarray, noffs: np.ndarray, lo: int, hi: int, hint: int) -> int:
    """The index in [lo, hi) of the name whose bytes are buf[s:s+n] (the hint tried first); -1 if none."""
    for t in range(hi - lo):
        j = lo + (hint - lo + t) % (hi - lo)
        a = noffs[j]
        if noffs[j + 1] - a != n:
            continue
        same = True
        for q in range(n):
            if buf[s + q] != names[a + q]:
                same = False
                break
        if same:
            return j
    return -1


@njit(cache=True, nogil=True)
def _str(buf: np.ndarray, p: int, e: int) -> tuple[int, int]:
    """(start, length) of the msgpack string at p; start -1 if there is none that ends by e."""
    if p >= e:
        return -1, 0
    b = np.int64(buf[p])
    if 0xA0 <= b <= 0xBF:
        s, n = p + 1, b & 0x1F
    elif b == 0xD9 and p + 1 < e:
        s, n = p + 2, np.int64(buf[p + 1])
    elif b == 0xDA and p + 2 < e:
        s, n = p + 3, (np.int64(buf[p + 1]) << 8) | np.int64(buf[p + 2])
    else:
        return -1, 0
    if s + n > e:
        return -1, 0
    return s, n


@njit(cache=True, nogil=True)
def _count(buf: np.ndarray, p: int, e: int, fix: int, long: int) -> tuple[int, int]:
    """(entries, next) of the map or array header at p, fix form (`fix` + n) or 16-bit (`long`); next -1: none."""
    if p >= e:
        return 0, -1
    b = np.int64(buf[p])
    if fix <= b <= fix + 0x0F:
        return b & 0x0F, p + 1
    if b == long and p + 3 <= e:
        return (np.int64(buf[p + 1]) << 8) | np.int64(buf[p + 2]), p + 3
    return 0, -1


@njit(cache=True, nogil=True)
def _uint(buf: np.ndarray, p: int, e: int) -> tuple[int, int]:
    """(value, next) of the msgpack unsigned integer at p that fits a signed 64-bit one; next -1 if none."""
    if p >= e:
        return 0, -1
    b = np.int64(buf[p])
    if b <= 0x7F:
        return b, p + 1
    n = 1 if b == 0xCC else 2 if b == 0xCD else 4 if b == 0xCE else 8 if b == 0xCF else 0
    if n == 0 or p + 1 + n > e or (n == 8 and buf[p + 1] >= 0x80):
        return 0, -1
    v = 0
    for q in range(n):
        v = (v << 8) | np.int64(buf[p + 1 + q])
    return v, p + 1 + n


@njit(cache=True, nogil=True)
def _float(
    buf: np.ndarray, p: int, e: int, t4: np.ndarray, f4: np.ndarray, t8: np.ndarray, f8: np.ndarray
) -> tuple[float, int]:  # noqa: E501
    """(value, next) of the msgpack float (32 or 64 bits) at p; next -1 if none."""
    if p >= e:
        return 0.0, -1
    b = buf[p]
    if b == 0xCA and p + 5 <= e:
        for q in range(4):
            t4[q] = buf[p + 4 - q] if _LITTLE else buf[p + 1 + q]
        return float(f4[0]), p + 5
    if b == 0xCB and p + 9 <= e:
        for q in range(8):
            t8[q] = buf[p + 8 - q] if _LITTLE else buf[p + 1 + q]
        return f8[0], p + 9
    return 0.0, -1


@njit(cache=True, nogil=True)
def _name_ok(buf: np.ndarray, s: int, n: int) -> bool:
    """An agent id: [a-z0-9][a-z0-9_-]{0,31} (swarm.wire.keys.NAME_RE)."""
    if n < 1 or n > 32:
        return False
    for q in range(n):
        c = buf[s + q]
        if not ((97 <= c <= 122) or (48 <= c <= 57) or (q > 0 and (c == 95 or c == 45))):
            return False
    return True


@njit(cache=True, nogil=True)
def _finite(x: float) -> bool:
    return x == x and x != np.inf and x != -np.inf


@njit(cache=True, nogil=True)
def _vec(buf: np.ndarray, p: int, e: int, n: int, bound: float, out: np.ndarray, t4: np.ndarray, f4: np.ndarray,
         t8: np.ndarray, f8: np.ndarray) -> int:  # fmt: skip
    """The n finite floats within +-bound (bound < 0: any) of the fixarray at p into out[:n]; next, or -1."""
    if p >= e or buf[p] != 0x90 + n:
        return -1
    p += 1
    for q in range(n):
        x, p = _float(buf, p, e, t4, f4, t8, f8)
        if p < 0 or not _finite(x) or (bound >= 0.0 and abs(x) > bound):
            return -1
        out[q] = x
    return p


@njit(cache=True, nogil=True)
def _health(buf: np.ndarray, p: int, e: int, names: np.ndarray, noffs: np.ndarray, t4: np.ndarray, f4: np.ndarray,
            t8: np.ndarray, f8: np.ndarray) -> tuple[float, int]:  # fmt: skip
    """(lateness the receiver adds in ms, next) of the health map at p (nil: 0); next -1 if the scan cannot vouch."""
    if p >= e:
        return 0.0, -1
    b = np.int64(buf[p])
    if b == 0xC0:
        return 0.0, p + 1
    if not 0x80 <= b <= 0x8F:
        return 0.0, -1
    p += 1
    late_ms, age_ms, seen, hint = 0.0, 0.0, 0, _H0
    for _ in range(b & 0x0F):
        ks, kn = _str(buf, p, e)
        if ks < 0:
            return 0.0, -1
        j = _which(buf, ks, kn, names, noffs, _H0, _M0, hint)
        if j < 0 or seen & (1 << (j - _H0)):
            return 0.0, -1
        seen |= 1 << (j - _H0)
        hint = j + 1 if j + 1 < _M0 else _H0
        p = ks + kn
        f = j - _H0
        if f == 0 or f == 1:  # late, lost
            _v, p = _uint(buf, p, e)
        elif f == 6:  # pace
            v, p = _uint(buf, p, e)
            if p >= 0 and not 1 <= v <= PACE_MAX:
                return 0.0, -1
        elif f == 5 or f == 12:  # impaired, battery_low
            if p >= e or not (buf[p] == 0xC2 or buf[p] == 0xC3):
                return 0.0, -1
            p += 1
        elif f == 7 or f == 8 or f == 11:  # failsafe, vehicle_link, vehicle_error: none, or the model decides
            if p >= e or buf[p] != 0xC0:
                return 0.0, -1
            p += 1
        else:  # uncertainty_m, speed, lateness_ms; telemetry_age_ms and battery may be nil
            if (f == 9 or f == 10) and p < e and buf[p] == 0xC0:
                p += 1
                continue
            x, p = _float(buf, p, e, t4, f4, t8, f8)
            if p < 0 or not _finite(x) or x < 0.0 or ((f == 3 or f == 10) and x > 1.0):
                return 0.0, -1
            if f == 4:
                late_ms = x
            elif f == 9:
                age_ms = x
        if p < 0:
            return 0.0, -1
    return late_ms + age_ms, p


@njit(cache=True, nogil=True)
def _scan(buf: np.ndarray, s: int, e: int, names: np.ndarray, noffs: np.ndarray, row: np.ndarray, span: np.ndarray,
          t4: np.ndarray, f4: np.ndarray, t8: np.ndarray, f8: np.ndarray, tmp: np.ndarray) -> int:  # fmt: skip
    """Scan the payload buf[s:e] into row and span; its seq, or -1 if the scan cannot vouch for it."""
    if e - s > MAX_PAYLOAD_B or s >= e:
        return -1
    n, p = _count(buf, s, e, 0x80, 0xDE)
    if p < 0:
        return -1
    seen, hint, seq = 0, 0, -1
    has_tgt, radius, landed, late_ms = False, 0.0, False, 0.0
    tx = ty = 0.0
    span[S_CMD], span[S_CMD_N] = -1, 0
    for _ in range(n):
        ks, kn = _str(buf, p, e)
        if ks < 0:
            return -1
        j = _which(buf, ks, kn, names, noffs, 0, _H0, hint)
        if j < 0 or seen & (1 << j):
            return -1
        seen |= 1 << j
        hint = j + 1 if j + 1 < _H0 else 0
        p = ks + kn
        if p >= e:
            return -1
        if j == 0:  # v: the integer 1
            if buf[p] != 0x01:
                return -1
            p += 1
        elif j == 1 or j == 10 or j == 16:  # id, mode, goal_status
            vs, vn = _str(buf, p, e)
            if vs < 0:
                return -1
            if j == 1:
                if not _name_ok(buf, vs, vn):
                    return -1
                span[S_ID], span[S_ID_N] = vs - s, vn
            else:
                lo, hi = (_M0, _G0) if j == 10 else (_G0, _G1)
                k = _which(buf, vs, vn, names, noffs, lo, hi, lo)
                if k < 0:
                    return -1
                if j == 10:
                    landed = k == _M0
            p = vs + vn
        elif j == 2:  # seq
            seq, p = _uint(buf, p, e)
        elif j == 14 or j == 15:  # rejected, deadline_misses
            _v, p = _uint(buf, p, e)
        elif j == 3 or j == 9 or j == 12:  # t_s, radius_m, cost
            x, p = _float(buf, p, e, t4, f4, t8, f8)
            if p < 0 or not _finite(x) or (j == 9 and not 0.0 <= x <= MAX_COORD_M):
                return -1
            if j == 3:
                row[R_T] = x
            elif j == 9:
                radius = x
        elif j == 4 or j == 5:  # pos_m, vel_mps
            p = _vec(buf, p, e, 3, MAX_COORD_M if j == 4 else MAX_SPEED_MPS, tmp, t4, f4, t8, f8)
            off = R_PX if j == 4 else R_VX
            row[off], row[off + 1], row[off + 2] = tmp[0], tmp[1], tmp[2]
        elif j == 6:  # quat_wxyz
            p = _vec(buf, p, e, 4, -1.0, tmp, t4, f4, t8, f8)
        elif j == 7 or j == 8:  # ref_m, target_m (nil: none)
            if j == 8 and buf[p] == 0xC0:
                p += 1
            else:
                p = _vec(buf, p, e, 3, MAX_COORD_M, tmp, t4, f4, t8, f8)
                if j == 8:
                    has_tgt, tx, ty = True, tmp[0], tmp[1]
        elif j == 11:  # neighbours
            m, p = _count(buf, p, e, 0x90, 0xDC)
            if p < 0:
                return -1
            for _k in range(m):
                vs, vn = _str(buf, p, e)
                if vs < 0 or not _name_ok(buf, vs, vn):
                    return -1
                p = vs + vn
        elif j == 13:  # cmd_id: nil, or 1 to 64 ASCII characters
            if buf[p] == 0xC0:
                p += 1
            else:
                vs, vn = _str(buf, p, e)
                if vs < 0 or not 1 <= vn <= CMD_ID_MAX:
                    return -1
                for q in range(vn):
                    if buf[vs + q] >= 0x80:
                        return -1
                span[S_CMD], span[S_CMD_N] = vs - s, vn
                p = vs + vn
        else:  # health
            late_ms, p = _health(buf, p, e, names, noffs, t4, f4, t8, f8)
        if p < 0:
            return -1
    if p != e or (seen & REQUIRED) != REQUIRED:
        return -1
    row[R_X], row[R_Y] = row[R_PX], row[R_PX + 1]
    row[R_GX] = tx if has_tgt else np.nan
    row[R_GY] = ty if has_tgt else np.nan
    row[R_GR] = radius if has_tgt else np.nan
    row[R_LANDED] = 1.0 if landed else 0.0
    row[R_LAT] = late_ms
    return seq


@njit(cache=True, nogil=True)
def _scan_all(buf: np.ndarray, offs: np.ndarray, names: np.ndarray, noffs: np.ndarray, rows: np.ndarray,
              spans: np.ndarray, seqs: np.ndarray) -> None:  # fmt: skip
    t4 = np.zeros(4, dtype=np.uint8)
    t8 = np.zeros(8, dtype=np.uint8)
    f4, f8 = t4.view(np.float32), t8.view(np.float64)
    tmp = np.zeros(4)
    for i in range(len(offs) - 1):
        seqs[i] = _scan(buf, offs[i], offs[i + 1], names, noffs, rows[i], spans[i], t4, f4, t8, f8, tmp)


def scan_states(payloads: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scan every payload: (rows (n, NR), seqs (n,), spans (n, 4)); a seq of -1: leave that payload to the model.

    A row is `agents.inbox.state_row` of the state the model would decode; spans[i] holds where its
    id and cmd_id are (`S_*`, from the payload's start; a cmd_id start of -1: none).
    """
    n = len(payloads)
    rows = np.full((n, NR), np.nan)
    spans = np.zeros((n, 4), dtype=np.int64)
    seqs = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return rows, seqs, spans
    offs = np.zeros(n + 1, dtype=np.int64)
    offs[1:] = np.cumsum([len(p) for p in payloads])
    buf = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    if len(buf) == 0:
        return rows, seqs, spans
    _scan_all(buf, offs, _NAMES, _NOFFS, rows, spans, seqs)
    return rows, seqs, spans
