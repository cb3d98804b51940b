"""The world's obstacles as an agent knows them, and what it senses of them (docs/contract.md section 5).

An agent keeps every obstacle it heard (circles and walls) in a small map keyed by obstacle id and,
at each plan, turns the ones within ``d_obs`` into points for the paper's cost: for each sensed
obstacle the nearest point of its *surface*, so that ``||x_obs - x||`` is the edge distance
(``||centre_point - x|| - radius_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg

Obstacle = CircleObstacleMsg | SegmentObstacleMsg
_ON_AXIS_M = 1e-9  # closer than this to the centre or centre line counts as on it


def _nearest_on_axis(obs: Obstacle, x: float, y: float) -> tuple[float, float]:
    """The nearest point to (x, y) of the obstacle's centre (circle) or centre line (wall)."""
    if isinstance(obs, CircleObstacleMsg):
        return obs.centre_m
    (ax, ay), (bx, by) = obs.a_m, obs.b_m
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    s = 0.0 if den == 0.0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / den))
    return ax + s * dx, ay + s * dy


def edge_distance(obs: Obstacle, x: float, y: float) -> float:
    """Distance from (x, y) to the obstacle's surface; negative inside it."""
    px, py = _nearest_on_axis(obs, x, y)
    return math.hypot(x - px, y - py) - obs.radius_m


def surface_point(obs: Obstacle, x: float, y: float) -> tuple[float, float]:
    """The nearest point of the obstacle's surface to (x, y) (its x_obs_k in the paper's cost)."""
    px, py = _nearest_on_axis(obs, x, y)
    d = math.hypot(x - px, y - py)
    # On the axis (within rounding: the projection onto a wall is off by ulps): any direction away from it
    # reaches a circle's surface, but along a wall it would not, so a wall's point is taken across it.
    if d < _ON_AXIS_M:
        ux, uy = 1.0, 0.0
        if isinstance(obs, SegmentObstacleMsg):
            dx, dy = obs.b_m[0] - obs.a_m[0], obs.b_m[1] - obs.a_m[1]
            length = math.hypot(dx, dy)
            if length > 0.0:
                ux, uy = -dy / length, dx / length  # across the wall
        return px + obs.radius_m * ux, py + obs.radius_m * uy
    k = obs.radius_m / d
    return px + k * (x - px), py + k * (y - py)


@dataclass
class ObstacleMap:
    """Obstacles heard on ``swarm/<fleet>/obstacle/<oid>``; a put replaces, a delete removes."""

    items: dict[str, Obstacle] = field(default_factory=dict)

    def put(self, oid: str, obs: Obstacle) -> None:
        """Keep `obs` as obstacle `oid` (replacing what it was)."""
        self.items[oid] = obs

    def delete(self, oid: str) -> None:
        """Forget obstacle `oid` (nothing if unknown)."""
        self.items.pop(oid, None)

    def sensed_points(self, x: float, y: float, d_obs_m: float) -> np.ndarray:  # (m, 2) float64
        """Surface points of the obstacles whose edge is within `d_obs_m` of (x, y)."""
        if not self.items:  # the common case, planned with at every tick
            return np.empty((0, 2))
        pts = [surface_point(o, x, y) for o in self.items.values() if edge_distance(o, x, y) <= d_obs_m]
        return np.array(pts, dtype=np.float64).reshape(-1, 2)

    def min_clearance(self, x: float, y: float) -> float:
        """Edge distance to the nearest obstacle (inf with none)."""
        return min((edge_distance(o, x, y) for o in self.items.values()), default=math.inf)
