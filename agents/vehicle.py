"""The seam between an agent and what it flies: a `Vehicle` protocol that `sim.Quadrotor` satisfies.

The agent's loop needs only the position, velocity and attitude it reads before a tick and the
reference it hands over after (`step`). A vehicle behind an autopilot (`agents.vehicles.mavlink`)
also arms, changes modes, takes off and lands on request, and may refuse: each request returns a
`Future` whose outcome is None (granted) or a `VehicleRefused` with the autopilot's reason. Its
telemetry arrives on its own time, so the properties are the latest it reported and `health` says
how old that is, whether the link is up and how full the battery. The simulated quadrotor grants
every request at once (`sim.ready.AlwaysReady`), so the loop and the planner treat both alike.
"""

from __future__ import annotations

from concurrent.futures import Future
from typing import Protocol

import numpy as np

from sim.ready import VehicleHealth

__all__ = ["Vehicle", "VehicleHealth", "VehicleRefused"]


class VehicleRefused(RuntimeError):
    """The vehicle refused a request (or never answered it): what was asked and the autopilot's reason."""

    def __init__(self, request: str, reason: str) -> None:
        """`request`: what was asked ("arm", "offboard", "push", ...); `reason`: the autopilot's words, or ours."""
        super().__init__(f"{request} refused: {reason}")
        self.request, self.reason = request, reason


class Vehicle(Protocol):
    """A vehicle that tracks a position reference; the simulated quadrotor, or a real one behind an autopilot."""

    @property
    def pos_w(self) -> np.ndarray:
        """(3,) float64: position in the world frame [m] (the latest the vehicle reported)."""
        ...

    @property
    def vel_w(self) -> np.ndarray:
        """(3,) float64: velocity in the world frame [m/s]."""
        ...

    @property
    def quat_wxyz(self) -> np.ndarray:
        """(4,) float64: attitude as a unit quaternion (w, x, y, z), body FLU to the world frame."""
        ...

    def reset(self, pos_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Put the vehicle at rest at `pos_w`, motors off (a real vehicle is where it is: it ignores this)."""

    def step(self, ref_pos_w: np.ndarray, duration_s: float, motors_on: bool = True) -> None:
        """Track the (3,) position reference `ref_pos_w` for `duration_s` (resting on the ground with motors off).

        A simulated vehicle flies the period now; a real one takes the reference as its latest and
        returns at once, its own threads keeping the autopilot fed.
        """

    def push(self, dpos_m: tuple[float, ...] = (0.0, 0.0, 0.0), dvel_mps: tuple[float, ...] = (0.0, 0.0, 0.0)) -> None:
        """Disturb the vehicle at once: add `dpos_m` to its position and `dvel_mps` to its velocity.

        Raises VehicleRefused where a disturbance cannot be applied (a real vehicle).
        """

    def health(self) -> VehicleHealth:
        """The link, the age of the latest telemetry, the battery, armed, the mode and the refusal in force."""
        ...

    def arm(self) -> Future[None]:
        """Ask to arm; the outcome is None, or VehicleRefused with the autopilot's reason."""
        ...

    def disarm(self) -> Future[None]:
        """Ask to disarm."""
        ...

    def set_mode(self, mode: str) -> Future[None]:
        """Ask for a mode by the project's name of it: "offboard" (PX4 Offboard, ArduPilot GUIDED) or "hold"."""
        ...

    def takeoff(self, z_m: float) -> Future[None]:
        """Ask to take off to `z_m` in the world frame [m]."""
        ...

    def land(self) -> Future[None]:
        """Ask to land where the vehicle is."""
        ...

    def hold(self) -> Future[None]:
        """Ask to hold where the vehicle is."""
        ...

    def emergency_stop(self) -> None:
        """Stop flying at once, by the vehicle's own means (a real one: land now, or terminate the flight)."""

    def close(self) -> None:
        """Release the link and the threads (a real vehicle is left holding where it is)."""
