"""What the stand-in does with each message it hears: commands (and their COMMAND_ACK), modes, setpoints, parameters.

A command addressed to another system, or to a component other than the autopilot (1) or all (0),
is not for us and gets no answer. Every command for us is answered with a COMMAND_ACK, including
those the stand-in does not implement (MAV_RESULT_UNSUPPORTED), so a ground station never waits
out its retries. SET_MODE (the message, not the command) is answered as MAV_CMD_DO_SET_MODE is.
MAV_CMD_SET_MESSAGE_INTERVAL sets a telemetry stream's rate (DENIED for a message it does not
stream), MAV_CMD_GET_MESSAGE_INTERVAL answers with MESSAGE_INTERVAL after its ack.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim.mavlink import telemetry
from sim.mavlink.flight import Flight
from sim.mavlink.guidance import StreamRate
from sim.mavlink.link import common as ml
from sim.mavlink.modes import ACCEPTED, DENIED, UNSUPPORTED, Phase, phase_of, px4_split
from sim.mavlink.params import Params

ARM_FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: arm or disarm without the checks
_POS_IGNORE = (
    ml.POSITION_TARGET_TYPEMASK_X_IGNORE,
    ml.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    ml.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
_VEL_IGNORE = (
    ml.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    ml.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    ml.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)


def _whole(value: float) -> int:
    """A command parameter as an integer; -1 for NaN or infinity (MAVSDK leaves unused parameters NaN)."""
    return round(value) if math.isfinite(value) else -1


def _axes(mask: int, bits: tuple[int, int, int], values: tuple[float, float, float]) -> np.ndarray | None:
    """The axes of a setpoint the type mask does not ignore (NaN where it does); None if it ignores all three."""
    out = np.array([math.nan if mask & b else float(v) for b, v in zip(bits, values, strict=True)])
    return None if np.all(np.isnan(out)) else out


class Dispatcher:
    """Routes received messages to the flight logic and answers them on the link."""

    def __init__(
        self,
        flight: Flight,
        params: Params,
        mav: Any,
        sysid: int,
        home: tuple[float, float, float],
        streams: telemetry.Streams | None = None,
    ) -> None:
        """Answer for system `sysid` through the encoder `mav`; `home` is (lat, lon, alt AMSL); `streams`: the rates."""
        self.flight, self.params, self.mav, self.sysid, self.home = flight, params, mav, sysid, home
        self.streams = streams or telemetry.Streams()
        self._frame_warned = False
        self.rate = StreamRate()  # the setpoints for us, in our frame, as they came
        self.commands = 0  # COMMAND_LONG, COMMAND_INT and SET_MODE for us
        self.acks = 0  # COMMAND_ACK sent

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.sysid) and getattr(msg, "target_component", 0) in (0, 1)

    def handle(self, msg: Any, now_s: float) -> None:
        """Act on one received message."""
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and self._for_us(msg):
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._command(msg, p, now_s)
        elif kind == "COMMAND_INT" and self._for_us(msg):
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            self._command(msg, p, now_s)
        elif kind == "SET_MODE" and msg.target_system == self.sysid:
            self.commands += 1
            result = self._mode(now_s, msg.base_mode, *self._split(msg.custom_mode))
            self._ack(msg, ml.MAV_CMD_DO_SET_MODE, result)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self._for_us(msg):
            self._setpoint(msg, now_s)
        elif kind.startswith("PARAM_") and getattr(msg, "target_system", -1) in (0, self.sysid):
            self._param(msg, kind)

    def _split(self, custom_mode: int) -> tuple[int, int]:
        return px4_split(custom_mode) if self.flight.autopilot == "px4" else (custom_mode, 0)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.acks += 1
        self.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _mode(self, now_s: float, base_mode: float, main: float, sub: float) -> int:
        if not _whole(base_mode) & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED  # the standard modes alone do not name one of the autopilot's
        phase = phase_of(self.flight.autopilot, _whole(main), max(0, _whole(sub)))
        return DENIED if phase is None else self.flight.set_phase(now_s, phase)

    def _command(self, msg: Any, p: tuple[float, ...], now_s: float) -> None:
        cmd, f = msg.command, self.flight
        self.commands += 1
        result, then = ACCEPTED, None
        if cmd == ml.MAV_CMD_COMPONENT_ARM_DISARM:
            result = f.arm(now_s, p[0] > 0.5, _whole(p[1]) == ARM_FORCE_MAGIC)
        elif cmd == ml.MAV_CMD_NAV_TAKEOFF:
            result = f.takeoff(self._takeoff_alt(p[6]))
        elif cmd == ml.MAV_CMD_NAV_LAND:
            result = f.land()
        elif cmd == ml.MAV_CMD_NAV_LOITER_UNLIM:
            result = f.set_phase(now_s, Phase.HOLD)
        elif cmd == ml.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = f.set_phase(now_s, Phase.RETURN)
        elif cmd == ml.MAV_CMD_DO_SET_MODE:
            result = self._mode(now_s, p[0], p[1], p[2])
        elif cmd == ml.MAV_CMD_DO_FLIGHTTERMINATION:
            result = f.terminate() if p[0] > 0.5 else ACCEPTED
        elif cmd == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = ACCEPTED if self.streams.set_interval(_whole(p[0]), p[1]) else DENIED
        elif cmd == ml.MAV_CMD_GET_MESSAGE_INTERVAL:
            wanted = _whole(p[0])
            then = lambda: self.mav.message_interval_send(wanted, self.streams.interval_us(wanted))  # noqa: E731
        elif cmd in (ml.MAV_CMD_REQUEST_MESSAGE, ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = _whole(p[0]) if cmd == ml.MAV_CMD_REQUEST_MESSAGE else ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            then = self._message_sender(wanted)
            result = ACCEPTED if then is not None else UNSUPPORTED
        else:
            result = UNSUPPORTED
        self._ack(msg, cmd, result)
        if then is not None:
            then()

    def _takeoff_alt(self, param7: float) -> float | None:
        """Takeoff altitude above home: PX4's param7 is AMSL (NaN: MIS_TAKEOFF_ALT), ArduPilot's relative to home."""
        if not math.isfinite(param7):
            return None
        return param7 - self.home[2] if self.flight.autopilot == "px4" else param7

    def _message_sender(self, msg_id: int) -> Any:
        """What sends the message MAV_CMD_REQUEST_MESSAGE asks for, or None if the stand-in has none of it."""
        if msg_id == ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return lambda: telemetry.autopilot_version(self.mav, self.flight, self.sysid)
        if msg_id == ml.MAVLINK_MSG_ID_HOME_POSITION:
            return lambda: telemetry.home_position(self.mav, self.home)
        if msg_id == ml.MAVLINK_MSG_ID_HEARTBEAT:
            return lambda: telemetry.heartbeat(self.mav, self.flight)
        return None

    def _setpoint(self, msg: Any, now_s: float) -> None:
        if msg.coordinate_frame != ml.MAV_FRAME_LOCAL_NED:
            if not self._frame_warned:
                self._frame_warned = True
                self.flight.notice(4, f"setpoints in frame {msg.coordinate_frame} ignored: only MAV_FRAME_LOCAL_NED")
            return
        self.rate.add(now_s)
        pos = _axes(msg.type_mask, _POS_IGNORE, (msg.x, msg.y, msg.z))
        vel = _axes(msg.type_mask, _VEL_IGNORE, (msg.vx, msg.vy, msg.vz))
        if pos is not None or vel is not None:
            self.flight.setpoint(now_s, pos, vel)

    def _param(self, msg: Any, kind: str) -> None:
        if kind == "PARAM_REQUEST_LIST":
            for p in self.params.table:
                self._param_value(p)
            return
        if kind == "PARAM_REQUEST_READ":
            table = self.params.table
            p = table[msg.param_index] if 0 <= msg.param_index < len(table) else self.params.find(msg.param_id)
        elif kind == "PARAM_SET":
            p = self.params.set(msg.param_id, msg.param_value, msg.param_type) or self.params.find(msg.param_id)
        else:
            return
        if p is not None:
            self._param_value(p)

    def _param_value(self, p: Any) -> None:
        value, kind = self.params.wire_value(p)
        self.mav.param_value_send(p.name.encode(), value, kind, len(self.params.table), self.params.index(p))
