"""The requests a MAVLink autopilot takes, as the `Vehicle` seam asks them: each a COMMAND_LONG with its outcome.

A mixin of `MavlinkVehicle`, which gives it `link` (the `MavlinkLink`), `frame` (the `VehicleFrame`)
and `px4` (False: ArduPilot). Each returns the `Future` of `MavlinkLink.command`: None once the
autopilot acks ACCEPTED, else `VehicleRefused` with its reason. PX4 lands by MAV_CMD_NAV_LAND,
ArduPilot by its LAND mode; PX4's takeoff altitude is AMSL, from home's altitude (GLOBAL_POSITION_INT),
ArduPilot's above home.
"""

from __future__ import annotations

import math
from concurrent.futures import Future

from agents.vehicle import VehicleRefused
from agents.vehicles.frames import VehicleFrame
from agents.vehicles.mavlink_link import MavlinkLink, ml
from agents.vehicles.modes import mode_request


class MavlinkRequests:
    """Arm, disarm, modes, takeoff, land and hold through COMMAND_LONG (see the module docstring)."""

    link: MavlinkLink
    frame: VehicleFrame
    px4: bool

    def arm(self) -> Future[None]:
        """MAV_CMD_COMPONENT_ARM_DISARM, arm."""
        return self.link.command("arm", ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self) -> Future[None]:
        """MAV_CMD_COMPONENT_ARM_DISARM, disarm (refused in the air)."""
        return self.link.command("disarm", ml.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def set_mode(self, mode: str) -> Future[None]:
        """MAV_CMD_DO_SET_MODE to "offboard" (ArduPilot: GUIDED), "hold" (LOITER) or "land"."""
        try:
            params = mode_request(self.px4, mode)
        except ValueError as exc:
            failed: Future[None] = Future()
            failed.set_exception(VehicleRefused(mode, str(exc)))
            return failed
        return self.link.command(mode, ml.MAV_CMD_DO_SET_MODE, *params)

    def takeoff(self, z_m: float) -> Future[None]:
        """MAV_CMD_NAV_TAKEOFF to `z_m` in the fleet's frame (PX4: AMSL from home's; ArduPilot: above home)."""
        above_home = z_m - self.frame.origin_m[2]
        with self.link.lock:
            home = self.link.tel.home_amsl_m
        alt = (home + above_home if math.isfinite(home) else math.nan) if self.px4 else above_home
        return self.link.command("takeoff", ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt)

    def land(self) -> Future[None]:
        """PX4: MAV_CMD_NAV_LAND where it is; ArduPilot: its LAND mode."""
        if not self.px4:
            return self.set_mode("land")
        return self.link.command("land", ml.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def hold(self) -> Future[None]:
        """PX4's Hold, ArduPilot's LOITER."""
        return self.set_mode("hold")
