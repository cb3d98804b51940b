"""Unit tests of the PSO planner: the cost against hand-worked values, optimality against a fine grid,
bounds, determinism, range filtering, input validation and the parameter model."""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest

from swarm.pso import kernels
from swarm.pso.params import PlannerParams
from swarm.pso.planner import PsoPlanner, cost, plan, should_plan

FLEET = PlannerParams(dd_ip_m=1.0)  # Table 1: dd_ip = 1 m in the fleet
PAPER = PlannerParams(guard=False)  # the paper's cost exactly, without our guards
GUARD_GAIN = 1000.0  # cost per metre inside a guard distance (swarm.pso.kernels.GUARD_GAIN)


def ref_cost(h: np.ndarray, pos, target, nbr, dd, obs, prm: PlannerParams) -> np.ndarray:
    """Independent vectorised L_i (eq. 6) for h (n, 2), with Algorithm 1's filtering; returns (n,)."""
    pos = np.asarray(pos, float)
    nbr = np.asarray(nbr, float).reshape(-1, 2)
    dd = np.asarray(dd, float).reshape(-1)
    obs = np.asarray(obs, float).reshape(-1, 2)
    x = pos + h  # (n, 2)
    f = prm.rho * np.abs(np.linalg.norm(np.asarray(target) - x, axis=1) - prm.dd_ip_m)
    for xj, d in zip(nbr, dd, strict=True):
        dij = np.linalg.norm(xj - pos)
        if dij <= prm.range_m:
            a = 1.0 + np.exp((prm.c_m - dij) / prm.sigma)
            f += a * np.abs(np.linalg.norm(xj - x, axis=1) - d)
    for xo in obs:
        if np.linalg.norm(xo - pos) <= prm.d_obs_m:
            f += np.exp((prm.c_m - np.linalg.norm(xo - x, axis=1)) / prm.sigma)
    if prm.guard:  # beyond the paper: a wall at c + margin from neighbours, obstacle_guard_m from obstacles
        for xj in nbr:
            if np.linalg.norm(xj - pos) <= prm.range_m:
                f += GUARD_GAIN * np.maximum(0.0, prm.c_m + prm.guard_margin_m - np.linalg.norm(xj - x, axis=1))
        for xo in obs:
            if np.linalg.norm(xo - pos) <= prm.d_obs_m:
                f += GUARD_GAIN * np.maximum(0.0, prm.obstacle_guard_m - np.linalg.norm(xo - x, axis=1))
    return f


def grid_min(scene: dict, prm: PlannerParams, n: int = 401) -> float:
    """Min of L_i on an n x n grid of the box, refined by four 21 x 21 zooms around the 3 best points."""
    hm = prm.h_max_m
    g = np.linspace(-hm, hm, n)
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    f = ref_cost(pts, **scene, prm=prm)
    best = float(f.min())
    for idx in np.argsort(f)[:3]:
        c, s = pts[idx], g[1] - g[0]
        for _ in range(4):
            z = np.stack(np.meshgrid(np.clip(np.linspace(c[0] - s, c[0] + s, 21), -hm, hm),
                                     np.clip(np.linspace(c[1] - s, c[1] + s, 21), -hm, hm)), axis=-1).reshape(-1, 2)
            zf = ref_cost(z, **scene, prm=prm)
            c, s = z[np.argmin(zf)], s / 10
            best = min(best, float(zf.min()))
    return best


def _ring(rng: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
    r, a = rng.uniform(lo, hi, n), rng.uniform(0, 2 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def make_scene(rng: np.random.Generator, family: str, q: int, m: int) -> dict:
    """The benchmark's scene families: transit (goal 1.5-4 m, annulus 1-4 m) and hover (jittered lattice)."""
    pos = rng.uniform(-2, 2, 2)
    if family == "transit":
        target, nbr = pos + _ring(rng, 1, 1.5, 4.0)[0], pos + _ring(rng, q, 1.0, 4.0)
    else:
        target = pos + _ring(rng, 1, 0.7, 1.3)[0]
        sites = [1.732 * np.array([i + 0.5 * j, np.sqrt(3) / 2 * j]) for i in range(-3, 4) for j in range(-3, 4)]
        sites = sorted((s for s in sites if np.any(s != 0)), key=lambda s: float(np.hypot(*s)))[:q]
        nbr = pos + np.array(sites).reshape(q, 2) + rng.uniform(-0.15, 0.15, (q, 2))
    return {"pos": pos, "target": target, "nbr": nbr, "dd": np.full(q, 1.732), "obs": pos + _ring(rng, m, 0.9, 3.0)}


def _plan(sc: dict, prm: PlannerParams | None = None, seed: int | None = 0) -> np.ndarray:
    return plan(sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"], params=prm, seed=seed)


# --- cost: hand-worked values -------------------------------------------------------------------------

# a_ij = 1 + exp((c - d_ij) / sigma) with c = 0.8, sigma = 0.4; d_ij is the current distance.
HAND = [
    # alone, target 5 m away, dd_ip = 0: rho * 5 = 25
    ((0.0, 0.0), (0, 0), (3, 4), [], [], [], 25.0),
    # moving 0.5 m straight at it: ||(2.7, 3.6)|| = 4.5, so 5 * 4.5 = 22.5
    ((0.3, 0.4), (0, 0), (3, 4), [], [], [], 22.5),
    # one neighbour at d_ij = 0.8 = c: a = 1 + e^0 = 2; |0.8 - 1.8| = 1, so 2 * 1 = 2 (target term 0)
    ((0.0, 0.0), (0, 0), (0, 0), [(0.8, 0.0)], [1.8], [], 2.0),
    # same, h = (0.4, 0): target 5 * 0.4 = 2; neighbour 2 * |0.4 - 1.8| = 2.8 (a stays 2), total 4.8
    ((0.4, 0.0), (0, 0), (0, 0), [(0.8, 0.0)], [1.8], [], 4.8),
    # one obstacle at 0.8 m: exp((0.8 - 0.8) / 0.4) = 1
    ((0.0, 0.0), (0, 0), (0, 0), [], [], [(0.8, 0.0)], 1.0),
    # h = (-0.4, 0): target 5 * 0.4 = 2; obstacle at 1.2 m: exp(-0.4 / 0.4) = e^-1, total 2 + e^-1
    ((-0.4, 0.0), (0, 0), (0, 0), [], [], [(0.8, 0.0)], 2.0 + math.exp(-1.0)),
    # a neighbour 3.5 m away is beyond range_m = 3 and an obstacle 3.2 m away beyond d_obs = 3: both ignored
    ((0.0, 0.0), (1, 1), (4, 5), [(4.5, 1.0)], [1.0], [(1.0, 4.2)], 25.0),
]


@pytest.mark.parametrize(("h", "pos", "target", "nbr", "dd", "obs", "expected"), HAND)
def test_cost_hand_worked(h, pos, target, nbr, dd, obs, expected) -> None:
    assert cost(h, pos, target, nbr, dd, obs, params=PAPER) == pytest.approx(expected, rel=1e-12)


# The guards add GUARD_GAIN per metre inside c + guard_margin_m = 1.05 m of a neighbour and inside
# obstacle_guard_m = 0.45 m of an obstacle point; outside them the cost is the paper's.
GUARDED = [
    # neighbour at 0.8 m: paper 2, plus 1000 * (1.05 - 0.8) = 250
    ((0.0, 0.0), (0, 0), (0, 0), [(0.8, 0.0)], [1.8], [], 252.0),
    # h = (-0.4, 0) puts it 1.2 m away, outside the guard: paper only, 5 * 0.4 + 2 * |1.2 - 1.8| = 3.2
    ((-0.4, 0.0), (0, 0), (0, 0), [(0.8, 0.0)], [1.8], [], 3.2),
    # obstacle point 0.4 m away: paper exp((0.8 - 0.4) / 0.4) = e, plus 1000 * (0.45 - 0.4) = 50
    ((0.0, 0.0), (0, 0), (0, 0), [], [], [(0.4, 0.0)], math.e + 50.0),
    # far from both: the paper's value exactly: target 25, neighbour at its desired 2 m adds 0,
    # obstacle 2 m away adds exp((0.8 - 2) / 0.4) = e^-3
    ((0.0, 0.0), (0, 0), (3, 4), [(-2.0, 0.0)], [2.0], [(0.0, -2.0)], 25.0 + math.exp(-3.0)),
]


@pytest.mark.parametrize(("h", "pos", "target", "nbr", "dd", "obs", "expected"), GUARDED)
def test_cost_guard_hand_worked(h, pos, target, nbr, dd, obs, expected) -> None:
    assert cost(h, pos, target, nbr, dd, obs) == pytest.approx(expected, rel=1e-12)


def test_plan_keeps_out_of_the_guard() -> None:
    """Target straight through a neighbour 1.3 m away: the paper's cost walks into it, the guard stops at 1.05 m."""
    pos, target, nbr, dd = (0.0, 0.0), (3.0, 0.0), [(1.3, 0.0)], [1.732]
    h_paper = plan(pos, target, nbr, dd, params=PAPER, seed=1)
    h = plan(pos, target, nbr, dd, seed=1)
    assert np.hypot(1.3 - h_paper[0], -h_paper[1]) < 1.05  # the paper alone accepts the intrusion
    assert np.hypot(1.3 - h[0], -h[1]) >= 1.05 - 1e-6


def test_cost_dd_ip_from_params() -> None:
    # target 3 m away, dd_ip = 1: 5 * |3 - 1| = 10
    assert cost((0, 0), (0, 0), (3, 0), (), (), params=FLEET) == pytest.approx(10.0)


@pytest.mark.parametrize("seed", range(5))
def test_kernel_cost_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sc = make_scene(rng, "transit", 10, 5)
    hs = rng.uniform(-0.4, 0.4, (20, 2))
    ref = ref_cost(hs, **sc, prm=FLEET)
    got = [cost(h, sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"], FLEET) for h in hs]
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    ref = ref_cost(hs, **sc, prm=FLEET.model_copy(update={"guard": False}))
    # cost_at (no filtering) on pre-filtered sets, compiled and pure-Python, agrees too
    keep = np.linalg.norm(sc["nbr"] - sc["pos"], axis=1) <= 3.0
    args = (sc["pos"], sc["target"], np.ascontiguousarray(sc["nbr"][keep]), sc["dd"][keep],
            np.ascontiguousarray(sc["obs"]), 5.0, 0.4, 0.8, 1.0)
    assert kernels.cost_at(*hs[0], *args) == pytest.approx(ref[0], rel=1e-12)
    assert kernels.cost_at.py_func(*hs[0], *args) == pytest.approx(ref[0], rel=1e-12)


# --- optimality -------------------------------------------------------------------------------------

OPT_CELLS = [(f, q, m) for f in ("transit", "hover") for q in (2, 10) for m in (0, 5)]


@pytest.mark.parametrize(("family", "q", "m"), OPT_CELLS)
def test_plan_within_1pct_of_grid_optimum(family: str, q: int, m: int) -> None:
    """Gap (f(h*) - f_grid) / |f_grid| <= 1 % on 15 scenes per cell (120 in all)."""
    rng = np.random.default_rng([11, q, m, family == "hover"])
    for k in range(15):
        sc = make_scene(rng, family, q, m)
        h = _plan(sc, FLEET, seed=k)
        f = float(ref_cost(h.reshape(1, 2), **sc, prm=FLEET)[0])
        fg = grid_min(sc, FLEET)
        assert (f - fg) / max(abs(fg), 1e-9) <= 0.01, (family, q, m, k, f, fg)


def test_bounds_held_and_never_worse_than_staying() -> None:
    rng = np.random.default_rng(5)
    hm = FLEET.h_max_m
    for k in range(300):
        fam = ("transit", "hover")[k % 2]
        sc = make_scene(rng, fam, int(rng.integers(0, 15)), int(rng.integers(0, 6)))
        sc["target"] = sc["pos"] + rng.normal(0, 5, 2)  # also far and very near targets
        h = _plan(sc, FLEET, seed=k)
        assert h.shape == (2,) and h.dtype == np.float64
        assert np.all(np.abs(h) <= hm)
        f = ref_cost(np.stack([h, np.zeros(2)]), **sc, prm=FLEET)
        assert f[0] <= f[1] * (1 + 1e-12)


# --- determinism ------------------------------------------------------------------------------------

def test_same_seed_same_bits_different_seeds_differ() -> None:
    rng = np.random.default_rng(3)
    differ = 0
    for _ in range(10):
        sc = make_scene(rng, "hover", 2, 0)
        a, b = _plan(sc, FLEET, seed=42), _plan(sc, FLEET, seed=42)
        assert a.tobytes() == b.tobytes()
        differ += _plan(sc, FLEET, seed=43).tobytes() != a.tobytes()
    assert differ > 0
    g1, g2 = np.random.default_rng(7), np.random.default_rng(7)
    sc = make_scene(rng, "transit", 10, 5)
    assert _plan(sc, seed=g1).tobytes() == _plan(sc, seed=g2).tobytes()


def test_planner_sequence_reproducible_and_warm_started() -> None:
    rng = np.random.default_rng(4)
    scenes = [make_scene(rng, "hover", 6, 3) for _ in range(5)]
    runs = []
    for _ in range(2):
        pl = PsoPlanner(FLEET, seed=9)
        runs.append([pl.solve(s["pos"], s["target"], s["nbr"], s["dd"], s["obs"])[0].tobytes() for s in scenes])
    assert runs[0] == runs[1]
    pl = PsoPlanner(FLEET, seed=1)
    sc = scenes[0]
    h, f = pl.solve(sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"])
    assert f == pytest.approx(float(ref_cost(h.reshape(1, 2), **sc, prm=FLEET)[0]), rel=1e-12)
    # warm start: the previous h* is a particle, so re-solving the same scene is never worse
    _, f2 = pl.solve(sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"])
    assert f2 <= f


def test_solve_many_equals_single() -> None:
    rng = np.random.default_rng(8)
    scenes = [make_scene(rng, ("transit", "hover")[b % 2], b % 7, b % 4) for b in range(9)]
    big_q, big_m, n = 7, 4, len(scenes)
    pos, tgt = np.array([s["pos"] for s in scenes]), np.array([s["target"] for s in scenes])
    nbr, dd, obs = np.zeros((n, big_q, 2)), np.zeros((n, big_q)), np.zeros((n, big_m, 2))
    for b, s in enumerate(scenes):
        nbr[b, : len(s["dd"])], dd[b, : len(s["dd"])], obs[b, : len(s["obs"])] = s["nbr"], s["dd"], s["obs"]
    nq = np.array([len(s["dd"]) for s in scenes])
    nm = np.array([len(s["obs"]) for s in scenes])
    seeds = np.arange(n, dtype=np.uint64) * np.uint64(977)
    warm = rng.uniform(-0.4, 0.4, (n, 2))
    p, prm = FLEET.as_array(), FLEET
    h_many, c_many = np.empty((n, 2)), np.empty(n)
    kernels.pso_solve_many(pos, tgt, nbr, dd, nq, obs, nm, p, prm.n_particles, prm.n_iters, prm.n_polish,
                           seeds, warm, True, h_many, c_many)
    for b, s in enumerate(scenes):
        h = np.empty(2)
        c = kernels.pso_solve(s["pos"], s["target"], np.ascontiguousarray(s["nbr"]), s["dd"],
                              np.ascontiguousarray(s["obs"]), p, prm.n_particles, prm.n_iters, prm.n_polish,
                              seeds[b], warm[b], True, h)
        assert h.tobytes() == h_many[b].tobytes() and c == c_many[b]


# --- filtering --------------------------------------------------------------------------------------

def test_far_neighbours_and_obstacles_ignored() -> None:
    rng = np.random.default_rng(6)
    for k in range(20):
        sc = make_scene(rng, "hover", 5, 3)
        keep_n = np.linalg.norm(sc["nbr"] - sc["pos"], axis=1) <= FLEET.range_m
        keep_o = np.linalg.norm(sc["obs"] - sc["pos"], axis=1) <= FLEET.d_obs_m
        near = {"pos": sc["pos"], "target": sc["target"], "nbr": sc["nbr"][keep_n], "dd": sc["dd"][keep_n],
                "obs": sc["obs"][keep_o]}
        far = dict(near)
        far["nbr"] = np.vstack([near["nbr"], sc["pos"] + _ring(rng, 4, 3.01, 9.0)])
        far["dd"] = np.concatenate([near["dd"], [1.0, 1.7, 2.0, 0.5]])
        far["obs"] = np.vstack([near["obs"], sc["pos"] + _ring(rng, 3, 3.01, 9.0)])
        assert _plan(far, FLEET, seed=k).tobytes() == _plan(near, FLEET, seed=k).tobytes()


@pytest.mark.parametrize("empty", [(), [], np.empty((0, 2)), np.empty(0)])
def test_empty_neighbours_and_obstacles(empty) -> None:
    h = plan((0, 0), (3, 0), empty, () if isinstance(empty, tuple) else np.empty(0), empty, seed=0)
    np.testing.assert_allclose(h, [0.4, 0.0], atol=1e-9)  # alone: straight at the target, to the wall


# --- validation -------------------------------------------------------------------------------------

GOOD = {"position_m": (0.0, 0.0), "target_m": (1.0, 0.0), "neighbours_m": [(1.0, 1.0), (2.0, 0.0)],
        "desired_m": [1.7, 1.7], "obstacles_m": [(0.0, 1.5)]}
BAD = [
    ("position_m", (0.0, np.nan), "finite"),
    ("target_m", (np.inf, 0.0), "finite"),
    ("neighbours_m", [(1.0, 1.0), (np.nan, 0.0)], "finite"),
    ("desired_m", [1.7, np.inf], "finite"),
    ("obstacles_m", [(0.0, -np.inf)], "finite"),
    ("position_m", (0.0, 0.0, 0.0), "expected shape (2,)"),
    ("target_m", [[1.0, 0.0]], "expected shape (2,)"),
    ("neighbours_m", (1.0, 1.0, 2.0), "expected shape (q, 2), got (3,)"),
    ("neighbours_m", [(1.0, 1.0, 0.0)], "expected shape (q, 2)"),
    ("desired_m", [1.7], "to match neighbours_m"),
    ("desired_m", [[1.7, 1.7]], "expected shape (q,)"),
    ("desired_m", [1.7, -0.1], ">= 0"),
    ("obstacles_m", [0.0, 1.0, 2.0], "expected shape (q, 2)"),
    ("position_m", ("a", "b"), "expected numbers"),
]


@pytest.mark.parametrize(("arg", "value", "why"), BAD)
@pytest.mark.parametrize("call", ["plan", "cost"])
def test_bad_input_raises_naming_argument(call: str, arg: str, value, why: str) -> None:
    kw = dict(GOOD, **{arg: value})
    with pytest.raises(ValueError, match=arg) as exc:
        if call == "plan":
            plan(**kw)
        else:
            cost((0.0, 0.0), **kw)
    assert why in str(exc.value)


def test_bad_h_and_seed_raise() -> None:
    with pytest.raises(ValueError, match="h: "):
        cost((0.0, np.nan), **GOOD)
    with pytest.raises(ValueError, match="seed"):
        plan(**GOOD, seed="x")


def test_vector_exp_within_two_ulp_of_the_c_library() -> None:
    """The obstacle term's exp (vector lanes, ``kernels._obstacle_lanes``) is the C library's to 2 ulp.

    One obstacle on the agent itself with c / sigma = u has the term exp(u); the padded lanes add 0.
    """
    from numba import njit

    lanes = kernels._LANES

    @njit
    def term(u: np.ndarray, out: np.ndarray) -> None:
        ox = np.full(lanes, np.inf)
        oy = np.full(lanes, np.inf)
        og = np.zeros(lanes)
        ox[0] = 0.0
        oy[0] = 0.0
        for i in range(u.shape[0]):
            out[i] = kernels._obstacle_lanes(ox, oy, og, 0, 0.0, 0.0, u[i], 1.0)

    rng = np.random.default_rng(0)
    u = np.concatenate([rng.uniform(-12.0, 3.0, 20_000), rng.uniform(-700.0, 700.0, 20_000), [0.0, -708.0, 709.0]])
    out = np.empty_like(u)
    term(u, out)
    ref = np.exp(u)
    assert np.max(np.abs(out - ref) / ref) <= 4.5e-16  # 2 ulp of the result
    assert np.mean(out == ref) > 0.5  # most of them equal to it
    edge = np.array([-720.0, -np.inf, 710.0, 800.0])
    term(edge, out[:4])
    assert list(out[:4]) == [0.0, 0.0, np.inf, np.inf]  # the C library: < 1e-312, 0, inf, inf


@pytest.mark.parametrize("guard", [True, False])
def test_cost_matches_reference_for_every_lane_fill(guard: bool) -> None:
    """The vector lanes (4 neighbours or obstacles a pass, the last padded) give the reference cost for any
    q and m, so no padded lane adds anything."""
    prm = FLEET.model_copy(update={"guard": guard})
    rng = np.random.default_rng(11)
    for q in range(2 * kernels._LANES + 2):
        for m in range(2 * kernels._LANES + 2):
            sc = make_scene(rng, "transit", q, m)
            hs = rng.uniform(-0.4, 0.4, (3, 2))
            got = [cost(h, sc["pos"], sc["target"], sc["nbr"], sc["dd"], sc["obs"], prm) for h in hs]
            np.testing.assert_allclose(got, ref_cost(hs, **sc, prm=prm), rtol=1e-12, err_msg=f"q={q} m={m}")


def _forms(a: np.ndarray) -> list:
    """The same values as other callers pass them: a list, a read-only array, a strided view, big-endian."""
    ro = a.copy()
    ro.flags.writeable = False
    wide = np.zeros(a.shape + (2,))
    wide[..., 0] = a
    return [a.tolist(), ro, wide[..., 0], a.astype(">f8")]


def test_plan_fast_path_equals_checked_path_and_compiles_once() -> None:
    """Kernel-ready arrays take one kernel call; every other form takes the checked path, same h* bit for bit.

    The fast kernel keeps its one compiled signature: other forms must not compile it again (a
    compilation would stall a caller for seconds).
    """
    rng = np.random.default_rng(5)
    for k in range(20):
        sc = make_scene(rng, ("transit", "hover")[k % 2], 10, 5)
        args = [np.ascontiguousarray(sc[n], dtype=float) for n in ("pos", "target", "nbr", "dd", "obs")]
        ref = plan(*args, params=FLEET, seed=k)
        assert np.array_equal(plan(*args, params=FLEET, seed=np.int64(k)), ref)
        for i in range(5):
            for form in _forms(args[i]):
                other = list(args)
                other[i] = form
                assert np.array_equal(plan(*other, params=FLEET, seed=k), ref), (k, i, type(form))
    assert len(kernels.plan_checked.signatures) == 1


def test_plan_generator_seed_drawn_once() -> None:
    """A Generator seed gives one draw per plan (none for a refused shape), as an int seed of that draw."""
    g = np.random.default_rng(3)
    state = g.bit_generator.state
    with pytest.raises(ValueError, match="neighbours_m"):
        plan(**dict(GOOD, neighbours_m=np.zeros((2, 3))), seed=g)
    assert g.bit_generator.state == state
    twin = np.random.default_rng(3).bit_generator
    for _ in range(3):
        assert np.array_equal(plan(**GOOD, seed=g), plan(**GOOD, seed=int(twin.random_raw())))
    assert g.bit_generator.state == twin.state


# --- parameters and trigger -------------------------------------------------------------------------

def test_params_defaults_are_table_1() -> None:
    p = PlannerParams()
    assert (p.rho, p.sigma, p.c_m, p.d_obs_m, p.h_max_m, p.tau_s, p.dd_ij_m, p.dd_ip_m, p.range_m) == (
        5.0, 0.4, 0.8, 3.0, 0.4, 0.1, 1.732, 0.0, 3.0)
    a = p.as_array()
    assert a.dtype == np.float64 and a.shape == (kernels.N_PARAMS,)
    assert a[kernels.P_SIGMA] == 0.4 and a[kernels.P_INERTIA] == 0.7298


@pytest.mark.parametrize("bad", [{"sigma": -0.4}, {"rho": 0.0}, {"h_max_m": float("nan")}, {"c_m": float("inf")},
                                 {"dd_ip_m": -1.0}, {"n_particles": 0}, {"unknown": 1.0},
                                 {"c1": 2.05, "c2": 2.05}])
def test_params_validation(bad: dict) -> None:
    with pytest.raises(pydantic.ValidationError):
        PlannerParams(**bad)


def test_params_frozen() -> None:
    with pytest.raises(pydantic.ValidationError):
        PlannerParams().sigma = 1.0  # type: ignore[misc]


def test_should_plan_every_tau_and_when_too_close() -> None:
    prm = PlannerParams()
    t, last, planned = 0.0, None, []
    for k in range(100):  # a 10 ms tick advanced by addition: drifts off the exact multiples of 0.1
        if should_plan(t, last, math.inf, prm):
            planned.append(k)
            last = t
        t += 0.01
    assert planned == list(range(0, 100, 10))
    assert should_plan(0.05, 0.0, 0.79, prm)  # some d_ij < c: at once
    assert not should_plan(0.05, 0.0, 0.81, prm)
    assert should_plan(0.3, 0.25, 1.0, prm)  # period index advanced since the last plan


def test_model_copy_with_update_repacks_and_validates() -> None:
    p = PlannerParams()
    q = p.model_copy(update={"guard": False, "c_m": 1.0})
    assert q.guard is False and q.as_array()[kernels.P_GUARD] == 0.0 and q.as_array()[kernels.P_C] == 1.0
    with pytest.raises(ValueError):
        p.model_copy(update={"sigma": -1.0})


def test_the_plain_forms_of_the_vector_passes_give_the_same_terms() -> None:
    """With compiled kernels a kernel the module lacks runs as Python, with these in place of the intrinsics."""
    rng = np.random.default_rng(9)
    ob = rng.uniform(-2, 2, (3, 8))
    nb = rng.uniform(-2, 2, (6, 8))
    for _ in range(20):
        x, y = rng.uniform(-2, 2, 2)
        d = np.hypot(ob[0, 2:6] - x, ob[1, 2:6] - y)
        want = np.exp(0.8 - d * 2.5) + kernels.GUARD_GAIN * np.maximum(0.0, ob[2, 2:6] - d)
        assert kernels._obstacle_terms(*ob, 2, x, y, 0.8, 2.5) == pytest.approx(want.sum(), rel=1e-12)
        d = np.hypot(nb[0, 4:8] - x, nb[1, 4:8] - y)
        e = d - nb[5, 4:8]
        want = nb[2, 4:8] * np.abs(e) + nb[3, 4:8] * np.maximum(0.0, -e)
        want += kernels.GUARD_GAIN * np.maximum(0.0, nb[4, 4:8] - d)
        assert kernels._neighbour_terms(*nb, 4, x, y) == pytest.approx(want.sum(), rel=1e-12)
