"""The geofence over real Zenoh: `swarm fence set` reaches every agent process, `swarm target` outside it exits 1
at once naming each agent that refused and why, a target inside is flown to, a late joiner gets the fence
before it flies, and `swarm fence clear` lets the same target through."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from swarm.testing import SwarmFleet
from tests.integration.operator_cli import cli

pytestmark = [pytest.mark.integration]




@pytest.mark.timeout(120)
def test_a_target_outside_the_fence_is_refused_by_name_and_a_late_joiner_holds_the_fence(
    swarm_fleet: Callable[..., SwarmFleet],
) -> None:
    fleet = swarm_fleet(2, positions=[(-1.5, 0.0), (1.5, 0.0)])
    r = cli(fleet, "fence", "set", "-5,-5", "5,-5", "5,5", "-5,5", "--z-max", "3")
    assert r.returncode == 0, r.stderr
    fleet.wait_until(lambda: cli(fleet, "fence", "show").returncode == 0, 10.0, "the agents holding the fence")
    t0 = time.monotonic()
    r = cli(fleet, "target", "9", "0", "--wait", "10")
    took_s = time.monotonic() - t0
    assert r.returncode == 1, (r.stdout, r.stderr)
    for aid in fleet.ids:
        assert f"refused by {aid}: target (9, 0) is outside the fence" in r.stderr
    assert took_s < 8.0, took_s  # answered by the refusals, not by waiting out --wait 10
    assert all(s.target_m is None for s in fleet.states().values())
    r = cli(fleet, "target", "0", "2")
    assert r.returncode == 0, r.stderr
    fleet.start("uav2", 0.0, -2.0)  # a late joiner: it fetches the fence before it flies
    fleet.wait_ready(["uav2"])
    r = cli(fleet, "target", "uav2", "9", "9")
    assert r.returncode == 1 and "refused by uav2" in r.stderr, (r.stdout, r.stderr)
    assert cli(fleet, "fence", "clear").returncode == 0
    fleet.wait_until(lambda: cli(fleet, "fence", "show").returncode == 1, 10.0, "the fence cleared everywhere")
    r = cli(fleet, "target", "uav2", "6", "0")
    assert r.returncode == 0, r.stderr
