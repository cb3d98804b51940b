"""The obstacles' geometry as numba kernels: an agent's distance to a surface, and the point it senses.

An obstacle is one row of a (M, 6) float64 array: kind (0 a circle, 1 a wall), the centre (circle)
or the ends a and b of the centre line (wall), and the radius (a wall's half thickness). The
kernels are the one implementation of the geometry: `swarm.world.obstacles` calls them for one
obstacle, the agents' compiled plan for every sensed one.
"""

from __future__ import annotations

import numpy as np

from swarm.kernels import njit

O_KIND, O_AX, O_AY, O_BX, O_BY, O_R = 0, 1, 2, 3, 4, 5
CIRCLE, SEGMENT = 0.0, 1.0
ON_AXIS_M = 1e-9  # closer than this to the centre or centre line counts as on it


@njit(cache=True, nogil=True)
def nearest_on_axis(o: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """The nearest point to (x, y) of obstacle row `o`'s centre (circle) or centre line (wall)."""
    if o[O_KIND] == CIRCLE:
        return o[O_AX], o[O_AY]
    ax, ay = o[O_AX], o[O_AY]
    dx, dy = o[O_BX] - ax, o[O_BY] - ay
    den = dx * dx + dy * dy
    s = 0.0 if den == 0.0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / den))
    return ax + s * dx, ay + s * dy


@njit(cache=True, nogil=True)
def edge_distance(o: np.ndarray, x: float, y: float) -> float:
    """Distance from (x, y) to obstacle row `o`'s surface; negative inside it."""
    px, py = nearest_on_axis(o, x, y)
    return np.hypot(x - px, y - py) - o[O_R]


@njit(cache=True, nogil=True)
def surface_point(o: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """The nearest point of obstacle row `o`'s surface to (x, y) (its x_obs_k in the paper's cost).

    On the axis (within rounding: the projection onto a wall is off by ulps) any direction away from
    it reaches a circle's surface, but along a wall it would not, so a wall's point is taken across it.
    """
    px, py = nearest_on_axis(o, x, y)
    d = np.hypot(x - px, y - py)
    if d < ON_AXIS_M:
        ux, uy = 1.0, 0.0
        if o[O_KIND] == SEGMENT:
            dx, dy = o[O_BX] - o[O_AX], o[O_BY] - o[O_AY]
            length = np.hypot(dx, dy)
            if length > 0.0:
                ux, uy = -dy / length, dx / length
        return px + o[O_R] * ux, py + o[O_R] * uy
    k = o[O_R] / d
    return px + k * (x - px), py + k * (y - py)


@njit(cache=True, nogil=True)
def sensed_points(obs: np.ndarray, n_obs: int, x: float, y: float, d_obs_m: float, out: np.ndarray) -> int:
    """Surface points of the obstacles whose edge is within `d_obs_m` of (x, y), into `out` (>= n_obs, 2); how many."""
    m = 0
    for k in range(n_obs):
        if edge_distance(obs[k], x, y) <= d_obs_m:
            px, py = surface_point(obs[k], x, y)
            out[m, 0] = px
            out[m, 1] = py
            m += 1
    return m


@njit(cache=True, nogil=True)
def min_clearance(obs: np.ndarray, n_obs: int, x: float, y: float) -> float:
    """Edge distance from (x, y) to the nearest obstacle (inf with none)."""
    best = np.inf
    for k in range(n_obs):
        best = min(best, edge_distance(obs[k], x, y))
    return best
