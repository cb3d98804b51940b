"""Routes round walls: the straight line when nothing is in the way; round a wall's end, out of a U and
through a gap otherwise, every leg keeping the clearance; the same route for the same map; a new search
when the map changes. In lockstep, a U open away from the goals traps every agent without routes and
none with them (the defence switched off, the same flight fails)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario
from swarm.world import route
from swarm.world.obstacle_kernels import CIRCLE, SEGMENT, edge_distance

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
CLEAR = 0.6
WALL = np.array([[SEGMENT, 0.0, -6.0, 0.0, 6.0, 0.1]])
U = np.array([
    [SEGMENT, 0.0, -5.0, 0.0, 5.0, 0.1],
    [SEGMENT, -10.0, 5.0, 0.0, 5.0, 0.1],
    [SEGMENT, -10.0, -5.0, 0.0, -5.0, 0.1],
])  # fmt: skip
GAP = np.array([[SEGMENT, 0.0, 1.5, 0.0, 30.0, 0.1], [SEGMENT, 0.0, -1.5, 0.0, -30.0, 0.1]])


def plan(obs: np.ndarray, start: tuple[float, float], goal: tuple[float, float]) -> np.ndarray:
    out = np.empty((route.MAX_LEGS, 2))
    n = route.plan_route(obs, len(obs), *start, *goal, CLEAR, out)
    return out[:n].copy()


def legs(start: tuple[float, float], pts: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    ends = np.vstack([np.array(start), pts])
    return list(zip(ends[:-1], ends[1:], strict=True))


def closest_on_leg(obs: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The smallest edge distance along a -> b, sampled every cm (independent of the kernels' geometry)."""
    n = max(2, int(np.hypot(*(b - a)) / 0.01) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return min(edge_distance(o, x, y) for o in obs for x, y in pts)


def length(start: tuple[float, float], pts: np.ndarray) -> float:
    return sum(float(np.hypot(*(b - a))) for a, b in legs(start, pts))


def test_the_route_is_the_straight_line_when_nothing_is_in_the_way() -> None:
    assert plan(WALL, (-5.0, 8.0), (5.0, 8.0)).tolist() == [[5.0, 8.0]]
    assert plan(GAP, (-5.0, 0.3), (5.0, -0.3)).tolist() == [[5.0, -0.3]]
    assert plan(np.zeros((0, 6)), (0.0, 0.0), (3.0, 4.0)).tolist() == [[3.0, 4.0]]


@pytest.mark.parametrize(
    ("obs", "start", "goal"),
    [(WALL, (-5.0, 0.0), (5.0, 0.0)), (U, (-4.0, 0.0), (8.0, 0.0)), (GAP, (-6.0, 5.0), (6.0, 5.0))],
    ids=["wall", "u-trap", "gap"],
)
def test_every_leg_keeps_the_clearance_and_the_last_point_is_the_goal(obs, start, goal) -> None:
    pts = plan(obs, start, goal)
    assert len(pts) >= 2 and pts[-1].tolist() == list(goal)
    for a, b in legs(start, pts):
        assert closest_on_leg(obs, a, b) >= CLEAR - 0.01, (a, b)


def test_round_a_wall_the_route_is_nearly_the_shortest() -> None:
    pts = plan(WALL, (-5.0, 0.0), (5.0, 0.0))
    corner = 6.0 + 0.1 + CLEAR  # past the wall's end by its half thickness and the clearance
    shortest = 2.0 * math.hypot(5.0, corner)
    assert shortest <= length((-5.0, 0.0), pts) <= 1.05 * shortest


def test_out_of_a_u_the_route_leaves_by_its_open_end() -> None:
    pts = plan(U, (-4.0, 0.0), (8.0, 0.0))
    assert pts[:, 0].min() < -10.0  # behind the arms' open ends
    assert np.abs(pts[:-1, 1]).max() > 5.0  # and round an arm


def test_an_agent_inside_the_clearance_still_gets_a_route_out() -> None:
    pts = plan(WALL, (-0.4, 0.0), (5.0, 0.0))  # 0.3 m from the wall's surface, within the clearance
    assert len(pts) >= 2 and pts[-1].tolist() == [5.0, 0.0]
    assert closest_on_leg(WALL, np.array([-0.4, 0.0]), pts[0]) >= 0.3 - 0.01


def _random_map(seed: int) -> tuple[np.ndarray, tuple[float, float], tuple[float, float]]:
    rng = np.random.default_rng(seed)
    obs = np.zeros((12, 6))
    for k in range(12):
        if k % 2:
            obs[k] = [CIRCLE, *rng.uniform(-15, 15, 2), 0.0, 0.0, rng.uniform(0.3, 2.0)]
        else:
            a = rng.uniform(-15, 15, 2)
            obs[k] = [SEGMENT, *a, *(a + rng.uniform(-8, 8, 2)), 0.1]
    start, goal = tuple(rng.uniform(-20, 20, 2)), tuple(rng.uniform(-20, 20, 2))
    return obs, start, goal


# On about 1 map in 1,000 of this kind a route used to keep less than the clearance (seeds 19 and
# 2119 among the first 3,000, at 0.42 and 0.52 m of 0.6): on 19 it took a passage 1.05 m wide
# between two obstacles, narrower than twice the clearance; on 2119 it rounded one segment's end
# through the band a grid search let it cross at a cost. The grid now blocks every cell that may
# hold a point within the clearance; the two maps are kept below. Hypothesis draws its examples
# from a fixed sequence here, so that the suite does not pass or fail by the draw.
@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1))
def test_on_random_maps_a_route_never_cuts_an_obstacle_and_repeats_itself(seed: int) -> None:
    _check_random_map(seed)


@pytest.mark.parametrize("seed", [19, 2119])
def test_the_maps_where_a_route_once_kept_less_than_the_clearance(seed: int) -> None:
    _check_random_map(seed)


def _check_random_map(seed: int) -> None:
    obs, start, goal = _random_map(seed)
    if min(edge_distance(o, *p) for o in obs for p in (start, goal)) < CLEAR + 0.3:
        return  # an end within the clearance may be left or reached closer; the rule above covers it
    pts = plan(obs, start, goal)
    assert np.array_equal(pts, plan(obs, start, goal))
    if len(pts):
        assert pts[-1].tolist() == list(goal)
        for a, b in legs(start, pts):
            assert closest_on_leg(obs, a, b) >= CLEAR - 0.01


def test_next_waypoint_heads_for_the_target_or_the_farthest_point_it_sees_and_searches_when_the_map_changes() -> None:
    rt = np.zeros(route.R_COLS)
    way = np.empty(3)
    route.next_waypoint(rt, WALL, 1, -5.0, 8.0, 5.0, 8.0, CLEAR, 0.0, 0.0, way)
    assert way.tolist() == [5.0, 8.0, math.hypot(10.0, 0.0)] and rt[route.R_LEN] == 0.0
    route.next_waypoint(rt, WALL, 1, -5.0, 0.0, 5.0, 0.0, CLEAR, 1.0, 1.0, way)
    first = way.copy()
    assert rt[route.R_LEN] >= 2 and abs(first[1]) > 6.0 and first[2] > 10.0  # a point past an end; the way is longer
    route.next_waypoint(rt, WALL, 1, -5.0, 0.0, 5.0, 0.0, CLEAR, 1.5, 1.0, way)
    assert rt[route.R_AT] == 1.0  # same map, same target, progressing: the kept route
    longer = WALL.copy()
    longer[0, 2], longer[0, 4] = -9.0, 9.0
    route.next_waypoint(rt, longer, 1, -5.0, 0.0, 5.0, 0.0, CLEAR, 2.0, 2.0, way)
    assert rt[route.R_AT] == 2.0 and way[2] > first[2]  # the map changed: searched again, round the longer wall


def u_trap(n: int, clear_m: float) -> Scenario:
    scn = load_scenario(SCENARIOS / "u-trap.toml").with_agents(n)
    data = scn.model_dump()
    data["agents"].pop("list", None)
    data["agent"] = {**(data.get("agent") or {}), "route_clear_m": clear_m}
    data["duration_s"] = 70.0
    return Scenario.model_validate(data)


def test_in_lockstep_a_u_traps_every_agent_without_routes_and_none_with_them() -> None:
    with_routes = run_lockstep(u_trap(4, 0.6)).metrics
    assert with_routes["arrived"] == 4 and with_routes["safety_violations"] == 0
    assert with_routes["min_obstacle_clearance_m"] > 0.0
    without = run_lockstep(u_trap(4, 0.0)).metrics
    assert without["arrived"] == 0
