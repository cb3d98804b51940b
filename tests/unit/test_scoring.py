"""The metrics: settle and recovery on trajectories whose answers are known in closed form; the close pairs by grid."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.scoring.metrics import compute_metrics
from swarm.scoring.runlog import RunLog
from swarm.wire.messages import StateMsg
from tests.factories import state_msg

DT = 0.05


def at(x_m: float, t_s: float) -> StateMsg:
    return state_msg("a0", x_m, seq=round(t_s / DT), t_s=t_s, target_m=(0.0, 0.0, 1.0))


def flight(x_of_t, duration_s: float) -> RunLog:  # noqa: ANN001
    rec = RunLog(agents=["a0"])
    for k in range(round(duration_s / DT) + 1):
        rec.add_state(k * DT, at(x_of_t(k * DT), k * DT))
    rec.add_event(0.0, "target", x_m=0.0, y_m=0.0, radius_m=0.0, agent=None)
    return rec


def score(rec: RunLog, duration_s: float) -> dict:
    return compute_metrics(rec, scenario="t", seed=0, duration_s=duration_s, dd_ij_m=1.0, c_m=0.3, dt_s=DT)


def test_settle_time_is_when_the_error_last_enters_the_tolerance() -> None:
    # 2.02 m away, closing at 1 m/s: the error is below 0.15 m from t = 1.87 s, at the 1.9 s sample
    m = score(flight(lambda t: max(0.0, 2.02 - t), 4.0), 4.0)
    (phase,) = m["phases"]
    assert phase["settle_time_s"] == pytest.approx(1.9, abs=1e-6)
    assert phase["target_error_m"] == 0.0


def test_leaving_the_tolerance_again_moves_the_settle_time_and_ending_outside_means_never() -> None:
    back_out = lambda t: max(0.0, 2.02 - t) if t < 3.0 else max(0.0, 0.52 * (1.0 - abs(t - 3.5) / 0.5))  # noqa: E731
    m = score(flight(back_out, 5.0), 5.0)
    # out again from 3 s to 4 s (|x| >= 0.15 for |t - 3.5| <= 0.356 s): settled again at the 3.9 s sample
    assert m["phases"][0]["settle_time_s"] == pytest.approx(3.9, abs=1e-6)
    m = score(flight(lambda t: 2.0 - 0.1 * t, 4.0), 4.0)
    assert m["phases"][0]["settle_time_s"] is None


def test_a_push_is_scored_by_its_peak_excursion_and_its_recovery_time() -> None:
    # At the target until 5 s; pushed 0.5 m, then back along a straight line within 1.1 s.
    x = lambda t: 0.0 if t < 5.0 else max(0.0, 0.5 * (1.0 - (t - 5.0) / 1.1))  # noqa: E731
    rec = flight(x, 8.0)
    rec.add_event(5.0, "push", agent="a0", dpos_m=(0.5, 0.0, 0.0), dvel_mps=(0.0, 0.0, 0.0))
    (push,) = score(rec, 8.0)["pushes"]
    # below RECOVER_TOL_M = 0.1 m once t - 5 > 0.88 s: the 5.9 s sample
    assert push["recovery_time_s"] == pytest.approx(0.9, abs=1e-6)
    assert push["peak_excursion_m"] == pytest.approx(0.5 * (1 - 0.05 / 1.1), abs=1e-4)  # the first sample after


def test_a_push_that_never_recovers_has_no_recovery_time() -> None:
    x = lambda t: 0.0 if t < 5.0 else 0.5  # noqa: E731
    rec = flight(x, 8.0)
    rec.add_event(5.0, "push", agent="a0", dpos_m=(0.5, 0.0, 0.0), dvel_mps=(0.0, 0.0, 0.0))
    (push,) = score(rec, 8.0)["pushes"]
    assert push["recovery_time_s"] is None and push["peak_excursion_m"] == pytest.approx(0.5)


def test_the_close_pairs_of_the_grid_are_those_of_every_pair() -> None:
    from swarm.scoring.pairs import close_pair_stats, pairs_within

    rng = np.random.default_rng(3)
    pos = rng.uniform(-6.0, 6.0, (30, 80, 3))
    pos[:, :5] = np.nan  # agents not started yet
    pos[4, 10:12, :2] = [[1.0, 1.0], [1.0, 1.0 + 1e-6]]  # a pair a micrometre apart
    iu, ju = np.triu_indices(80, 1)
    d = np.hypot(pos[:, iu, 0] - pos[:, ju, 0], pos[:, iu, 1] - pos[:, ju, 1])
    best, below = close_pair_stats(pos, 3.0, 0.5)
    with np.errstate(invalid="ignore"):
        want_best = np.where(np.nanmin(d, axis=1) < 3.0, np.nanmin(d, axis=1), np.inf)
        assert np.array_equal(below, (d < 0.5).sum(axis=1))
    assert np.array_equal(best, want_best)  # to the bit
    xy = np.ascontiguousarray(pos[0, :, :2])
    gi, gj = pairs_within(xy, 2.0)
    near = np.hypot(xy[iu, 0] - xy[ju, 0], xy[iu, 1] - xy[ju, 1]) < 2.0
    want = zip(iu[near].tolist(), ju[near].tolist(), strict=True)
    assert sorted(zip(gi.tolist(), gj.tolist(), strict=True)) == sorted(want)


def test_metrics_of_a_sparse_fleet_fall_back_to_every_pair() -> None:
    rec = RunLog(agents=["a", "b"])
    for k in range(20):
        for a, x in (("a", 0.0), ("b", 40.0)):  # never within the grid's few metres
            rec.add_round(k * DT, [a], np.array([[x, 0.0, 1.0]]), np.array([[x, 0.0, 1.0]]))
    m = compute_metrics(rec, scenario="s", seed=0, duration_s=19 * DT, dd_ij_m=2.0, c_m=0.5, dt_s=DT)
    assert m["min_separation_m"] == 40.0 and m["safety_violations"] == 0
