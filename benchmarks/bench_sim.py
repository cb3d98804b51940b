"""Benchmark of sim/: RK4 + controller steps per second per core, numba vs a plain NumPy version.

Measures (single thread, so "per core"):
  numba_single     Quadrotor.step with long durations (10 s = 5000 sub-steps in one njit call)
  numba_many_300   step_many on N = 300 vehicles (vehicle-steps per second)
  numpy_single     the same model + controller + RK4 written below with NumPy array operations
                   per step for one vehicle (the "obvious" implementation)
  rotorpy          RotorPy's Multirotor.step at dt 2 ms, if rotorpy is importable (not installed here)
Cases run interleaved in rotating order; medians over repeats. Writes benchmarks/results/bench_sim.json.
Run: python benchmarks/bench_sim.py [--quick] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
from harness import add_out_option, run_meta, write_json

from sim import ControlGains, QuadParams, Quadrotor, make_state, step_many

DT_S = 0.002
PARAMS = QuadParams()
GAINS = ControlGains()


# ---- plain NumPy version of the same model (docs/paper.md, eq. 10-13) --------------------------------
_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product by fancy indexing (np.cross costs ~10 us a call on small arrays)."""
    return a[_I1] * b[_I2] - a[_I2] * b[_I1]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.concatenate(([a[0] * b[0] - a[1:] @ b[1:]], a[0] * b[1:] + b[0] * a[1:] + _cross(a[1:], b[1:])))


class NumpyQuad:
    """Reference-style NumPy implementation: same equations, controller and RK4, vectorised per step."""

    def __init__(self, prm: QuadParams, gains: ControlGains) -> None:
        """Cache the parameters as arrays."""
        self.m = prm.mass_kg
        self.j = np.array([prm.ixx_kgm2, prm.iyy_kgm2, prm.izz_kgm2])
        self.g = prm.g_mps2
        self.prm = prm
        self.kp = np.array([gains.kp_xy, gains.kp_xy, gains.kp_z])
        self.kd = np.array([gains.kd_xy, gains.kd_xy, gains.kd_z])
        self.kp_att = np.array([gains.kp_att, gains.kp_att, gains.kp_yaw])
        self.kd_att = np.array([gains.kd_att, gains.kd_att, gains.kd_yaw])
        self.tau_max = np.array([prm.tau_xy_max_nm, prm.tau_xy_max_nm, prm.tau_z_max_nm])

    def deriv(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Eq. 10."""
        v, q, w = x[3:6], x[6:10], x[10:13]
        rotated = _qmul(_qmul(q, np.array([0.0, 0.0, 0.0, u[0] / self.m])), q * [1, -1, -1, -1])[1:]
        dv = rotated + np.array([0.0, 0.0, -self.g]) - self.prm.drag_per_s * v
        dq = 0.5 * _qmul(q, np.concatenate(([0.0], w)))
        dw = (u[1:] - _cross(w, self.j * w)) / self.j
        return np.concatenate((v, dv, dq, dw))

    def control(self, x: np.ndarray, ref: np.ndarray, yaw: float) -> np.ndarray:
        """Eq. 11-13 with the same saturation as sim/controller.py."""
        prm = self.prm
        u = self.m * (-self.kp * (x[:3] - ref) - self.kd * x[3:6] + [0.0, 0.0, self.g])
        u[2] = np.clip(u[2], 0.0, prm.f_max_n)
        h = np.hypot(u[0], u[1])
        h_max = min(u[2] * np.tan(prm.tilt_max_rad), np.sqrt(max(prm.f_max_n**2 - u[2] ** 2, 0.0)))
        if h > h_max:
            u[:2] *= h_max / h
        norm = np.linalg.norm(u)
        q_tilt = np.array([u[2] + norm, -u[1], u[0], 0.0])
        q_tilt = q_tilt / np.linalg.norm(q_tilt) if np.linalg.norm(q_tilt) > 1e-12 else np.array([1.0, 0, 0, 0])
        q_d = _qmul(q_tilt, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
        q_e = _qmul(q_d * [1, -1, -1, -1], x[6:10])
        if q_e[0] < 0:
            q_e = -q_e
        n = np.linalg.norm(q_e[1:])
        log2 = q_e[1:] * (2 * np.arctan2(n, q_e[0]) / n if n > 1e-12 else 2.0)
        w = x[10:13]
        tau = self.j * (-self.kp_att * log2 - self.kd_att * w) + _cross(w, self.j * w)
        return np.concatenate(([np.clip(norm, prm.f_min_n, prm.f_max_n)], np.clip(tau, -self.tau_max, self.tau_max)))

    def run(self, x: np.ndarray, ref: np.ndarray, yaw: float, n_steps: int, dt: float) -> np.ndarray:
        """Controller + RK4 + quaternion normalisation, n_steps times (no ground: flown high)."""
        for _ in range(n_steps):
            u = self.control(x, ref, yaw)
            k1 = self.deriv(x, u)
            k2 = self.deriv(x + 0.5 * dt * k1, u)
            k3 = self.deriv(x + 0.5 * dt * k2, u)
            k4 = self.deriv(x + dt * k3, u)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            x[6:10] /= np.linalg.norm(x[6:10])
        return x


# ---- cases -----------------------------------------------------------------------------------
def case_numba_single(n_steps: int, chunk: int = 5_000) -> Callable[[], int]:
    """Quadrotor.step in calls of ``chunk`` sub-steps (10 s), the reference jumping each call.

    The jumps keep the vehicle manoeuvring: a vehicle settled at hover skips the atan2 of the
    attitude log map and would flatter the figure.
    """
    quad = Quadrotor(PARAMS, GAINS, DT_S)
    refs = [(2.0, -1.0, 1.5), (-2.0, 1.0, 1.0)]

    def run() -> int:
        quad.reset((0.0, 0.0, 1.0))
        for k in range(n_steps // chunk):
            quad.step(refs[k % 2], chunk * DT_S)
        return (n_steps // chunk) * chunk

    return run


def case_numba_many(n_vehicles: int, n_steps: int) -> Callable[[], int]:
    """step_many over n_vehicles x n_steps."""
    rng = np.random.default_rng(0)
    x0 = np.array([make_state((*rng.uniform(-3, 3, 2), 1.0)) for _ in range(n_vehicles)])
    refs = x0[:, :3] + rng.uniform(-0.4, 0.4, size=(n_vehicles, 3))
    on = np.ones(n_vehicles, dtype=np.bool_)
    g, p = GAINS.as_array(), PARAMS.as_array()

    def run() -> int:
        states = x0.copy()
        step_many(states, refs, on, n_steps, g, p, DT_S)
        return n_vehicles * n_steps

    return run


def case_numpy_single(n_steps: int) -> Callable[[], int]:
    """The NumPy implementation for one vehicle."""
    quad = NumpyQuad(PARAMS, GAINS)

    def run() -> int:
        quad.run(make_state((0.0, 0.0, 1.0)), np.array([2.0, -1.0, 1.5]), 0.0, n_steps, DT_S)
        return n_steps

    return run


def case_rotorpy(n_steps: int) -> Callable[[], int] | None:
    """RotorPy Multirotor.step at DT_S, or None if rotorpy is not importable."""
    try:
        from rotorpy.vehicles.crazyflie_params import quad_params  # type: ignore[import-not-found]
        from rotorpy.vehicles.multirotor import Multirotor  # type: ignore[import-not-found]
    except ImportError:
        return None
    vehicle = Multirotor(quad_params)
    state0 = vehicle.initial_state
    cmd = {"cmd_motor_speeds": [1788.53] * 4}

    def run() -> int:
        state = state0
        for _ in range(n_steps):
            state = vehicle.step(state, cmd, DT_S)
        return n_steps

    return run


def check_same_model() -> float:
    """Max |position difference| (m) between numba and NumPy versions after 1 s of closed loop."""
    quad = Quadrotor(PARAMS, GAINS, DT_S)
    quad.reset((0.0, 0.0, 1.0))
    quad.step((2.0, -1.0, 1.5), 1.0)
    x_np = NumpyQuad(PARAMS, GAINS).run(make_state((0.0, 0.0, 1.0)), np.array([2.0, -1.0, 1.5]), 0.0, 500, DT_S)
    return float(np.max(np.abs(quad.pos_w - x_np[:3])))


def main() -> None:
    """Run the benchmark, print a table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes and fewer repeats")
    add_out_option(parser, "bench_sim")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    scale = 10 if args.quick else 1

    t0 = time.perf_counter()
    Quadrotor().step((0.0, 0.0, 1.0), 0.01)  # compile (or load the numba cache)
    step_many(np.zeros((1, 13)) + make_state(), np.zeros((1, 3)), np.ones(1, np.bool_), 1,
              GAINS.as_array(), PARAMS.as_array(), DT_S)  # fmt: skip
    warmup_s = time.perf_counter() - t0
    model_diff_m = check_same_model()

    cases: dict[str, Callable[[], int]] = {
        "numba_single": case_numba_single(2_000_000 // scale),
        "numba_many_300": case_numba_many(300, 5_000 // scale),
        "numpy_single": case_numpy_single(5_000 // scale),
    }
    rotorpy_case = case_rotorpy(5_000 // scale)
    if rotorpy_case is None:
        print("rotorpy: not installed, skipped (not installed on purpose)")
    else:
        cases["rotorpy_single"] = rotorpy_case
    for run in cases.values():  # warm each case once
        run()

    rates: dict[str, list[float]] = {name: [] for name in cases}
    names = list(cases)
    for rep in range(repeats):
        for name in names[rep % len(names) :] + names[: rep % len(names)]:
            start = time.perf_counter()
            steps = cases[name]()
            rates[name].append(steps / (time.perf_counter() - start))

    medians = {name: statistics.median(r) for name, r in rates.items()}
    numpy_rate = medians["numpy_single"]
    print(f"\nsim RK4 + controller, dt {DT_S * 1e3:g} ms, single thread, median of {repeats}")
    print(f"{'case':<16} {'steps/s':>14} {'min':>14} {'max':>14} {'x numpy':>10}")
    for name, r in rates.items():
        print(f"{name:<16} {medians[name]:>14,.0f} {min(r):>14,.0f} {max(r):>14,.0f} "
              f"{medians[name] / numpy_rate:>10,.0f}")  # fmt: skip
    print(f"numba vs numpy |dp| after 1 s: {model_diff_m:.2e} m; warm-up (compile/cache load) {warmup_s:.2f} s")
    target = 5e6
    print(f"target >= {target:,.0f} steps/s per core: "
          f"{'met' if medians['numba_single'] >= target else 'NOT met'} (single), "
          f"{'met' if medians['numba_many_300'] >= target else 'NOT met'} (step_many)")  # fmt: skip

    out = write_json(
        args.out,
        {
            "benchmark": "bench_sim",
            "quick": args.quick,
            "dt_s": DT_S,
            "repeats": repeats,
            "unit": "RK4+controller steps per second, one thread",
            "median_steps_per_s": medians,
            "all_steps_per_s": rates,
            "ratio_to_numpy": {name: m / numpy_rate for name, m in medians.items()},
            "rotorpy": "measured" if rotorpy_case is not None else "not installed",
            "numba_vs_numpy_max_pos_diff_m": model_diff_m,
            "warmup_s": warmup_s,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "machine": platform.machine(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "meta": {k: v for k, v in run_meta().items() if k not in ("cpus", "python")},  # those are above
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
