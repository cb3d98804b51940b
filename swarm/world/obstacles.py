"""The world's obstacles as an agent knows them, and what it senses of them (docs/contract.md, "Obstacles").

An agent keeps every obstacle it heard (circles and walls) in a small map keyed by obstacle id and,
at each plan, turns the ones within ``d_obs`` into points for the paper's cost: for each sensed
obstacle the nearest point of its *surface*, so that ``||x_obs - x||`` is the edge distance
(``||centre_point - x|| - radius_m``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg
from swarm.world import obstacle_kernels as _k
from swarm.world.obstacle_kernels import CIRCLE, SEGMENT

Obstacle = CircleObstacleMsg | SegmentObstacleMsg


def edge_distance(obs: Obstacle, x: float, y: float) -> float:
    """Distance from (x, y) to the obstacle's surface; negative inside it."""
    return float(_k.edge_distance(np.array(obstacle_row(obs)), x, y))


def surface_point(obs: Obstacle, x: float, y: float) -> tuple[float, float]:
    """The nearest point of the obstacle's surface to (x, y) (its x_obs_k in the paper's cost)."""
    px, py = _k.surface_point(np.array(obstacle_row(obs)), x, y)
    return float(px), float(py)


def obstacle_row(obs: Obstacle) -> list[float]:
    """The obstacle as a row of `swarm.world.obstacle_kernels` (kind, a or centre, b, radius)."""
    if isinstance(obs, CircleObstacleMsg):
        return [CIRCLE, obs.centre_m[0], obs.centre_m[1], 0.0, 0.0, obs.radius_m]
    return [SEGMENT, obs.a_m[0], obs.a_m[1], obs.b_m[0], obs.b_m[1], obs.radius_m]


MAX_OBSTACLES = 1000  # the default bound of a map (AgentConfig.max_obstacles): real worlds hold hundreds


@dataclass
class ObstacleMap:
    """Obstacles heard on ``swarm/<fleet>/obstacle/<oid>``; a put replaces, a delete removes.

    The map holds at most `limit` obstacles: each costs memory and, at every plan, a row the
    kernels read, so whoever may put obstacles (anyone, on a fleet without keys) must not be able
    to grow it without bound. A put of a new id into a full map is refused (`put` returns False);
    a put that replaces a known id always passes.
    """

    items: dict[str, Obstacle] = field(default_factory=dict)
    limit: int = MAX_OBSTACLES
    _rows: np.ndarray | None = field(default=None, repr=False)

    def put(self, oid: str, obs: Obstacle) -> bool:
        """Keep `obs` as obstacle `oid` (replacing what it was); False, and nothing kept, if the map is full."""
        if oid not in self.items and len(self.items) >= self.limit:
            return False
        self.items[oid] = obs
        self._rows = None
        return True

    def delete(self, oid: str) -> None:
        """Forget obstacle `oid` (nothing if unknown)."""
        self.items.pop(oid, None)
        self._rows = None

    def arrays(self) -> tuple[np.ndarray, int]:
        """The obstacles as (M, 6) rows for the kernels, in the map's order, and how many."""
        if self._rows is None:
            rows = [obstacle_row(o) for o in self.items.values()] or [[0.0] * 6]
            self._rows = np.array(rows, dtype=np.float64)
        return self._rows, len(self.items)

    def sensed_points(self, x: float, y: float, d_obs_m: float) -> np.ndarray:  # (m, 2) float64
        """Surface points of the obstacles whose edge is within `d_obs_m` of (x, y)."""
        rows, n = self.arrays()
        out = np.empty((max(n, 1), 2))
        return out[: _k.sensed_points(rows, n, x, y, d_obs_m, out)]

    def min_clearance(self, x: float, y: float) -> float:
        """Edge distance to the nearest obstacle (inf with none)."""
        rows, n = self.arrays()
        return float(_k.min_clearance(rows, n, x, y))
