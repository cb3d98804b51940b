"""Real agent processes on a bad network (docs/network.md): an impaired receive path, and kill -9 + restart.

Every fleet comes from the package's own pytest plugin (`swarm_fleet`, swarm/testing/plugin.py), or from
`swarm launch`, on loopback only.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import pytest

from swarm.testing import SwarmFleet
from tests.early_start import EarlyLaunch
from tests.scenario_toml import scenario_variant

THREE = {"uav0": (-1.5, 0.0), "uav1": (1.5, 0.0), "uav2": (0.0, 2.0)}


def _impaired_args(tmp: Path) -> list[str]:
    """paper-4.4's first target over three processes, each emulating 0.3 s, 0.05 s jitter and 20 % loss."""

    def impair(scn: dict) -> None:
        scn["duration_s"], scn["events"] = 12.0, scn["events"][:1]
        scn["network"] = {"delay_s": 0.3, "jitter_s": 0.05, "loss": 0.2}

    return [str(scenario_variant("paper-4.4", tmp / "impaired.toml", impair)), "--fleet", f"t-impair-{os.getpid()}"]


IMPAIRED = EarlyLaunch("impaired", make_args=_impaired_args, timeout_s=110.0)  # started with the session


@pytest.mark.timeout(120)
@pytest.mark.early_start(IMPAIRED)
def test_launch_at_0_3_s_and_20_percent_loss_keeps_separation() -> None:
    """paper-4.4's first target over three processes, each emulating 0.3 s, 0.05 s jitter and 20 % loss."""
    res = IMPAIRED.result()
    assert res.returncode == 0, res.stderr[-4000:]
    assert IMPAIRED.out is not None
    m = json.loads(res.stdout)
    assert m["agents"] == 3 and m["safety_violations"] == 0 and m["min_separation_m"] > 0.8, m
    logs = "".join(p.read_text() for p in (IMPAIRED.out / "agents").glob("uav*.log"))
    assert "impaired" in logs  # the agents said that they emulate a bad network


@pytest.mark.timeout(120)
def test_kill_9_mid_mission_and_the_restarted_agent_resumes_its_target(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(3, positions=list(THREE.values()))
    fl = fleet.client
    # its own target, 2 m away from its start and from the others: what matters is that it resumes it
    res = fl.set_target(0.0, 4.0, radius_m=0.0, agent="uav2", wait_s=10.0)
    assert res.ok
    fleet.wait_state("uav2", lambda s: s.goal_status == "going", 10.0, "uav2 on its way")
    first = fleet.agent("uav2").pid
    fleet.kill("uav2")  # SIGKILL: its mission existed only in its memory and its last states
    again = fleet.restart("uav2")
    assert again.pid != first
    st = fleet.wait_state(
        "uav2",
        lambda s: s.target_m is not None,
        5.0,
        "the restarted uav2 to carry a target",
    )
    assert st.target_m[:2] == (0.0, 4.0) and st.cmd_id == res.cmd_id
    fleet.wait_arrived(["uav2"], timeout_s=40.0)


@pytest.mark.timeout(180)
def test_an_agent_whose_host_cannot_keep_up_paces_its_loop_stays_heard_and_comes_back(
    swarm_fleet: Callable[..., SwarmFleet],
) -> None:
    """uav1's steps cost 30 ms of a 20 ms period for its first 12 s (--inject busy=0.03:12): it slows to once
    per tau, taking states by tick (still express); both agents keep planning with each other
    meanwhile; once it keeps up again it goes back to the full rate. The pace follows the loop's own
    lateness here (pace_wait = inf): the wait for a core is another test's business."""
    fleet = swarm_fleet(1, positions=[(-0.75, 0.0)], config={"pace_wait": math.inf})
    fleet.start("uav1", 0.75, 0.0, args=["--inject", "busy=0.03:12"])
    fl = fleet.client

    def pace_of_uav1(pace: int) -> Callable[[], object]:
        def check() -> object:
            st = fl.states(timeout_s=1.0).get("uav1")
            return st if st is not None and st.health is not None and st.health.pace == pace else None

        return check

    paced = fleet.wait_until(pace_of_uav1(5), 20.0, "uav1's health to say paced 1/5")
    assert paced.health.summary().endswith("paced 1/5")

    def both_plan_with_each_other_while_paced() -> bool:
        st = fl.states(timeout_s=1.0)
        if {"uav0", "uav1"} - st.keys() or st["uav1"].health.pace != 5:
            return False
        return st["uav1"].seq >= paced.seq + 5 and "uav0" in st["uav1"].neighbours and "uav1" in st["uav0"].neighbours

    fleet.wait_until(both_plan_with_each_other_while_paced, 10.0, "both to plan with each other while uav1 is paced")
    fleet.wait_until(pace_of_uav1(1), 90.0, "uav1 back at the full rate (10 s with headroom after its first 12 s)")
    log = fleet.logs("uav1")
    assert "loop at 10 Hz, states at most as often: the host cannot keep up (" in log
    assert "loop at 50 Hz, states at most as often: the host keeps up again (" in log

    def both_plan_with_each_other_at_full_rate() -> bool:  # the callback path is back
        st = fl.states(timeout_s=1.0)
        if {"uav0", "uav1"} - st.keys():
            return False
        return "uav0" in st["uav1"].neighbours and "uav1" in st["uav0"].neighbours

    fleet.wait_until(both_plan_with_each_other_at_full_rate, 10.0, "both to plan with each other at the full rate")
