"""The battery failsafe over real Zenoh: an agent process started nearly empty flies to its target, warns,
and at the critical level returns to where it took off and lands there, its health saying so throughout."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from swarm.testing import SwarmFleet

pytestmark = [pytest.mark.integration]


@pytest.mark.timeout(90)
def test_an_agent_started_nearly_empty_returns_home_and_lands_there(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(1, positions=[(1.0, -1.0)], config={"battery_start": 0.165, "battery_warning": 0.3})
    st = fleet.wait_state("uav0", lambda s: True, 5.0, "uav0's first state")
    assert st.health.battery is not None and st.health.battery < 0.3 and st.health.battery_low
    res = fleet.client.set_target(4.0, 2.0, wait_s=5.0)
    assert res.accepted == ["uav0"]
    fleet.wait_state("uav0", lambda s: s.health.failsafe == "battery", 40.0, "the battery failsafe")
    st = fleet.wait_state("uav0", lambda s: s.mode == "landed", 40.0, "uav0 landed")
    assert math.hypot(st.pos_m[0] - 1.0, st.pos_m[1] + 1.0) <= 0.2, st.pos_m
    assert st.health.failsafe == "battery"
