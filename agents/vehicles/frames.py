"""Between the fleet's world frame and one autopilot's local frame: positions, velocities and attitude.

The fleet plans in one world frame, x, y horizontal and z up (ENU when x points east). Each autopilot
keeps its own local NED frame (x north, y east, z down) with its origin at its home, and its body
frame is FRD. A `VehicleFrame` is where that origin is in the fleet's world (`origin_m`) and how the
two frames are turned: `heading_deg`, the bearing of the fleet's +y axis clockwise from the
autopilot's north (0: the fleet's x is east and its y north). For a world vector (dx, dy, dz) and
heading h:

    north = dy cos h - dx sin h,   east = dy sin h + dx cos h,   down = -dz

The attitude goes through the rotation matrix: R_world_flu = R_world_ned R_ned_frd diag(1, -1, -1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method: stable near every turn)."""
    t = r[0, 0] + r[1, 1] + r[2, 2]
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return out if out[0] >= 0.0 else -out


_FRD_FLU = np.diag([1.0, -1.0, -1.0])  # FLU body coordinates -> FRD (its own inverse)


@dataclass(frozen=True)
class VehicleFrame:
    """One autopilot's local NED frame in the fleet's world: its origin [m] and heading [deg]."""

    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    _r: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 3): NED coordinates -> world

    def __post_init__(self) -> None:
        """Make the rotation once: its columns are north, east and down in world coordinates."""
        h = math.radians(self.heading_deg)
        c, s = math.cos(h), math.sin(h)
        r = np.array([[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, -1.0]])
        object.__setattr__(self, "_r", r)

    def ned_vector(self, v_w: np.ndarray) -> np.ndarray:
        """A (3,) world vector (a velocity, a displacement) in NED."""
        return self._r.T @ np.asarray(v_w, dtype=np.float64)

    def world_vector(self, v_ned: np.ndarray) -> np.ndarray:
        """A (3,) NED vector in the world frame; the inverse of `ned_vector`."""
        return self._r @ np.asarray(v_ned, dtype=np.float64)

    def ned_point(self, p_w: np.ndarray) -> np.ndarray:
        """A (3,) world position as the autopilot's local NED position."""
        return self.ned_vector(np.asarray(p_w, dtype=np.float64) - np.asarray(self.origin_m))

    def world_point(self, p_ned: np.ndarray) -> np.ndarray:
        """A (3,) local NED position in the fleet's world; the inverse of `ned_point`."""
        return self.world_vector(p_ned) + np.asarray(self.origin_m)

    def world_attitude(self, q_ned_frd: np.ndarray) -> np.ndarray:
        """MAVLink's attitude (w, x, y, z; FRD body -> NED) as the fleet's (FLU body -> world), w >= 0."""
        return matrix_to_quat(self._r @ quat_to_matrix(q_ned_frd) @ _FRD_FLU)
