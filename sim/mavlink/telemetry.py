"""What the stand-in tells a ground station, and how often: the HEARTBEAT, the state, the health, the battery.

Fast (every step, 50 Hz): LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, GLOBAL_POSITION_INT.
Slow (5 Hz): SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE, ALTITUDE. 1 Hz: HEARTBEAT (and at once
after a mode change), HOME_POSITION. MAVSDK derives its `health()` from SYS_STATUS: gyro, accel and
magnetometer calibrated from their present and health bits, global and local position from the GPS
bits, `is_armable` from the MAV_SYS_STATUS_PREARM_CHECK health bit; `is_home_position_ok` from
HOME_POSITION. So every sensor is reported present, enabled and healthy, and PREARM_CHECK healthy
exactly when arming would be accepted.
"""

from __future__ import annotations

import math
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


def fast(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """The state: local position and velocity (NED), attitude (both forms), global position."""
    q = flight.quad
    pos, vel = frames.enu_to_ned(q.pos_w), frames.enu_to_ned(q.vel_w)
    att = frames.quat_enu_to_ned(q.quat_wxyz)
    rates = frames.flu_to_frd(q.omega_b)
    mav.local_position_ned_send(boot_ms, *(float(v) for v in pos), *(float(v) for v in vel))
    mav.attitude_quaternion_send(boot_ms, *(float(v) for v in att), *(float(v) for v in rates))
    roll, pitch, yaw = frames.euler_zyx(att)
    mav.attitude_send(boot_ms, roll, pitch, yaw, *(float(v) for v in rates))
    lat, lon, alt = frames.ned_to_geodetic(pos, home)
    hdg = round(math.degrees(yaw) * 100.0) % 36000
    cms = [int(round(v * 100.0)) for v in vel]
    mav.global_position_int_send(
        boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(-pos[2] * 1000), *cms, hdg
    )


def slow(mav: Any, flight: Flight, boot_ms: int, home: tuple[float, float, float]) -> None:
    """Health (SYS_STATUS), the battery, the landed state, the altitudes."""
    b = flight.battery
    mv, ca, pct = round(b.voltage_v * 1000), round(b.current_a * 100), round(b.remaining * 100)
    health = SENSORS | (PREARM_CHECK if flight.ready_problem() is None else 0)
    mav.sys_status_send(SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK, health, 50, mv, ca, pct, 0, 0, 0, 0, 0, 0)
    cells = [mv // 3] * 3 + [65535] * 7
    mav.battery_status_send(0, 1, 3, 32767, cells, ca, round(b.consumed_mah), -1, pct)
    mav.extended_sys_state_send(0, landed_state(flight))
    up = float(flight.quad.pos_w[2])
    mav.altitude_send(boot_ms * 1000, home[2] + up, home[2] + up, -up, up, math.nan, up)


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
