"""A partition longer than keep_s in lockstep: the 4-agent square of tests/integration/test_multihost.py.

Two pairs of agents (ua*, ub*) at the corners of a 2.4 m square fly to the square inscribed in a
circle of 1 m around (0.5, 0.3); 0.05 s after the target the bus cuts the pairs apart for 5 s
(docs/network.md, `[[network.events]]`). Without the partition no pair comes within c; with it,
the lost neighbours are kept clear of until heard again (``lost_s``, unbounded by default), so none
does either, however long the cut lasts; with a finite ``lost_s`` shorter than the cut, they are
dropped while they still fly there, and the square collides.
"""

from __future__ import annotations

import math

from agents.lockstep import run_lockstep
from swarm.scenario import Scenario


def square(partition_s: float, lost_s: float | None = None) -> Scenario:
    events = [{"t_s": 3.05, "kind": "partition", "groups": [["ua0", "ua1"], ["ub0", "ub1"]], "duration_s": partition_s}]
    return Scenario.model_validate(
        {
            "name": "partition-square",
            "duration_s": max(14.0, 9.0 + partition_s),
            "seed": 0,
            "params": {"dd_ij_m": math.sqrt(2.0)},
            "agents": {
                "placement": "list",
                "list": [
                    {"id": "ua0", "x0_m": -1.2, "y0_m": -1.2},
                    {"id": "ua1", "x0_m": 1.2, "y0_m": 1.2},
                    {"id": "ub0", "x0_m": 1.2, "y0_m": -1.2},
                    {"id": "ub1", "x0_m": -1.2, "y0_m": 1.2},
                ],
            },
            "events": [{"t_s": 3.0, "kind": "target", "x_m": 0.5, "y_m": 0.3, "radius_m": 1.0}],
            "network": {"events": events if partition_s > 0 else []},
            "agent": {} if lost_s is None else {"lost_s": lost_s},
        }
    )


def test_without_the_partition_the_square_keeps_apart() -> None:
    m = run_lockstep(square(0.0), 0).metrics
    assert m["safety_violations"] == 0 and m["min_separation_m"] > 0.8


def test_a_partition_longer_than_keep_s_keeps_the_square_apart() -> None:
    m = run_lockstep(square(5.0), 0).metrics
    assert m["safety_violations"] == 0, f"min separation {m['min_separation_m']} m"


def test_a_partition_of_half_a_minute_keeps_the_square_apart_and_heals() -> None:
    m = run_lockstep(square(30.0), 0).metrics
    assert m["safety_violations"] == 0, f"min separation {m['min_separation_m']} m"
    assert m["arrived"] == 4  # heard again after the cut, the square forms


def test_dropping_lost_neighbours_before_the_cut_heals_is_what_collides() -> None:
    m = run_lockstep(square(12.0, lost_s=10.0), 0).metrics
    assert m["safety_violations"] > 0 and m["min_separation_m"] < 0.8
