"""The step kept out of the guard (``agents.uncertainty.keep_apart``, ``swarm.pso.kernels.apart_step``).

The guard in the cost is summed over neighbours; squeezed from several sides a plan may trade some
intrusion on one for less on others. The planned step is then moved to the nearest step that ends no
nearer than the guard to where each neighbour will be, and no closer to one it is already within.
"""

from __future__ import annotations

import numpy as np

from agents.lockstep import run_lockstep
from swarm.pso.kernels import apart_step
from swarm.scenario import Scenario
from swarm.testing.harness import safe_spread

GAP = 1.05
HMAX = 0.4
NO_OBS = np.empty((0, 2))


def feasible_rows(h: np.ndarray, pos: np.ndarray, nbr: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(k,) for steps `h` (k, 2): inside the box, and u . h >= min(0, GAP - d) for every neighbour."""
    u = pos - nbr  # (q, 2)
    d = np.hypot(u[:, 0], u[:, 1])
    lhs = h @ (u / d[:, None]).T  # (k, q)
    return (np.abs(h).max(axis=1) <= HMAX + tol) & (lhs >= np.minimum(0.0, GAP - d) - tol).all(axis=1)


def feasible(h: np.ndarray, pos: np.ndarray, nbr: np.ndarray) -> bool:
    return bool(feasible_rows(h[None, :], pos, nbr)[0])


def test_the_kept_step_is_the_nearest_feasible_one_and_a_feasible_step_is_untouched() -> None:
    rng = np.random.default_rng(7)
    grid = np.stack(np.meshgrid(np.linspace(-HMAX, HMAX, 81), np.linspace(-HMAX, HMAX, 81)), -1).reshape(-1, 2)
    changed = 0
    for _ in range(300):
        pos = rng.uniform(-1, 1, 2)
        nbr = pos + rng.uniform(-1.6, 1.6, (int(rng.integers(1, 7)), 2))
        h0 = rng.uniform(-HMAX, HMAX, 2)
        h = h0.copy()
        bad = apart_step(pos, h, nbr, len(nbr), GAP, NO_OBS, 0, 0.45, HMAX)
        assert feasible(h, pos, nbr)
        if bad == 0:
            assert feasible(h0, pos, nbr) and np.array_equal(h, h0)
            continue
        changed += 1
        assert not feasible(h0, pos, nbr)
        # no grid step that is feasible lies nearer to the plan than the kept step (up to the grid's pitch)
        ok = feasible_rows(grid, pos, nbr)
        nearest = np.hypot(*(grid[ok] - h0).T).min()
        assert np.hypot(*(h - h0)) <= nearest + 1e-12
    assert changed > 50  # the cases exercise the projection, not only untouched steps


def test_a_step_that_starts_inside_the_guard_gets_no_closer_and_rows_past_nq_are_ignored() -> None:
    pos = np.zeros(2)
    nbr = np.array([[0.6, 0.0], [0.0, 0.9], [-0.5, -0.5]])  # the third row, beyond nq, would bind
    h = np.array([-0.3, -0.3])  # away from both, towards the third
    assert apart_step(pos, h, nbr, 2, GAP, NO_OBS, 0, 0.45, HMAX) == 0
    assert np.array_equal(h, [-0.3, -0.3])
    h = np.array([0.3, 0.3])  # towards both
    assert apart_step(pos, h, nbr, 2, GAP, NO_OBS, 0, 0.45, HMAX) == 2
    assert h[0] <= 1e-12 and h[1] <= 1e-12  # no closer to either (u . h >= 0 for both)


def test_the_moved_step_does_not_turn_into_an_obstacle() -> None:
    """A neighbour ahead pushes the step sideways; an obstacle point on that side bounds it too."""
    pos = np.zeros(2)
    nbr = np.array([[1.2, 0.0]])
    wall = np.array([[0.0, 0.6]])  # a surface point 0.6 m to the left (guard 0.45)
    h = np.array([0.4, 0.3])
    assert apart_step(pos, h.copy(), nbr, 1, GAP, NO_OBS, 0, 0.45, HMAX) > 0
    free = h.copy()
    apart_step(pos, free, nbr, 1, GAP, NO_OBS, 0, 0.45, HMAX)
    kept = h.copy()
    apart_step(pos, kept, nbr, 1, GAP, wall, 1, 0.45, HMAX)
    assert free[1] > 0.15  # alone, the neighbour's constraint leaves the step 0.3 m to the left
    assert kept[1] <= 0.6 - 0.45 + 1e-12 and kept[0] <= 1.2 - GAP + 1e-12


def crowd(n: int, keep: bool) -> Scenario:
    """`n` agents sent to one target with the default 1 m radius, which has room for 3 of them."""
    spread = safe_spread(n)
    return Scenario.model_validate({
        "name": "crowd",
        "duration_s": 15.0,
        "seed": 0,
        "agents": {"placement": "list",
                   "list": [{"id": f"u{i}", "x0_m": x, "y0_m": y} for i, (x, y) in enumerate(spread)]},
        "events": [{"t_s": 1.0, "kind": "target", "x_m": 0.0, "y_m": 0.0, "radius_m": 1.0}],
        "params": {"keep_apart": keep},
    })


def test_a_crowd_squeezed_around_one_target_keeps_its_guard() -> None:
    kept = run_lockstep(crowd(8, True), 0)
    summed = run_lockstep(crowd(8, False), 0)
    # the summed guard alone lets the squeeze push pairs well into it; kept apart they stay at it
    assert summed.metrics["min_separation_m"] < 0.9
    assert kept.metrics["min_separation_m"] > 0.95
    assert sum(c.counters.kept_apart for c in kept.cores) > 0 and sum(c.counters.kept_apart for c in summed.cores) == 0


def test_the_points_kernel_is_the_uncertainty_functions_bit_for_bit() -> None:
    """``apart_points`` does in one compiled pass what ``uncertainty_m`` and ``nearest_possible`` do."""
    from agents.config import AgentConfig
    from agents.goals import MAX_PREDICT_S
    from agents.uncertainty import NEAREST_M, nearest_possible, uncertainty_m
    from swarm.pso.kernels import apart_points

    cfg = AgentConfig(id="a", fleet="f")
    rng = np.random.default_rng(1)
    for trial in range(500):
        q = int(rng.integers(1, 12))
        own = rng.uniform(-2, 2, 2)
        pos, vel = own + rng.uniform(-3, 3, (q, 2)), rng.uniform(-1.5, 1.5, (q, 2))
        age = np.where(rng.random(q) < 0.3, 0.0, rng.exponential(0.5, q))
        if trial % 7 == 0:
            pos[0] = own  # a disk centred on the agent itself
        ahead = np.minimum(age + cfg.params.tau_s, MAX_PREDICT_S)[:, None]
        want = nearest_possible(own, pos + vel * ahead, uncertainty_m(age, cfg.peer_speed_mps, cfg.peer_accel_mps2))
        got = np.empty((q, 2))
        apart_points(own, pos, vel, age, q, cfg.params.tau_s, MAX_PREDICT_S, cfg.peer_speed_mps,
                     cfg.peer_accel_mps2, NEAREST_M, got)
        assert np.array_equal(got, want)
