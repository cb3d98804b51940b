"""What the stand-in tells a ground station, and how often: the HEARTBEAT, the state, the health, the battery.

By default (`DEFAULT_INTERVALS_S`), every step (50 Hz): LOCAL_POSITION_NED, ATTITUDE_QUATERNION,
ATTITUDE, GLOBAL_POSITION_INT; 5 Hz: SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE, ALTITUDE; 1 Hz:
HOME_POSITION; and the HEARTBEAT at 1 Hz (and at once after a mode change), whose rate is fixed. A
ground station changes a stream's rate with MAV_CMD_SET_MESSAGE_INTERVAL, as PX4 and ArduPilot
take it: an interval in microseconds, -1 to stop the stream, 0 for its default (`Streams`).

MAVSDK derives its `health()` from SYS_STATUS: gyro, accel and magnetometer calibrated from their
present and health bits, global and local position from the GPS bits, `is_armable` from the
MAV_SYS_STATUS_PREARM_CHECK health bit; `is_home_position_ok` from HOME_POSITION. So every sensor is
reported present, enabled and healthy, and PREARM_CHECK healthy exactly when arming would be accepted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sim.mavlink import frames
from sim.mavlink.flight import Flight
from sim.mavlink.link import common as ml
from sim.mavlink.modes import Phase, custom_mode_of

MAV_AUTOPILOT = {"px4": ml.MAV_AUTOPILOT_PX4, "ardupilot": ml.MAV_AUTOPILOT_ARDUPILOTMEGA}
# every sensor and controller of the vehicle, reported present, enabled and healthy
SENSORS = (
    ml.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | ml.MAV_SYS_STATUS_SENSOR_3D_MAG
    | ml.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | ml.MAV_SYS_STATUS_SENSOR_GPS
    | ml.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | ml.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | ml.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | ml.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | ml.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | ml.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | ml.MAV_SYS_STATUS_AHRS
    | ml.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM_CHECK = ml.MAV_SYS_STATUS_PREARM_CHECK
_AUTO = (Phase.HOLD, Phase.TAKEOFF, Phase.LAND, Phase.RETURN)


def _base_mode(flight: Flight) -> int:
    mode = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | ml.MAV_MODE_FLAG_STABILIZE_ENABLED
    if flight.phase is not Phase.STABILIZE:
        mode |= ml.MAV_MODE_FLAG_GUIDED_ENABLED
    if flight.phase in _AUTO:
        mode |= ml.MAV_MODE_FLAG_AUTO_ENABLED
    return mode | (ml.MAV_MODE_FLAG_SAFETY_ARMED if flight.armed else 0)


def heartbeat(mav: Any, flight: Flight) -> None:
    """HEARTBEAT: a quadrotor, its autopilot, armed or not, its mode in the personality's encoding."""
    if flight.terminated:
        status = ml.MAV_STATE_FLIGHT_TERMINATION
    else:
        status = ml.MAV_STATE_ACTIVE if flight.armed else ml.MAV_STATE_STANDBY
    custom = custom_mode_of(flight.phase, flight.autopilot)
    mav.heartbeat_send(ml.MAV_TYPE_QUADROTOR, MAV_AUTOPILOT[flight.autopilot], _base_mode(flight), custom, status)


def landed_state(flight: Flight) -> int:
    """MAV_LANDED_STATE of the vehicle now."""
    if flight.landed:
        return ml.MAV_LANDED_STATE_ON_GROUND
    if flight.phase is Phase.TAKEOFF:
        return ml.MAV_LANDED_STATE_TAKEOFF
    if flight.phase is Phase.LAND:
        return ml.MAV_LANDED_STATE_LANDING
    return ml.MAV_LANDED_STATE_IN_AIR


def local_position(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """LOCAL_POSITION_NED: position and velocity in the local NED frame."""
    q = flight.quad
    pos, vel = frames.enu_to_ned(q.pos_w), frames.enu_to_ned(q.vel_w)
    mav.local_position_ned_send(boot_ms, *(float(v) for v in pos), *(float(v) for v in vel))


def _attitude_ned(flight: Flight) -> tuple[Any, Any]:
    q = flight.quad
    return frames.quat_enu_to_ned(q.quat_wxyz), frames.flu_to_frd(q.omega_b)


def attitude_quaternion(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """ATTITUDE_QUATERNION: FRD body to NED, and the body rates."""
    att, rates = _attitude_ned(flight)
    mav.attitude_quaternion_send(boot_ms, *(float(v) for v in att), *(float(v) for v in rates))


def attitude(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """ATTITUDE: roll, pitch and yaw (ZYX), and the body rates."""
    att, rates = _attitude_ned(flight)
    roll, pitch, yaw = frames.euler_zyx(att)
    mav.attitude_send(boot_ms, roll, pitch, yaw, *(float(v) for v in rates))


def global_position(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """GLOBAL_POSITION_INT: latitude, longitude, altitude AMSL and above home, velocity, heading."""
    q = flight.quad
    pos, vel = frames.enu_to_ned(q.pos_w), frames.enu_to_ned(q.vel_w)
    _roll, _pitch, yaw = frames.euler_zyx(frames.quat_enu_to_ned(q.quat_wxyz))
    lat, lon, alt = frames.ned_to_geodetic(pos, home)
    hdg = round(math.degrees(yaw) * 100.0) % 36000
    cms = [int(round(v * 100.0)) for v in vel]
    mav.global_position_int_send(
        boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(-pos[2] * 1000), *cms, hdg
    )


def sys_status(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """SYS_STATUS: the sensors' health (PREARM_CHECK healthy exactly when arming would be accepted), the battery."""
    b = flight.battery
    mv, ca, pct = round(b.voltage_v * 1000), round(b.current_a * 100), round(b.remaining * 100)
    health = SENSORS | (PREARM_CHECK if flight.ready_problem() is None else 0)
    mav.sys_status_send(SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK, health, 50, mv, ca, pct, 0, 0, 0, 0, 0, 0)


def battery_status(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """BATTERY_STATUS: three cells, the current, what was drawn and what is left."""
    b = flight.battery
    mv, ca, pct = round(b.voltage_v * 1000), round(b.current_a * 100), round(b.remaining * 100)
    cells = [mv // 3] * 3 + [65535] * 7
    mav.battery_status_send(0, 1, 3, 32767, cells, ca, round(b.consumed_mah), -1, pct)


def extended_sys_state(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """EXTENDED_SYS_STATE: the landed state."""
    mav.extended_sys_state_send(0, landed_state(flight))


def altitude(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """ALTITUDE: AMSL, local and above home."""
    up = float(flight.quad.pos_w[2])
    mav.altitude_send(boot_ms * 1000, home[2] + up, home[2] + up, -up, up, math.nan, up)


def home_stream(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """HOME_POSITION, as a stream."""
    home_position(mav, home)


Sender = Callable[[Any, Flight, int, tuple[float, float, float]], None]
# message id -> (what sends it, its default interval [s]); the order is the order within a step
STREAMS: dict[int, tuple[Sender, float]] = {
    ml.MAVLINK_MSG_ID_HOME_POSITION: (home_stream, 1.0),
    ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (local_position, 0.02),
    ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (attitude_quaternion, 0.02),
    ml.MAVLINK_MSG_ID_ATTITUDE: (attitude, 0.02),
    ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (global_position, 0.02),
    ml.MAVLINK_MSG_ID_SYS_STATUS: (sys_status, 0.2),
    ml.MAVLINK_MSG_ID_BATTERY_STATUS: (battery_status, 0.2),
    ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (extended_sys_state, 0.2),
    ml.MAVLINK_MSG_ID_ALTITUDE: (altitude, 0.2),
}
DEFAULT_INTERVALS_S = {i: dt for i, (_fn, dt) in STREAMS.items()}


class Streams:
    """Each stream's interval (None: stopped) and when it is due next; `due` says which to send at a step."""

    def __init__(self) -> None:
        """Every stream at its default interval, all due at the first step."""
        self.interval_s: dict[int, float | None] = dict(DEFAULT_INTERVALS_S)
        self.next_s: dict[int, float] = dict.fromkeys(STREAMS, -math.inf)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL's param2 for `msg_id`: > 0 an interval, -1 stop, 0 the default.

        False (nothing changed) for a message that is not one of the streams or a value of no meaning.
        """
        if msg_id not in STREAMS or not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            return False
        if interval_us == -1:
            self.interval_s[msg_id] = None
        else:
            self.interval_s[msg_id] = DEFAULT_INTERVALS_S[msg_id] if interval_us == 0 else interval_us / 1e6
            self.next_s[msg_id] = -math.inf  # from the next step on
        return True

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's interval for `msg_id`: microseconds, -1 stopped, 0 not a stream."""
        if msg_id not in STREAMS:
            return 0
        dt = self.interval_s[msg_id]
        return -1 if dt is None else round(dt * 1e6)

    def due(self, now_s: float, step_s: float) -> list[Sender]:
        """What to send at the step of `now_s`: each stream whose time came (at most once a step)."""
        out = []
        for msg_id, (fn, _default) in STREAMS.items():
            dt = self.interval_s[msg_id]
            if dt is None or now_s < self.next_s[msg_id] - 0.5 * step_s:
                continue
            out.append(fn)
            nxt = self.next_s[msg_id] + dt
            self.next_s[msg_id] = nxt if nxt > now_s - dt else now_s + dt  # behind (or the first): from now
        return out


def home_position(mav: Any, home: tuple[float, float, float]) -> None:
    """HOME_POSITION: where the vehicle started, the local origin."""
    lat, lon, alt = home
    q = (1.0, 0.0, 0.0, 0.0)
    mav.home_position_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0.0, 0.0, 0.0, q, 0.0, 0.0, 0.0)


def autopilot_version(mav: Any, flight: Flight, sysid: int) -> None:
    """AUTOPILOT_VERSION: MAVLink 2, COMMAND_INT, local-NED setpoints, the personality's parameter encoding."""
    caps = (
        ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | ml.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | ml.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
        | ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )
    if flight.autopilot == "px4":
        caps |= ml.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    else:
        caps |= ml.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    version = (1 << 24) | (15 << 16) | (0 << 8) | 255 if flight.autopilot == "px4" else (4 << 24) | (5 << 16) | 255
    zeros = [0] * 8
    mav.autopilot_version_send(caps, version, 0, 0, 0, zeros, zeros, zeros, 0, 0, 0x5354414E44000000 | sysid)
