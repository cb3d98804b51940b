"""Layout of the 13-element state vector, and named views over it.

Kernels index the state with the integer offsets (numba folds them as compile-time constants);
Python code uses the slices or a ``StateView``. Keeping both here means one place defines the
layout that sim/dynamics.py, sim/controller.py and their callers all share (docs/paper.md eq. 10):

    x = [p (3, world, m), v (3, world, m/s), q (4, wxyz, unit, body->world), omega (3, body, rad/s)]
"""

from __future__ import annotations

import numpy as np

# Integer offsets (usable inside numba kernels).
PX, PY, PZ = 0, 1, 2
VX, VY, VZ = 3, 4, 5
QW, QX, QY, QZ = 6, 7, 8, 9
WX, WY, WZ = 10, 11, 12
N_STATE = 13

# Slices (Python side).
POS = slice(PX, PZ + 1)
VEL = slice(VX, VZ + 1)
QUAT = slice(QW, QZ + 1)
OMEGA = slice(WX, WZ + 1)


def make_state(
    pos_w: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    vel_w: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    yaw_rad: float = 0.0,
    omega_b: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Return a new state (13,) float64: level attitude rotated by ``yaw_rad`` about world z."""
    x = np.zeros(N_STATE, dtype=np.float64)
    x[POS] = pos_w
    x[VEL] = vel_w
    x[QW] = np.cos(0.5 * yaw_rad)
    x[QZ] = np.sin(0.5 * yaw_rad)
    x[OMEGA] = omega_b
    return x


class StateView:
    """Named, writable views over one state buffer (13,) float64; no copy is made."""

    __slots__ = ("_x",)

    def __init__(self, x: np.ndarray) -> None:
        """Wrap ``x`` (13,) float64; raises ValueError on another shape or dtype."""
        if x.shape != (N_STATE,) or x.dtype != np.float64:
            raise ValueError(f"x must be a (13,) float64 array, got {x.shape} {x.dtype}")
        self._x = x

    @property
    def buffer(self) -> np.ndarray:
        """The wrapped state (13,)."""
        return self._x

    @property
    def pos_w(self) -> np.ndarray:
        """Position (3,) m, world frame (view)."""
        return self._x[POS]

    @property
    def vel_w(self) -> np.ndarray:
        """Velocity (3,) m/s, world frame (view)."""
        return self._x[VEL]

    @property
    def quat_wxyz(self) -> np.ndarray:
        """Attitude quaternion (4,) wxyz, body to world (view)."""
        return self._x[QUAT]

    @property
    def omega_b(self) -> np.ndarray:
        """Angular velocity (3,) rad/s, body frame (view)."""
        return self._x[OMEGA]
