"""What a neighbour hands a restarted agent (agents.handover): never a state older than the fleet command in force."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

from agents.config import AgentConfig
from agents.core import AgentCore
from agents.handover import CMD_SHOWN_S, adopt_mission, answer
from sim.quadrotor import Quadrotor
from swarm.wire import keys
from swarm.wire.messages import TargetCmd, encode

FLEET = "f"


def core_of(aid: str) -> AgentCore:
    return AgentCore(AgentConfig(id=aid, fleet=FLEET, seed=1), Quadrotor())


def target(cmd_id: str, x: float, agent: str | None = None) -> tuple[str, bytes]:
    key = keys.fleet_cmd_key(FLEET, "target") if agent is None else keys.agent_cmd_key(FLEET, agent, "target")
    return key, encode(TargetCmd(cmd_id=cmd_id, x_m=x, y_m=0.0))


_SEQ = itertools.count(1)


def hear(nbr: AgentCore, aid: str, cmd: tuple[str, bytes] | None, sent_s: float, received_s: float) -> None:
    """`nbr` receives at `received_s` the state `aid` sent at `sent_s` after it took `cmd` (one clock)."""
    core = core_of(aid)
    if cmd is not None:
        core.handle_command(*cmd, sent_s)
    msg = core.state(sent_s).model_copy(update={"seq": next(_SEQ)})  # one agent's states: its seq goes up
    nbr.handle_state(keys.state_key(FLEET, aid, (0, 0)), encode(msg), received_s, sender_clock=True)


def mission_replies(nbr: AgentCore, aid: str) -> list[tuple[str, bytes]]:
    """What `nbr` answers to `swarm/<fleet>/agent/<aid>/mission`, as the runtime would send it."""
    q = SimpleNamespace(key=keys.mission_key(FLEET, aid), parameters="")
    return [(k, p) for k, p, _enc in answer("mission", q, nbr, nbr.cfg, ("", None), lambda _brief: None)]


def named_answers(nbr: AgentCore, aid: str) -> list[tuple[str, bytes]]:
    """What `nbr` answers to `swarm/<fleet>/agent/<aid>/mission/*` (since 0.4.0), as the runtime would send it."""
    q = SimpleNamespace(key=keys.mission_answers_selector(FLEET, aid), parameters="")
    return [(k, p) for k, p, _enc in answer("mission_answer", q, nbr, nbr.cfg, ("", None), lambda _brief: None)]


def restart(aid: str, neighbours: list[AgentCore], now_s: float, legacy: bool = False) -> AgentCore:
    """`aid` restarted: it asks each neighbour for its mission and the fleet command, as at a join.

    `legacy`: the neighbours are agents before 0.4.0, which answer only the old mission and fleet-command queries.
    """
    joiner = core_of(aid)
    mission = [r for n in neighbours for r in mission_replies(n, aid)]
    fleet_cmds = [n.memory.fleet_cmd for n in neighbours if n.memory.fleet_cmd is not None]
    answers = [] if legacy else [r for n in neighbours for r in named_answers(n, aid)]
    adopt_mission(joiner, aid, mission, fleet_cmds, lambda: now_s, answers=answers)
    return joiner


def test_a_victim_killed_before_its_state_showed_the_new_fleet_target_takes_that_target() -> None:
    old, new = target("c1", 1.0), target("c2", 5.0)
    nbr = core_of("uav0")
    nbr.handle_command(*old, 1.0)
    hear(nbr, "uav1", old, 5.0, 5.01)
    nbr.handle_command(*new, 10.0)  # uav1 acknowledges it too, and is killed before its next state
    hear(nbr, "uav1", old, 9.98, 10.6)  # sent before c2, delivered late: its send time says so
    assert mission_replies(nbr, "uav1") == []
    again = restart("uav1", [nbr], 12.0)
    assert again.mission.cmd_id == "c2" and again.mission.target_m is not None and again.mission.target_m[0] == 5.0


def test_a_command_to_the_victim_alone_after_the_fleet_target_is_kept() -> None:
    fleet_cmd, own = target("c1", 1.0), target("c9", -3.0, agent="uav1")
    nbr = core_of("uav0")
    nbr.handle_command(*fleet_cmd, 1.0)
    t = 1.0 + CMD_SHOWN_S + 2.0
    hear(nbr, "uav1", own, t, t + 0.01)  # sent well after c1: c9 came after it
    again = restart("uav1", [nbr], t + 1.0)
    assert again.mission.cmd_id == "c9" and again.mission.target_m is not None and again.mission.target_m[0] == -3.0


def test_a_command_to_the_victim_alone_right_after_a_state_that_showed_the_fleet_target_is_kept() -> None:
    fleet_cmd, own = target("c1", 1.0), target("c9", -3.0, agent="uav1")
    nbr = core_of("uav0")
    nbr.handle_command(*fleet_cmd, 1.0)
    hear(nbr, "uav1", fleet_cmd, 1.1, 1.11)  # uav1 showed c1 ...
    hear(nbr, "uav1", own, 1.2, 1.21)  # ... so c9, within CMD_SHOWN_S of c1, came after it
    again = restart("uav1", [nbr], 2.0)
    assert again.mission.cmd_id == "c9"


def test_a_state_that_shows_the_fleet_command_is_handed_back_at_once() -> None:
    cmd = target("c1", 2.0)
    nbr = core_of("uav0")
    nbr.handle_command(*cmd, 1.0)
    hear(nbr, "uav1", cmd, 1.05, 1.06)
    assert len(mission_replies(nbr, "uav1")) == 1
    assert restart("uav1", [nbr], 2.0).mission.cmd_id == "c1"
    assert restart("uav1", [nbr], 2.0, legacy=True).mission.cmd_id == "c1"  # from an agent before 0.4.0 too


def test_a_neighbour_that_took_the_fleet_command_at_its_own_join_hands_back_what_it_hears() -> None:
    fleet_cmd, own = target("c1", 1.0), target("c9", -3.0, agent="uav1")
    late = core_of("uav0")
    adopt_mission(late, "uav0", [], [fleet_cmd], lambda: 50.0)  # joined long after c1 was issued
    hear(late, "uav1", own, 50.1, 50.11)
    assert late.mission.cmd_id == "c1" and len(mission_replies(late, "uav1")) == 1
