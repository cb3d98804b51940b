"""Unit tests of sim/: the numba model, integrator and controller against an independent reference.

The reference below re-writes docs/paper.md eq. 10 in plain numpy (rotation matrix, quaternion product,
np.cross) and integrates it with scipy's DOP853 at rtol 1e-10 / atol 1e-12. Closed-loop runs hold the
controller output over each step (zero-order hold) in the reference too, since that is the system the
simulator models; the controller itself is the same code, called through ``control.py_func``.
"""

from __future__ import annotations

import ast
import importlib.util
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

_ROOT = Path(__file__).resolve().parents[2]
if importlib.util.find_spec("sim") is None:  # project not installed and no pytest `pythonpath`
    sys.path.insert(0, str(_ROOT))

from scipy.integrate import solve_ivp  # noqa: E402

from sim import (  # noqa: E402
    ControlGains,
    QuadParams,
    Quadrotor,
    QuadrotorBatch,
    StateView,
    control,
    make_state,
    rk4_step,
    simulate,
    state_derivative,
    step_many,
)
from sim.state import OMEGA, POS, QUAT, VEL  # noqa: E402

PARAMS = QuadParams()
GAINS = ControlGains()
P_ARR = PARAMS.as_array()
G_ARR = GAINS.as_array()
RTOL, ATOL = 1e-10, 1e-12


# ---- independent reference model ------------------------------------------------------------
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return np.concatenate(([aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)))


def rot_matrix(q: np.ndarray) -> np.ndarray:
    """Body-to-world rotation matrix of a unit wxyz quaternion."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def reference_rhs(x: np.ndarray, u: np.ndarray, prm: QuadParams) -> np.ndarray:
    """docs/paper.md eq. 10 in plain numpy."""
    v, q, w = x[3:6], x[6:10], x[10:13]
    inertia = np.diag([prm.ixx_kgm2, prm.iyy_kgm2, prm.izz_kgm2])
    dv = rot_matrix(q) @ np.array([0.0, 0.0, u[0] / prm.mass_kg]) + np.array([0, 0, -prm.g_mps2])
    dv -= prm.drag_per_s * v
    dq = 0.5 * quat_mul(q, np.concatenate(([0.0], w)))
    dw = np.linalg.solve(inertia, u[1:] - np.cross(w, inertia @ w))
    return np.concatenate((v, dv, dq, dw))


def reference_hold(x0: np.ndarray, u: np.ndarray, t_s: float, prm: QuadParams = PARAMS) -> np.ndarray:
    """Integrate the reference with input ``u`` held for ``t_s``; return the final state."""
    sol = solve_ivp(lambda _t, x: reference_rhs(x, u, prm), (0.0, t_s), x0, method="DOP853", rtol=RTOL, atol=ATOL)
    return sol.y[:, -1]


def reference_closed_loop(x0: np.ndarray, ref: np.ndarray, yaw_ref: float, n_steps: int, dt_s: float) -> np.ndarray:
    """Controller (via ``control.py_func``) held over each ``dt_s`` step, plant by DOP853."""
    control_py = getattr(control, "py_func", control)  # plain function also under NUMBA_DISABLE_JIT=1
    x = x0.copy()
    u = np.zeros(4)
    traj = [x.copy()]
    for _ in range(n_steps):
        control_py(x, ref, yaw_ref, G_ARR, P_ARR, u)
        x = reference_hold(x, u.copy(), dt_s)
        traj.append(x.copy())
    return np.array(traj)


def yaw_of(q: np.ndarray) -> float:
    """ZYX Euler yaw (rad) of a wxyz quaternion."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def twist_of(q: np.ndarray) -> float:
    """Twist (rad) about the body z axis in q = swing (x) twist, the yaw the controller holds."""
    return 2.0 * math.atan2(q[3], q[0])


def angle_diff(a: float, b: float) -> float:
    """|a - b| wrapped to [0, pi]."""
    return abs(math.remainder(a - b, 2 * math.pi))


# ---- model ------------------------------------------------------------------------------------
@pytest.mark.parametrize("drag", [0.0, 0.4])
def test_state_derivative_matches_reference(drag: float) -> None:
    """The numba right-hand side equals the numpy re-write at random states and inputs."""
    prm = QuadParams(drag_per_s=drag)
    rng = np.random.default_rng(1)
    out = np.empty(13)
    for _ in range(50):
        x = rng.normal(size=13)
        x[QUAT] /= np.linalg.norm(x[QUAT])
        u = rng.normal(size=4) * np.array([5.0, 0.1, 0.1, 0.05])
        state_derivative(x, u, prm.as_array(), out)
        np.testing.assert_allclose(out, reference_rhs(x, u, prm), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("drag", [0.0, 0.4])
@pytest.mark.parametrize("vel0", [(0.0, 0.0, 0.0), (1.0, -0.5, 2.0)])
def test_free_fall(drag: float, vel0: tuple[float, float, float]) -> None:
    """Motors off from z = 10 m for 1 s: matches the reference (and the parabola without drag)."""
    prm = QuadParams(drag_per_s=drag)
    quad = Quadrotor(prm)
    quad.reset((0.0, 0.0, 10.0), vel0)
    quad.step((0.0, 0.0, 0.0), 1.0, motors_on=False)
    assert quad.t_s == pytest.approx(1.0)
    expected = reference_hold(make_state((0, 0, 10), vel0), np.zeros(4), 1.0, prm)
    np.testing.assert_allclose(quad.state, expected, atol=1e-9)
    if drag == 0.0:
        g = prm.g_mps2
        v0 = np.array(vel0)
        np.testing.assert_allclose(quad.pos_w, np.array([0, 0, 10]) + v0 + [0, 0, -0.5 * g], atol=1e-12)
        np.testing.assert_allclose(quad.vel_w, v0 + [0, 0, -g], atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_spin_single_axis(axis: int) -> None:
    """Constant torque about one body axis: omega = tau t / J, angle = tau t^2 / (2 J)."""
    tau = 0.01
    u = np.zeros(4)
    u[1 + axis] = tau
    x = make_state((0, 0, 100))
    dt, n = 0.002, 500
    for _ in range(n):
        rk4_step(x, u, P_ARR, dt, x)
    t = n * dt
    inertia = (PARAMS.ixx_kgm2, PARAMS.iyy_kgm2, PARAMS.izz_kgm2)[axis]
    angle = 0.5 * tau / inertia * t * t
    q_expected = np.zeros(4)
    q_expected[0] = math.cos(angle / 2)
    q_expected[1 + axis] = math.sin(angle / 2)
    np.testing.assert_allclose(x[OMEGA][axis], tau / inertia * t, rtol=1e-12)
    np.testing.assert_allclose(x[QUAT], q_expected, atol=1e-9)
    np.testing.assert_allclose(x, reference_hold(make_state((0, 0, 100)), u, t), atol=1e-9)


def test_spin_tumbling_matches_reference() -> None:
    """Multi-axis rates with torque (gyroscopic coupling) over 1 s: RK4 matches DOP853."""
    u = np.array([0.0, 0.003, -0.002, 0.001])
    x0 = make_state((0, 0, 100), omega_b=(2.0, -1.0, 3.0))
    x = x0.copy()
    for _ in range(500):
        rk4_step(x, u, P_ARR, 0.002, x)
    expected = reference_hold(x0, u, 1.0)
    np.testing.assert_allclose(x[OMEGA], expected[OMEGA], atol=1e-9)
    np.testing.assert_allclose(x[QUAT], expected[QUAT], atol=1e-9)


def test_quaternion_unit_and_momentum_after_1e5_steps() -> None:
    """Torque-free tumbling for 10^5 steps: |q| = 1 and world angular momentum conserved."""
    x = make_state((0, 0, 1e6), omega_b=(3.0, -2.0, 5.0))
    inertia = np.diag([PARAMS.ixx_kgm2, PARAMS.iyy_kgm2, PARAMS.izz_kgm2])

    def momentum(s: np.ndarray) -> np.ndarray:
        return rot_matrix(s[QUAT]) @ inertia @ s[OMEGA]

    l0 = momentum(x)
    simulate(x, np.zeros(3), 0.0, False, 100_000, G_ARR, P_ARR, 0.002, np.zeros(4))
    assert abs(np.linalg.norm(x[QUAT]) - 1.0) < 1e-14
    np.testing.assert_allclose(momentum(x), l0, rtol=1e-6)


# ---- controller ------------------------------------------------------------------------------
@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_hover(yaw: float) -> None:
    """At the reference, level and still: F = m g, no torque, and the vehicle stays put."""
    u = np.empty(4)
    x = make_state((1.0, 2.0, 3.0), yaw_rad=yaw)
    control(x, np.array([1.0, 2.0, 3.0]), yaw, G_ARR, P_ARR, u)
    np.testing.assert_allclose(u, [PARAMS.mass_kg * PARAMS.g_mps2, 0, 0, 0], atol=1e-12)
    quad = Quadrotor()
    quad.reset((1.0, 2.0, 3.0), yaw_rad=yaw)
    quad.step((1.0, 2.0, 3.0), 5.0)
    np.testing.assert_allclose(quad.pos_w, [1.0, 2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(quad.last_input[0], PARAMS.mass_kg * PARAMS.g_mps2, rtol=1e-9)


@pytest.mark.parametrize(("ref", "yaw"), [((2.0, 0.0, 1.0), 0.0), ((1.0, -1.0, 2.0), 1.0), ((-0.5, 2.0, 0.5), -2.5)])
def test_closed_loop_matches_reference(ref: tuple[float, float, float], yaw: float) -> None:
    """2 s closed loop: numba RK4 + controller vs DOP853 plant with the same held control."""
    dt, n = 0.004, 500
    x0 = make_state((0.0, 0.0, 1.0), yaw_rad=yaw)
    expected = reference_closed_loop(x0, np.array(ref), yaw, n, dt)
    quad = Quadrotor(dt_s=dt)
    quad.reset((0.0, 0.0, 1.0), yaw_rad=yaw)
    got = [quad.state]
    for _ in range(n):
        quad.step(ref, dt)
        got.append(quad.state)
    got_arr = np.array(got)
    assert np.max(np.abs(got_arr[:, POS] - expected[:, POS])) < 1e-7  # measured ~2e-9 m
    assert np.max(np.abs(got_arr[:, VEL] - expected[:, VEL])) < 1e-6


@pytest.mark.parametrize(
    ("direction", "yaw"),
    [((1.0, 0.0, 0.0), 0.0), ((0.0, 1.0, 0.0), 0.0), ((-0.6, 0.8, 0.0), 1.2), ((1.0, 0.0, 0.0), -2.5)],
)
def test_step_response_settles(direction: tuple[float, float, float], yaw: float) -> None:
    """A 2 m horizontal step settles within 0.15 m in < 4 s, overshoot < 10 %, yaw and altitude held."""
    dt = 0.002
    start = np.array([0.0, 0.0, 1.0])
    ref = start + 2.0 * np.array(direction)
    quad = Quadrotor(dt_s=dt)
    quad.reset(start, yaw_rad=yaw)
    n = 3000  # 6 s, sampled every 10 ms
    pos = np.empty((n // 5, 3))
    twist_err = euler_yaw_err = 0.0
    for k in range(n // 5):
        quad.step(ref, 5 * dt)
        pos[k] = quad.pos_w
        twist_err = max(twist_err, angle_diff(twist_of(quad.quat_wxyz), yaw))
        euler_yaw_err = max(euler_yaw_err, angle_diff(yaw_of(quad.quat_wxyz), yaw))
    t = (np.arange(n // 5) + 1) * 5 * dt
    progress = (pos - start) @ np.array(direction)
    err = np.linalg.norm(pos - ref, axis=1)
    outside = np.nonzero(err > 0.15)[0]
    settle_s = t[outside[-1] + 1] if outside.size else 0.0
    assert settle_s < 4.0
    assert progress.max() < 2.0 * 1.10
    assert np.max(np.abs(pos[:, 2] - 1.0)) < 0.05
    assert twist_err < 1e-3  # the held yaw: twist about the thrust axis
    assert euler_yaw_err < 0.12  # Euler yaw differs by second order in tilt (35 deg at most) while manoeuvring
    assert angle_diff(yaw_of(quad.quat_wxyz), yaw) < 1e-4  # and not at all once level again
    assert err[-1] < 0.01


# ---- shell: push, ground, batch, validation -----------------------------------------------------
def test_push_adds_exactly() -> None:
    """push() adds dpos/dvel to the state at once and changes nothing else."""
    quad = Quadrotor()
    quad.reset((0.5, -1.0, 2.0), (0.1, 0.2, 0.3), yaw_rad=0.7)
    before = quad.state
    quad.push((3.0, -2.0, 0.25), (1.0, 0.0, -0.5))
    after = quad.state
    np.testing.assert_array_equal(after[POS], before[POS] + [3.0, -2.0, 0.25])
    np.testing.assert_array_equal(after[VEL], before[VEL] + [1.0, 0.0, -0.5])
    np.testing.assert_array_equal(after[6:], before[6:])
    assert quad.t_s == 0.0


@pytest.mark.parametrize(("ref_z", "motors_on"), [(0.0, False), (-1.0, True), (0.0, True)])
def test_ground_holds_vehicle(ref_z: float, motors_on: bool) -> None:
    """Falling, or thrust at/below weight: z never goes below 0 and the vehicle comes to rest level."""
    quad = Quadrotor()
    quad.reset((0.0, 0.0, 1.0), (1.0, 0.5, 0.0), yaw_rad=0.4)
    zs = []
    for _ in range(300):
        quad.step((0.0, 0.0, ref_z), 0.01, motors_on=motors_on)
        zs.append(quad.pos_w[2])
    assert min(zs) >= 0.0
    if ref_z == 0.0 and motors_on:  # hover at z = 0 is approached from above, asymptotically
        assert quad.pos_w[2] < 2e-3
        return
    assert quad.pos_w[2] == 0.0
    assert np.linalg.norm(quad.vel_w) < 1e-4  # friction vs. the residual in-step tilt
    assert angle_diff(yaw_of(quad.quat_wxyz), 0.4) < 1e-2


def test_takeoff_from_ground() -> None:
    """From rest on the ground, a reference 1 m up is reached."""
    quad = Quadrotor()
    quad.reset((0.0, 0.0, 0.0))
    quad.step((0.0, 0.0, 1.0), 6.0)
    np.testing.assert_allclose(quad.pos_w, [0.0, 0.0, 1.0], atol=0.01)


def test_batch_equals_single() -> None:
    """step_many / QuadrotorBatch give bit-identical results to Quadrotor.step per vehicle."""
    rng = np.random.default_rng(7)
    n = 6
    start = rng.uniform(-2, 2, size=(n, 3)) + [0, 0, 3]
    refs = rng.uniform(-2, 2, size=(n, 3)) + [0, 0, 3]
    yaws = rng.uniform(-3, 3, size=n)
    on = np.array([True, True, False, True, True, True])
    batch = QuadrotorBatch(n)
    batch.reset(start, yaws)
    batch.push(1, (0.5, 0.0, 0.0), (0.0, 1.0, 0.0))
    batch.step(refs, 0.5, on)
    for i in range(n):
        quad = Quadrotor()
        quad.reset(start[i], yaw_rad=yaws[i])
        if i == 1:
            quad.push((0.5, 0.0, 0.0), (0.0, 1.0, 0.0))
        quad.step(refs[i], 0.5, motors_on=bool(on[i]))
        np.testing.assert_array_equal(batch.state[i], quad.state)
    assert batch.t_s == pytest.approx(0.5)


def test_state_view_shares_buffer() -> None:
    """StateView properties are views over the same buffer."""
    x = make_state((1, 2, 3), (4, 5, 6), omega_b=(7, 8, 9))
    view = StateView(x)
    np.testing.assert_array_equal(view.pos_w, [1, 2, 3])
    np.testing.assert_array_equal(view.vel_w, [4, 5, 6])
    np.testing.assert_array_equal(view.quat_wxyz, [1, 0, 0, 0])
    np.testing.assert_array_equal(view.omega_b, [7, 8, 9])
    view.pos_w[0] = 10.0
    assert x[0] == 10.0


def _quad() -> Quadrotor:
    quad = Quadrotor()
    quad.reset((0.0, 0.0, 1.0))
    return quad


def _many(**overrides: object) -> None:
    args: dict[str, object] = {
        "X": np.tile(make_state((0, 0, 1)), (3, 1)),
        "refs": np.zeros((3, 3)),
        "motors_on": np.ones(3, dtype=np.bool_),
        "n_steps": 5,
        "gains_arr": G_ARR,
        "params_arr": P_ARR,
        "dt_s": 0.002,
    }
    args.update(overrides)
    step_many(*args.values())


NAN3 = (0.0, float("nan"), 0.0)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: _quad().step(NAN3, 0.1), "ref_pos_w"),
        (lambda: _quad().step((0.0, 1.0), 0.1), "ref_pos_w"),
        (lambda: _quad().step((0.0, 0.0, "a"), 0.1), "ref_pos_w"),
        (lambda: _quad().step((0.0, 0.0, 1.0), -0.1), "duration_s"),
        (lambda: _quad().step((0.0, 0.0, 1.0), float("inf")), "duration_s"),
        (lambda: _quad().push(NAN3), "dpos_m"),
        (lambda: _quad().push((0, 0, 0), (1, 2, 3, 4)), "dvel_mps"),
        (lambda: _quad().reset((0.0, 0.0, float("inf"))), "pos_w"),
        (lambda: _quad().reset(yaw_rad=float("nan")), "yaw_rad"),
        (lambda: Quadrotor(dt_s=0.0), "dt_s"),
        (lambda: QuadParams(mass_kg=-1.0), "mass_kg"),
        (lambda: QuadParams(ixx_kgm2=float("nan")), "ixx_kgm2"),
        (lambda: ControlGains(kp_xy=-1.0), "kp_xy"),
        (lambda: _many(refs=np.full((3, 3), np.nan)), "refs"),
        (lambda: _many(refs=np.zeros((2, 3))), "refs"),
        (lambda: _many(X=np.zeros((3, 12))), "X"),
        (lambda: _many(motors_on=np.ones(2, dtype=np.bool_)), "motors_on"),
        (lambda: _many(n_steps=-1), "n_steps"),
        (lambda: _many(dt_s=float("nan")), "dt_s"),
        (lambda: QuadrotorBatch(3).step(np.zeros((3, 2)), 0.1), "refs"),
        (lambda: QuadrotorBatch(0), "n"),
    ],
)
def test_bad_input_raises(call: Callable[[], object], name: str) -> None:
    """Bad input raises ValueError naming the argument."""
    with pytest.raises(ValueError, match=name):
        call()


def test_sim_imports_only_numpy_and_numba() -> None:
    """sim/ never imports zenoh, pydantic, scipy, agents, or of swarm more than its numba seam (docs/design.md)."""
    allowed = {"numpy", "numba", "sim", "math", "dataclasses", "collections", "concurrent", "typing", "__future__"}
    for path in (_ROOT / "sim").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                roots = {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module == "swarm.kernels":
                continue  # numba's njit, or the same kernels compiled ahead of time (the kernels layer)
            elif isinstance(node, ast.ImportFrom):
                roots = {(node.module or "").split(".")[0]}
            else:
                continue
            assert roots <= allowed, f"{path.name} imports {roots - allowed}"
