"""What an agent flies, chosen by `AgentConfig.vehicle`: the simulated quadrotor, or a vehicle behind MAVLink.

`make_vehicle` builds it; `agents.vehicles.spec` reads the `--vehicle` text without pymavlink, so a
bad one is a usage error at once, and pymavlink is imported only by an agent that flies MAVLink.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from agents.vehicles.spec import VehicleSpec, parse_vehicle

if TYPE_CHECKING:
    from agents.config import AgentConfig
    from agents.vehicle import Vehicle

__all__ = ["VehicleSpec", "make_vehicle", "parse_vehicle"]


def make_vehicle(cfg: AgentConfig) -> Vehicle:
    """The vehicle `cfg.vehicle` names; a MAVLink one connected, its first telemetry in.

    RuntimeError when there is no telemetry, or no pymavlink (naming the extra to install).
    """
    spec = parse_vehicle(cfg.vehicle)
    if spec.kind == "sim":
        from sim.quadrotor import Quadrotor

        return Quadrotor(dt_s=cfg.sim_dt_s)
    try:
        from agents.vehicles.mavlink import MavlinkVehicle
    except ImportError as exc:  # pymavlink is an extra: the agent says which, and exits 1
        raise RuntimeError(str(exc)) from None
    return MavlinkVehicle.connect(spec, cfg)
