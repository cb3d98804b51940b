"""The link-loss failsafe over real Zenoh: an operator's tool (a real client process with its heartbeat) killed
with SIGKILL leaves a lone agent cut off: it holds after link_loss_s and lands link_loss_land_s later, saying
so in its health; a tool that closes cleanly says goodbye, and the agent flies on."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

from swarm.testing import SwarmFleet

pytestmark = [pytest.mark.integration]
LOSS = {"link_loss_s": 2.0, "link_loss_land_s": 3.0}
TOOL = """
import sys, time
from swarm import Fleet
with Fleet.connect(fleet=sys.argv[1], connect=[sys.argv[2]]) as f:
    f.set_target(1.0, 1.0, wait_s=5.0)
    print("connected", flush=True)
    time.sleep(float(sys.argv[3]))
"""


def tool(fleet: SwarmFleet, stay_s: float) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, "-c", TOOL, fleet.fleet_name, fleet.endpoints[0], str(stay_s)],
                         stdout=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    assert p.stdout is not None and p.stdout.readline().strip() == "connected"
    return p


@pytest.mark.timeout(90)
def test_a_killed_operator_tool_leaves_a_lone_agent_cut_off_a_closed_one_does_not(
    swarm_fleet: Callable[..., SwarmFleet],
) -> None:
    fleet = swarm_fleet(1, config=LOSS)
    quiet = tool(fleet, 0.5)  # says goodbye as it closes
    try:
        assert quiet.wait(timeout=20) == 0
    finally:
        if quiet.poll() is None:
            os.killpg(quiet.pid, signal.SIGKILL)
    closed = fleet.states()["uav0"].seq
    span = round((LOSS["link_loss_s"] + 1.5) * 20)  # states of longer than link_loss_s at 20 Hz

    def flying_on() -> bool:  # each state read meanwhile: flying, no failsafe
        st = fleet.states()["uav0"]
        assert st.mode == "flying" and st.health.failsafe is None, st.health
        return st.seq >= closed + span

    fleet.wait_until(flying_on, 15.0, "link_loss_s and more of states after the tool closed")
    killed = tool(fleet, 60.0)
    try:
        os.killpg(killed.pid, signal.SIGKILL)
        killed.wait(timeout=10)
        t0 = time.monotonic()
        fleet.wait_state("uav0", lambda s: s.health.failsafe == "link_loss", 10.0, "uav0 in link loss")
        held_s = time.monotonic() - t0
        fleet.wait_state("uav0", lambda s: s.mode in ("landing", "landed"), 10.0, "uav0 landing")
        landing_s = time.monotonic() - t0
    finally:
        if killed.poll() is None:
            os.killpg(killed.pid, signal.SIGKILL)
    assert held_s < landing_s
    print(f"link loss {held_s:.2f} s after the tool died, landing {landing_s:.2f} s after")
