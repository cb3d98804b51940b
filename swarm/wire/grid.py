"""A state's kinematics on the wire: IEEE single precision on binary grids, and the packers that write them.

Positions, references, targets and the radius cross to 1/1024 m, velocities to 1/1024 m/s, the
quaternion to 1/4096 (receivers draw it, none plans with it); the cost rounded to single precision;
t_s stays double (Unix seconds need it). The error is at most half a grid step (0.49 mm, 0.49 mm/s,
1.2e-4, about 0.014 degrees of attitude) and 2^-24 of the cost. On the wire's ranges every grid
value is exact in single precision, so decoding gives the grid value and encoding a decoded state
again gives the same bytes. Beyond the grids (an agent's own output is not validated): a
non-finite value is packed as it is, a finite one beyond single precision's range as its largest
value (never infinity); receivers refuse what lies outside a field's range.
"""

from __future__ import annotations

import math
import threading

import msgpack

# per unit: 1024 per m (or m/s), 4096 per unit of the quaternion (the module's docstring)
STATE_GRID: dict[str, float] = {
    "pos_m": 1024.0,
    "vel_mps": 1024.0,
    "quat_wxyz": 4096.0,
    "ref_m": 1024.0,
    "target_m": 1024.0,
    "radius_m": 1024.0,
}
_SINGLE_EXACT = float(1 << 24)  # integers below this are exact in single precision


F32_MAX = 3.4028234663852886e38  # the largest finite IEEE single


def in_single_range(x: float) -> float:
    """`x`, a finite value beyond single precision's range moved to its end (never inf: receivers would refuse it)."""
    return math.copysign(F32_MAX, x) if (x > F32_MAX or x < -F32_MAX) and not math.isinf(x) else x


def on_state_grid(x: float, per_unit: float) -> float:
    """`x` to the nearest multiple of 1/per_unit (half to even), where single precision holds that exactly.

    That is while |x| * per_unit < 2^24; beyond, or not finite: `in_single_range(x)`.
    """
    y = x * per_unit
    return round(y) / per_unit if -_SINGLE_EXACT < y < _SINGLE_EXACT else in_single_range(x)


def map_header(n: int) -> bytes:
    """The header of a msgpack map of `n` entries (fixmap or map16)."""
    return bytes((0x80 | n,)) if n < 16 else b"\xde" + n.to_bytes(2, "big")


def grid3(v: tuple[float, ...] | None, per_unit: float) -> list[float] | None:
    """A vector's components on the grid of `per_unit` (None stays None)."""
    return None if v is None else [on_state_grid(x, per_unit) for x in v]



_LOCAL = threading.local()  # a msgpack Packer is not safe to share between threads


def packers() -> tuple[msgpack.Packer, msgpack.Packer]:
    """This thread's two msgpack packers: doubles, and singles (msgpack's single switch is per packer)."""
    got: tuple[msgpack.Packer, msgpack.Packer] | None = getattr(_LOCAL, "packers", None)
    if got is None:
        single = msgpack.Packer(use_bin_type=True, use_single_float=True)
        got = _LOCAL.packers = (msgpack.Packer(use_bin_type=True), single)
    return got


