"""The seam between an agent and what it flies: a `Vehicle` protocol that `sim.Quadrotor` satisfies."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Vehicle(Protocol):
    """A vehicle that tracks a position reference; the simulated quadrotor, or one day a real one."""

    @property
    def pos_w(self) -> np.ndarray:
        """(3,) float64: position in the world frame [m]."""
        ...

    @property
    def vel_w(self) -> np.ndarray:
        """(3,) float64: velocity in the world frame [m/s]."""
        ...

    @property
    def quat_wxyz(self) -> np.ndarray:
        """(4,) float64: attitude as a unit quaternion (w, x, y, z)."""
        ...

    def reset(self, pos_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Put the vehicle at rest at `pos_w`, motors off."""

    def step(self, ref_pos_w: np.ndarray, duration_s: float, motors_on: bool = True) -> None:
        """Track the (3,) position reference `ref_pos_w` for `duration_s` (resting on the ground with motors off)."""

    def push(self, dpos_m: tuple[float, ...] = (0.0, 0.0, 0.0), dvel_mps: tuple[float, ...] = (0.0, 0.0, 0.0)) -> None:
        """Disturb the vehicle at once: add `dpos_m` to its position and `dvel_mps` to its velocity."""
