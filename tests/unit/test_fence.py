"""The geofence: the message's checks; the kernels (inside or out, the nearest point inside, a step shortened at
the margin); in lockstep, a swap inside a fence whose moved goals are refused while the rest arrive with no
excursion, a push clipped at the fence, an agent the fence moved past coming back in, the route kept inside."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario
from swarm.wire.messages import BadMessage, FenceMsg, decode_fence, decode_state, encode
from swarm.world.fence import MARGIN_M, Fence, clip_step, fence_rows, nearest_inside, signed_distance

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
SQUARE = ((-6.5, -6.5), (6.5, -6.5), (6.5, 6.5), (-6.5, 6.5))
L_SHAPE = ((0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (4.0, 4.0), (4.0, 10.0), (0.0, 10.0))


def test_a_fence_must_be_a_simple_polygon_of_some_area_with_its_ceiling_above_its_floor() -> None:
    assert decode_fence(encode(FenceMsg(polygon_m=SQUARE, z_max_m=3.0))).z_max_m == 3.0
    for bad, why in [
        ({"v": 1, "polygon_m": [[0, 0], [1, 0]]}, "polygon_m"),
        ({"v": 1, "polygon_m": [[0, 0], [0.5, 0], [0, 0.5]]}, "area"),
        ({"v": 1, "polygon_m": [[0, 0], [4, 4], [4, 0], [0, 6]]}, "cross"),
        ({"v": 1, "polygon_m": SQUARE, "z_min_m": 2.0, "z_max_m": 1.0}, "z_max_m"),
        ({"v": 1, "polygon_m": [[0, 0], [1e9, 0], [0, 4]]}, "polygon_m"),
    ]:
        with pytest.raises(BadMessage, match=why):
            decode_fence(msgpack.packb(bad))


def test_inside_outside_and_the_nearest_point_inside_an_l() -> None:
    rows = fence_rows(FenceMsg(polygon_m=L_SHAPE))
    assert signed_distance(rows, 2.0, 2.0) == pytest.approx(2.0)
    assert signed_distance(rows, 7.0, 7.0) < 0.0  # in the L's notch
    assert signed_distance(rows, -1.0, 5.0) == pytest.approx(-1.0)
    out = np.empty(2)
    for x, y in [(7.0, 7.0), (-3.0, 5.0), (12.0, -2.0), (5.0, 5.0)]:
        nearest_inside(rows, x, y, MARGIN_M, out)
        assert signed_distance(rows, *out) >= MARGIN_M - 1e-9
        assert np.hypot(out[0] - x, out[1] - y) <= -signed_distance(rows, x, y) + MARGIN_M + 0.2


@settings(max_examples=200, deadline=None)
@given(st.floats(0.5, 9.5), st.floats(0.5, 9.5), st.floats(-3, 3), st.floats(-3, 3))
def test_a_clipped_step_never_ends_closer_to_the_fence_than_the_margin_or_where_it_began(x, y, hx, hy) -> None:
    rows = fence_rows(FenceMsg(polygon_m=L_SHAPE))
    start = signed_distance(rows, x, y)
    if start < 0.0:
        return
    h = np.array([hx, hy])
    clip_step(rows, x, y, h, MARGIN_M)
    assert signed_distance(rows, x + h[0], y + h[1]) >= min(MARGIN_M, start) - 1e-6
    assert abs(h[0]) <= abs(hx) + 1e-12 and abs(h[1]) <= abs(hy) + 1e-12


def test_targets_near_or_outside_the_fence_and_altitudes_above_it_are_refused_with_a_reason() -> None:
    f = Fence()
    assert f.refuses(100.0, 0.0) is None  # no fence, no refusal
    f.set(FenceMsg(polygon_m=SQUARE, z_max_m=3.0))
    assert "outside the fence" in f.refuses(8.0, 0.0)
    assert "within 0.3 m" in f.refuses(6.4, 0.0)
    assert "altitude 4" in f.refuses(0.0, 0.0, 4.0)
    assert f.refuses(6.0, 0.0, 2.0) is None


def swap(seed: int, moved: tuple[int, ...], fence: list | None = SQUARE, extra: tuple = ()) -> Scenario:
    """The 16-agent circle swap with own targets: the antipodes, those of `moved` pushed out to 2.2 times as far."""
    scn = load_scenario(SCENARIOS / "swap-circle.toml")
    d = scn.model_dump()
    d["agents"].pop("list", None)
    starts = [(a.id, a.x0_m, a.y0_m) for a in scn.agents_at(seed)]
    far = [2.2 if k in moved else 1.0 for k in range(len(starts))]
    ev = [{"t_s": 3.0, "kind": "target", "agent": a, "x_m": -x * far[k], "y_m": -y * far[k], "radius_m": 0.0}
          for k, (a, x, y) in enumerate(starts)]  # fmt: skip
    d["events"] = sorted([*ev, *extra], key=lambda e: e["t_s"])
    if fence is not None:
        d["fence"] = {"polygon_m": [list(v) for v in fence], "z_max_m": 3.0}
    d["duration_s"] = 40.0
    return Scenario.model_validate(d)


def test_a_swap_inside_a_fence_refuses_the_goals_moved_out_and_the_rest_arrive_without_an_excursion() -> None:
    moved = (0, 8, 3, 11, 5, 13)  # pairs of antipodes: a refused agent stays where its partner is not going
    refusals: dict[str, str] = {}

    def tap(t_s: float, key: str, payload: bytes | None) -> None:
        if "/state/" in key and payload:
            st = decode_state(payload)
            if st.refusal is not None:
                refusals[st.id] = st.refusal.reason

    m = run_lockstep(swap(0, moved), tap=tap).metrics
    assert sorted(refusals) == sorted(f"uav{k}" for k in moved)
    assert all("outside the fence" in why for why in refusals.values())
    assert m["arrived"] == 16 - len(moved) and m["safety_violations"] == 0
    assert m["fence_excursion_m"] is not None and m["fence_excursion_m"] <= 0.05
    without = run_lockstep(swap(0, moved, fence=None)).metrics  # the defence off: the moved goals are flown to
    assert without["fence_excursion_m"] is None and without["arrived"] == 16


def test_a_push_towards_the_fence_ends_at_its_margin() -> None:
    push = {"t_s": 2.0, "kind": "push", "agent": "uav0", "dpos_m": [30.0, 0.0, 0.0]}
    m = run_lockstep(swap(0, (), extra=(push,))).metrics
    assert m["fence_excursion_m"] <= 0.05 and m["safety_violations"] == 0


def test_an_agent_the_fence_moves_past_comes_back_inside() -> None:
    shrink = {"t_s": 20.0, "kind": "fence", "polygon_m": [[-6.5, -6.5], [2.0, -6.5], [2.0, 6.5], [-6.5, 6.5]]}
    r = run_lockstep(swap(0, (), extra=(shrink,)))
    rows = fence_rows(FenceMsg(polygon_m=tuple(tuple(v) for v in shrink["polygon_m"])))
    for p in r.runlog.pos.values():
        x, y = np.asarray(p)[-1, :2]
        assert signed_distance(rows, x, y) >= 0.0  # inside (crowded at the new edge, some short of its margin)
