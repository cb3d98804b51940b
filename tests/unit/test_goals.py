"""Own goals in lockstep: circle swaps and random goals arrive without a violation, deterministically; the
formation term only among agents that share a goal; the passing side; the cannot-reach statuses; one plan
trigger and one radius rule."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agents.config import AgentConfig
from agents.core import AgentCore
from agents.goals import BLOCKED_S, GoalProgress, neighbour_terms, sharing
from agents.lockstep import run_lockstep
from sim.quadrotor import Quadrotor
from swarm.cli import main
from swarm.pso.params import PlannerParams, default_radius_m
from swarm.pso.planner import cost, plan, should_plan
from swarm.scenario import Scenario, load_scenario
from swarm.scenario.events import TargetRecord
from swarm.scoring.metrics import _radius
from swarm.wire.messages import StateMsg, decode_state, encode
from swarm.world.neighbourhood import PeerView

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
C_M = PlannerParams().c_m


def scenario(name: str, n: int | None = None, duration_s: float | None = None) -> Scenario:
    scn = load_scenario(SCENARIOS / f"{name}.toml")
    scn = scn if n is None else scn.with_agents(n)
    return scn if duration_s is None else Scenario.model_validate({**scn.model_dump(), "duration_s": duration_s})


def assert_all_arrived(m: dict) -> None:
    late = [(a["id"], a["final_pos_m"], a["goal_m"], a["status"]) for a in m["per_agent"] if a["arrival_s"] is None]
    assert not late, late
    assert m["arrived"] == m["agents"]
    assert m["makespan_s"] == max(a["arrival_s"] for a in m["per_agent"])  # one goal time for all
    assert m["safety_violations"] == 0 and m["min_separation_m"] > C_M


# -- the scenarios ---------------------------------------------------------------------------------
@pytest.mark.timeout(300)
def test_swap_circle_of_8_arrives_without_violation_and_same_seed_gives_same_bytes(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    short = tmp_path / "swap-circle.toml"  # the shipped file, flown for 20 s (the 8 arrive within about 11)
    short.write_text((SCENARIOS / "swap-circle.toml").read_text().replace("duration_s = 60.0", "duration_s = 20.0"))
    for out in (a, b):
        args = ["sim", str(short), "--agents", "8", "--seed", "2", "--out", str(out), "--json"]
        assert main(args) == 0
    assert (a / "metrics.json").read_bytes() == (b / "metrics.json").read_bytes()
    m = json.loads((a / "metrics.json").read_text())
    assert m["agents"] == 8 and m["duration_s"] == 20.0
    assert_all_arrived(m)
    for row in m["per_agent"]:  # everyone ends at its antipode
        assert math.dist(row["final_pos_m"][:2], row["goal_m"]) < 0.1
        assert row["status"] == "arrived"
    assert (a / "swap-circle.png").stat().st_size > 10_000


@pytest.mark.timeout(300)
def test_random_goals_of_10_arrive_without_violation() -> None:
    m = run_lockstep(scenario("random-goals", 10, duration_s=30.0), seed=4).metrics
    assert_all_arrived(m)


def test_swap_circle_scales_its_radius_with_the_agents_and_sends_each_to_its_antipode() -> None:
    for n in (8, 16, 64):
        scn = scenario("swap-circle", n)
        start = np.array([[a.x0_m, a.y0_m] for a in scn.agents_at()])
        assert len(start) == n
        chord = np.hypot(*(start - np.roll(start, 1, axis=0)).T)
        assert chord == pytest.approx(np.full(n, 2.0), abs=1e-3)  # neighbours on the circle 2 m apart
        assert np.hypot(*start.T) == pytest.approx(np.full(n, 1.0 / math.sin(math.pi / n)), abs=1e-3)
        f = scn.formation(scn.events[0])
        sites = np.array([[x, y] for _, x, y in f.targets])
        assert sites == pytest.approx(-start, abs=1e-3)


def test_random_goals_are_distinct_2c_apart_seeded_and_the_box_grows_with_the_agents() -> None:
    scn = scenario("random-goals", 30)

    def sites(seed: int) -> np.ndarray:
        return np.array([[x, y] for _, x, y in scn.formation(scn.events[0], seed).targets])

    for pts in (sites(0), np.array([[a.x0_m, a.y0_m] for a in scn.agents_at(0)])):
        d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
        assert d[np.triu_indices(len(pts), 1)].min() >= 2 * C_M
        half = 0.5 * math.sqrt(30 * 10.0)  # area_per_agent_m2 = 10
        assert np.abs(pts).max() <= half + 1e-9
    assert np.array_equal(sites(3), sites(3))
    assert not np.array_equal(sites(3), sites(4))


# -- the cost: formation only among agents that share a goal -----------------------------------------
def test_formation_term_only_towards_a_neighbour_sharing_the_goal() -> None:
    pos, target, nbr, dd = [0.0, 0.0], [0.0, -5.0], [[2.5, 0.0]], [1.732]  # neighbour beside, not ahead
    h = [0.2, 0.1]
    x = np.add(pos, h)
    target_term = 5.0 * math.dist(x, target)
    a = 1.0 + math.exp((C_M - 2.5) / 0.4)
    shared = cost(h, pos, target, nbr, dd, same_goal=[True])
    assert shared == pytest.approx(target_term + a * abs(math.dist(x, nbr[0]) - 1.732), rel=1e-12)
    assert cost(h, pos, target, nbr, dd) == shared  # the default is the paper's cost
    # another goal: beyond dd_ij the neighbour costs nothing, inside it only the one-sided term
    assert cost(h, pos, target, nbr, dd, same_goal=[False]) == pytest.approx(target_term, rel=1e-12)
    near = [[1.5, 0.0]]
    a = 1.0 + math.exp((C_M - 1.5) / 0.4)
    assert cost(h, pos, target, near, dd, same_goal=[False]) == pytest.approx(
        target_term + a * (1.732 - math.dist(x, near[0])), rel=1e-12
    )


def test_a_neighbour_ahead_with_another_goal_is_passed_on_the_right() -> None:
    # heading +x with a neighbour straight ahead: the step turns right (-y), for any seed
    for seed in range(5):
        h = plan([0.0, 0.0], [6.0, 0.0], [[1.6, 0.0]], [1.2], seed=seed, same_goal=[False])
        assert h[1] < -0.1, h
        assert h[0] > 0.1, h  # and still progresses
    # with the preference off, the cost alone has no side to prefer: the step stays on the line
    prm = PlannerParams(pass_gain=0.0)
    h = plan([0.0, 0.0], [6.0, 0.0], [[1.6, 0.0]], [1.2], params=prm, seed=0, same_goal=[False])
    assert abs(h[1]) < 0.05, h


def test_same_goal_is_validated() -> None:
    with pytest.raises(ValueError, match="same_goal"):
        plan([0, 0], [1, 0], [[1, 1]], [1.0], same_goal=[True, False])


# -- the agent: which neighbours share its goal, and its goal status ----------------------------------
def core(agent_id: str = "a", x: float = 0.0, y: float = 0.0) -> AgentCore:
    cfg = AgentConfig(id=agent_id, fleet="t", x0_m=x, y0_m=y, auto_takeoff=False)
    c = AgentCore(cfg, Quadrotor(dt_s=cfg.sim_dt_s))
    c.flight.mode = "flying"
    return c


def peer_state(
    agent_id: str, x: float, y: float, target: tuple | None, radius: float, mode: str = "flying"
) -> StateMsg:
    msg = StateMsg(id=agent_id, seq=1, t_s=0.0, pos_m=(x, y, 1.0), vel_mps=(0.0, 0.0, 0.0),
                   quat_wxyz=(1.0, 0.0, 0.0, 0.0), ref_m=(x, y, 1.0), target_m=target, radius_m=radius, mode=mode,
                   neighbours=(), cost=0.0, cmd_id=None, rejected=0, deadline_misses=0)
    return decode_state(encode(msg))


def test_a_state_without_goal_status_still_decodes() -> None:
    old = peer_state("b", 0.0, 0.0, None, 0.0).model_dump()
    del old["goal_status"]
    import msgpack

    assert decode_state(msgpack.packb(old)).goal_status == "none"


def test_agent_applies_formation_only_to_neighbours_with_its_target_and_radius() -> None:
    c = core()
    c.mission.target_m, c.mission.radius_m = (4.0, 0.0, 1.0), 1.0
    for (peer, tgt, r), (x, y) in zip(
        (("same", (4.0, 0.0, 1.0), 1.0), ("other", (-4.0, 0.0, 1.0), 1.0), ("radius", (4.0, 0.0, 1.0), 0.0),
         ("none", None, 0.0)),
        ((0.0, 1.5), (0.0, -1.5), (-1.5, 0.0), (1.2, 1.2)),
        strict=True,
    ):
        c.accept_state(peer_state(peer, x, y, tgt, r), 0.0)
    c._plan(0.0, np.array([0.0, 0.0, 1.0]))
    assert sorted(c.picture.neighbours) == ["none", "other", "radius", "same"]
    # what the plan weighs each neighbour with: its view, and the agent's own target and radius
    view = c.picture.table.around(0.0, 0.0, c.params.range_m, 0.0, c.cfg.keep_s, c.cfg.peer_speed_mps)
    same = sharing(view.goal_m, np.array(c.mission.target_m[:2]), c.mission.radius_m)
    _, dd, sep = neighbour_terms(view, same, 3.0, c.params)
    by_id = dict(zip(view.ids, sep, strict=True))
    assert by_id["same"] == 0.0  # the paper's formation term
    assert by_id["other"] > 0 and by_id["radius"] > 0 and by_id["none"] > 0  # separation only
    dd = dict(zip(view.ids, dd, strict=True))
    assert dd["same"] == c.params.dd_ij_m and dd["other"] == c.params.clear_m


def test_goal_inside_an_obstacle_or_taken_by_a_landed_agent_is_unreachable_and_held_off() -> None:
    from swarm.wire.messages import CircleObstacleMsg

    c = core()
    c.mission.target_m, c.mission.radius_m = (3.0, 0.0, 1.0), 0.0
    c.picture.obstacles.put("rock", CircleObstacleMsg(kind="circle", centre_m=(3.0, 0.2), radius_m=0.5))
    c._plan(0.0, np.array([0.0, 0.0, 1.0]))
    assert c.mission.goal_status == "unreachable"
    assert math.hypot(c.flight.ref_m[0], c.flight.ref_m[1]) < 0.05  # holds where it found out, does not push at it
    assert c.state(0.0).goal_status == "unreachable"
    c.picture.obstacles.delete("rock")
    c._plan(0.1, np.array([0.0, 0.0, 1.0]))
    assert c.mission.goal_status == "going" and c.flight.ref_m[0] > 0.3  # the obstacle went: it goes

    d = core("d")
    d.mission.target_m, d.mission.radius_m = (1.5, 0.0, 1.0), 0.0
    d.accept_state(peer_state("parked", 1.6, 0.1, None, 0.0, mode="landed"), 0.0)
    d._plan(0.0, np.array([0.0, 0.0, 1.0]))
    assert d.mission.goal_status == "unreachable"


def test_no_progress_for_long_says_blocked_and_progress_says_going() -> None:
    c = core()
    target = (5.0, 0.0, 1.0)
    nobody = PeerView([], np.empty((0, 2)), np.empty((0, 2)), np.empty(0), np.empty((0, 3)), np.empty(0, bool))
    p = GoalProgress()

    def status(t: float, x: float) -> str:
        return p.status(t, (x, 0.0), target, 0.0, c.picture.obstacles, nobody, c.params.c_m)

    assert status(0.0, 0.0) == "going"
    assert status(BLOCKED_S - 1.0, 0.05) == "going"
    assert status(BLOCKED_S + 1.0, 0.05) == "blocked"
    assert p.pass_gain(BLOCKED_S + 1.0, "blocked", 1.0) > 1.0  # a stall turns the passing preference harder
    assert status(BLOCKED_S + 2.0, 1.0) == "going"
    assert p.pass_gain(BLOCKED_S + 2.0, "going", 1.0) == 1.0  # and it falls back once the agent progresses
    assert status(BLOCKED_S + 3.0, 4.95) == "arrived"


# -- one rule in one place ---------------------------------------------------------------------------
def test_the_agent_plans_exactly_when_should_plan_says() -> None:
    c = core()
    c.mission.target_m, c.mission.radius_m = (3.0, 0.0, 1.0), 0.0
    last, expected, got = None, [], []
    for k in range(1, 60):
        t = k * c.control_dt_s
        due = should_plan(t, last, math.inf, c.params)
        if due:
            last = t
        expected.append(due)
        before = c.counters.plans
        c.tick(t)
        got.append(c.counters.plans > before)
    assert got == expected and sum(got) >= 10


def test_one_default_radius_for_the_agent_and_the_metrics() -> None:
    assert default_radius_m(1) == 0.0 and default_radius_m(2) == 1.0
    no_radius = TargetRecord(t_s=0.0, x_m=0.0, y_m=0.0, radius_m=None)
    assert _radius(no_radius, 1) == default_radius_m(1)
    assert _radius(no_radius, 3) == default_radius_m(3)
    alone, pair = core("alone"), core("p")
    pair.peer_joined("q")
    from swarm.wire.keys import agent_cmd_key
    from swarm.wire.messages import TargetCmd

    for c in (alone, pair):
        c.handle_command(agent_cmd_key("t", c.cfg.id, "target"), encode(TargetCmd(cmd_id="x", x_m=1.0, y_m=1.0)), 0.0)
    assert alone.mission.radius_m == default_radius_m(1) and pair.mission.radius_m == default_radius_m(2)
