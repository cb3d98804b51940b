"""A restart's mission by vote (agents.handover): one vote per answering identity, nothing from the future,
and the command ids handed over so that a replay does nothing. Each defence is also switched off
(`inject_weaken`) to show the attack it stops then works."""

from __future__ import annotations

import pytest

from agents.config import AgentConfig
from agents.core import AgentCore
from agents.handover import MISSION_AHEAD_S, adopt_mission
from sim.quadrotor import Quadrotor
from swarm.wire import keys
from swarm.wire.messages import EstopCmd, MissionMsg, PushCmd, TakeoffCmd, decode_mission, encode
from tests.factories import state_msg
from tests.unit.test_handover import FLEET, core_of, hear, named_answers, target

NOW_S = 1000.0  # the restarted agent's wall clock, on which its own earlier states were stamped


def joiner(aid: str, weaken: tuple[str, ...] = ()) -> AgentCore:
    return AgentCore(AgentConfig(id=aid, fleet=FLEET, seed=1, inject_weaken=weaken), Quadrotor())


def fleet_of(n: int, victim: str, cmd: tuple[str, bytes]) -> list[AgentCore]:
    """`n` agents that took fleet command `cmd` at 900 s and heard `victim` show it at 990 s."""
    out = []
    for i in range(n):
        nbr = core_of(f"h{i}")
        nbr.handle_command(*cmd, 900.0)
        hear(nbr, victim, cmd, 990.0, 990.01)
        out.append(nbr)
    return out


def forged(aid: str, victim: str, t_s: float, x_m: float = 9.0, cmd_id: str = "evil") -> tuple[str, bytes]:
    """An answer of `aid` that hands `victim` a made-up state (target x_m, stamped t_s) and fleet target."""
    st = state_msg(victim, 0.0, t_s=t_s, target_m=(x_m, 9.0, 1.0), radius_m=0.0, cmd_id=cmd_id)
    _key, cmd = target(cmd_id, x_m)
    msg = MissionMsg(id=aid, state=encode(st), fleet_verb="target", fleet_cmd=cmd, cmd_ids=(cmd_id,))
    return keys.mission_answer_key(FLEET, victim, aid), encode(msg)


def restart(victim: AgentCore, answers: list[tuple[str, bytes]]) -> AgentCore:
    adopt_mission(victim, victim.cfg.id, [], [], lambda: 0.0, answers=answers, wall_s=NOW_S)
    return victim


@pytest.mark.parametrize("weaken", [(), ("mission_votes",)])
def test_one_identity_answering_many_times_does_not_decide_against_two(weaken: tuple[str, ...]) -> None:
    honest = fleet_of(2, "v", target("c1", 2.0))
    answers = [r for n in honest for r in named_answers(n, "v")] + [forged("liar", "v", NOW_S - 1.0)] * 20
    got = restart(joiner("v", weaken), answers)
    if weaken:  # the newest state handed over decides: the liar's, stamped a second ago
        assert got.mission.cmd_id == "evil" and got.mission.target_m[:2] == (9.0, 9.0)  # type: ignore[index]
    else:
        assert got.mission.cmd_id == "c1" and got.mission.target_m[:2] == (2.0, 0.0)  # type: ignore[index]


def test_one_against_one_decides_nothing_of_theirs_and_the_fleet_command_neither() -> None:
    honest = fleet_of(1, "v", target("c1", 2.0))
    answers = [*named_answers(honest[0], "v"), forged("liar", "v", NOW_S - 1.0)]
    got = restart(joiner("v"), answers)
    assert got.mission.cmd_id is None and got.mission.target_m is None


@pytest.mark.parametrize("weaken", [(), ("mission_future",)])
def test_a_state_from_the_future_wins_nothing(weaken: tuple[str, ...]) -> None:
    """A late joiner nobody remembers: the only state handed over is a liar's, stamped 10^6 s ahead."""
    honest = fleet_of(2, "other", target("c1", 2.0))  # they know the fleet command, not the joiner
    answers = [r for n in honest for r in named_answers(n, "v")] + [forged("liar", "v", NOW_S + 1e6)]
    got = restart(joiner("v", weaken), answers)
    if weaken:
        assert got.mission.cmd_id == "evil"
    else:  # refused and counted; the fleet command the two hold is taken
        assert got.mission.cmd_id == "c1" and got.counters.rejected == 1


def test_a_state_within_the_margin_ahead_is_taken() -> None:
    answers = [forged("h0", "v", NOW_S + MISSION_AHEAD_S - 0.1, x_m=3.0, cmd_id="c7")]
    assert restart(joiner("v"), answers).mission.cmd_id == "c7"


def test_an_answer_naming_another_than_its_key_or_about_another_is_refused_and_counted() -> None:
    key, payload = forged("liar", "v", NOW_S - 1.0)
    wrong_key = keys.mission_answer_key(FLEET, "v", "h0")  # the payload says "liar"
    about_other = forged("liar", "w", NOW_S - 1.0)
    got = restart(joiner("v"), [(wrong_key, payload), about_other, (key, b"\x93garbage")])
    assert got.mission.cmd_id is None and got.counters.rejected == 3


@pytest.mark.parametrize("weaken", [(), ("cmd_dedup",)])
def test_a_replayed_fleet_command_does_nothing_to_a_restarted_agent(weaken: tuple[str, ...]) -> None:
    first, second = target("c1", 1.0), target("c2", 5.0)
    honest = fleet_of(2, "v", first)
    for n in honest:
        n.handle_command(*second, 950.0)
        hear(n, "v", second, 991.0, 991.01)
    got = restart(joiner("v", weaken), [r for n in honest for r in named_answers(n, "v")])
    assert got.mission.cmd_id == "c2"
    got.handle_command(*first, 1.0)  # the captured c1, put again
    if weaken:
        assert got.mission.cmd_id == "c1" and got.mission.target_m[0] == 1.0  # type: ignore[index]
    else:
        assert got.mission.cmd_id == "c2" and got.mission.target_m[0] == 5.0  # type: ignore[index]


def test_own_commands_its_states_showed_are_handed_over_too() -> None:
    own_old, own_new = target("o1", -2.0, agent="v"), target("o2", -4.0, agent="v")
    nbr = core_of("h0")
    hear(nbr, "v", own_old, 10.0, 10.01)
    hear(nbr, "v", own_new, 20.0, 20.01)
    got = restart(joiner("v"), named_answers(nbr, "v"))
    assert got.mission.cmd_id == "o2"
    got.handle_command(*own_old, 1.0)
    assert got.mission.cmd_id == "o2"


def test_an_estop_is_obeyed_also_with_an_id_seen_before() -> None:
    core = core_of("v")
    stop = (keys.fleet_cmd_key(FLEET, "estop"), encode(EstopCmd(cmd_id="s1")))
    core.handle_command(*stop, 1.0)
    core.handle_command(keys.fleet_cmd_key(FLEET, "takeoff"), encode(TakeoffCmd(cmd_id="t1", z_m=1.0)), 2.0)
    assert core.health_msg().failsafe is None
    core.handle_command(*stop, 3.0)  # the same estop again: stopped again, never refused as stale
    assert core.health_msg().failsafe == "estop" and core.mission.cmd_id == "s1"


def test_the_answer_hands_over_the_fleet_command_and_the_recent_ids() -> None:
    honest = fleet_of(1, "v", target("c1", 2.0))
    push = PushCmd(cmd_id="p1", dvel_mps=(0.0, 0.0, 0.0))
    honest[0].handle_command(keys.fleet_cmd_key(FLEET, "push"), encode(push), 950.0)
    ((key, payload),) = named_answers(honest[0], "v")
    msg = decode_mission(payload)
    assert key == keys.mission_answer_key(FLEET, "v", "h0") and msg.id == "h0"
    assert msg.fleet_verb == "target" and msg.cmd_ids == ("c1", "p1") and msg.state is not None
    assert named_answers(honest[0], "h0") == []  # never about itself
