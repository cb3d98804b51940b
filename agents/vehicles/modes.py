"""The autopilots' mode numbers, as the agent asks for them and reads them back from a HEARTBEAT.

PX4 packs its mode in `custom_mode`: the main mode in bits 16-23, the sub mode (of AUTO) in bits
24-31 (px4_custom_mode.h): Offboard is main 6, Hold is AUTO (4) with sub LOITER (3), Land AUTO with
sub LAND (6). ArduPilot's copter puts its mode number there as it is: GUIDED 4, LOITER 5, LAND 9.
MAV_CMD_DO_SET_MODE carries them as param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 the main mode
(ArduPilot's number), param3 the sub mode.
"""

from __future__ import annotations

CUSTOM_MODE_ENABLED = 1
PX4_AUTOPILOT, ARDUPILOT_AUTOPILOT = 12, 3  # MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_ARDUPILOTMEGA
_PX4_NAMES = {(1, 0): "manual", (2, 0): "altitude", (3, 0): "position", (4, 2): "takeoff", (4, 3): "hold",
              (4, 4): "mission", (4, 5): "return", (4, 6): "land", (5, 0): "acro", (6, 0): "offboard",
              (7, 0): "stabilized"}  # fmt: skip
_APM_NAMES = {0: "stabilize", 2: "alt_hold", 3: "auto", 4: "guided", 5: "loiter", 6: "rtl", 9: "land", 16: "poshold"}
_PX4_ASK = {"offboard": (6, 0), "hold": (4, 3), "land": (4, 6)}
_APM_ASK = {"offboard": 4, "hold": 5, "land": 9}


def autopilot_name(autopilot: int) -> str:
    """"px4", "ardupilot", or the MAV_AUTOPILOT number."""
    return {PX4_AUTOPILOT: "px4", ARDUPILOT_AUTOPILOT: "ardupilot"}.get(autopilot, f"autopilot {autopilot}")


def mode_name(autopilot: int, custom_mode: int) -> str:
    """The mode a HEARTBEAT's `custom_mode` names, in the autopilot's own words ("offboard", "guided", "hold")."""
    if autopilot == ARDUPILOT_AUTOPILOT:
        return _APM_NAMES.get(custom_mode, f"mode {custom_mode}")
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return _PX4_NAMES.get((main, sub), f"mode {main}.{sub}")


def mode_request(px4: bool, mode: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE's param1 to param3 for "offboard", "hold" or "land"; ValueError for another."""
    if mode not in _PX4_ASK:
        raise ValueError(f"unknown mode {mode!r}: offboard, hold or land")
    if px4:
        main, sub = _PX4_ASK[mode]
        return float(CUSTOM_MODE_ENABLED), float(main), float(sub)
    return float(CUSTOM_MODE_ENABLED), float(_APM_ASK[mode]), 0.0
