"""The simulated battery: a full one lasts about the AR.Drone 2.0's 12 minutes in hover; health says when it is
low; at the critical level an agent heads back to where it took off, keeping clear of the others, and lands there;
an emergency stop overrides it; a scenario can start agents with less charge, one by one or all at once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.lockstep import agent_configs, run_lockstep
from sim.params import QuadParams
from swarm.scenario import Scenario, load_scenario, shipped_scenario
from swarm.wire.messages import HealthMsg, TargetCmd, decode_state, encode

HOVER_S = 12 * 60.0  # the maker's figure for a full battery


def _hover_flight(start: float = 1.0, **kw: float) -> tuple[CoreBatch, float]:
    """One agent at 10 Hz that takes off to 1 m and hovers; ticked a second at a time to keep the test short."""
    b = CoreBatch([AgentConfig(id="a", seed=1, control_rate_hz=10.0, battery_start=start, **kw)])
    b.start_takeoff(0, 1.0)
    now = 0.0
    for _ in range(10):  # up, and settled in hover
        now += 1.0
        b.tick(now, periods=10)
    return b, now


def test_a_full_battery_lasts_about_twelve_minutes_in_hover() -> None:
    b, now = _hover_flight(battery_critical=0.0, battery_warning=0.0)
    assert b.mode(0) == "flying"
    before = b.fs[0, tk.F_BATTERY]
    for _ in range(60):
        now += 1.0
        b.tick(now, periods=10)
    per_s = (before - b.fs[0, tk.F_BATTERY]) / 60.0
    assert 1.0 / per_s == pytest.approx(HOVER_S, rel=0.1)
    p = QuadParams()
    assert p.battery_wh / p.hover_power_w * 3600.0 == pytest.approx(HOVER_S)  # 11.1 Wh at 55.5 W


def test_landed_it_draws_nothing() -> None:
    b = CoreBatch([AgentConfig(id="a", seed=1, control_rate_hz=10.0, battery_start=0.5, auto_takeoff=False)])
    for k in range(20):
        b.tick(float(k + 1), periods=10)
    assert b.mode(0) == "landed" and b.fs[0, tk.F_BATTERY] == 0.5


def test_health_says_low_below_the_warning_level_and_the_failsafe_at_the_critical_level() -> None:
    b = CoreBatch([AgentConfig(id="a", seed=1)])
    h = b.health_msg(0)
    assert h.battery is None and not h.battery_low and h.ok  # full: the wire as before
    assert b"battery" not in encode(b.state(0, 0.0))
    b.fs[0, tk.F_BATTERY] = 0.25
    b.tick(0.02)
    h = b.health_msg(0)
    assert h.battery == 0.25 and h.battery_low and h.failsafe is None and not h.ok
    assert "battery low 25%" in h.summary()
    back = decode_state(encode(b.state(0, 0.1))).health
    assert back.battery == 0.25 and back.battery_low
    assert "battery_low" not in HealthMsg().model_dump()  # off the wire unless low


def test_at_the_critical_level_it_heads_home_and_lands_there() -> None:
    b, now = _hover_flight(start=0.2)
    b.apply_command(0, _target(3.0, 0.0))
    while b.fs[0, tk.F_BATTERY] >= 0.15:
        now += 0.1
        b.tick(now)
    assert b.fs[0, tk.F_POS] > 0.5  # on its way out
    for _ in range(300):
        now += 0.1
        b.tick(now)
        if b.mode(0) == "landed":
            break
    assert b.mode(0) == "landed" and b.health_msg(0).failsafe == "battery"
    assert math.hypot(*b.xs[0, :2]) < 0.2
    b.start_takeoff(0, 1.0)  # no charge to fly on: down again at once
    for _ in range(50):
        now += 0.1
        b.tick(now)
    assert b.mode(0) == "landed" and b.xs[0, 2] < 0.2


def test_an_emergency_stop_overrides_it() -> None:
    b, now = _hover_flight(start=0.2)
    b.apply_command(0, _target(3.0, 0.0))
    while b.fs[0, tk.F_BATTERY] >= 0.15:
        now += 0.1
        b.tick(now)
    now += 0.1
    b.tick(now)
    b.estop(0)
    x = b.xs[0, 0]
    for _ in range(100):
        now += 0.1
        b.tick(now)
    assert b.mode(0) == "landed" and b.health_msg(0).failsafe == "estop"
    assert abs(b.xs[0, 0] - x) < 0.3  # down where it was stopped, not at home


def _target(x: float, y: float) -> TargetCmd:
    return TargetCmd(cmd_id="t", x_m=x, y_m=y, radius_m=0.0)


def _circle_of_eight(low: dict[int, float]) -> Scenario:
    """The swap-circle with 8 agents, listed so that `low` (index: charge) start with less."""
    scn = load_scenario(shipped_scenario("swap-circle")).with_agents(8)
    start = scn.agents_at(scn.seed)
    data = scn.model_dump(mode="python")
    data["agents"] = {"placement": "list", "list": [
        {"id": a.id, "x0_m": a.x0_m, "y0_m": a.y0_m, **({"battery": low[k]} if k in low else {})}
        for k, a in enumerate(start)
    ]}  # fmt: skip
    data["duration_s"] = 40.0
    return Scenario.model_validate(data)


def test_eight_agents_those_reaching_the_critical_level_land_home_and_none_come_closer_than_c() -> None:
    low = {0: 0.165, 3: 0.17, 5: 0.175}  # critical some seconds into the swap: mid-way, among the others
    scn = _circle_of_eight(low)
    res = run_lockstep(scn)
    assert res.metrics["safety_violations"] == 0
    homes = {a.id: (a.x0_m, a.y0_m) for a in scn.agents_at(res.seed)}
    for core in res.cores:
        cid = core.cfg.id
        last = res.runlog.last[cid]
        if int(cid.removeprefix("uav")) in low:
            assert last.health.failsafe == "battery" and last.mode == "landed", cid
            pos = np.array(res.runlog.pos[cid])
            hx, hy = homes[cid]
            assert np.hypot(pos[:, 0] - hx, pos[:, 1] - hy).max() > 1.0, cid  # it had left home
            assert math.hypot(last.pos_m[0] - hx, last.pos_m[1] - hy) < 0.2, cid
        else:
            assert last.health.failsafe is None and last.mode == "flying", cid


def test_a_scenario_starts_agents_with_less_charge() -> None:
    scn = _circle_of_eight({2: 0.4})
    cfgs = agent_configs(scn, 0)
    assert [c.battery_start for c in cfgs] == [1.0, 1.0, 0.4, 1.0, 1.0, 1.0, 1.0, 1.0]
    data = scn.model_dump(mode="python")
    data["agent"] = {"battery_start": 0.5}
    cfgs = agent_configs(Scenario.model_validate(data), 0)
    assert [c.battery_start for c in cfgs] == [0.5, 0.5, 0.4, 0.5, 0.5, 0.5, 0.5, 0.5]  # its own goes first
    with pytest.raises(ValueError, match="battery_critical"):
        AgentConfig(id="a", battery_warning=0.1, battery_critical=0.2)
