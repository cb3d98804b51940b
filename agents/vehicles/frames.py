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
from collections.abc import Sequence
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


@dataclass(frozen=True)
class VehicleFrame:
    """One autopilot's local NED frame in the fleet's world: its origin [m] and heading [deg]."""

    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    _r: np.ndarray = field(init=False, repr=False, compare=False)  # (3, 3): NED coordinates -> world
    _cs: tuple[float, float] = field(init=False, repr=False, compare=False)  # cos h, sin h
    _q: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)  # _r as a quaternion

    def __post_init__(self) -> None:
        """Make the rotation once: its columns are north, east and down in world coordinates."""
        h = math.radians(self.heading_deg)
        c, s = math.cos(h), math.sin(h)
        r = np.array([[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, -1.0]])
        object.__setattr__(self, "_r", r)
        object.__setattr__(self, "_cs", (c, s))
        object.__setattr__(self, "_q", tuple(float(x) for x in matrix_to_quat(r)))

    # The agent turns every telemetry message and every setpoint: in plain floats, a few microseconds
    # each, where numpy's small matrix products cost ten times that.
    def ned_vector(self, v_w: Sequence[float]) -> np.ndarray:
        """A (3,) world vector (a velocity, a displacement) in NED."""
        c, s = self._cs
        x, y, z = (float(v) for v in v_w)
        return np.array((c * y - s * x, s * y + c * x, -z))

    def ned_setpoint(
        self, p_w: Sequence[float], v_w: Sequence[float]
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """A world position and velocity as NED ones, in plain floats (the link packs them 30 times a second)."""
        c, s = self._cs
        o = self.origin_m
        x, y, z = float(p_w[0]) - o[0], float(p_w[1]) - o[1], float(p_w[2]) - o[2]
        vx, vy, vz = float(v_w[0]), float(v_w[1]), float(v_w[2])
        return (c * y - s * x, s * y + c * x, -z), (c * vy - s * vx, s * vy + c * vx, -vz)

    def world_vector(self, v_ned: Sequence[float]) -> np.ndarray:
        """A (3,) NED vector in the world frame; the inverse of `ned_vector`."""
        c, s = self._cs
        n, e, d = v_ned
        return np.array((c * e - s * n, c * n + s * e, -d))

    def ned_point(self, p_w: Sequence[float]) -> np.ndarray:
        """A (3,) world position as the autopilot's local NED position."""
        o = self.origin_m
        return self.ned_vector((float(p_w[0]) - o[0], float(p_w[1]) - o[1], float(p_w[2]) - o[2]))

    def world_point(self, p_ned: Sequence[float]) -> np.ndarray:
        """A (3,) local NED position in the fleet's world; the inverse of `ned_point`."""
        c, s = self._cs
        n, e, d = p_ned
        o = self.origin_m
        return np.array((c * e - s * n + o[0], c * n + s * e + o[1], o[2] - d))

    def world_attitude(self, q_ned_frd: Sequence[float]) -> np.ndarray:
        """MAVLink's attitude (w, x, y, z; FRD body -> NED) as the fleet's (FLU body -> world), w >= 0.

        q_world_ned * q_ned_frd * q_frd_flu, the last the half turn about x (0, 1, 0, 0).
        """
        aw, ax, ay, az = self._q
        bw, bx, by, bz = q_ned_frd
        w = aw * bw - ax * bx - ay * by - az * bz  # a * b
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
        n = n if x <= 0.0 else -n  # (w, x, y, z) * (0, 1, 0, 0) = (-x, w, z, -y), its w made >= 0
        return np.array((-x / n, w / n, z / n, -y / n))
