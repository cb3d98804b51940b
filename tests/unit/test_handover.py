"""What a neighbour hands a restarted agent (agents.handover): never a state older than the fleet command in force."""

from __future__ import annotations

from agents.config import AgentConfig
from agents.core import CMD_SHOWN_S, AgentCore
from agents.handover import adopt_mission
from sim.quadrotor import Quadrotor
from swarm import keys
from swarm.messages import TargetCmd, encode

FLEET = "f"


def core_of(aid: str) -> AgentCore:
    return AgentCore(AgentConfig(id=aid, fleet=FLEET, seed=1), Quadrotor())


def target(cmd_id: str, x: float, agent: str | None = None) -> tuple[str, bytes]:
    key = keys.fleet_cmd_key(FLEET, "target") if agent is None else keys.agent_cmd_key(FLEET, agent, "target")
    return key, encode(TargetCmd(cmd_id=cmd_id, x_m=x, y_m=0.0))


def state_of(aid: str, cmd: tuple[str, bytes] | None, t_s: float) -> bytes:
    """`aid`'s state after it took `cmd` (None: no command yet)."""
    core = core_of(aid)
    if cmd is not None:
        core.handle_command(*cmd, t_s)
    return encode(core.state(t_s))


def restart(aid: str, neighbours: list[AgentCore], now_s: float) -> AgentCore:
    """`aid` restarted: it asks each neighbour for its mission and the fleet command, as at a join."""
    joiner = core_of(aid)
    mission, fleet_cmds = [], []
    for n in neighbours:
        msg = n.mission_of(aid)
        if msg is not None:
            mission.append((keys.mission_key(FLEET, aid), encode(msg)))
        if n.last_fleet_cmd is not None:
            fleet_cmds.append(n.last_fleet_cmd)
    adopt_mission(joiner, aid, mission, fleet_cmds, lambda: now_s)
    return joiner


def test_a_victim_killed_before_its_state_showed_the_new_fleet_target_takes_that_target() -> None:
    old, new = target("c1", 1.0), target("c2", 5.0)
    nbr = core_of("uav0")
    nbr.handle_command(*old, 1.0)
    nbr.handle_state(keys.state_key(FLEET, "uav1", (0, 0)), state_of("uav1", old, 5.0), 5.0)
    nbr.handle_command(*new, 10.0)  # uav1 acknowledges it too, and is killed before its next state
    nbr.handle_state(keys.state_key(FLEET, "uav1", (0, 0)), state_of("uav1", old, 10.1), 10.1)  # sent before c2
    assert nbr.mission_of("uav1") is None
    again = restart("uav1", [nbr], 12.0)
    assert again.cmd_id == "c2" and again.target_m is not None and again.target_m[0] == 5.0


def test_a_command_to_the_victim_alone_after_the_fleet_target_is_kept() -> None:
    fleet_cmd, own = target("c1", 1.0), target("c9", -3.0, agent="uav1")
    nbr = core_of("uav0")
    nbr.handle_command(*fleet_cmd, 1.0)
    t = 1.0 + CMD_SHOWN_S + 2.0
    nbr.handle_state(keys.state_key(FLEET, "uav1", (0, 0)), state_of("uav1", own, t), t)
    assert nbr.mission_of("uav1") is not None
    again = restart("uav1", [nbr], t + 1.0)
    assert again.cmd_id == "c9" and again.target_m is not None and again.target_m[0] == -3.0


def test_a_state_that_shows_the_fleet_command_is_handed_back_at_once() -> None:
    cmd = target("c1", 2.0)
    nbr = core_of("uav0")
    nbr.handle_command(*cmd, 1.0)
    nbr.handle_state(keys.state_key(FLEET, "uav1", (0, 0)), state_of("uav1", cmd, 1.05), 1.05)
    assert nbr.mission_of("uav1") is not None and nbr.mission_of("uav1").cmd_id == "c1"


def test_a_neighbour_that_took_the_fleet_command_at_its_own_join_hands_back_what_it_hears() -> None:
    fleet_cmd, own = target("c1", 1.0), target("c9", -3.0, agent="uav1")
    late = core_of("uav0")
    adopt_mission(late, "uav0", [], [fleet_cmd], lambda: 50.0)  # joined long after c1 was issued
    late.handle_state(keys.state_key(FLEET, "uav1", (0, 0)), state_of("uav1", own, 50.1), 50.1)
    assert late.cmd_id == "c1" and late.mission_of("uav1") is not None
