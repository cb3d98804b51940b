"""Fixed-step integrators for the model in sim/dynamics.py.

Classic RK4 with the input held constant over the step (zero-order hold: the controller runs once
per step, as a digital autopilot does), quaternion re-normalised after every step. The core works on
tuples (see sim/dynamics.py for why); ``rk4_step`` is its array form. ``out`` may be ``x`` itself.
"""

from __future__ import annotations

import math

import numpy as np

from sim.dynamics import Input, State, as_tuple, derivative_t, store
from swarm.kernels import njit


@njit(cache=True)
def _axpy(a: float, k: State, x: State) -> State:
    """Return x + a k for 13-tuples."""
    return (
        x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3], x[4] + a * k[4],
        x[5] + a * k[5], x[6] + a * k[6], x[7] + a * k[7], x[8] + a * k[8], x[9] + a * k[9],
        x[10] + a * k[10], x[11] + a * k[11], x[12] + a * k[12],
    )  # fmt: skip


@njit(cache=True)
def _normalised(x: State) -> State:
    """Return ``x`` with its quaternion (entries 6..9) scaled to unit norm."""
    inv = 1.0 / math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    return (
        x[0], x[1], x[2], x[3], x[4], x[5],
        x[6] * inv, x[7] * inv, x[8] * inv, x[9] * inv,
        x[10], x[11], x[12],
    )  # fmt: skip


@njit(cache=True)
def rk4_t(x: State, u: Input, p: np.ndarray, dt_s: float) -> State:
    """Return the state one RK4 step of ``dt_s`` after ``x``, input ``u`` held, quaternion normalised."""
    half = 0.5 * dt_s
    k1 = derivative_t(x, u, p)
    k2 = derivative_t(_axpy(half, k1, x), u, p)
    k3 = derivative_t(_axpy(half, k2, x), u, p)
    k4 = derivative_t(_axpy(dt_s, k3, x), u, p)
    s = dt_s / 6.0
    return _normalised(
        (
            x[0] + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            x[1] + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            x[2] + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            x[3] + s * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            x[4] + s * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            x[5] + s * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
            x[6] + s * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
            x[7] + s * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
            x[8] + s * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
            x[9] + s * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9]),
            x[10] + s * (k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10]),
            x[11] + s * (k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11]),
            x[12] + s * (k1[12] + 2.0 * k2[12] + 2.0 * k3[12] + k4[12]),
        )
    )


@njit(cache=True)
def rk4_step(
    x: np.ndarray,  # (13,) state at t
    u: np.ndarray,  # (4,) [F_th, tau_x, tau_y, tau_z], held over the step
    p: np.ndarray,  # (N_PARAMS,) sim.params layout
    dt_s: float,
    out: np.ndarray,  # (13,) state at t + dt (may alias x)
) -> None:
    """Advance ``x`` by one RK4 step of ``dt_s`` into ``out``; allocates nothing."""
    store(rk4_t(as_tuple(x), (u[0], u[1], u[2], u[3]), p, dt_s), out)
