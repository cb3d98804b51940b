"""Emergency stop in lockstep: every agent leaves flight at the tick that takes the command, descends at its
estop rate, stops its motors on the ground and stays down through a new target until a takeoff; its health
says "estop", and an estop to one agent stops that one alone. The wire: the command and the optional
health field, which a receiver that does not know it ignores."""

from __future__ import annotations

from pathlib import Path

import msgpack
import pytest

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.lockstep import run_lockstep
from swarm.scenario import Scenario, load_scenario
from swarm.wire.messages import (
    BadMessage,
    EstopCmd,
    HealthMsg,
    TakeoffCmd,
    TargetCmd,
    decode_command,
    decode_state,
    encode,
)

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def fly(events: list[dict], n: int = 6, duration_s: float = 22.0) -> list[tuple[float, str, str, str | None, float]]:
    """(t, id, mode, failsafe, z) of every state a swap-circle of `n` agents published, with `events` added."""
    scn = load_scenario(SCENARIOS / "swap-circle.toml").with_agents(n)
    data = scn.model_dump()
    data["agents"].pop("list", None)
    data["events"] = [*data["events"], *events]
    data["duration_s"] = duration_s
    seen: list[tuple[float, str, str, str | None, float]] = []

    def tap(t_s: float, key: str, payload: bytes | None) -> None:
        if "/state/" in key and payload:
            st = decode_state(payload)
            seen.append((t_s, st.id, st.mode, st.health.failsafe if st.health else None, st.pos_m[2]))

    run_lockstep(Scenario.model_validate(data), tap=tap)
    return seen


def test_every_agent_descends_at_once_and_stays_down_through_a_target() -> None:
    stop_then_target = [{"t_s": 8.0, "kind": "estop"}, {"t_s": 13.0, "kind": "target", "x_m": 0.0, "y_m": 0.0}]
    seen = fly(stop_then_target, duration_s=16.0)
    ids = {a for _, a, *_ in seen}
    before = [s for s in seen if s[0] < 8.0]
    assert all(fs is None for *_, fs, _z in before)
    assert {m for t, _, m, _, _ in before if t > 4.0} == {"flying"}
    first = {a: min(t for t, b, m, fs, _ in seen if b == a and fs == "estop") for a in ids}
    assert max(first.values()) <= 8.0 + 0.1  # the first state after the command says so
    after = [s for s in seen if s[0] >= 8.1]
    assert all(fs == "estop" for *_, fs, _z in after)
    assert all(m in ("landing", "landed") for _, _, m, _, _ in after)
    down = {a: min((t for t, b, m, _, _ in after if b == a and m == "landed"), default=None) for a in ids}
    assert all(t is not None and t <= 8.0 + 4.0 for t in down.values()), down  # the vehicle follows in ~2.6 s
    late = [s for s in seen if s[0] >= 13.5]  # a target after the stop lifts nobody
    assert late and all(m == "landed" and z < 0.05 for _, _, m, _, z in late)


def test_an_estop_to_one_agent_stops_that_one_alone() -> None:
    seen = fly([{"t_s": 8.0, "kind": "estop", "agent": "uav0"}], duration_s=13.0)
    after = [s for s in seen if s[0] >= 12.0]
    assert {m for _, a, m, _, _ in after if a == "uav0"} == {"landed"}
    assert {fs for _, a, _, fs, _ in after if a == "uav0"} == {"estop"}
    others = [s for s in after if s[1] != "uav0"]
    assert others and all(m == "flying" and fs is None for _, _, m, fs, _ in others)


def test_the_command_decodes_and_a_health_without_a_failsafe_leaves_it_off_the_wire() -> None:
    assert decode_command("estop", encode(EstopCmd(cmd_id="e1"))) == EstopCmd(cmd_id="e1")
    with pytest.raises(BadMessage):
        decode_command("estop", msgpack.packb({"v": 1}))
    assert "failsafe" not in HealthMsg().model_dump()
    assert HealthMsg(failsafe="estop").model_dump()["failsafe"] == "estop"
    assert not HealthMsg(failsafe="estop").ok and "estop" in HealthMsg(failsafe="estop").summary()


def test_only_a_takeoff_lifts_an_agent_out_of_an_estop() -> None:
    b = CoreBatch([AgentConfig(id="a", seed=1)])
    now, dt = 0.0, b.control_dt_s

    def run(s: float) -> None:
        nonlocal now
        for _ in range(round(s / dt)):
            now += dt
            b.tick(now)

    run(3.0)
    assert b.ist[0, tk.I_MODE] == tk.M_FLYING
    b.apply_command(0, EstopCmd(cmd_id="stop"))
    run(0.2)
    assert b.ist[0, tk.I_MODE] == tk.M_LANDING and b.xs[0, 5] < -0.02  # descending at once
    run(4.0)
    assert b.ist[0, tk.I_MODE] == tk.M_LANDED and b.health_msg(0).failsafe == "estop"
    assert abs(b.xs[0, 2]) < 0.05 and abs(b.u[0, 0]) == 0.0  # on the ground, motors off
    b.apply_command(0, TargetCmd(cmd_id="go", x_m=2.0, y_m=0.0))
    run(1.0)
    assert b.ist[0, tk.I_MODE] == tk.M_LANDED
    b.apply_command(0, TakeoffCmd(cmd_id="up", z_m=1.0))
    assert b.ist[0, tk.I_MODE] == tk.M_TAKEOFF and b.health_msg(0).failsafe is None
    run(4.0)
    assert b.ist[0, tk.I_MODE] == tk.M_FLYING
