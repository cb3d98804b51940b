"""The stand-in's parameters: a few of each personality's own, by their names, and how they travel.

Only the parameters the stand-in acts on exist (PX4: COM_OF_LOSS_T, COM_OBL_RC_ACT, MIS_TAKEOFF_ALT,
...; ArduPilot: RTL_ALT, LAND_SPEED, ...), plus SIM_NOT_READY, a stand-in's own, which a test sets
to 1 to make arming fail. Each maps to a name the flight logic reads (`Params.get`), so the logic
does not care which personality named it. On the wire PARAM_VALUE carries a float: PX4 puts an
integer's four bytes in it as they are (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), ArduPilot
converts the integer to a float (PARAM_ENCODE_C_CAST); `wire_value` and `from_wire` do either.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9

# COM_OBL_RC_ACT, the values the stand-in takes: PX4's "4: Land mode" and "5: Hold mode"
PX4_LOSS_ACTIONS = {"land": 4, "hold": 5}


@dataclass
class Param:
    """One parameter: its wire name, its value, whether it is an integer, and what the flight logic calls it."""

    name: str
    value: float
    is_int: bool
    key: str  # the flight logic's name for it
    scale: float = 1.0  # the value in the logic's unit is value * scale (ArduPilot's centimetres)


def _px4(loss_action: str) -> list[Param]:
    return [
        Param("COM_OF_LOSS_T", 1.0, False, "offboard_loss_s"),
        Param("COM_OBL_RC_ACT", PX4_LOSS_ACTIONS[loss_action], True, "loss_action"),
        Param("MIS_TAKEOFF_ALT", 2.5, False, "takeoff_alt_m"),
        Param("RTL_RETURN_ALT", 10.0, False, "return_alt_m"),
        Param("COM_DISARM_LAND", 2.0, False, "disarm_land_s"),
        Param("MPC_LAND_SPEED", 0.7, False, "land_speed_mps"),
        Param("MPC_XY_VEL_MAX", 5.0, False, "speed_xy_mps"),
        Param("BAT1_CAPACITY", 1500.0, False, "capacity_mah"),
        Param("SIM_NOT_READY", 0, True, "not_ready"),
    ]


def _ardupilot() -> list[Param]:
    return [
        Param("PILOT_TKOFF_ALT", 250, True, "takeoff_alt_m", 0.01),
        Param("RTL_ALT", 1000, True, "return_alt_m", 0.01),
        Param("DISARM_DELAY", 2, True, "disarm_land_s"),
        Param("LAND_SPEED", 50, True, "land_speed_mps", 0.01),
        Param("WPNAV_SPEED", 500, True, "speed_xy_mps", 0.01),
        Param("BATT_CAPACITY", 1500, True, "capacity_mah"),
        Param("SIM_NOT_READY", 0, True, "not_ready"),
    ]


class Params:
    """The parameter table of one stand-in, in the order PARAM_REQUEST_LIST sends it."""

    def __init__(self, autopilot: str, loss_action: str = "hold") -> None:
        """The table of `autopilot` ('px4' or 'ardupilot'); `loss_action` ('hold' or 'land') seeds COM_OBL_RC_ACT."""
        if loss_action not in PX4_LOSS_ACTIONS:
            raise ValueError(f"loss action must be one of {sorted(PX4_LOSS_ACTIONS)}, got {loss_action!r}")
        self.bytewise = autopilot == "px4"
        self.table = _px4(loss_action) if autopilot == "px4" else _ardupilot()
        self._by_name = {p.name: p for p in self.table}
        self._by_key = {p.key: p for p in self.table}

    def get(self, key: str, default: float = math.nan) -> float:
        """The value the flight logic calls `key`, in its unit (metres, seconds, ...), or `default` if absent."""
        p = self._by_key.get(key)
        return default if p is None else p.value * p.scale

    def find(self, name: str) -> Param | None:
        """The parameter of wire name `name`, or None."""
        return self._by_name.get(name)

    def index(self, p: Param) -> int:
        """`p`'s place in the table (PARAM_VALUE's param_index)."""
        return self.table.index(p)

    def set(self, name: str, raw: float, param_type: int) -> Param | None:
        """Set `name` from a PARAM_SET's value and type; the parameter, or None if there is none or the value is bad."""
        p = self._by_name.get(name)
        if p is None:
            return None
        value = self.from_wire(raw, param_type if param_type else (MAV_PARAM_TYPE_INT32 if p.is_int else 0))
        if not math.isfinite(value):
            return None
        p.value = int(value) if p.is_int else float(value)
        return p

    def wire_value(self, p: Param) -> tuple[float, int]:
        """PARAM_VALUE's (param_value, param_type) for `p`."""
        if not p.is_int:
            return float(p.value), MAV_PARAM_TYPE_REAL32
        if self.bytewise:
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0], MAV_PARAM_TYPE_INT32
        return float(p.value), MAV_PARAM_TYPE_INT32

    def from_wire(self, raw: float, param_type: int) -> float:
        """The value a PARAM_SET's float carries for a parameter of type `param_type`."""
        if param_type == MAV_PARAM_TYPE_INT32 and self.bytewise:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)
