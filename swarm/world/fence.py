"""The geofence: a keep-in polygon with a floor and a ceiling, as numba kernels and the agent's copy of it.

A fence is one (K + 1, 2) float64 array: row 0 holds (z_min_m, z_max_m) (z_max inf: no ceiling),
rows 1..K the polygon's vertices in order (either winding). K = 0 is no fence. The kernels are the
one implementation of the geometry: the agents' compiled plan keeps each step inside
(`clip_step`), sends an agent found outside to the nearest point inside (`nearest_inside`), and the
metrics and the operator's tools measure with `signed_distance`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm.kernels import njit
from swarm.wire.messages import FenceMsg

MARGIN_M = 0.3  # an agent's reference stays this far inside the fence; a target must be at least this far in
NO_FENCE = np.zeros((1, 2))
CLIP_STEPS = 24  # bisections of a step that would leave the fence (2^-24 of h_max: far below a micrometre)


@njit(cache=True, nogil=True)
def signed_distance(fence: np.ndarray, x: float, y: float) -> float:
    """Horizontal distance from (x, y) to the polygon's boundary: positive inside, negative outside (inf: no fence)."""
    k = fence.shape[0] - 1
    if k < 3:
        return np.inf
    inside = False
    best = np.inf
    for a in range(1, k + 1):
        b = 1 + (a % k)
        ax, ay, bx, by = fence[a, 0], fence[a, 1], fence[b, 0], fence[b, 1]
        if (ay > y) != (by > y) and x < ax + (y - ay) * (bx - ax) / (by - ay):
            inside = not inside
        dx, dy = bx - ax, by - ay
        den = dx * dx + dy * dy
        s = 0.0 if den == 0.0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / den))
        best = min(best, math.hypot(x - ax - s * dx, y - ay - s * dy))
    return best if inside else -best


@njit(cache=True, nogil=True)
def nearest_inside(fence: np.ndarray, x: float, y: float, margin_m: float, out: np.ndarray) -> None:
    """Into `out`: a point near (x, y) at least `margin_m` inside the polygon ((x, y) itself if it is).

    From the nearest boundary point, inwards: along the line from (x, y) through that point when
    (x, y) is outside, away from the boundary when it is inside, along the edge's inner normal when it
    is on it; the step grows until the point is `margin_m` inside (a narrow corner needs more than the
    margin), at most 20 times.
    """
    out[0], out[1] = x, y
    d0 = signed_distance(fence, x, y)
    if d0 >= margin_m:
        return
    k = fence.shape[0] - 1
    area = 0.0
    for a in range(1, k + 1):
        b = 1 + (a % k)
        area += fence[a, 0] * fence[b, 1] - fence[b, 0] * fence[a, 1]
    turn = 1.0 if area > 0.0 else -1.0  # counter-clockwise: the inside is on the left of each edge
    best, px, py, nx, ny = np.inf, x, y, 0.0, 0.0
    for a in range(1, k + 1):
        b = 1 + (a % k)
        ax, ay, bx, by = fence[a, 0], fence[a, 1], fence[b, 0], fence[b, 1]
        dx, dy = bx - ax, by - ay
        den = dx * dx + dy * dy
        if den == 0.0:
            continue
        s = min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / den))
        d = math.hypot(x - ax - s * dx, y - ay - s * dy)
        if d < best:
            length = math.sqrt(den)
            best, px, py, nx, ny = d, ax + s * dx, ay + s * dy, -turn * dy / length, turn * dx / length
    if best > 1e-9:  # off the boundary: inwards is along the line through the nearest boundary point
        sign = 1.0 if d0 < 0.0 else -1.0
        nx, ny = sign * (px - x) / best, sign * (py - y) / best
    step = margin_m + 1e-3
    for _ in range(20):
        out[0], out[1] = px + step * nx, py + step * ny
        if signed_distance(fence, out[0], out[1]) >= margin_m:
            return
        step *= 1.5


@njit(cache=True, nogil=True)
def clip_step(fence: np.ndarray, x: float, y: float, h: np.ndarray, margin_m: float) -> bool:
    """Shorten the step `h` (in place) so that (x, y) + h stays `margin_m` inside; whether it was shortened.

    A step from a point already closer than the margin (pushed there, or the fence moved) may not
    bring the agent any closer to the boundary than it is; moving inwards is always allowed.
    """
    if fence.shape[0] - 1 < 3:
        return False
    need = min(margin_m, signed_distance(fence, x, y))
    if signed_distance(fence, x + h[0], y + h[1]) >= need:
        return False
    lo, hi = 0.0, 1.0
    for _ in range(CLIP_STEPS):
        mid = 0.5 * (lo + hi)
        if signed_distance(fence, x + mid * h[0], y + mid * h[1]) >= need:
            lo = mid
        else:
            hi = mid
    h[0] *= lo
    h[1] *= lo
    return True


@njit(cache=True, nogil=True)
def as_walls(fence: np.ndarray, obs: np.ndarray, n_obs: int) -> np.ndarray:
    """The obstacle rows `obs[:n_obs]` and the fence's edges as walls of no thickness (a route that stays inside)."""
    k = fence.shape[0] - 1
    out = np.zeros((n_obs + k, 6))
    out[:n_obs] = obs[:n_obs]
    for a in range(1, k + 1):
        b = 1 + (a % k)
        out[n_obs + a - 1, 0] = 1.0  # a segment (obstacle_kernels.SEGMENT)
        out[n_obs + a - 1, 1], out[n_obs + a - 1, 2] = fence[a, 0], fence[a, 1]
        out[n_obs + a - 1, 3], out[n_obs + a - 1, 4] = fence[b, 0], fence[b, 1]
    return out


def fence_rows(msg: FenceMsg | None) -> np.ndarray:
    """The message as the kernels' (K + 1, 2) array (NO_FENCE for None)."""
    if msg is None:
        return NO_FENCE.copy()
    z_max = math.inf if msg.z_max_m is None else msg.z_max_m
    return np.array([(msg.z_min_m, z_max), *msg.polygon_m], dtype=np.float64)


@dataclass
class Fence:
    """The fence an agent (or a batch of them) holds: the last one put on ``swarm/<fleet>/fence``, or none."""

    msg: FenceMsg | None = None
    rows: np.ndarray = field(default_factory=lambda: NO_FENCE.copy())

    def set(self, msg: FenceMsg | None) -> None:
        """Hold `msg` (None: no fence)."""
        self.msg = msg
        self.rows = fence_rows(msg)

    def refuses(self, x: float, y: float, z: float | None = None) -> str | None:
        """Why a target at (x, y[, z]) is refused, or None when it is inside with the margin."""
        if self.msg is None:
            return None
        d = float(signed_distance(self.rows, x, y))
        if d < MARGIN_M:
            where = "outside the fence" if d < 0.0 else f"within {MARGIN_M} m of the fence"
            return f"target ({x:g}, {y:g}) is {where}"
        if z is not None and not (self.rows[0, 0] <= z <= self.rows[0, 1]):
            return f"altitude {z:g} m is outside the fence's {self.rows[0, 0]:g} to {self.rows[0, 1]:g} m"
        return None

    def clip_push(self, x: float, y: float, dx: float, dy: float) -> tuple[float, float]:
        """A push of (dx, dy) from (x, y), shortened so that it ends inside the fence's margin (or no closer)."""
        h = np.array([dx, dy], dtype=np.float64)
        clip_step(self.rows, x, y, h, MARGIN_M)
        return float(h[0]), float(h[1])
