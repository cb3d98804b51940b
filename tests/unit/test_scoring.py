"""The metrics' settle and recovery logic, on trajectories whose answers are known in closed form."""

from __future__ import annotations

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
