"""numba kernels of the planner: the cost L_i(h) of Belkadi et al. (2017) and the PSO that minimises it.

Why the module is shaped this way:

- Kernels take only arrays and scalars. The planner's settings arrive packed in one float64 vector whose
  layout is given by the ``P_*`` index constants below (``PlannerParams.as_array()`` builds it), so the
  kernels never see a pydantic model and a change of settings never triggers a recompilation.
- Range filtering (Algorithm 1: neighbours within ``range_m``, obstacles within ``d_obs_m``) and the
  neighbour weights a_ij (eq. 3, which depend on the *current* distance d_ij, not on h) are done once
  per solve, before the particle loop; the loop then evaluates a cost with precomputed weights only.
- Randomness is a splitmix64 stream inside the kernel, started from a uint64 seed that the caller draws
  from a ``np.random.Generator`` it owns. The same seed gives the same h* bit for bit, and no array of
  random numbers has to be drawn in Python per solve.
- ``pso_solve`` (one agent) and ``pso_solve_many`` (B agents, padded arrays + counts) both call the same
  ``pso_solve_buffers`` on views, so they agree exactly. ``PsoPlanner`` calls ``pso_solve_buffers``
  itself with scratch arrays it owns, so its hot path allocates nothing but the returned h*.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from swarm.kernels import intrinsic, njit

if TYPE_CHECKING:  # the code generators' types: llvmlite is imported only where numba compiles
    from llvmlite import ir

# Layout of the float64 parameter vector (PlannerParams.as_array()).
P_RHO = 0  # rho, weight of the target term (eq. 6)
P_SIGMA = 1  # sigma, softness of the barrier terms (eq. 3 and 6)
P_C = 2  # c, safety distance [m]
P_D_OBS = 3  # d_obs, obstacle detection range [m]
P_H_MAX = 4  # bound of each component of h [m]
P_RANGE = 5  # l, neighbourhood range [m] (eq. 2)
P_DD_IP = 6  # dd_ip, desired distance to the target [m]
P_INERTIA = 7  # PSO inertia w (Clerc constriction chi)
P_C1 = 8  # PSO cognitive coefficient
P_C2 = 9  # PSO social coefficient
P_VMAX = 10  # velocity clamp as a fraction of the box width 2 * h_max
P_GUARD = 11  # separation guard: candidate distance to a neighbour below which GUARD_GAIN applies [m]; 0 = off
P_GUARD_OBS = 12  # obstacle guard: candidate distance to an obstacle surface point, same rule [m]; 0 = off
P_PASS_GAIN = 13  # passing-side preference per separation-only neighbour ahead (cost per metre of h); 0 = off
P_PASS_RANGE = 14  # neighbours ahead closer than this add the passing-side preference [m]
N_PARAMS = 15
# Cost per metre of intrusion into a guard distance. Far above any slope of the paper's terms (rho = 5,
# a_ij <= 1 + e^(c / sigma)), so inside the guard it dominates: the guard acts as a wall, and outside it
# the cost is the paper's exactly (beyond the paper: its soft terms alone let agents meet, see docs/paper.md).
GUARD_GAIN = 1000.0

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S32 = np.uint64(32)
_LOW32 = np.uint64(0xFFFFFFFF)
_INV32 = 1.0 / 4294967296.0
# fastmath without "nnan"/"ninf", on every kernel that inlines ``_cost`` (an inlined function takes its
# caller's flags): lets LLVM vectorise the neighbour sum, keeps comparisons with inf exact.
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}

# The obstacle term of 4 obstacles at once (``_obstacle_lanes``), exp included: x = k ln2 + r, |r| <= ln2 / 2
# (Cody-Waite, ln2 in two parts), exp(r) by its Taylor polynomial of degree 13 (remainder < 5e-18
# relative) evaluated by Estrin's scheme (depth 4 instead of Horner's 13), times 2^k built in the exponent
# bits. Within 2 ulp of the C library's exp, most results equal to it (tests/unit/test_planner.py).
_LANES = 4
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5 * 2**52: k + _ROUND holds the integer k in its low mantissa bits
_ROUND_BITS = 0x4338000000000000
_EXP_LO = -708.0  # below: 0 (the C library's exp is subnormal there, < 3.3e-308)
_EXP_HI = 709.0  # above: inf (the C library's exp overflows from 709.78)
_TAYLOR = tuple(1.0 / math.factorial(n) for n in range(14))


def _vec_exp(builder: ir.IRBuilder, x0: ir.Value) -> ir.Value:
    """The exp of each lane of x0, in LLVM vector IR without fast-math flags (the rounding must not fold)."""
    from llvmlite import ir
    from numba.core import cgutils

    vec = x0.type
    n_lanes = vec.count
    ivec = ir.VectorType(ir.IntType(64), n_lanes)

    def const(v: float) -> ir.Constant:
        return ir.Constant(vec, [v] * n_lanes)

    def intr(name: str, n: int) -> ir.Function:
        return cgutils.get_or_insert_function(builder.module, ir.FunctionType(vec, [vec] * n), f"{name}.v{n_lanes}f64")

    fma = intr("llvm.fma", 3)
    low = builder.fcmp_ordered("<", x0, const(_EXP_LO))
    high = builder.fcmp_ordered(">", x0, const(_EXP_HI))
    x = builder.select(low, const(_EXP_LO), builder.select(high, const(_EXP_HI), x0))
    kf = builder.call(intr("llvm.rint", 1), [builder.fmul(x, const(_LOG2E))])
    r = builder.call(fma, [kf, const(-_LN2_HI), x])
    r = builder.call(fma, [kf, const(-_LN2_LO), r])
    # Estrin: pairs c_2i + c_2i+1 r, then pairs of pairs with r^2, r^4, r^8 (depth 4 instead of 13)
    terms = [builder.call(fma, [const(_TAYLOR[i + 1]), r, const(_TAYLOR[i])]) for i in range(0, 14, 2)]
    power = builder.fmul(r, r)
    while len(terms) > 1:
        nxt = [builder.call(fma, [terms[i + 1], power, terms[i]]) for i in range(0, len(terms) - 1, 2)]
        if len(terms) % 2:
            nxt.append(terms[-1])
        terms = nxt
        power = builder.fmul(power, power)
    k = builder.sub(builder.bitcast(builder.fadd(kf, const(_ROUND)), ivec), ir.Constant(ivec, [_ROUND_BITS] * n_lanes))
    scale = builder.bitcast(builder.shl(builder.add(k, ir.Constant(ivec, [1023] * n_lanes)),
                                        ir.Constant(ivec, [52] * n_lanes)), vec)
    e = builder.fmul(terms[0], scale)
    return builder.select(low, const(0.0), builder.select(high, const(math.inf), e))


def _lane_sum(builder: ir.IRBuilder, v: ir.Value) -> ir.Value:
    """The lanes of v added pairwise in a fixed order."""
    from llvmlite import ir

    lanes = [builder.extract_element(v, ir.Constant(ir.IntType(32), i)) for i in range(v.type.count)]
    while len(lanes) > 1:
        lanes = [builder.fadd(lanes[i], lanes[i + 1]) for i in range(0, len(lanes), 2)]
    return lanes[0]


@intrinsic(plain=lambda: _obstacle_terms)
def _obstacle_lanes(typingctx, ox, oy, og, k0, x, y, c_over_sigma, inv_sigma):  # noqa: ANN001, ANN202
    """The obstacle terms of the obstacles k0 .. k0 + _LANES - 1 in one vector pass.

    That is the sum over l of exp(c / sigma - d_l / sigma) + GUARD_GAIN max(0, guard_l - d_l), d_l the
    distance from (x, y) to (ox, oy)[k0 + l]; the rows must hold k0 + _LANES columns.

    LLVM emits the lanes as vector instructions (one AVX2 register), so 4 obstacles cost about one exp
    of the C library; the lanes are added in a fixed order, and no fast-math flag of the caller reaches
    this code, so the result is the same on every call.
    """
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils

    sig = types.float64(ox, oy, og, types.intp, types.float64, types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        vec = ir.VectorType(ir.DoubleType(), _LANES)

        def row(i: int) -> ir.Value:
            ary = context.make_array(signature.args[i])(context, builder, args[i])
            return builder.load(builder.bitcast(builder.gep(ary.data, [args[3]]), vec.as_pointer()), align=8)

        def splat(v: ir.Value) -> ir.Value:
            return _splat(builder, v, vec)

        dx = builder.fsub(row(0), splat(args[4]))
        dy = builder.fsub(row(1), splat(args[5]))
        sqrt = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vec, [vec]), f"llvm.sqrt.v{_LANES}f64")
        d = builder.call(sqrt, [builder.fadd(builder.fmul(dx, dx), builder.fmul(dy, dy))])
        e = _vec_exp(builder, builder.fsub(splat(args[6]), builder.fmul(d, splat(args[7]))))
        zero = ir.Constant(vec, [0.0] * _LANES)
        gap = builder.fsub(row(2), d)
        wall = builder.fmul(ir.Constant(vec, [GUARD_GAIN] * _LANES),
                            builder.select(builder.fcmp_ordered(">", gap, zero), gap, zero))
        return _lane_sum(builder, builder.fadd(e, wall))

    return sig, codegen


@intrinsic(plain=lambda: _neighbour_terms)
def _neighbour_lanes(typingctx, nx, ny, nw, ns, ng, ndd, k0, x, y):  # noqa: ANN001, ANN202
    """The neighbour terms of the neighbours k0 .. k0 + _LANES - 1 in one vector pass.

    That is the sum over l of w |d - dd| + s max(0, dd - d) + GUARD_GAIN max(0, guard - d) (the rows of
    ``nb``, layout in ``_cost``), d the distance of neighbour k0 + l to (x, y).

    The lanes are added in a fixed order, as in ``_obstacle_lanes``.
    """
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils

    sig = types.float64(nx, ny, nw, ns, ng, ndd, types.intp, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        vec = ir.VectorType(ir.DoubleType(), _LANES)

        def row(i: int) -> ir.Value:
            ary = context.make_array(signature.args[i])(context, builder, args[i])
            return builder.load(builder.bitcast(builder.gep(ary.data, [args[6]]), vec.as_pointer()), align=8)

        zero = ir.Constant(vec, [0.0] * _LANES)

        def pos(v: ir.Value) -> ir.Value:
            return builder.select(builder.fcmp_ordered(">", v, zero), v, zero)

        dx = builder.fsub(row(0), _splat(builder, args[7], vec))
        dy = builder.fsub(row(1), _splat(builder, args[8], vec))
        sqrt = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vec, [vec]), f"llvm.sqrt.v{_LANES}f64")
        d = builder.call(sqrt, [builder.fadd(builder.fmul(dx, dx), builder.fmul(dy, dy))])
        e = builder.fsub(d, row(5))
        fabs = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vec, [vec]), f"llvm.fabs.v{_LANES}f64")
        t = builder.fadd(builder.fmul(row(2), builder.call(fabs, [e])), builder.fmul(row(3), pos(builder.fneg(e))))
        t = builder.fadd(t, builder.fmul(ir.Constant(vec, [GUARD_GAIN] * _LANES), pos(builder.fsub(row(4), d))))
        return _lane_sum(builder, t)

    return sig, codegen


def _lanes_added(t: list[float]) -> float:
    """Four lanes added pairwise, in the vector passes' order."""
    return (t[0] + t[1]) + (t[2] + t[3])


def _obstacle_terms(ox, oy, og, k0, x, y, c_over_sigma, inv_sigma):  # noqa: ANN001, ANN202
    """``_obstacle_lanes`` in plain Python (a kernel the compiled module lacks): the C library's exp."""
    t = []
    for k in range(k0, k0 + _LANES):
        d = math.sqrt((ox[k] - x) ** 2 + (oy[k] - y) ** 2)
        t.append(math.exp(c_over_sigma - d * inv_sigma) + GUARD_GAIN * max(0.0, og[k] - d))
    return _lanes_added(t)


def _neighbour_terms(nx, ny, nw, ns, ng, ndd, k0, x, y):  # noqa: ANN001, ANN202
    """``_neighbour_lanes`` in plain Python (a kernel the compiled module lacks)."""
    t = []
    for j in range(k0, k0 + _LANES):
        d = math.sqrt((nx[j] - x) ** 2 + (ny[j] - y) ** 2)
        e = d - ndd[j]
        t.append(nw[j] * abs(e) + ns[j] * max(0.0, -e) + GUARD_GAIN * max(0.0, ng[j] - d))
    return _lanes_added(t)


def _splat(builder: ir.IRBuilder, v: ir.Value, vec: ir.VectorType) -> ir.Value:
    """A vector of type vec with v in every lane."""
    from llvmlite import ir

    one = builder.insert_element(ir.Constant(vec, ir.Undefined), v, ir.Constant(ir.IntType(32), 0))
    mask = ir.Constant(ir.VectorType(ir.IntType(32), vec.count), [0] * vec.count)
    return builder.shuffle_vector(one, ir.Constant(vec, ir.Undefined), mask)


@njit(cache=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:
    """Finaliser of splitmix64 (Steele, Lea, Flood 2014): a bijective avalanche of a 64-bit word."""
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def _cost(
    hx: float,
    hy: float,
    px: float,
    py: float,
    tx: float,
    ty: float,
    nb: np.ndarray,  # (6, >=lane_columns(nq)) float64, by rows: x_j, y_j, w_j, s_j, guard_j, dd_ij (``_prepare``)
    nq: int,
    ob: np.ndarray,  # (3, >=lane_columns(nm)) float64, by rows: x_obs_k, y_obs_k, guard_k (``_prepare``)
    nm: int,
    rho: float,
    inv_sigma: float,
    c_over_sigma: float,
    dd_ip: float,
    bx: float,
    by: float,
) -> float:
    """L_i(h) of eq. 6 with the weights a_ij already computed (eq. 3) and the sets already filtered.

    A neighbour that shares this agent's goal has w_j = a_ij, s_j = 0: the paper's a_ij |d_ij - dd_ij|;
    one that does not (sep_j > 0) has w_j = 0, s_j = sep_j a_ij: only the one-sided s_j max(0, dd_ij - d_ij).
    Whole groups of _LANES neighbours and obstacles go to ``_neighbour_lanes`` and ``_obstacle_lanes``, in
    vector instructions; the rest (fewer than _LANES) term by term, the same terms with the C library's exp.
    (bx, by) is the passing-side preference: the cost falls by bx hx + by hy.
    """
    x = px + hx
    y = py + hy
    dx = tx - x
    dy = ty - y
    f = rho * abs(np.sqrt(dx * dx + dy * dy) - dd_ip) - bx * hx - by * hy
    full = nq - nq % _LANES
    for j0 in range(0, full, _LANES):
        f += _neighbour_lanes(nb[0], nb[1], nb[2], nb[3], nb[4], nb[5], j0, x, y)
    for j in range(full, nq):  # the rest one by one: a vector pass costs more than 3 scalar terms
        dx = nb[0, j] - x
        dy = nb[1, j] - y
        d = np.sqrt(dx * dx + dy * dy)
        e = d - nb[5, j]
        f += nb[2, j] * abs(e) + nb[3, j] * max(0.0, -e) + GUARD_GAIN * max(0.0, nb[4, j] - d)
    full = nm - nm % _LANES
    for k0 in range(0, full, _LANES):
        f += _obstacle_lanes(ob[0], ob[1], ob[2], k0, x, y, c_over_sigma, inv_sigma)
    for k in range(full, nm):
        dx = ob[0, k] - x
        dy = ob[1, k] - y
        d = np.sqrt(dx * dx + dy * dy)
        f += np.exp(c_over_sigma - d * inv_sigma) + GUARD_GAIN * max(0.0, ob[2, k] - d)
    return f


@njit(cache=True, nogil=True)  # the agent calls it from Python: nogil, as every kernel compiled ahead for it
def lane_columns(m: int) -> int:
    """Scratch columns for m points in whole lanes: ``nb`` takes those of q neighbours, ``ob`` of m obstacles."""
    return max(_LANES, -(-m // _LANES) * _LANES)


@njit(cache=True)
def _prepare(
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (q, 2)
    dd: np.ndarray,  # (q,)
    sep: np.ndarray,  # (q,) 0.0 formation neighbour; > 0 separation only, with this weight
    nq_in: int,
    obs: np.ndarray,  # (m, 2)
    nm_in: int,
    p: np.ndarray,  # (N_PARAMS,) float64
    nb: np.ndarray,  # (6, >=lane_columns(q)) out: kept neighbours by rows, layout in ``_cost``
    ob: np.ndarray,  # (3, >=lane_columns(m)) out: kept obstacle points and guards, by rows
    bias: np.ndarray,  # (2,) out: passing-side preference (bx, by)
) -> tuple[int, int]:
    """Keep the neighbours with d_ij <= l (eq. 2) and the obstacles within d_obs; weight them (eq. 3).

    Also sums the passing-side preference: each separation-only neighbour j ahead (towards the goal,
    e_j = unit vector to it, g = unit vector to the goal, e_j . g > 0) and closer than pass_range adds
    gain (e_j . g) (1 - d_ij / pass_range) times its right-hand normal (e_jy, -e_jx), scaled down within
    1 m of the goal. Every agent turns the same way, so two that meet head-on pass each other on
    their right, and a jam of many turns into a roundabout instead of a balance.
    """
    sigma = p[P_SIGMA]
    c = p[P_C]
    range_m = p[P_RANGE]
    d_obs_m = p[P_D_OBS]
    gain = p[P_PASS_GAIN]
    pass_range = p[P_PASS_RANGE]
    px = pos[0]
    py = pos[1]
    gx = target[0] - px
    gy = target[1] - py
    dg = np.sqrt(gx * gx + gy * gy)
    if dg > 0.0:
        gx /= dg
        gy /= dg
    near_goal = min(1.0, dg)  # the preference fades within 1 m of the goal, so that arrivals settle
    bx = 0.0
    by = 0.0
    nq = 0
    for j in range(nq_in):
        dx = nbr[j, 0] - px
        dy = nbr[j, 1] - py
        d = np.sqrt(dx * dx + dy * dy)
        if d <= range_m:
            a = 1.0 + np.exp((c - d) / sigma)
            nb[0, nq] = nbr[j, 0]
            nb[1, nq] = nbr[j, 1]
            nb[2, nq] = a if sep[j] == 0.0 else 0.0
            nb[3, nq] = 0.0 if sep[j] == 0.0 else sep[j] * a
            nb[4, nq] = p[P_GUARD]
            nb[5, nq] = dd[j]
            if sep[j] > 0.0 and gain > 0.0 and 0.0 < d < pass_range and dg > 0.0:
                ex = dx / d
                ey = dy / d
                ahead = ex * gx + ey * gy
                if ahead > 0.0:
                    w = gain * ahead * (1.0 - d / pass_range) * near_goal
                    bx += w * ey
                    by -= w * ex
            nq += 1
    nm = 0
    for k in range(nm_in):
        dx = obs[k, 0] - px
        dy = obs[k, 1] - py
        if np.sqrt(dx * dx + dy * dy) <= d_obs_m:
            ob[0, nm] = obs[k, 0]
            ob[1, nm] = obs[k, 1]
            ob[2, nm] = p[P_GUARD_OBS]
            nm += 1
    bias[0] = bx
    bias[1] = by
    return nq, nm


@njit(cache=True)
def first_invalid(
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (q, 2)
    dd: np.ndarray,  # (q,)
    obs: np.ndarray,  # (m, 2)
) -> int:
    """0 when every input is finite and dd >= 0; else 1-5, the first non-finite argument; 6 if dd < 0.

    One pass in compiled code: the public ``plan`` validates for the price of one kernel call.
    """
    for v in pos.flat:
        if not np.isfinite(v):
            return 1
    for v in target.flat:
        if not np.isfinite(v):
            return 2
    for v in nbr.flat:
        if not np.isfinite(v):
            return 3
    for v in dd.flat:
        if not np.isfinite(v):
            return 4
    for v in obs.flat:
        if not np.isfinite(v):
            return 5
    for v in dd.flat:
        if v < 0.0:
            return 6
    return 0


@njit(cache=True)
def cost_at(
    hx: float,
    hy: float,
    pos: np.ndarray,  # (2,) x_i, world [m]
    target: np.ndarray,  # (2,) Pd, world [m]
    nbr: np.ndarray,  # (q, 2) x_j, world [m], already filtered by range
    dd: np.ndarray,  # (q,) dd_ij [m]
    obs: np.ndarray,  # (m, 2) x_obs_k, world [m], already filtered by d_obs
    rho: float,
    sigma: float,
    c: float,
    dd_ip: float,
) -> float:
    """L_i(h) of eq. 6 on the given sets, no filtering; a_ij = 1 + exp((c - d_ij) / sigma) (eq. 3).

    d_ij is the current distance ||x_j - x_i||, so a_ij does not depend on h.
    """
    px = pos[0]
    py = pos[1]
    x = px + hx
    y = py + hy
    dx = target[0] - x
    dy = target[1] - y
    f = rho * abs(np.sqrt(dx * dx + dy * dy) - dd_ip)
    for j in range(nbr.shape[0]):
        ex = nbr[j, 0] - px
        ey = nbr[j, 1] - py
        a = 1.0 + np.exp((c - np.sqrt(ex * ex + ey * ey)) / sigma)
        dx = nbr[j, 0] - x
        dy = nbr[j, 1] - y
        f += a * abs(np.sqrt(dx * dx + dy * dy) - dd[j])
    for k in range(obs.shape[0]):
        dx = obs[k, 0] - x
        dy = obs[k, 1] - y
        f += np.exp((c - np.sqrt(dx * dx + dy * dy)) / sigma)
    return f


@njit(cache=True, fastmath=_FM)
def filtered_cost_mixed(
    hx: float,
    hy: float,
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (q, 2)
    dd: np.ndarray,  # (q,)
    sep: np.ndarray,  # (q,) 0.0 formation neighbour; > 0 separation only, with this weight
    obs: np.ndarray,  # (m, 2)
    p: np.ndarray,  # (N_PARAMS,) float64
) -> float:
    """L_i(h) after the range filtering of Algorithm 1, each neighbour's term chosen by ``sep``."""
    nb = np.empty((6, lane_columns(nbr.shape[0])))
    ob = np.empty((3, lane_columns(obs.shape[0])))
    bias = np.empty(2)
    sigma = p[P_SIGMA]
    c = p[P_C]
    nq, nm = _prepare(pos, target, nbr, dd, sep, nbr.shape[0], obs, obs.shape[0], p, nb, ob, bias)
    return _cost(hx, hy, pos[0], pos[1], target[0], target[1], nb, nq, ob, nm,
                 p[P_RHO], 1.0 / sigma, c / sigma, p[P_DD_IP], bias[0], bias[1])


@njit(cache=True)
def filtered_cost(
    hx: float,
    hy: float,
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (q, 2)
    dd: np.ndarray,  # (q,)
    obs: np.ndarray,  # (m, 2)
    p: np.ndarray,  # (N_PARAMS,) float64
) -> float:
    """L_i(h) after the range filtering of Algorithm 1, with the settings packed in ``p``.

    Every neighbour is a formation neighbour: this is the paper's cost.
    """
    return filtered_cost_mixed(hx, hy, pos, target, nbr, dd, np.zeros(nbr.shape[0]), obs, p)


@njit(cache=True, inline="always")
def _clip_eval(
    x: float, y: float, sx: np.ndarray, sf: np.ndarray, i: int, hmax: float,
    px: float, py: float, tx: float, ty: float, nb: np.ndarray, nq: int, ob: np.ndarray, nm: int,
    rho: float, inv_sigma: float, c_over_sigma: float, dd_ip: float, bx: float, by: float,
) -> None:
    x = min(max(x, -hmax), hmax)
    y = min(max(y, -hmax), hmax)
    sx[i, 0] = x
    sx[i, 1] = y
    sf[i] = _cost(x, y, px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by)


@njit(cache=True, fastmath=_FM)
def _polish(
    h: np.ndarray,  # (2,) in: start point, out: best point
    f0: float,
    px: float, py: float, tx: float, ty: float, nb: np.ndarray, nq: int, ob: np.ndarray, nm: int,
    rho: float, inv_sigma: float, c_over_sigma: float, dd_ip: float, bx: float, by: float,
    hmax: float,
    step: float,
    budget: int,
) -> float:
    """Nelder-Mead (reflection 1, expansion 2, contraction 1/2, shrink 1/2) from h, points clipped to the box.

    The cost is a sum of cones |r - d| whose minimum usually sits where two of their kink circles cross;
    a PSO closes in on such a vertex slowly, while a simplex adapts its shape to the valley and reaches it
    in a few dozen evaluations. Stops after ``budget`` evaluations; returns min cost, point in ``h``.
    """
    sx = np.empty((4, 2))  # 3 vertices + 1 trial point
    sf = np.empty(4)
    sx[0, 0] = h[0]
    sx[0, 1] = h[1]
    sf[0] = f0
    sx[1, 0] = h[0] + step if h[0] + step <= hmax else h[0] - step
    sx[1, 1] = h[1]
    sf[1] = _cost(sx[1, 0], sx[1, 1], px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
    sx[2, 0] = h[0]
    sx[2, 1] = h[1] + step if h[1] + step <= hmax else h[1] - step
    sf[2] = _cost(sx[2, 0], sx[2, 1], px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
    used = 2
    while used < budget:
        # order: 0 best, 1 middle, 2 worst
        for a, b in ((0, 1), (1, 2), (0, 1)):
            if sf[b] < sf[a]:
                sf[a], sf[b] = sf[b], sf[a]
                sx[a, 0], sx[b, 0] = sx[b, 0], sx[a, 0]
                sx[a, 1], sx[b, 1] = sx[b, 1], sx[a, 1]
        cx = 0.5 * (sx[0, 0] + sx[1, 0])
        cy = 0.5 * (sx[0, 1] + sx[1, 1])
        dx = cx - sx[2, 0]
        dy = cy - sx[2, 1]
        if abs(dx) + abs(dy) < 1e-12:
            break
        _clip_eval(cx + dx, cy + dy, sx, sf, 3, hmax, px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma,
                   c_over_sigma, dd_ip, bx, by)
        used += 1
        fr = sf[3]
        if fr < sf[0]:
            rx = sx[3, 0]
            ry = sx[3, 1]
            _clip_eval(cx + 2.0 * dx, cy + 2.0 * dy, sx, sf, 3, hmax, px, py, tx, ty, nb, nq, ob, nm, rho,
                       inv_sigma, c_over_sigma, dd_ip, bx, by)
            used += 1
            if sf[3] < fr:
                sx[2, 0] = sx[3, 0]
                sx[2, 1] = sx[3, 1]
                sf[2] = sf[3]
            else:
                sx[2, 0] = rx
                sx[2, 1] = ry
                sf[2] = fr
        elif fr < sf[1]:
            sx[2, 0] = sx[3, 0]
            sx[2, 1] = sx[3, 1]
            sf[2] = fr
        else:
            if fr < sf[2]:
                _clip_eval(cx + 0.5 * dx, cy + 0.5 * dy, sx, sf, 3, hmax, px, py, tx, ty, nb, nq, ob, nm,
                           rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
            else:
                _clip_eval(cx - 0.5 * dx, cy - 0.5 * dy, sx, sf, 3, hmax, px, py, tx, ty, nb, nq, ob, nm,
                           rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
            used += 1
            if sf[3] < min(fr, sf[2]):
                sx[2, 0] = sx[3, 0]
                sx[2, 1] = sx[3, 1]
                sf[2] = sf[3]
            else:
                for i in (1, 2):
                    _clip_eval(0.5 * (sx[0, 0] + sx[i, 0]), 0.5 * (sx[0, 1] + sx[i, 1]), sx, sf, i, hmax,
                               px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
                used += 2
    k = 0
    for i in (1, 2):
        if sf[i] < sf[k]:
            k = i
    h[0] = sx[k, 0]
    h[1] = sx[k, 1]
    return sf[k]


@njit(cache=True, nogil=True, fastmath=_FM)  # nogil: the agent's state callback may run while it plans
def pso_solve_mixed(
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (>=nq_in, 2)
    dd: np.ndarray,  # (>=nq_in,)
    sep: np.ndarray,  # (>=nq_in,) 0.0 formation neighbour; > 0 separation only, with this weight (_cost)
    nq_in: int,
    obs: np.ndarray,  # (>=nm_in, 2)
    nm_in: int,
    p: np.ndarray,  # (N_PARAMS,)
    n_particles: int,
    n_iters: int,
    n_polish: int,
    seed: np.uint64,
    warm: np.ndarray,  # (2,) previous h*
    use_warm: bool,
    nb: np.ndarray,  # (6, >=lane_columns(nq_in)) scratch
    ob: np.ndarray,  # (3, >=lane_columns(nm_in)) scratch
    sw: np.ndarray,  # (>=n_particles, 7) scratch: x, y, vx, vy, pbest x, pbest y, pbest f
    h_out: np.ndarray,  # (2,) out
) -> float:
    """Global-best PSO with constriction coefficients over [-h_max, h_max]^2; returns min L_i, h in h_out.

    Particle 0 is h = 0 (staying put: the result is never worse), particle 1 the previous h* when
    ``use_warm``, particle 2 the point of the box that heads for the desired distance to the target;
    the others are uniform. Positions are clipped to the box and the velocity component that hit a wall
    is zeroed. The global best is updated as soon as a particle improves (asynchronous update). Then
    ``n_polish`` evaluations of Nelder-Mead (``_polish``) refine the global best.
    """
    sigma = p[P_SIGMA]
    c = p[P_C]
    rho = p[P_RHO]
    dd_ip = p[P_DD_IP]
    hmax = p[P_H_MAX]
    w = p[P_INERTIA]
    c1 = p[P_C1]
    c2 = p[P_C2]
    vmax = p[P_VMAX] * 2.0 * hmax
    inv_sigma = 1.0 / sigma
    c_over_sigma = c / sigma
    px = pos[0]
    py = pos[1]
    tx = target[0]
    ty = target[1]
    n = max(n_particles, 1)
    if (nb.shape[0] != 6 or nb.shape[1] < lane_columns(nq_in) or ob.shape[0] != 3 or ob.shape[1] < lane_columns(nm_in)
            or sw.shape[0] < n or sw.shape[1] != 7):
        raise ValueError("pso_solve_mixed: scratch nb (6, lane_columns(q)), ob (3, lane_columns(m)), sw (n, 7)")
    bias = np.empty(2)
    nq, nm = _prepare(pos, target, nbr, dd, sep, nq_in, obs, nm_in, p, nb, ob, bias)
    bx = bias[0]
    by = bias[1]

    state = np.uint64(seed)
    width = 2.0 * hmax
    gx = 0.0
    gy = 0.0
    gf = np.inf
    for i in range(n):
        if i == 0:
            x = 0.0
            y = 0.0
        elif i == 1 and use_warm:
            x = min(max(warm[0], -hmax), hmax)
            y = min(max(warm[1], -hmax), hmax)
        elif i == 2:
            ex = tx - px
            ey = ty - py
            d = np.sqrt(ex * ex + ey * ey)
            s = 1.0 - dd_ip / d if d > 0.0 else 0.0
            x = min(max(s * ex, -hmax), hmax)
            y = min(max(s * ey, -hmax), hmax)
        else:
            state += _GOLDEN
            z = _mix(state)
            x = -hmax + width * (float(z >> _S32) * _INV32)
            y = -hmax + width * (float(z & _LOW32) * _INV32)
        state += _GOLDEN
        z = _mix(state)
        sw[i, 0] = x
        sw[i, 1] = y
        sw[i, 2] = vmax * (2.0 * float(z >> _S32) * _INV32 - 1.0)
        sw[i, 3] = vmax * (2.0 * float(z & _LOW32) * _INV32 - 1.0)
        f = _cost(x, y, px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
        sw[i, 4] = x
        sw[i, 5] = y
        sw[i, 6] = f
        if f < gf:
            gf = f
            gx = x
            gy = y

    for _ in range(n_iters):
        for i in range(n):
            state += _GOLDEN
            z1 = _mix(state)
            state += _GOLDEN
            z2 = _mix(state)
            x = sw[i, 0]
            y = sw[i, 1]
            vx = (w * sw[i, 2] + c1 * (float(z1 >> _S32) * _INV32) * (sw[i, 4] - x)
                  + c2 * (float(z2 >> _S32) * _INV32) * (gx - x))
            vy = (w * sw[i, 3] + c1 * (float(z1 & _LOW32) * _INV32) * (sw[i, 5] - y)
                  + c2 * (float(z2 & _LOW32) * _INV32) * (gy - y))
            vx = min(max(vx, -vmax), vmax)
            vy = min(max(vy, -vmax), vmax)
            x += vx
            y += vy
            if x > hmax:
                x = hmax
                vx = 0.0
            elif x < -hmax:
                x = -hmax
                vx = 0.0
            if y > hmax:
                y = hmax
                vy = 0.0
            elif y < -hmax:
                y = -hmax
                vy = 0.0
            sw[i, 0] = x
            sw[i, 1] = y
            sw[i, 2] = vx
            sw[i, 3] = vy
            f = _cost(x, y, px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by)
            if f < sw[i, 6]:
                sw[i, 4] = x
                sw[i, 5] = y
                sw[i, 6] = f
                if f < gf:
                    gf = f
                    gx = x
                    gy = y
    if n_polish > 0:
        h_out[0] = gx
        h_out[1] = gy
        return _polish(h_out, gf, px, py, tx, ty, nb, nq, ob, nm, rho, inv_sigma, c_over_sigma, dd_ip, bx, by,
                       hmax, 0.02 * width, n_polish)
    h_out[0] = gx
    h_out[1] = gy
    return gf


@njit(cache=True, nogil=True)
def pso_solve_buffers(
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (>=nq_in, 2)
    dd: np.ndarray,  # (>=nq_in,)
    nq_in: int,
    obs: np.ndarray,  # (>=nm_in, 2)
    nm_in: int,
    p: np.ndarray,  # (N_PARAMS,)
    n_particles: int,
    n_iters: int,
    n_polish: int,
    seed: np.uint64,
    warm: np.ndarray,  # (2,) previous h*
    use_warm: bool,
    nb: np.ndarray,  # (6, >=lane_columns(nq_in)) scratch
    ob: np.ndarray,  # (3, >=lane_columns(nm_in)) scratch
    sw: np.ndarray,  # (>=n_particles, 7) scratch
    h_out: np.ndarray,  # (2,) out
) -> float:
    """``pso_solve_mixed`` with every neighbour a formation neighbour: the paper's cost."""
    return pso_solve_mixed(pos, target, nbr, dd, np.zeros(max(nq_in, 1)), nq_in, obs, nm_in, p, n_particles,
                           n_iters, n_polish, seed, warm, use_warm, nb, ob, sw, h_out)


@njit(cache=True)
def pso_solve(
    pos: np.ndarray,  # (2,) x_i, world [m]
    target: np.ndarray,  # (2,) Pd, world [m]
    nbr: np.ndarray,  # (q, 2) x_j, world [m]; those beyond range are ignored
    dd: np.ndarray,  # (q,) dd_ij [m]
    obs: np.ndarray,  # (m, 2) nearest points of sensed obstacles; those beyond d_obs are ignored
    p: np.ndarray,  # (N_PARAMS,) float64, PlannerParams.as_array()
    n_particles: int,
    n_iters: int,
    n_polish: int,
    seed: np.uint64,
    warm: np.ndarray,  # (2,) previous h*, used when use_warm
    use_warm: bool,
    h_out: np.ndarray,  # (2,) out: h*
) -> float:
    """Minimise L_i(h) (eq. 6) over [-h_max, h_max]^2 for one agent; write h* into h_out, return L_i(h*)."""
    q = nbr.shape[0]
    m = obs.shape[0]
    nb = np.empty((6, lane_columns(q)))
    ob = np.empty((3, lane_columns(m)))
    sw = np.empty((max(n_particles, 1), 7))
    return pso_solve_buffers(pos, target, nbr, dd, q, obs, m, p, n_particles, n_iters, n_polish, seed, warm,
                             use_warm, nb, ob, sw, h_out)


@njit(cache=True)
def pso_solve_checked(
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (q, 2)
    dd: np.ndarray,  # (q,)
    obs: np.ndarray,  # (m, 2)
    p: np.ndarray,  # (N_PARAMS,)
    n_particles: int,
    n_iters: int,
    n_polish: int,
    seed: np.uint64,
    h_out: np.ndarray,  # (2,) out
) -> float:
    """``first_invalid`` then ``pso_solve`` (no warm start) in one dispatch: ``plan``'s single kernel call.

    Returns L_i(h*) >= 0, or minus the ``first_invalid`` code when an input is invalid (h_out untouched).
    """
    code = first_invalid(pos, target, nbr, dd, obs)
    if code != 0:
        return -float(code)
    return pso_solve(pos, target, nbr, dd, obs, p, n_particles, n_iters, n_polish, seed, h_out, False, h_out)


@njit(cache=True)
def plan_checked(
    pos: np.ndarray,  # (2,)
    target: np.ndarray,  # (2,)
    nbr: np.ndarray,  # (q, 2)
    dd: np.ndarray,  # (q,)
    obs: np.ndarray,  # (m, 2)
    p: np.ndarray,  # (N_PARAMS,)
    n_particles: int,
    n_iters: int,
    n_polish: int,
    seed: np.uint64,
    h_out: np.ndarray,  # (2,) out
) -> float:
    """``pso_solve_checked`` after checking the shapes too: the public ``plan``'s fast path, one dispatch.

    Returns L_i(h*) >= 0, or -1.0 when a shape is not the documented one or an input is invalid (h_out
    untouched); the caller then takes the checked path, which says why (or accepts an empty shape).
    """
    q = nbr.shape[0]
    if pos.shape[0] != 2 or target.shape[0] != 2 or nbr.shape[1] != 2 or dd.shape[0] != q or obs.shape[1] != 2:
        return -1.0
    if first_invalid(pos, target, nbr, dd, obs) != 0:
        return -1.0
    return pso_solve(pos, target, nbr, dd, obs, p, n_particles, n_iters, n_polish, seed, h_out, False, h_out)


@njit(cache=True)
def pso_solve_many(
    pos: np.ndarray,  # (B, 2)
    target: np.ndarray,  # (B, 2)
    nbr: np.ndarray,  # (B, Q, 2) padded; row b uses the first nq[b]
    dd: np.ndarray,  # (B, Q)
    nq: np.ndarray,  # (B,) int64
    obs: np.ndarray,  # (B, M, 2) padded; row b uses the first nm[b]
    nm: np.ndarray,  # (B,) int64
    p: np.ndarray,  # (N_PARAMS,)
    n_particles: int,
    n_iters: int,
    n_polish: int,
    seeds: np.ndarray,  # (B,) uint64
    warm: np.ndarray,  # (B, 2)
    use_warm: bool,
    h_out: np.ndarray,  # (B, 2) out
    cost_out: np.ndarray,  # (B,) out
) -> None:
    """``pso_solve`` for B independent agents in one call; row b equals pso_solve on row b's data."""
    nb = np.empty((6, lane_columns(nbr.shape[1])))
    ob = np.empty((3, lane_columns(obs.shape[1])))
    sw = np.empty((max(n_particles, 1), 7))
    for b in range(pos.shape[0]):
        cost_out[b] = pso_solve_buffers(pos[b], target[b], nbr[b], dd[b], nq[b], obs[b], nm[b], p, n_particles,
                             n_iters, n_polish, seeds[b], warm[b], use_warm, nb, ob, sw, h_out[b])



@njit(cache=True)
def apart_step(
    pos: np.ndarray,  # (2,) x_i, world [m]
    h: np.ndarray,  # (2,) in: the planned step; out: the step kept apart
    nbr: np.ndarray,  # (>=nq, 2) where each neighbour will be when the step ends, world [m]
    nq: int,
    gap_m: float,
    obs: np.ndarray,  # (>=nm, 2) sensed obstacle surface points, world [m]
    nm: int,
    gap_obs_m: float,
    hmax: float,
) -> int:
    """Move h to the nearest step that keeps the agent `gap_m` from every neighbour, or no closer.

    For a neighbour at distance d in direction -u (u: unit vector from it to x_i) the step must satisfy
    u . h >= min(0, gap_m - d): it may close the excess of d over gap_m, and once within gap_m it does
    not get closer (d + u . h is a lower bound of the distance after the step). Obstacle points give
    the same constraint with `gap_obs_m`, so that the moved step never turns into a wall. With the box
    |h_x|, |h_y| <= hmax this is a convex polygon that contains h = 0, so a nearest feasible step
    always exists: h itself, its projection onto one constraint's line, or a vertex where two lines
    cross; all are tried. Returns how many constraints h violated (0: h kept).
    """
    k_max = nq + nm + 4
    nx = np.empty(k_max)
    ny = np.empty(k_max)
    b = np.empty(k_max)
    k = 0
    px = pos[0]
    py = pos[1]
    for j in range(nq + nm):
        if j < nq:
            ux = px - nbr[j, 0]
            uy = py - nbr[j, 1]
            gap = gap_m
        else:
            ux = px - obs[j - nq, 0]
            uy = py - obs[j - nq, 1]
            gap = gap_obs_m
        d = np.sqrt(ux * ux + uy * uy)
        if d < 1e-9:  # no direction to keep: the guard's cost pushes the agent out
            continue
        nx[k] = ux / d
        ny[k] = uy / d
        b[k] = min(0.0, gap - d)
        k += 1
    for sx, sy in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        nx[k] = sx
        ny[k] = sy
        b[k] = -hmax
        k += 1
    hx = h[0]
    hy = h[1]
    bad = 0
    for i in range(k):
        if nx[i] * hx + ny[i] * hy < b[i] - 1e-12:
            bad += 1
    if bad == 0:
        return 0
    best = np.inf
    bx = 0.0
    by = 0.0
    for i in range(k):
        for jj in range(i, k):
            if jj == i:  # h projected onto line i
                s = nx[i] * hx + ny[i] * hy - b[i]
                cx = hx - s * nx[i]
                cy = hy - s * ny[i]
            else:  # the vertex of lines i and jj
                det = nx[i] * ny[jj] - ny[i] * nx[jj]
                if abs(det) < 1e-12:
                    continue
                cx = (b[i] * ny[jj] - ny[i] * b[jj]) / det
                cy = (nx[i] * b[jj] - b[i] * nx[jj]) / det
            dist = (cx - hx) * (cx - hx) + (cy - hy) * (cy - hy)
            if dist >= best:
                continue
            ok = True
            for m in range(k):
                if nx[m] * cx + ny[m] * cy < b[m] - 1e-9:
                    ok = False
                    break
            if ok:
                best = dist
                bx = cx
                by = cy
    h[0] = bx  # h = 0 is feasible, so some candidate was; (0, 0) stays if rounding rejected them all
    h[1] = by
    return bad


@njit(cache=True, nogil=True)
def nearest_of_disk(ox: float, oy: float, cx: float, cy: float, r_m: float, nearest_m: float) -> tuple[float, float]:
    """The point of the disk (centre (cx, cy), radius r_m > 0) nearest to (ox, oy).

    A disk that covers (ox, oy) gives the point `nearest_m` from it towards the centre (or along +x
    when the centre is (ox, oy) itself).
    """
    rx = cx - ox
    ry = cy - oy
    d = np.hypot(rx, ry)
    if d > 1e-9:
        dm = max(d, 1e-9)
        ux = rx / dm
        uy = ry / dm
    else:
        ux = 1.0
        uy = 0.0
    keep = min(max(d - r_m, nearest_m), d)
    return ox + ux * keep, oy + uy * keep


@njit(cache=True)
def apart_points(
    own: np.ndarray,  # (2,) the agent, world [m]
    pos: np.ndarray,  # (>=nq, 2) each neighbour where it was heard, world [m]
    vel: np.ndarray,  # (>=nq, 2) its velocity [m/s]
    age: np.ndarray,  # (>=nq,) its state's age [s]
    nq: int,
    tau_s: float,
    ahead_max_s: float,
    speed_mps: float,
    accel_mps2: float,
    nearest_m: float,
    out: np.ndarray,  # (>=nq, 2) out: where each could be nearest to the agent when the step ends
) -> None:
    """``apart_step``'s points: where each neighbour could be nearest to the agent when the step ends.

    Each neighbour followed along its velocity for min(age + tau, ahead_max_s), then the point of its
    uncertainty disk nearest to the agent.

    The same arithmetic as ``agents.uncertainty.uncertainty_m`` and ``nearest_possible`` in one pass (no
    fastmath: the same bits), without their arrays of intermediates.
    """
    ox = own[0]
    oy = own[1]
    for j in range(nq):
        a = max(age[j], 0.0)
        r = min(0.5 * accel_mps2 * a * a, 2.0 * speed_mps * a)
        ahead = min(age[j] + tau_s, ahead_max_s)
        cx = pos[j, 0] + vel[j, 0] * ahead
        cy = pos[j, 1] + vel[j, 1] * ahead
        if not r > 0.0:
            out[j, 0] = cx
            out[j, 1] = cy
            continue
        out[j, 0], out[j, 1] = nearest_of_disk(ox, oy, cx, cy, r, nearest_m)
