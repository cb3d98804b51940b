"""The emergency stop over real Zenoh: `swarm estop` to three real agent processes lands every one at once,
each says "estop" in its health and stays down through a target, and `swarm takeoff` lifts them again;
`swarm estop ID` stops that agent alone."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from swarm.testing import SwarmFleet
from tests.integration.operator_cli import cli

pytestmark = [pytest.mark.integration]
POSITIONS = [(-1.5, 0.0), (1.5, 0.0), (0.0, 2.0)]




@pytest.mark.timeout(90)
def test_estop_lands_every_agent_at_once_and_only_a_takeoff_lifts_them(
    swarm_fleet: Callable[..., SwarmFleet],
) -> None:
    fleet = swarm_fleet(3, positions=POSITIONS)
    client = fleet.client
    t0 = time.monotonic()
    res = client.estop(wait_s=5.0)
    assert sorted(res.accepted) == fleet.ids and not res.missing

    def stopping() -> dict | None:
        st = fleet.states()
        ok = len(st) == 3 and all(s.health and s.health.failsafe == "estop" and s.mode != "flying" for s in st.values())
        return st if ok else None

    fleet.wait_until(stopping, 5.0, "every agent in estop and out of flight")
    took_s = time.monotonic() - t0
    fleet.wait_until(lambda: {s.mode for s in fleet.states().values()} == {"landed"}, 15.0, "every agent landed")
    client.set_target(0.0, -2.0, wait_s=3.0)
    taken = {a: s.seq for a, s in fleet.states().items()}

    def a_second_of_states_on_the_ground() -> bool:  # each state read until 20 more (1 s) came: still down
        st = fleet.states()
        assert all(s.mode == "landed" and s.pos_m[2] < 0.05 for s in st.values()), st
        return all(st[a].seq >= taken[a] + 20 for a in taken)

    fleet.wait_until(a_second_of_states_on_the_ground, 10.0, "a second of states after the target")
    r = cli(fleet, "takeoff")
    assert r.returncode == 0, r.stderr
    fleet.wait_until(
        lambda: all(s.mode == "flying" and s.health.failsafe is None for s in fleet.states().values()),
        20.0, "every agent flying again after the takeoff",
    )  # fmt: skip
    print(f"estop accepted and every agent out of flight {took_s:.2f} s after it was sent")


@pytest.mark.timeout(60)
def test_estop_to_one_agent_stops_that_one_alone(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(2, positions=POSITIONS[:2])
    r = cli(fleet, "estop", "uav1")
    assert r.returncode == 0 and "uav1" in r.stdout, (r.stdout, r.stderr)
    fleet.wait_state("uav1", lambda s: s.mode == "landed", 15.0, "uav1 landed")
    st = fleet.states()
    assert st["uav0"].mode == "flying" and st["uav0"].health.failsafe is None
    assert st["uav1"].health.failsafe == "estop"
