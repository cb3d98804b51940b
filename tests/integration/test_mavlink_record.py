"""A MAVLink vehicle's telemetry in a recording: an agent flies `swarm sitl`, `swarm record` takes a few seconds of it.

Real processes on loopback (`swarm.testing.SwarmFleet`: each in its own process group, stopped by
group at the end): the stand-in, the agent flying it over `mavlink:udp://`, and the recorder. The
MCAP file is read back: its `/swarm/vehicle` channel holds the agent's `swarm/<fleet>/vehicle/<id>`
messages, in the autopilot's NED frame, next to the agent's states in the fleet's frame.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from swarm.bus.zenoh_config import free_udp_port
from swarm.recording import open_recording
from swarm.testing import SwarmFleet, wait_until
from swarm.wire.messages import decode_state, decode_vehicle

pytestmark = [pytest.mark.integration]
ORIGIN = (2.0, -1.0, 0.0)


@pytest.mark.timeout(120)
def test_swarm_record_writes_the_vehicles_telemetry_beside_the_agents_states(tmp_path: Path) -> None:
    with SwarmFleet(tmp_path / "fleet") as fleet:
        gcs, own = free_udp_port(), free_udp_port()
        fleet.spawn("sitl", [sys.executable, "-m", "swarm.cli", "sitl", "--sysid", "3", "--port", str(gcs),
                             "--listen-port", str(own)])  # fmt: skip
        args = ["--vehicle", f"mavlink:udp://127.0.0.1:{gcs}", "--vehicle-sysid", "3",
                "--vehicle-origin", ",".join(map(str, ORIGIN))]  # fmt: skip
        fleet.start("uav0", ORIGIN[0], ORIGIN[1], args)  # waits until it is a member and flying
        fleet.wait_state("uav0", lambda s: s.pos_m[2] > 0.9, 30.0, "the climb")
        out = tmp_path / "run.mcap"
        rec = fleet.spawn("record", [sys.executable, "-m", "swarm.cli", "record", "-o", str(out), "--fleet",
                                     fleet.fleet_name, "--connect", fleet.endpoints[0], "--duration", "3"])  # fmt: skip
        wait_until(lambda: rec.poll() is not None, 40.0, "the recorder to stop after its 3 s")
        assert rec.returncode == 0, (fleet.tmp_dir / "record.log").read_text()[-2000:]

    rf = open_recording(out)
    assert "/swarm/vehicle" in rf.topics
    samples = list(rf.samples())
    tel = [decode_vehicle(s.payload) for s in samples if s.family == "vehicle" and s.payload is not None]
    states = [decode_state(s.payload) for s in samples if s.family == "state" and s.payload is not None]
    assert len(tel) >= 5 and states  # 5 Hz over about 3 s
    assert {s.key for s in samples if s.family == "vehicle"} == {f"swarm/{fleet.fleet_name}/vehicle/uav0"}
    last, state = tel[-1], states[-1]
    assert (last.id, last.sysid, last.autopilot, last.mode, last.armed, last.link) == (
        "uav0", 3, "px4", "offboard", True, "ok"
    )
    assert last.setpoint_ned_m is not None and last.setpoints_sent > 0 and last.telemetry_age_ms < 500.0
    assert last.requests >= last.requests_acked >= 2  # at least the arm and Offboard were answered
    assert 0.5 < last.battery <= 1.0  # type: ignore[operator]
    # NED at home (ORIGIN) against the fleet's frame: north = y - y0, east = x - x0, down = -z
    north, east, down = last.pos_ned_m
    assert abs(down + state.pos_m[2]) < 0.2 and abs(north - (state.pos_m[1] - ORIGIN[1])) < 0.2
    assert abs(east - (state.pos_m[0] - ORIGIN[0])) < 0.2
    assert abs(sum(q * q for q in last.quat_ned_frd) - 1.0) < 1e-3
