"""What the stand-in is doing (a `Phase`) and how each personality names it in MAVLink.

One set of phases drives the vehicle; the personality only changes the numbers a HEARTBEAT carries
and a mode request asks for. PX4 packs its mode into `custom_mode` as a union: the main mode in
bits 16-23 and the sub mode (of AUTO) in bits 24-31, so Position is 3 << 16 = 196608, Offboard
6 << 16 = 393216, and Hold (AUTO, LOITER) 4 << 16 | 3 << 24 = 50593792. ArduPilot's copter puts
its mode number in `custom_mode` as it is (GUIDED 4). Neither needs pymavlink: the numbers are the
ones the MAVLink and autopilot documents fix.
"""

from __future__ import annotations

import enum


class Phase(enum.Enum):
    """What the vehicle does; the personalities' modes map onto these."""

    POSITION = "position"  # hold where it is (no sticks: PX4's Position with centred sticks)
    HOLD = "hold"  # hold where it was when the phase began
    TAKEOFF = "takeoff"  # climb to the takeoff altitude above where it was, then hold
    LAND = "land"  # descend where it is, stop the motors on the ground
    RETURN = "return"  # climb, fly to home, land
    OFFBOARD = "offboard"  # follow external setpoints (PX4 Offboard, ArduPilot GUIDED)
    STABILIZE = "stabilize"  # ArduPilot's manual mode: no sticks, so it holds where it is


# MAV_RESULT (COMMAND_ACK.result)
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4

# PX4's main modes and AUTO's sub modes (px4_custom_mode.h)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_AUTO_LAND = 2, 3, 4, 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's `custom_mode` for a main mode and a sub mode: main in bits 16-23, sub in bits 24-31."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main and sub modes are bytes, got {main}, {sub}")
    return (main << 16) | (sub << 24)


def px4_split(custom_mode: int) -> tuple[int, int]:
    """The (main, sub) modes packed in PX4's `custom_mode`."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_PX4 = {
    Phase.POSITION: (PX4_MAIN_POSCTL, 0),
    Phase.STABILIZE: (PX4_MAIN_POSCTL, 0),
    Phase.HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
    Phase.TAKEOFF: (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
    Phase.LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND),
    Phase.RETURN: (PX4_MAIN_AUTO, PX4_AUTO_RTL),
    Phase.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
}
_PX4_BACK = {v: k for k, v in _PX4.items() if k is not Phase.STABILIZE}

# ArduPilot copter modes (ArduCopter's mode.h)
APM_STABILIZE, APM_GUIDED, APM_LOITER, APM_RTL, APM_LAND = 0, 4, 5, 6, 9
_APM = {
    Phase.STABILIZE: APM_STABILIZE,
    Phase.POSITION: APM_LOITER,
    Phase.HOLD: APM_LOITER,
    Phase.TAKEOFF: APM_GUIDED,  # a guided takeoff stays GUIDED
    Phase.OFFBOARD: APM_GUIDED,
    Phase.RETURN: APM_RTL,
    Phase.LAND: APM_LAND,
}
_APM_BACK = {
    APM_STABILIZE: Phase.STABILIZE,
    APM_GUIDED: Phase.OFFBOARD,
    APM_LOITER: Phase.HOLD,
    APM_RTL: Phase.RETURN,
    APM_LAND: Phase.LAND,
}


def custom_mode_of(phase: Phase, autopilot: str) -> int:
    """The HEARTBEAT's `custom_mode` of `phase` for the personality `autopilot` ('px4' or 'ardupilot')."""
    if autopilot == "px4":
        return px4_custom_mode(*_PX4[phase])
    return _APM[phase]


def phase_of(autopilot: str, main: int, sub: int = 0) -> Phase | None:
    """The phase a mode request asks for (PX4: main and sub mode; ArduPilot: the mode number), None if unknown.

    The stand-in takes PX4's AUTO without a sub mode as Hold, the AUTO mode it has that flies no plan.
    """
    if autopilot == "px4":
        if main == PX4_MAIN_AUTO and sub == 0:
            return Phase.HOLD
        return _PX4_BACK.get((main, sub))
    return _APM_BACK.get(main)
