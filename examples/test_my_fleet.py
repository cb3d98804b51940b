"""Test your own code against a real fleet: the `swarm_fleet` pytest fixture (docs/testing.md).

The package ships a pytest plugin: with it installed, every pytest run has the `swarm_fleet` fixture.
`swarm_fleet(3)` starts three real agent processes (`uav0`, `uav1`, `uav2`) over Zenoh on free
loopback ports, in a fleet of its own with multicast off, waits until they fly, and stops them all
when the test ends, passed or failed. `fleet.client` is a connected `swarm.Fleet`; `wait_arrived`
polls the states with a deadline. This test flies the three to a target and checks, in every state
heard on the way, that no two agents came closer than the safety distance c.

Run it (needs pytest and pytest-timeout; nothing to start first):

    python -m pytest examples/test_my_fleet.py        # or: python examples/test_my_fleet.py
"""

from __future__ import annotations

import itertools
import math
import sys
import threading

import pytest

C_M = 0.8  # the safety distance c: PlannerParams.c_m's default (Table 1)


@pytest.mark.timeout(120)
def test_three_agents_reach_a_target_and_keep_apart(swarm_fleet):
    """Three agents fly to a target together and never come within c of each other."""
    fleet = swarm_fleet(3)  # members and flying when this returns
    latest, closest, lock = {}, [math.inf], threading.Lock()

    def on_state(st):  # every state the fleet publishes, on Zenoh's thread
        with lock:
            latest[st.id] = st.pos_m
            others = [math.dist(st.pos_m, p) for aid, p in latest.items() if aid != st.id]
            closest[0] = min([closest[0], *others])

    fleet.client.subscribe(on_state)
    result = fleet.client.set_target(0.5, 0.5, radius_m=1.0)  # what your ground station would send
    assert result.ok, f"not accepted by {result.missing}"

    states = fleet.wait_arrived(tol_m=0.15, timeout_s=60)  # each on the 1 m circle around (0.5, 0.5)
    assert set(states) == {"uav0", "uav1", "uav2"}
    for a, b in itertools.combinations(states.values(), 2):
        assert math.dist(a.pos_m, b.pos_m) > C_M, f"{a.id} and {b.id} closer than c"
    assert closest[0] > C_M, f"two agents came {closest[0]:.2f} m apart on the way"


def main(argv: list[str] | None = None) -> int:
    """Run pytest on this file (with `argv` as more pytest options) and return its exit code."""
    return int(pytest.main([__file__, "-q", *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    sys.exit(main())
