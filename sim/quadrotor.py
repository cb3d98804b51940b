"""Stateful vehicle shells over the kernels: ``Quadrotor`` (one) and ``QuadrotorBatch`` / ``step_many``.

Why this shape: the agent loop asks for "fly towards this reference for tau seconds" (docs/paper.md,
Algorithm 1, tau = 0.1 s), which is ~50 integration steps at dt = 2 ms. Doing those sub-steps inside
one njit call (controller + RK4 + ground, zero-order hold per step) keeps the Python overhead to one
call per planning tick. A lockstep simulator of hundreds of agents uses ``step_many``, which runs
every vehicle for ``n_steps`` in one call. The shells validate input once and hold the buffers; they
do no I/O. The heading reference is the yaw at reset, held (docs/paper.md "Control": yaw is held).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim.controller import control_t
from sim.dynamics import as_tuple, ground_t, store
from sim.integrators import rk4_t
from sim.params import ControlGains, QuadParams
from sim.ready import AlwaysReady
from sim.state import N_STATE, OMEGA, POS, QUAT, VEL, make_state
from swarm.kernels import njit

Vec3 = Sequence[float] | np.ndarray
_DEFAULT_PARAMS = QuadParams()  # frozen, so sharing the default instance is safe
_DEFAULT_GAINS = ControlGains()


@njit(cache=True)
def advance(
    x: np.ndarray,  # (13,) in place
    ref_pos_w: np.ndarray,  # (3,)
    yaw_ref: float,
    motors_on: bool,
    n_steps: int,
    gains: np.ndarray,  # (N_GAINS,)
    p: np.ndarray,  # (N_PARAMS,)
    dt_s: float,
    u_out: np.ndarray,  # (4,) receives the input of the last step
) -> None:
    """Controller (ZOH) + RK4 + ground, ``n_steps`` times; the state is carried in registers."""
    rx, ry, rz = ref_pos_w[0], ref_pos_w[1], ref_pos_w[2]
    cy = math.cos(0.5 * yaw_ref)
    sy = math.sin(0.5 * yaw_ref)
    xt = as_tuple(x)
    u = (0.0, 0.0, 0.0, 0.0)
    for _ in range(n_steps):
        if motors_on:
            u = control_t(xt, rx, ry, rz, cy, sy, gains, p)
        xt = ground_t(rk4_t(xt, u, p, dt_s), p, dt_s)
    store(xt, x)
    for i in range(4):
        u_out[i] = u[i]


@njit(cache=True, nogil=True)  # the agent's state callback may run meanwhile
def simulate(
    x: np.ndarray,  # (13,) float64, advanced in place
    ref_pos_w: np.ndarray,  # (3,) float64, m, world
    yaw_ref: float,
    motors_on: bool,
    n_steps: int,
    gains_arr: np.ndarray,  # (N_GAINS,)
    params_arr: np.ndarray,  # (N_PARAMS,)
    dt_s: float,
    u_out: np.ndarray,  # (4,) float64, receives the input of the last step
) -> None:
    """Advance one vehicle ``n_steps`` control + RK4 + ground steps of ``dt_s``, in place. No checks."""
    advance(x, ref_pos_w, yaw_ref, motors_on, n_steps, gains_arr, params_arr, dt_s, u_out)


@njit(cache=True)
def step_many(
    X: np.ndarray,  # noqa: N803  (N, 13) float64, advanced in place
    refs: np.ndarray,  # (N, 3) float64, m, world
    motors_on: np.ndarray,  # (N,) bool
    n_steps: int,
    gains_arr: np.ndarray,  # (N_GAINS,)
    params_arr: np.ndarray,  # (N_PARAMS,)
    dt_s: float,
    yaw_refs: np.ndarray | None = None,  # (N,) float64, rad, held heading; None -> all 0
) -> None:
    """Advance N independent vehicles ``n_steps`` steps of ``dt_s`` each, in place, in one call.

    Raises ValueError (naming the argument) on a wrong shape, non-finite ``refs``/``yaw_refs``,
    ``n_steps < 0`` or ``dt_s`` not finite and > 0. Single-threaded: one vehicle after another.
    """
    n = X.shape[0]
    if X.shape[1] != N_STATE:
        raise ValueError("X must have shape (N, 13)")
    if refs.shape[0] != n or refs.shape[1] != 3:
        raise ValueError("refs must have shape (N, 3)")
    if motors_on.shape[0] != n:
        raise ValueError("motors_on must have shape (N,)")
    yaw = np.zeros(n) if yaw_refs is None else yaw_refs
    if yaw.shape[0] != n:
        raise ValueError("yaw_refs must have shape (N,)")
    if n_steps < 0:
        raise ValueError("n_steps must be >= 0")
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError("dt_s must be finite and > 0")
    for i in range(n):
        if not (np.isfinite(refs[i, 0]) and np.isfinite(refs[i, 1]) and np.isfinite(refs[i, 2])):
            raise ValueError("refs must be finite")
        if not np.isfinite(yaw[i]):
            raise ValueError("yaw_refs must be finite")
    u = np.empty(4)
    for i in range(n):
        advance(X[i], refs[i], yaw[i], motors_on[i], n_steps, gains_arr, params_arr, dt_s, u)


def _vec3(value: Vec3, name: str) -> np.ndarray:
    """Return ``value`` as a finite (3,) float64 array or raise ValueError naming ``name``."""
    if type(value) is np.ndarray and value.shape == (3,) and value.dtype == np.float64:
        # the agent's hot path (a reference array every tick): three scalar checks, no temporaries
        if math.isfinite(value[0]) and math.isfinite(value[1]) and math.isfinite(value[2]):
            return value
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}") from exc
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return arr


def _n_steps(duration_s: float, dt_s: float) -> int:
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
    return round(duration_s / dt_s)


def _check_dt(dt_s: float) -> float:
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    return float(dt_s)


class Quadrotor(AlwaysReady):
    """One simulated quadrotor: eq. 10 model, eq. 11-13 controller, RK4 at ``dt_s``, ground at z = 0."""

    def __init__(
        self, params: QuadParams = _DEFAULT_PARAMS, gains: ControlGains = _DEFAULT_GAINS, dt_s: float = 0.002
    ) -> None:
        """Build a vehicle at rest at the origin; raises ValueError if ``dt_s`` is not finite and > 0."""
        self.params = params
        self.gains = gains
        self.dt_s = _check_dt(dt_s)
        self._p = params.as_array()  # (N_PARAMS,)
        self._g = gains.as_array()  # (N_GAINS,)
        self._u = np.zeros(4)  # (4,) input of the last step
        self._x = make_state()  # (13,)
        self._yaw = np.zeros(1)  # (1,) the held heading reference, rad
        self._t_s = 0.0

    def attach(self, state: np.ndarray, yaw: np.ndarray, last_input: np.ndarray) -> None:
        """Keep the vehicle's state in `state` (13,), its heading in `yaw` (1,) and its input in `last_input` (4,).

        The arrays are rows of a batch's (agents.batch.CoreBatch steps them in one compiled call); what
        the vehicle holds now is copied in, and from then on the vehicle and the batch see one state.
        """
        state[:] = self._x
        yaw[:] = self._yaw
        last_input[:] = self._u
        self._x, self._yaw, self._u = state, yaw, last_input

    def reset(self, pos_w: Vec3 = (0.0, 0.0, 0.0), vel_w: Vec3 = (0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        """Put the vehicle at ``pos_w`` (m) with ``vel_w`` (m/s), level, heading ``yaw_rad`` (held); t = 0."""
        if not np.isfinite(yaw_rad):
            raise ValueError(f"yaw_rad must be finite, got {yaw_rad!r}")
        self._x[:] = make_state(_vec3(pos_w, "pos_w"), _vec3(vel_w, "vel_w"), float(yaw_rad))
        self._yaw[0] = float(yaw_rad)
        self._u[:] = 0.0
        self._t_s = 0.0

    def step(self, ref_pos_w: Vec3, duration_s: float, motors_on: bool = True) -> None:
        """Fly towards ``ref_pos_w`` (m, world) for ``round(duration_s / dt_s)`` steps; blocks, no I/O.

        ``motors_on=False`` applies zero thrust and torque. Raises ValueError on a non-finite or
        wrongly shaped reference or a negative / non-finite duration.
        """
        ref = _vec3(ref_pos_w, "ref_pos_w")
        n = _n_steps(duration_s, self.dt_s)
        simulate(self._x, ref, float(self._yaw[0]), bool(motors_on), n, self._g, self._p, self.dt_s, self._u)
        self._t_s += n * self.dt_s

    def push(self, dpos_m: Vec3 = (0.0, 0.0, 0.0), dvel_mps: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Displace the vehicle by ``dpos_m`` and add ``dvel_mps`` at once (docs/paper.md section 4.2)."""
        dp = _vec3(dpos_m, "dpos_m")
        dv = _vec3(dvel_mps, "dvel_mps")
        self._x[POS] += dp
        self._x[VEL] += dv

    @property
    def pos_w(self) -> np.ndarray:
        """Position (3,) m, world (copy)."""
        return self._x[POS].copy()

    @property
    def vel_w(self) -> np.ndarray:
        """Velocity (3,) m/s, world (copy)."""
        return self._x[VEL].copy()

    @property
    def quat_wxyz(self) -> np.ndarray:
        """Attitude (4,) wxyz body->world (copy)."""
        return self._x[QUAT].copy()

    @property
    def omega_b(self) -> np.ndarray:
        """Body rates (3,) rad/s (copy)."""
        return self._x[OMEGA].copy()

    @property
    def state(self) -> np.ndarray:
        """Full state (13,) float64, sim/state.py layout (copy)."""
        return self._x.copy()

    @property
    def last_input(self) -> np.ndarray:
        """Input of the last step (4,) [F_th N, tau_x, tau_y, tau_z N m] (copy)."""
        return self._u.copy()

    @property
    def yaw_ref_rad(self) -> float:
        """Held heading reference, rad."""
        return float(self._yaw[0])

    @property
    def t_s(self) -> float:
        """Simulated time since reset, s."""
        return self._t_s


class QuadrotorBatch:
    """``n`` independent quadrotors stepped together by ``step_many`` (lockstep simulation)."""

    def __init__(
        self,
        n: int,
        params: QuadParams = _DEFAULT_PARAMS,
        gains: ControlGains = _DEFAULT_GAINS,
        dt_s: float = 0.002,
    ) -> None:
        """Build ``n`` vehicles at rest at the origin; raises ValueError on n < 1 or a bad ``dt_s``."""
        if int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)
        self.params = params
        self.gains = gains
        self.dt_s = _check_dt(dt_s)
        self._p = params.as_array()
        self._g = gains.as_array()
        self._X = np.tile(make_state(), (self.n, 1))  # (n, 13)
        self._yaw = np.zeros(self.n)  # (n,)
        self._t_s = 0.0

    def reset(self, pos_w: np.ndarray, yaw_rad: np.ndarray | None = None) -> None:
        """Put vehicle i at ``pos_w[i]`` (n, 3) m, at rest, level, heading ``yaw_rad[i]`` (n,); t = 0."""
        pos = self._array(pos_w, (self.n, 3), "pos_w")
        yaw = np.zeros(self.n) if yaw_rad is None else self._array(yaw_rad, (self.n,), "yaw_rad")
        for i in range(self.n):
            self._X[i] = make_state(pos[i], yaw_rad=yaw[i])
        self._yaw = yaw
        self._t_s = 0.0

    def step(self, refs: np.ndarray, duration_s: float, motors_on: np.ndarray | bool = True) -> None:
        """Fly vehicle i towards ``refs[i]`` (n, 3) m for ``round(duration_s / dt_s)`` steps; blocks."""
        ref = self._array(refs, (self.n, 3), "refs")
        on = np.broadcast_to(np.asarray(motors_on, dtype=np.bool_), (self.n,)).copy()
        n_steps = _n_steps(duration_s, self.dt_s)
        step_many(self._X, ref, on, n_steps, self._g, self._p, self.dt_s, self._yaw)
        self._t_s += n_steps * self.dt_s

    def push(self, i: int, dpos_m: Vec3 = (0.0, 0.0, 0.0), dvel_mps: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Displace vehicle ``i`` by ``dpos_m`` and add ``dvel_mps`` at once."""
        self._X[i, POS] += _vec3(dpos_m, "dpos_m")
        self._X[i, VEL] += _vec3(dvel_mps, "dvel_mps")

    @staticmethod
    def _array(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
        arr = np.ascontiguousarray(value, dtype=np.float64)
        if arr.shape != shape or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be a finite array of shape {shape}, got {arr.shape}")
        return arr

    @property
    def pos_w(self) -> np.ndarray:
        """Positions (n, 3) m, world (copy)."""
        return self._X[:, POS].copy()

    @property
    def vel_w(self) -> np.ndarray:
        """Velocities (n, 3) m/s, world (copy)."""
        return self._X[:, VEL].copy()

    @property
    def state(self) -> np.ndarray:
        """All states (n, 13) float64 (copy)."""
        return self._X.copy()

    @property
    def t_s(self) -> float:
        """Simulated time since reset, s."""
        return self._t_s
