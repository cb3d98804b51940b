"""An agent flies `swarm sitl` through `--vehicle mavlink:...`: real processes, pymavlink watching the autopilot.

Each test starts `swarm sitl` and agents (`python -m agents`) as processes of a test fleet
(`swarm.testing.SwarmFleet`: each in its own process group, on free loopback ports, stopped at the
end by process group). The agent listens where the stand-in sends (MAVSDK's `udp://`, PX4 SITL's
way); a pymavlink ground station (`Watch`) sends to the stand-in's own port and reads its
HEARTBEAT and LOCAL_POSITION_NED, so what the autopilot does is measured on the autopilot's side.
Every wait is a condition with a deadline.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from pymavlink import mavutil

from agents.vehicles.frames import VehicleFrame
from agents.vehicles.modes import mode_name
from swarm.bus.zenoh_config import free_udp_port
from swarm.run.process_groups import signal_group
from swarm.testing import SwarmFleet
from swarm.wire.messages import StateMsg

pytestmark = [pytest.mark.integration]
ORIGIN, HEADING = (5.0, -3.0, 0.0), 30.0
LOSS_S = 1.0  # the stand-in's COM_OF_LOSS_T




class Watch:
    """A pymavlink ground station on a stand-in's own port: its modes and positions, with their arrival times."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, source_component=190)
        self.modes: list[tuple[float, str]] = []
        self.pos_ned: np.ndarray | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() - beat > 0.5:  # stay one of the stand-in's peers
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, active
                beat = time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            if msg.get_type() == "HEARTBEAT":
                self.modes.append((time.monotonic(), mode_name(msg.autopilot, msg.custom_mode)))
            elif msg.get_type() == "LOCAL_POSITION_NED":
                self.pos_ned = np.array([msg.x, msg.y, msg.z])

    @property
    def mode(self) -> str | None:
        return self.modes[-1][1] if self.modes else None

    def first(self, mode: str, after: float) -> float | None:
        """When a HEARTBEAT first said `mode` after the monotonic instant `after`."""
        return next((t for t, m in self.modes if t > after and m == mode), None)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.conn.close()


class Rig:
    """A test fleet with stand-ins: `sitl()` starts one and watches it; `agent()` flies it."""

    def __init__(self, fleet: SwarmFleet) -> None:
        self.fleet = fleet
        self.watches: list[Watch] = []
        self.sitls: dict[int, tuple[int, int, object]] = {}  # sysid -> (gcs port, own port, process)

    def sitl(self, sysid: int = 1, *options: str) -> Watch:
        gcs, own = free_udp_port(), free_udp_port()
        argv = [sys.executable, "-m", "swarm.cli", "sitl", "--sysid", str(sysid), "--port", str(gcs)]
        proc = self.fleet.spawn(f"sitl-{sysid}", [*argv, "--listen-port", str(own), *options])
        self.sitls[sysid] = (gcs, own, proc)
        w = Watch(own)
        self.watches.append(w)
        self.fleet.wait_until(lambda: w.mode is not None, 20.0, f"stand-in {sysid}'s first HEARTBEAT")
        return w

    def vehicle_args(self, sysid: int = 1) -> list[str]:
        gcs = self.sitls[sysid][0]
        return ["--vehicle", f"mavlink:udp://127.0.0.1:{gcs}", "--vehicle-sysid", str(sysid),
                "--vehicle-origin", ",".join(map(str, ORIGIN)), "--vehicle-heading", str(HEADING)]  # fmt: skip

    def agent(self, aid: str, sysid: int = 1, wait: bool = True) -> None:
        self.fleet.start(aid, ORIGIN[0], ORIGIN[1], self.vehicle_args(sysid), wait=wait)

    def close(self) -> None:
        for w in self.watches:
            w.close()


@pytest.fixture
def rig(swarm_fleet: Callable[..., SwarmFleet]) -> Iterator[Rig]:
    r = Rig(swarm_fleet(0))
    try:
        yield r
    finally:
        for _gcs, _own, proc in r.sitls.values():  # a stopped stand-in must take its SIGTERM at teardown
            if proc.poll() is None:  # type: ignore[attr-defined]
                signal_group(proc, signal.SIGCONT)  # type: ignore[arg-type]
        r.close()


def cpu_s(pid: int) -> float:
    """User and system CPU seconds of a process so far (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100.0


@pytest.mark.timeout(120)
def test_an_agent_flies_the_stand_in_to_a_fleet_target_in_the_fleets_frame(rig: Rig) -> None:
    w = rig.sitl(1)
    rig.agent("uav0")
    fleet = rig.fleet
    fleet.start("uav1", -20.0, 0.0)  # a simulated agent far away: the CPU of the built-in model, for comparison
    st = fleet.states()["uav0"]
    assert math.dist(st.pos_m[:2], ORIGIN[:2]) < 0.1 and w.mode == "offboard"
    assert st.health.vehicle_link == "ok" and 0.5 < st.health.battery <= 1.0
    target = (7.0, -1.0)
    fleet.client.set_target(*target, radius_m=0.0, agent="uav0")
    fleet.wait_arrived(["uav0"], tol_m=0.1, timeout_s=30.0)
    st = fleet.states()["uav0"]
    assert math.dist(st.pos_m, (*target, 1.0)) <= 0.1, st.pos_m
    want_ned = VehicleFrame(ORIGIN, HEADING).ned_point(np.array([*target, 1.0]))
    assert w.pos_ned is not None and np.linalg.norm(w.pos_ned - want_ned) <= 0.1, (w.pos_ned, want_ned)
    pids = {a: fleet.agent(a).proc.pid for a in ("uav0", "uav1")}
    before, t0 = {a: cpu_s(p) for a, p in pids.items()}, time.monotonic()
    fleet.wait_until(lambda: time.monotonic() - t0 >= 10.0, 15.0, "10 s of hovering")
    share = {a: (cpu_s(p) - before[a]) / (time.monotonic() - t0) for a, p in pids.items()}
    print(f"CPU while hovering: MAVLink agent {share['uav0']:.1%} of a core, simulated agent {share['uav1']:.1%}")
    res = fleet.client.push("uav0", dpos_m=(1.0, 0.0, 0.0), wait_s=0.5)  # does not apply: refused, counted
    fleet.wait_state("uav0", lambda s: s.rejected >= 1, 5.0, "the push counted in rejected")
    assert fleet.agent("uav0").returncode is None, res
    t_stop = time.monotonic()
    fleet.client.estop(agent="uav0")
    fleet.wait_until(lambda: w.first("land", t_stop), 2.0, "the autopilot landing at the estop")
    print(f"estop: the autopilot in Land {w.first('land', t_stop) - t_stop:.2f} s after it was sent")
    fleet.wait_state("uav0", lambda s: s.mode == "landed", 20.0, "uav0 landed")


@pytest.mark.alone  # Hold within 0.1 s of the autopilot's 1 s offboard timeout
@pytest.mark.timeout(150)
def test_a_killed_agent_leaves_its_autopilot_holding_and_a_restarted_one_takes_it_over(rig: Rig) -> None:
    w = rig.sitl(1)
    rig.agent("uav0")
    fleet = rig.fleet
    fleet.start("uav1", 3.0, -3.0)  # a simulated neighbour: it remembers the fleet's target for a restart
    fleet.client.set_target(6.0, 0.0)
    fleet.wait_arrived(["uav0", "uav1"], tol_m=0.15, timeout_s=40.0)
    assert w.mode == "offboard"
    t_kill = time.monotonic()
    fleet.kill("uav0")
    fleet.wait_until(lambda: w.first("hold", t_kill), LOSS_S + 2.0, "the autopilot in Hold after its agent was killed")
    took = w.first("hold", t_kill) - t_kill
    print(f"killed agent: the autopilot left Offboard for Hold {took:.3f} s after the SIGKILL")
    assert 0.8 <= took <= LOSS_S + 0.1
    t_back = time.monotonic()
    fleet.restart("uav0")
    fleet.wait_until(lambda: w.first("offboard", t_back), 10.0, "the restarted agent back in control (Offboard)")
    st = fleet.wait_arrived(["uav0"], tol_m=0.15, timeout_s=30.0)["uav0"]
    assert st.target_m is not None and st.target_m[:2] == (6.0, 0.0) and st.mode == "flying"  # the fleet's target


@pytest.mark.timeout(120)
def test_a_lost_autopilot_link_shows_in_health_and_the_neighbour_grows_uncertain(rig: Rig) -> None:
    rig.sitl(1)
    rig.agent("uav0")
    fleet = rig.fleet
    fleet.start("uav1", 3.0, -3.0)
    sitl = rig.sitls[1][2]

    def health(aid: str) -> object:
        s = fleet.states().get(aid)
        return s.health if s is not None else None

    signal_group(sitl, signal.SIGSTOP)  # type: ignore[arg-type]
    t_stop = time.monotonic()
    try:
        fleet.wait_until(lambda: health("uav0").vehicle_link == "lost", 5.0, "uav0's health: vehicle link lost")
        lost_s = time.monotonic() - t_stop
        fleet.wait_until(lambda: health("uav1").uncertainty_m > 0.3, 10.0, "uav1 planning with uav0 uncertain")
        h0, h1 = health("uav0"), health("uav1")
        assert h0.telemetry_age_ms > 1000.0 and not h0.ok and fleet.agent("uav0").returncode is None
        print(f"link lost: in uav0's health {lost_s:.2f} s after the SIGSTOP; uav1's uncertainty {h1.uncertainty_m} m")
    finally:
        signal_group(sitl, signal.SIGCONT)  # type: ignore[arg-type]
    fleet.wait_until(lambda: health("uav0").vehicle_link == "ok", 5.0, "uav0's vehicle link back")
    fleet.wait_until(lambda: health("uav1").uncertainty_m < 0.1, 10.0, "uav1 certain of uav0 again")


@pytest.mark.timeout(90)
def test_an_autopilot_that_refuses_to_arm_gives_a_clear_error_and_the_agent_keeps_running(rig: Rig) -> None:
    w = rig.sitl(1, "--not-ready", "no GPS fix")
    rig.agent("uav0", wait=False)
    fleet = rig.fleet

    def refused(s: StateMsg) -> bool:
        err = s.health.vehicle_error if s.health is not None else None
        return bool(err and "no GPS fix" in err)

    st = fleet.wait_state("uav0", refused, 30.0, "uav0's health naming the autopilot's reason")
    assert st.health.vehicle_error.startswith("arm refused: TEMPORARILY_REJECTED") and st.pos_m[2] < 0.05
    assert w.mode == "hold" and fleet.agent("uav0").returncode is None
    fleet.wait_until(lambda: fleet.logs("uav0").count("arm refused") >= 2, 15.0, "a second attempt, refused again")
    assert "Preflight Fail: no GPS fix" in fleet.logs("uav0") and "Traceback" not in fleet.logs("uav0")


@pytest.mark.alone  # a rate at the 5th percentile
@pytest.mark.timeout(120)
@pytest.mark.parametrize("busy", [None, "busy=0.03:25"], ids=["idle", "busy"])
def test_setpoints_reach_the_autopilot_at_a_steady_rate_whatever_the_agents_pace(rig: Rig, busy: str | None) -> None:
    """A stand-in in this process counts the setpoints it takes; busy, the agent spends 30 ms of CPU in every step."""
    from sim.mavlink.standin import StandIn, StandInConfig

    gcs, own = free_udp_port(), free_udp_port()
    standin = StandIn(StandInConfig(sysid=1, gcs_port=gcs, listen_port=own))
    arrivals: list[float] = []
    handle = standin.dispatch.handle

    def counting(msg: object, now_s: float) -> None:
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":  # type: ignore[attr-defined]
            arrivals.append(time.monotonic())
        handle(msg, now_s)

    standin.dispatch.handle = counting  # type: ignore[method-assign]
    standin.start()
    fleet = rig.fleet
    try:
        rig.sitls[1] = (gcs, own, None)
        args = [*rig.vehicle_args(1), *(["--inject", busy] if busy else [])]
        fleet.start("uav0", ORIGIN[0], ORIGIN[1], args)
        fleet.client.set_target(9.0, -3.0, radius_m=0.0, agent="uav0")
        t0 = time.monotonic()
        fleet.wait_until(lambda: time.monotonic() - t0 >= 8.0, 12.0, "8 s of flight")
        st = fleet.states()["uav0"]
        window = np.array([t for t in arrivals if t >= t0])
    finally:
        del rig.sitls[1]
        standin.stop()
    gaps = np.diff(window)
    p5_hz = 1.0 / np.percentile(gaps, 95)
    print(f"setpoints at the autopilot: {len(window) / 8.0:.1f} Hz on average, {p5_hz:.1f} Hz at p5 "
          f"(longest gap {gaps.max() * 1e3:.0f} ms), the agent's loop paced 1/{st.health.pace}")  # fmt: skip
    assert p5_hz >= 20.0 and standin.flight.phase.value == "offboard"


@pytest.mark.timeout(90)
def test_an_agent_flies_the_ardupilot_stand_in_in_guided(rig: Rig) -> None:
    w = rig.sitl(1, "--autopilot", "ardupilot")
    rig.agent("uav0")
    fleet = rig.fleet
    assert w.mode == "guided"
    fleet.client.set_target(4.0, -4.0, radius_m=0.0, agent="uav0")
    st = fleet.wait_arrived(["uav0"], tol_m=0.1, timeout_s=30.0)["uav0"]
    assert math.dist(st.pos_m, (4.0, -4.0, 1.0)) <= 0.1 and st.health.vehicle_error is None
    assert "takeoff: ACCEPTED" in fleet.logs("uav0")
    fleet.client.land(agent="uav0")
    fleet.wait_state("uav0", lambda s: s.mode == "landed", 20.0, "uav0 landed")
    fleet.wait_until(lambda: w.mode == "land", 5.0, "the autopilot asked to land once the agent is down")


def _pids_with(text: str) -> list[int]:
    """Pids of this user's processes whose command line holds `text` (a run's unique port or fleet)."""
    import os
    from pathlib import Path

    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text.encode() in (d / "cmdline").read_bytes().replace(b"\0", b" "):
                    found.append(int(d.name))
            except OSError:
                continue
    return [p for p in found if p != os.getpid()]


@pytest.mark.timeout(150)
def test_swarm_launch_flies_a_scenario_with_a_stand_in_per_agent(tmp_path: object) -> None:
    import json
    import os
    import subprocess
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    out = Path(str(tmp_path)) / "run"
    fleet = f"t-mav-{os.getpid()}"
    argv = [sys.executable, "-m", "swarm.cli", "launch", str(repo / "scenarios/paper-4.3.toml"), "--fleet", fleet,
            "--out", str(out), "--json", "--vehicle", "mavlink"]  # fmt: skip
    launcher = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    port = ""
    try:
        stdout, stderr = launcher.communicate(timeout=120)
        assert launcher.returncode == 0, stderr.decode()[-2000:]
        m = json.loads(stdout)
        assert m["arrived"] == 1 and m["safety_violations"] == 0 and m["rejected"] == 0
        cfg = (out / "agents" / "uav0.toml").read_text()
        port = cfg.split('vehicle = "mavlink:udp://127.0.0.1:')[1].split('"')[0]
        assert "in control (Offboard)" in (out / "agents" / "uav0.log").read_text()
        assert "px4 stand-in, system 1" in (out / "agents" / "uav0.sitl.log").read_text()
        assert _pids_with(f"--port {port} ") == [] and _pids_with(fleet) == []  # every process it started is gone
    finally:
        for pid in [launcher.pid, *(_pids_with(f"--port {port} ") if port else []), *_pids_with(fleet)]:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.mark.timeout(60)
def test_the_vehicles_requests_have_outcomes_and_a_refusal_names_the_autopilots_reason() -> None:
    """MavlinkVehicle against a stand-in in this process, over udpout: its HEARTBEAT, and each request's outcome."""
    from agents.config import AgentConfig
    from agents.vehicle import VehicleRefused
    from agents.vehicles import make_vehicle
    from sim.mavlink.standin import StandIn, StandInConfig

    own = free_udp_port()  # the stand-in sends to no fixed port: the vehicle sends first (udpout) and is answered
    standin = StandIn(StandInConfig(sysid=3, gcs_port=None, listen_port=own, not_ready="compass not calibrated"))
    heard: list[tuple[int, int, int]] = []
    handle = standin.dispatch.handle

    def listening(msg: object, now_s: float) -> None:
        if msg.get_type() == "HEARTBEAT":  # type: ignore[attr-defined]
            heard.append((msg.get_srcSystem(), msg.get_srcComponent(), msg.type))  # type: ignore[attr-defined]
        handle(msg, now_s)

    standin.dispatch.handle = listening  # type: ignore[method-assign]
    standin.start()
    link = f"mavlink:udpout://127.0.0.1:{own}"
    origin = (1.0, 2.0, 0.0)
    cfg = AgentConfig(id="a", vehicle=link, vehicle_sysid=3, vehicle_origin_m=origin, vehicle_estop="terminate")
    v = make_vehicle(cfg)
    try:
        assert np.allclose(v.pos_w, (1.0, 2.0, 0.0), atol=0.01) and v.health().link_ok and not v.health().armed
        with pytest.raises(VehicleRefused, match="Preflight Fail: compass not calibrated") as got:
            v.arm().result(5.0)
        assert got.value.request == "arm" and "TEMPORARILY_REJECTED" in got.value.reason
        with pytest.raises(VehicleRefused, match="Offboard denied: no setpoint stream"):
            v.set_mode("offboard").result(5.0)  # no reference yet: nothing streams
        assert v.hold().result(5.0) is None and v.disarm().result(5.0) is None
        with pytest.raises(VehicleRefused, match="unknown mode"):
            v.set_mode("acro").result(1.0)
        with pytest.raises(VehicleRefused, match="simulated vehicle only"):
            v.push((1.0, 0.0, 0.0))
        assert (3, 191, 18) in heard  # its own HEARTBEAT: MAV_COMP_ID_ONBOARD_COMPUTER, MAV_TYPE_ONBOARD_CONTROLLER
        assert v.link.acks[("arm", "TEMPORARILY_REJECTED")] == 1 and v.link.acks[("hold", "ACCEPTED")] == 1
        v.emergency_stop()  # configured to terminate the flight
        deadline = time.monotonic() + 5.0
        while not v.link.acks[("terminate", "ACCEPTED")] and time.monotonic() < deadline:
            time.sleep(0.02)
        assert standin.flight.terminated and v.link.acks[("terminate", "ACCEPTED")] == 1
    finally:
        v.close()
        standin.stop()
