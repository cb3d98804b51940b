"""Between the model's world frame and MAVLink's frames: positions, velocities, attitude, latitude and longitude.

The quadrotor model (sim/quadrotor.py) works in a world frame with z up, and its body frame is
x forward, z up. The stand-in reads that world frame as ENU (x east, y north, z up) and the body
as FLU (forward, left, up), the ROS convention. MAVLink speaks NED (x north, y east, z down) for
local positions and FRD (forward, right, down) for the body, so:

    NED = (y, x, -z) of ENU;   q_ned_frd = q(ENU -> NED) * q_enu_flu * q(FRD -> FLU)

with q(ENU -> NED) the half turn about (1, 1, 0) / sqrt 2 and q(FRD -> FLU) the half turn about x.
The local NED origin is home, where the vehicle starts; latitude and longitude come from it on a
flat Earth (a sphere of WGS-84's equatorial radius), good to centimetres over the few hundred
metres a stand-in flies.
"""

from __future__ import annotations

import math

import numpy as np

EARTH_RADIUS_M = 6_378_137.0
_H = math.sqrt(0.5)
_Q_NED_ENU = np.array([0.0, _H, _H, 0.0])  # wxyz: ENU coordinates -> NED coordinates
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz: FRD coordinates -> FLU coordinates


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """A (3,) vector of the world frame (ENU) in NED: (north, east, down) = (y, x, -z)."""
    return np.array([v[1], v[0], -v[2]], dtype=np.float64)


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """A (3,) vector in NED in the world frame (ENU): (x, y, z) = (east, north, -down); the inverse of enu_to_ned."""
    return np.array([v[1], v[0], -v[2]], dtype=np.float64)


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """A (3,) body vector (FLU, the model's body frame) in FRD, e.g. the body rates: (x, -y, -z)."""
    return np.array([v[0], -v[1], -v[2]], dtype=np.float64)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product a * b of two wxyz quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_enu_to_ned(q_enu_flu: np.ndarray) -> np.ndarray:
    """The attitude (wxyz, FLU body -> ENU world) as MAVLink's (wxyz, FRD body -> NED), with w >= 0."""
    q = quat_mul(quat_mul(_Q_NED_ENU, np.asarray(q_enu_flu, dtype=np.float64)), _Q_FLU_FRD)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def euler_zyx(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, aerospace z-y-x order) of the wxyz quaternion `q`, as MAVLink's ATTITUDE has them."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def ned_to_geodetic(ned: np.ndarray, home: tuple[float, float, float]) -> tuple[float, float, float]:
    """Latitude, longitude (deg) and altitude (m above mean sea level) of the NED point `ned` from `home`."""
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(ned[0] / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - float(ned[2])


def parse_home(text: str) -> tuple[float, float, float]:
    """`LAT,LON,ALT` (degrees, degrees, metres above mean sea level) as a tuple; ValueError saying why not."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"home must be LAT,LON,ALT, got {text!r}")
    lat, lon, alt = (float(p) for p in parts)
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise ValueError(f"home out of range (latitude in (-90, 90), longitude in [-180, 180]): {text!r}")
    return lat, lon, alt
