"""A stand-in autopilot: the project's quadrotor model behind MAVLink 2, as PX4 or ArduPilot presents itself.

    frames.py     the model's world (ENU) and body (FLU) frames <-> MAVLink's NED and FRD, lat / lon
    modes.py      what the vehicle does (Phase) <-> PX4's and ArduPilot's custom modes
    params.py     the few parameters of each personality, and their encoding on the wire
    guidance.py   the setpoint stream's proof of life, references towards a goal, the battery
    flight.py     Flight: arming, modes, takeoff, landing, offboard and its failsafe (no I/O)
    link.py       the UDP socket on 127.0.0.1 and pymavlink's encoder and parser
    telemetry.py  HEARTBEAT, state, health, battery: what a ground station hears
    handlers.py   commands, modes, setpoints and parameters: what it does with what it hears
    standin.py    StandIn / StandInConfig: the real-time loop (`swarm sitl` runs one)

frames, modes, params, guidance and flight need numpy only; link and what uses it need pymavlink
(the `mavlink` extra), and importing them without it says so.
"""

from __future__ import annotations

from typing import Any

__all__ = ["StandIn", "StandInConfig"]


def __getattr__(name: str) -> Any:
    """`StandIn` and `StandInConfig` on first use, so that the pymavlink-free modules import without it."""
    if name in __all__:
        from sim.mavlink import standin

        return getattr(standin, name)
    raise AttributeError(f"module 'sim.mavlink' has no attribute {name!r}")
