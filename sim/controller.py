"""Quaternion position/attitude controller of docs/paper.md eq. 11-13 (Carino, Abaunza, Castillo 2015).

One kernel, ``control``, maps state + position reference + held yaw to ``[F_th, tau_x, tau_y, tau_z]``.
It is a plain function of arrays (callable through ``control.py_func`` by the independent reference
test); the integration loops of sim/quadrotor.py call its tuple core ``control_t`` once per step
(see sim/dynamics.py for why the loops carry tuples).

Structure (eq. 11-13):
  1. u_pos = m (-Kp (p - p_ref) - Kd v) + m g e3          desired force, gravity compensation inside
  2. saturate: 0 <= u_z <= F_max; |u_xy| <= u_z tan(tilt_max) and |u| <= F_max (vertical first)
  3. q_tilt = normalise(b.u + |u|, b x u), b = e3          shortest rotation taking b onto u
     q_d = q_tilt (x) q_z(yaw_ref)                          yaw applied *first*, in the body frame,
                                                            so q_d still maps b onto u (the other
                                                            order would tilt the thrust) and its
                                                            twist about the thrust axis is yaw_ref.
     "Yaw held" thus means this twist, 2 atan2(q_z, q_w), is held; the ZYX Euler yaw equals it when
     level and differs by second order in tilt while manoeuvring (< 0.09 rad at 35 deg tilt).
  4. q_err = conj(q_d) (x) q (body-frame error), sign chosen so w >= 0 (shortest path)
     tau = J (-Kp_att 2 ln q_err - Kd_att omega) + omega x J omega,  clipped to the torque limits
  F_th = |u|, clipped to [F_min, F_max].

Gains (sim.params.ControlGains defaults; per unit mass / inertia, so kp = wn^2, kd = 2 zeta wn):
  position xy: kp 9.0 1/s^2,  kd 4.8 1/s  (wn 3.0 rad/s, zeta 0.8)
  position z:  kp 4.0,        kd 3.6      (wn 2.0 rad/s, zeta 0.9)
  roll/pitch:  kp 400,        kd 32       (wn 20 rad/s, zeta 0.8; 6.7x the position loop)
  yaw:         kp 16,         kd 8        (wn 4 rad/s, zeta 1; yaw torque authority is small)
Measured, 2 m step in x from hover at z = 1 m (dt 2 ms, default QuadParams; test_sim.py re-checks):
  rise time 10-90 %: 0.77 s    overshoot: 0.4 %
  settle to +-0.15 m: 1.15 s   settle to +-2 % (0.04 m): 1.36 s    altitude excursion: +40 / -5 mm
  peak tilt: 35 deg (the tilt limit: a 2 m step saturates it). Attitude loop wn 20 rad/s vs 3 rad/s.
Why wn = 3 and not slower: eq. 8 keeps the reference h* (<= 0.4 m per axis) ahead of the *measured*
position, and the PD (desired velocity 0) then cruises at v = (kp / kd) |h|: 0.75 m/s along an axis
here, 0.33 m/s with wn 1.5. The slower loop made the paper's 4.4 phases too slow to settle and, with
the vehicle lagging its reference, let agents meet.
"""

from __future__ import annotations

import math

import numpy as np

from sim.dynamics import Input, State, as_tuple
from sim.params import (
    G_KD_ATT,
    G_KD_XY,
    G_KD_YAW,
    G_KD_Z,
    G_KP_ATT,
    G_KP_XY,
    G_KP_YAW,
    G_KP_Z,
    P_F_MAX,
    P_F_MIN,
    P_G,
    P_IXX,
    P_IYY,
    P_IZZ,
    P_MASS,
    P_TAU_XY_MAX,
    P_TAU_Z_MAX,
    P_TILT_MAX,
)
from sim.state import PX, PY, PZ, QW, QX, QY, QZ, VX, VY, VZ, WX, WY, WZ
from swarm.kernels import njit


@njit(cache=True)
def _clip(value: float, lo: float, hi: float) -> float:
    return min(max(value, lo), hi)


@njit(cache=True)
def control_t(
    x: State,
    ref_x: float,
    ref_y: float,
    ref_z: float,
    cos_half_yaw: float,
    sin_half_yaw: float,
    gains: np.ndarray,  # (N_GAINS,) sim.params G_* layout
    p: np.ndarray,  # (N_PARAMS,) sim.params P_* layout
) -> Input:
    """Return (F_th, tau_x, tau_y, tau_z) of eq. 11-13 for state tuple ``x`` (tuple core of ``control``)."""
    m = p[P_MASS]
    f_max = p[P_F_MAX]
    # 1. Position PD with gravity compensation (eq. 11).
    ux = m * (-gains[G_KP_XY] * (x[PX] - ref_x) - gains[G_KD_XY] * x[VX])
    uy = m * (-gains[G_KP_XY] * (x[PY] - ref_y) - gains[G_KD_XY] * x[VY])
    uz = m * (-gains[G_KP_Z] * (x[PZ] - ref_z) - gains[G_KD_Z] * x[VZ] + p[P_G])
    # 2. Saturation: vertical first, then horizontal within the tilt cone and the thrust ball.
    uz = _clip(uz, 0.0, f_max)
    h = math.sqrt(ux * ux + uy * uy)
    h_max = min(uz * math.tan(p[P_TILT_MAX]), math.sqrt(max(f_max * f_max - uz * uz, 0.0)))
    if h > h_max:
        s = h_max / h
        ux *= s
        uy *= s
    u_norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    thrust = _clip(u_norm, p[P_F_MIN], f_max)
    # 3. Attitude reference (eq. 12): q_tilt = (uz + |u|, -uy, ux, 0) normalised, then yaw.
    a = uz + u_norm
    b = -uy
    c = ux
    n = math.sqrt(a * a + b * b + c * c)
    if n > 1e-12:
        a /= n
        b /= n
        c /= n
    else:
        a, b, c = 1.0, 0.0, 0.0
    cy = cos_half_yaw
    sy = sin_half_yaw
    dw = a * cy
    dx = b * cy + c * sy
    dy = c * cy - b * sy
    dz = a * sy
    # 4. Error q_err = conj(q_d) (x) q, shortest path, log map (eq. 13).
    qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    ew = dw * qw + dx * qx + dy * qy + dz * qz
    ex = dw * qx - dx * qw - dy * qz + dz * qy
    ey = dw * qy - dy * qw - dz * qx + dx * qz
    ez = dw * qz - dz * qw - dx * qy + dy * qx
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    ev = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 2.0 * math.atan2(ev, ew) / ev if ev > 1e-12 else 2.0
    ex *= k
    ey *= k
    ez *= k
    wx, wy, wz = x[WX], x[WY], x[WZ]
    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    tx = ixx * (-gains[G_KP_ATT] * ex - gains[G_KD_ATT] * wx) + (izz - iyy) * wy * wz
    ty = iyy * (-gains[G_KP_ATT] * ey - gains[G_KD_ATT] * wy) + (ixx - izz) * wz * wx
    tz = izz * (-gains[G_KP_YAW] * ez - gains[G_KD_YAW] * wz) + (iyy - ixx) * wx * wy
    t_xy = p[P_TAU_XY_MAX]
    t_z = p[P_TAU_Z_MAX]
    return (thrust, _clip(tx, -t_xy, t_xy), _clip(ty, -t_xy, t_xy), _clip(tz, -t_z, t_z))


@njit(cache=True)
def control(
    x: np.ndarray,  # (13,) state, sim/state.py layout
    ref_pos_w: np.ndarray,  # (3,) m, world
    yaw_ref: float,  # rad, held heading
    gains: np.ndarray,  # (N_GAINS,) sim.params G_* layout
    p: np.ndarray,  # (N_PARAMS,) sim.params P_* layout
    out_u: np.ndarray,  # (4,) written: [F_th N, tau_x, tau_y, tau_z N m]
) -> None:
    """Write the thrust and body torques of eq. 11-13 for state ``x`` into ``out_u``."""
    u = control_t(
        as_tuple(x),
        ref_pos_w[0],
        ref_pos_w[1],
        ref_pos_w[2],
        math.cos(0.5 * yaw_ref),
        math.sin(0.5 * yaw_ref),
        gains,
        p,
    )
    for i in range(4):
        out_u[i] = u[i]
