"""Rigid-body quadrotor model (docs/paper.md eq. 10) and a crude ground contact, as numba kernels.

The input is the collective thrust and body torques ``u = [F_th (N), tau_x, tau_y, tau_z (N m)]``
rather than rotor speeds: the paper's controller (eq. 11-13) outputs exactly these, and a rotor
mixer would add states and parameters the experiments do not need.

Each kernel comes twice: a ``*_t`` core on tuples of floats (``State`` = 13 floats, sim/state.py
layout), and the array form every kernel shares (``state_derivative(x, u, p, out)``) that wraps it. The
tuple core is what the integration loops use: tuples live in registers, whereas writing the stages
into arrays that numba must assume may alias each other made RK4 ~5x slower (measured: 2.9 M vs
14 M RK4 steps/s). The equations exist once, in the tuple core.
"""

from __future__ import annotations

import math

import numpy as np

from sim.params import P_DRAG, P_G, P_GROUND_FRICTION, P_IXX, P_IYY, P_IZZ, P_MASS
from sim.state import N_STATE, PX, PY, QW, QX, QY, QZ, VX, VY, VZ, WX, WY, WZ
from swarm.kernels import njit

# A state as 13 floats / an input as 4 floats (typing aid; numba sees UniTuple(float64, n)).
State = tuple[float, ...]
Input = tuple[float, float, float, float]


@njit(cache=True)
def as_tuple(x: np.ndarray) -> State:
    """Return the 13-element array ``x`` as a tuple of floats."""
    return (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12])


@njit(cache=True)
def store(xt: State, out: np.ndarray) -> None:
    """Write the 13-tuple ``xt`` into ``out`` (13,)."""
    for i in range(N_STATE):
        out[i] = xt[i]


@njit(cache=True)
def derivative_t(x: State, u: Input, p: np.ndarray) -> State:
    """Return dx/dt for state tuple ``x`` under input tuple ``u``; ``p`` (N_PARAMS,).

    Eq. 10:  dp = v;  dv = R(q) (0, 0, F/m) + (0, 0, -g) - drag v;  dq = 1/2 q (x) (0, omega);
    domega = J^-1 (tau - omega x J omega), J diagonal.
    """
    qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    wx, wy, wz = x[WX], x[WY], x[WZ]
    a_th = u[0] / p[P_MASS]
    drag = p[P_DRAG]
    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    return (
        x[VX],
        x[VY],
        x[VZ],
        # Third column of R(q) times F/m: the body z-axis in the world frame.
        2.0 * (qx * qz + qw * qy) * a_th - drag * x[VX],
        2.0 * (qy * qz - qw * qx) * a_th - drag * x[VY],
        (1.0 - 2.0 * (qx * qx + qy * qy)) * a_th - p[P_G] - drag * x[VZ],
        -0.5 * (qx * wx + qy * wy + qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy + qz * wx - qx * wz),
        0.5 * (qw * wz + qx * wy - qy * wx),
        (u[1] - (izz - iyy) * wy * wz) / ixx,
        (u[2] - (ixx - izz) * wz * wx) / iyy,
        (u[3] - (iyy - ixx) * wx * wy) / izz,
    )


@njit(cache=True)
def state_derivative(x: np.ndarray, u: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Write dx/dt of state ``x`` (13,) under input ``u`` (4,) with params ``p`` into ``out`` (13,)."""
    store(derivative_t(as_tuple(x), (u[0], u[1], u[2], u[3]), p), out)


@njit(cache=True)
def ground_t(x: State, p: np.ndarray, dt_s: float) -> State:
    """Return ``x`` after the crude ground plane at z = 0 (applied once after each integration step).

    Not a contact model, just a floor: if the vehicle is at or below z = 0 and not moving up, it is
    put on the ground (z = 0, vz = 0), its horizontal velocity decays by exp(-friction dt), its body
    rates are zeroed and its attitude is levelled (yaw kept). A vehicle with thrust below its weight
    thus sits on the ground; with more thrust it lifts off on the next step. Below ground while
    moving up (e.g. after a push), only z is clamped.
    """
    if x[2] > 0.0:
        return x
    if x[VZ] > 0.0:
        return (x[0], x[1], 0.0, x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12])
    decay = math.exp(-p[P_GROUND_FRICTION] * dt_s)
    qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    half_yaw = 0.5 * math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return (
        x[PX], x[PY], 0.0,
        x[VX] * decay, x[VY] * decay, 0.0,
        math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw),
        0.0, 0.0, 0.0,
    )  # fmt: skip


@njit(cache=True)
def ground_contact(x: np.ndarray, p: np.ndarray, dt_s: float) -> None:
    """Apply the ground plane of ``ground_t`` to ``x`` (13,) in place."""
    store(ground_t(as_tuple(x), p, dt_s), x)
