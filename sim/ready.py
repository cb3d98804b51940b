"""What the simulated quadrotor answers to the requests an autopilot takes: it is always ready.

A real vehicle flies behind an autopilot that arms, changes modes, takes off and lands on request,
may refuse, reports its battery and can lose its link (agents/vehicle.py, the `Vehicle` protocol).
The simulated quadrotor has none of that: its agent's own modes are the whole story. `AlwaysReady`
gives it the same face at no cost: every request is granted at once, the link is always up, the
telemetry is never old and the battery always full, so the agent's loop treats both vehicles alike.
"""

from __future__ import annotations

from concurrent.futures import Future
from typing import NamedTuple


class VehicleHealth(NamedTuple):
    """How a vehicle stands: its link, the age of its telemetry, its battery and what it last refused."""

    link_ok: bool  # False: nothing heard from the autopilot for its link timeout
    telemetry_age_s: float  # since the position the vehicle reports was measured
    battery: float | None  # remaining charge, 0 to 1 (None: not reported)
    armed: bool
    mode: str  # the autopilot's mode, as it names it ("sim": the simulated vehicle)
    error: str | None = None  # the last refusal still in force, with the autopilot's reason


def granted() -> Future[None]:
    """A request's outcome that is already known: granted."""
    done: Future[None] = Future()
    done.set_result(None)
    return done


class AlwaysReady:
    """The requests of `agents.vehicle.Vehicle` for a vehicle without an autopilot: each granted at once."""

    def health(self) -> VehicleHealth:
        """Link up, telemetry of now, battery full; armed: the agent's modes decide when the motors run."""
        return VehicleHealth(True, 0.0, 1.0, True, "sim")

    def arm(self) -> Future[None]:
        """Granted: the motors run whenever the agent flies."""
        return granted()

    def disarm(self) -> Future[None]:
        """Granted: the motors stop whenever the agent has landed."""
        return granted()

    def set_mode(self, mode: str) -> Future[None]:
        """Granted: the agent's own modes are the only ones."""
        return granted()

    def takeoff(self, z_m: float) -> Future[None]:
        """Granted: the agent's takeoff ramp lifts the vehicle."""
        return granted()

    def land(self) -> Future[None]:
        """Granted: the agent's landing ramp brings the vehicle down."""
        return granted()

    def hold(self) -> Future[None]:
        """Granted: the agent holds by keeping its reference."""
        return granted()

    def emergency_stop(self) -> None:
        """Nothing at once: the agent's own emergency descent (`estop_descent_mps`) is the simulated stop."""

    def close(self) -> None:
        """Nothing to release."""
