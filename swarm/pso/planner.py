"""Python face of the PSO planner: the public ``plan``/``cost`` calls and the agent's ``PsoPlanner``.

Two entry points because they have two kinds of caller. ``plan`` and ``cost`` are the public API
(docs/contract.md, "Planning"): they accept lists or arrays, validate everything and raise ``ValueError``
naming the argument, and are stateless. ``PsoPlanner`` is the agent's hot path: its inputs were
validated where they arrived from the network (validate once, at the wire: docs/design.md), so it skips validation, owns
its random stream, its warm start and its scratch buffers, and calls the kernel directly.

Validation is kept cheap because it runs on every public call: arrays that already are C-contiguous
float64 are not copied, shapes are checked on attributes, and finiteness and the sign of the desired
distances are checked by one compiled pass (``kernels.first_invalid``); NumPy reductions per array
cost more than the whole check.
"""

from __future__ import annotations

import math
import os

import numpy as np

from swarm.pso import kernels as _k
from swarm.pso.params import PlannerParams

__all__ = ["PsoPlanner", "cost", "plan", "should_plan"]

_DEFAULT = PlannerParams()
_DEFAULT_ARRAY = _DEFAULT.as_array()
_EMPTY_POINTS = np.empty((0, 2))
_EMPTY_DIST = np.empty(0)
_U64 = (1 << 64) - 1
# Ticks of a clock advanced by adding dt_s drift from exact multiples of tau by a few ulps; a plan is due
# when t_s has crossed a multiple of tau_s, counted with this tolerance in units of tau_s.
_TICK_TOL = 1e-6


def _as_float(value: object, name: str) -> np.ndarray:
    """``value`` as a writable C-contiguous float64 array, without copying when it already is one.

    A read-only array is copied: numba types it apart from a writable one, and a kernel met with a new
    type compiles again (seconds) inside the call.
    """
    if type(value) is np.ndarray and value.dtype == np.float64 and value.flags.c_contiguous and value.flags.writeable:
        return value
    try:
        a = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected numbers, got {type(value).__name__} ({exc})") from None
    return a if a.flags.writeable else a.copy()


def _vec2(value: object, name: str) -> np.ndarray:
    a = _as_float(value, name)
    if a.shape != (2,):
        raise ValueError(f"{name}: expected shape (2,), got {a.shape}")
    return a  # (2,)


def _points(value: object, name: str) -> np.ndarray:
    if type(value) is tuple and not value:
        return _EMPTY_POINTS
    a = _as_float(value, name)
    if a.ndim != 2 or a.shape[1] != 2:
        if a.size == 0:
            return _EMPTY_POINTS
        raise ValueError(f"{name}: expected shape (q, 2), got {a.shape}")
    return a  # (q, 2)


_NAMES = ("", "position_m", "target_m", "neighbours_m", "desired_m", "obstacles_m")


def _raise_invalid(code: int, arrays: tuple[np.ndarray, ...]) -> None:
    """Turn a ``kernels.first_invalid`` code into the ``ValueError`` that names the argument."""
    if code == 6:
        dd = arrays[3]
        j = int(np.argmin(dd))
        raise ValueError(f"desired_m: distances must be >= 0, got {dd[j]} at index {j}")
    a = arrays[code - 1]
    bad = a.flat[int(np.flatnonzero(~np.isfinite(a))[0])]
    raise ValueError(f"{_NAMES[code]}: values must be finite, got {bad}")


def _inputs(
    position_m: object,
    target_m: object,
    neighbours_m: object,
    desired_m: object,
    obstacles_m: object,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Check types and shapes of the public inputs; ``ValueError`` names the argument and says why.

    Finiteness and the sign of dd_ij are checked in compiled code (``kernels.first_invalid``), by the
    caller, inside its one kernel call when it can.
    """
    pos = _vec2(position_m, "position_m")
    target = _vec2(target_m, "target_m")
    nbr = _points(neighbours_m, "neighbours_m")
    if type(desired_m) is tuple and not desired_m:
        dd = _EMPTY_DIST
    else:
        dd = _as_float(desired_m, "desired_m")
        if dd.ndim != 1:
            if dd.size == 0:
                dd = _EMPTY_DIST
            else:
                raise ValueError(f"desired_m: expected shape (q,), got {dd.shape}")
    if dd.shape[0] != nbr.shape[0]:
        raise ValueError(
            f"desired_m: expected shape ({nbr.shape[0]},) to match neighbours_m {nbr.shape}, got {dd.shape}"
        )
    obs = _points(obstacles_m, "obstacles_m")
    return pos, target, nbr, dd, obs


def _seed_word(seed: int | np.random.Generator | None) -> np.uint64:
    """The kernel's uint64 seed: from an int (taken modulo 2**64), a Generator, or OS entropy."""
    if seed is None:
        return np.uint64(int.from_bytes(os.urandom(8), "little"))
    if isinstance(seed, np.random.Generator):
        return np.uint64(seed.bit_generator.random_raw())
    if isinstance(seed, int | np.integer):
        return np.uint64(int(seed) & _U64)
    raise ValueError(f"seed: expected an int, a numpy Generator or None, got {type(seed).__name__}")


def _param_array(params: PlannerParams | None) -> tuple[PlannerParams, np.ndarray]:
    if params is None:
        return _DEFAULT, _DEFAULT_ARRAY
    if not isinstance(params, PlannerParams):
        raise ValueError(f"params: expected PlannerParams or None, got {type(params).__name__}")
    return params, params.as_array()


def plan(
    position_m: object,
    target_m: object,
    neighbours_m: object,
    desired_m: object,
    obstacles_m: object = (),
    params: PlannerParams | None = None,
    seed: int | np.random.Generator | None = None,
    same_goal: object = None,
) -> np.ndarray:
    """The paper's h* for one agent: PSO minimum of L_i(h) (eq. 6) over [-h_max, h_max]^2.

    Args:
        position_m: x_i, (2,) world frame [m].
        target_m: Pd, (2,) world frame [m].
        neighbours_m: x_j, (q, 2) world frame [m]; those farther than ``params.range_m`` are ignored.
        desired_m: dd_ij, (q,) [m], >= 0, one per neighbour.
        obstacles_m: x_obs_k, (m, 2) nearest obstacle points [m]; those beyond ``params.d_obs_m``
            are ignored.
        params: planner settings; Table 1 defaults when None. The defaults include our separation and
            obstacle guards (zero outside c + guard_margin_m and obstacle_guard_m); pass
            ``PlannerParams(guard=False)`` for the paper's cost exactly.
        seed: int or Generator for a reproducible h* (same seed, same h* bit for bit); None draws one.
        same_goal: (q,) bools, whether each neighbour shares this agent's goal (target and radius).
            True: the paper's formation term a_ij |d_ij - dd_ij|; False: only the one-sided separation
            a_ij max(0, dd_ij - d_ij) and the passing-side preference (docs/goals.md). None: all True,
            the paper's cost.

    Returns:
        h*, shape (2,) [m]; the reference handed to the controller is x_i + h* (eq. 8). Never costs
        more than h = 0. Does not block beyond the computation (~tens of microseconds).

    Raises:
        ValueError: an input has a wrong shape, a non-finite value or a negative desired distance; the
            message names the argument.
    """
    if same_goal is None:
        h, word = _plan_fast(position_m, target_m, neighbours_m, desired_m, obstacles_m, params, seed)
        if h is not None:
            return h
    else:
        word = None
    return _plan_checked(position_m, target_m, neighbours_m, desired_m, obstacles_m, params, seed, same_goal, word)


# The fast path's kernel compiles (or loads) for the one set of argument types ``plan`` passes it, then
# refuses any other with a TypeError instead of compiling again (a list, an int array, a strided view,
# a read-only input): those take the checked path, which converts them. In a process flying the kernels
# compiled ahead of time (`swarm.kernels.use_compiled`, an agent's), the module holds no such kernel:
# every call takes the checked path, whose kernels then run as plain Python (slow, but the same plan).
_FAST = {"ready": False, "usable": False}


def _prime_fast() -> None:
    if hasattr(_k.plan_checked, "disable_compile"):  # a numba dispatcher (else no fast path: see above)
        pts = np.zeros((1, 2))
        _k.plan_checked(np.zeros(2), np.ones(2), pts, np.ones(1), pts, _DEFAULT_ARRAY, 1, 0, 0, np.uint64(0),
                        np.empty(2))  # fmt: skip
        _k.plan_checked.disable_compile()
        _FAST["usable"] = True
    _FAST["ready"] = True


def _plan_fast(
    position_m: object,
    target_m: object,
    neighbours_m: object,
    desired_m: object,
    obstacles_m: object,
    params: PlannerParams | None,
    seed: object,
) -> tuple[np.ndarray | None, np.uint64 | None]:
    """``plan`` in one kernel call when every input already is what the kernel takes; else (None, seed word).

    Takes an integer seed or None (OS entropy, whose word is handed on to the checked path on a fall back).
    Anything irregular (a type, a shape, a bad value, params or seed of another kind) falls back before
    any error is raised, so that errors come from the checked path, in its order.
    """
    if params is None:
        prm, p = _DEFAULT, _DEFAULT_ARRAY
    elif type(params) is PlannerParams:
        prm, p = params, params.as_array()
    else:
        return None, None
    if type(seed) is int or isinstance(seed, np.integer):
        word = np.uint64(int(seed) & _U64)
    elif seed is None:
        word = _seed_word(None)
    else:  # a Generator is drawn from only once the inputs passed, as the checked path does
        return None, None
    if not _FAST["usable"]:  # one look-up per call once primed
        if not _FAST["ready"]:
            _prime_fast()
        if not _FAST["usable"]:
            return None, word
    h = np.empty(2)  # (2,)
    try:
        f = _k.plan_checked(position_m, target_m, neighbours_m, desired_m, obstacles_m, p, prm.n_particles,
                            prm.n_iters, prm.n_polish, word, h)
    except (TypeError, ValueError):  # not the kernel's argument types (numba cannot even type []): the
        return None, word  # checked path converts or refuses them
    return (h, word) if f >= 0.0 else (None, word)


def _plan_checked(
    position_m: object,
    target_m: object,
    neighbours_m: object,
    desired_m: object,
    obstacles_m: object,
    params: PlannerParams | None,
    seed: object,
    same_goal: object,
    word: np.uint64 | None,
) -> np.ndarray:
    """``plan`` with every input checked and converted; ``word``: the seed word already drawn, or None."""
    pos, target, nbr, dd, obs = _inputs(position_m, target_m, neighbours_m, desired_m, obstacles_m)
    prm, p = _param_array(params)
    h = np.empty(2)  # (2,)
    if same_goal is not None:
        sep = _separation_weights(same_goal, nbr.shape[0])
        code = _k.first_invalid(pos, target, nbr, dd, obs)
        if code:
            _raise_invalid(code, (pos, target, nbr, dd, obs))
        word = _seed_word(seed) if word is None else word
        _k.pso_solve_mixed(pos, target, nbr, dd, sep, nbr.shape[0], obs, obs.shape[0], p, prm.n_particles,
                           prm.n_iters, prm.n_polish, word, h, False, np.empty((6, _k.lane_columns(nbr.shape[0]))),
                           np.empty((3, _k.lane_columns(obs.shape[0]))), np.empty((prm.n_particles, 7)), h)
        return h
    word = _seed_word(seed) if word is None else word
    f = _k.pso_solve_checked(pos, target, nbr, dd, obs, p, prm.n_particles, prm.n_iters, prm.n_polish, word, h)
    if f < 0.0:
        _raise_invalid(int(-f), (pos, target, nbr, dd, obs))
    return h


def cost(
    h: object,
    position_m: object,
    target_m: object,
    neighbours_m: object,
    desired_m: object,
    obstacles_m: object = (),
    params: PlannerParams | None = None,
    same_goal: object = None,
) -> float:
    """L_i(h) of eq. 6 (a_ij of eq. 3 from the current distances), with the filtering of ``plan``.

    ``h`` is the displacement (2,) [m]; it is not restricted to the box. ``same_goal`` as in ``plan``.
    Raises ``ValueError`` as ``plan``.
    """
    hv = _vec2(h, "h")
    hx, hy = float(hv[0]), float(hv[1])
    if not (math.isfinite(hx) and math.isfinite(hy)):
        raise ValueError(f"h: values must be finite, got ({hx}, {hy})")
    pos, target, nbr, dd, obs = _inputs(position_m, target_m, neighbours_m, desired_m, obstacles_m)
    code = _k.first_invalid(pos, target, nbr, dd, obs)
    if code:
        _raise_invalid(code, (pos, target, nbr, dd, obs))
    _, p = _param_array(params)
    if same_goal is not None:
        sep = _separation_weights(same_goal, nbr.shape[0])
        return float(_k.filtered_cost_mixed(hx, hy, pos, target, nbr, dd, sep, obs, p))
    return float(_k.filtered_cost(hx, hy, pos, target, nbr, dd, obs, p))


def _with(p: np.ndarray, index: int, value: float) -> np.ndarray:
    """A read-only copy of the kernel vector `p` with `p[index] = value`.

    Read-only like ``PlannerParams.as_array()``: numba compiles a kernel per argument type, and a
    writable array is another type, so a writable copy made the first plan after a target with its
    own radius load (or compile) the planner kernel inside the control loop, after ``warm_up``.
    """
    out = p.copy()
    out[index] = value
    out.flags.writeable = False
    return out


def _separation_weights(same_goal: object, q: int) -> np.ndarray:
    """The kernels' per-neighbour ``sep`` (0.0: formation neighbour, 1.0: separation only) from bools."""
    try:
        same = np.asarray(same_goal, dtype=bool).reshape(-1) if q or np.size(same_goal) else np.zeros(0, bool)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"same_goal: expected booleans ({exc})") from None
    if same.shape != (q,):
        raise ValueError(f"same_goal: expected shape ({q},) to match neighbours_m, got {same.shape}")
    return np.where(same, 0.0, 1.0)


class PsoPlanner:
    """The planner of one agent: its random stream, its warm start and its scratch buffers.

    ``solve`` does no validation: pass C-contiguous float64 arrays that are finite, shaped as documented
    and with q matching between ``nbr`` and ``dd`` (the agent validated them at the wire).
    """

    def __init__(self, params: PlannerParams | None = None, seed: int | np.random.Generator | None = None) -> None:
        """Use ``params`` (Table 1 defaults when None); ``seed`` seeds the Generator the planner owns."""
        self.params, self._p = _param_array(params)
        self._rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self._bits = self._rng.bit_generator
        self._warm = np.zeros(2)  # (2,) last h*
        self._has_warm = False
        self._use_warm = self.params.warm_start
        self._np = self.params.n_particles
        self._ni = self.params.n_iters
        self._npol = self.params.n_polish
        self._sw = np.empty((self._np, 7))  # particle state, layout in kernels.pso_solve_buffers
        self._nb = np.empty((6, _k.lane_columns(0)))  # (6, >=lane_columns(q)) kept neighbours, grown on demand
        self._zeros = np.zeros(0)  # (q,) every neighbour a formation neighbour, grown on demand
        self._ob = np.empty((3, _k.lane_columns(0)))  # (3, >=lane_columns(m)) kept obstacle points, grown on demand

    def reset(self) -> None:
        """Forget the warm start (after a jump of target, a landing, ...)."""
        self._has_warm = False

    def solve(
        self,
        position: np.ndarray,  # (2,) x_i [m]
        target: np.ndarray,  # (2,) Pd [m]
        nbr: np.ndarray,  # (q, 2) x_j [m]
        dd: np.ndarray,  # (q,) dd_ij [m]
        obs: np.ndarray = _EMPTY_POINTS,  # (m, 2) x_obs_k [m]
        dd_ip_m: float | None = None,
        sep: np.ndarray | None = None,  # (q,) float64: 0.0 formation neighbour, > 0 separation weight
        pass_gain: float | None = None,
    ) -> tuple[np.ndarray, float]:
        """h* (2,) and L_i(h*); filters by range as ``plan`` does; warm-started when ``params.warm_start``.

        ``dd_ip_m`` overrides ``params.dd_ip_m`` for this and later calls (a target command may carry
        its own radius, docs/contract.md, "Commands"). ``sep`` says, per neighbour, whether it shares this
        agent's goal (0.0: the paper's formation term) or not (> 0: only a one-sided separation term of
        that weight, and the passing-side preference); None: every neighbour shares it. ``pass_gain``
        overrides ``params.pass_gain`` for this and later calls (the agent raises it while it makes no
        progress).
        """
        if dd_ip_m is not None and dd_ip_m != self._p[_k.P_DD_IP]:
            self._p = _with(self._p, _k.P_DD_IP, dd_ip_m)
        if pass_gain is not None and pass_gain != self._p[_k.P_PASS_GAIN]:
            self._p = _with(self._p, _k.P_PASS_GAIN, pass_gain)
        q = nbr.shape[0]
        m = obs.shape[0]
        if self._nb.shape[1] < q:
            self._nb = np.empty((6, _k.lane_columns(max(q, 2 * self._nb.shape[1]))))
        if sep is None:
            if self._zeros.shape[0] < q:
                self._zeros = np.zeros(max(q, 2 * self._zeros.shape[0]))
            sep = self._zeros
        if self._ob.shape[1] < m:
            self._ob = np.empty((3, _k.lane_columns(max(m, 2 * self._ob.shape[1]))))
        h = np.empty(2)  # (2,)
        f = _k.pso_solve_mixed(position, target, nbr, dd, sep, q, obs, m, self._p, self._np, self._ni, self._npol,
                                 np.uint64(self._bits.random_raw()), self._warm,
                                 self._use_warm and self._has_warm, self._nb, self._ob, self._sw, h)
        self._warm[:] = h
        self._has_warm = True
        return h, f


def should_plan(
    t_s: float,
    last_plan_t_s: float | None,
    min_neighbour_distance: float,
    params: PlannerParams | None = None,
) -> bool:
    """The trigger of Algorithm 1: plan when some d_ij < c, or when t is a multiple of tau.

    "t is a multiple of tau" is read as "a multiple of tau has been reached since the last plan": the
    period index floor(t / tau + 1e-6) is compared with the last plan's. The 1e-6 of a period absorbs the
    drift of a clock advanced by adding dt (0.1 + 0.2 = 0.30000000000000004) and a jittery real-time tick
    still plans once per period, locked to the multiples of tau. ``last_plan_t_s`` None (never planned)
    plans; ``min_neighbour_distance`` is inf when there is no neighbour.
    """
    prm = _DEFAULT if params is None else params
    if min_neighbour_distance < prm.c_m or last_plan_t_s is None:
        return True
    tau = prm.tau_s
    return math.floor(t_s / tau + _TICK_TOL) > math.floor(last_plan_t_s / tau + _TICK_TOL)
