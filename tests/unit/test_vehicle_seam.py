"""The `Vehicle` seam as an autopilot needs it: the simulated quadrotor satisfies it, an outside vehicle is driven
through it (its refusals counted, its emergency stop called, its health published), and the MAVLink vehicle's
frames, modes and `--vehicle` forms are right without a network."""

from __future__ import annotations

import math
from concurrent.futures import Future

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agents import tick as tk
from agents.config import AgentConfig
from agents.core import AgentCore
from agents.vehicle import Vehicle, VehicleHealth, VehicleRefused
from agents.vehicles.frames import VehicleFrame
from agents.vehicles.modes import mode_name, mode_request
from agents.vehicles.spec import parse_vehicle
from sim.mavlink.frames import enu_to_ned, quat_enu_to_ned
from sim.quadrotor import Quadrotor
from swarm.wire import keys
from swarm.wire.messages import EstopCmd, PushCmd, encode


class Outside:
    """A vehicle of its own that flies where it is told at once, refuses a push and counts emergency stops."""

    def __init__(self, pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.p = np.array(pos, dtype=float)
        self.stops = 0
        self.link_ok = True
        self.steps: list[tuple[np.ndarray, bool]] = []

    pos_w = property(lambda self: self.p.copy())
    vel_w = property(lambda self: np.zeros(3))
    quat_wxyz = property(lambda self: np.array([1.0, 0.0, 0.0, 0.0]))

    def reset(self, pos_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        pass

    def step(self, ref_pos_w: np.ndarray, duration_s: float, motors_on: bool = True) -> None:
        self.steps.append((ref_pos_w.copy(), motors_on))
        self.p = ref_pos_w.copy() if motors_on else self.p

    def push(self, dpos_m: tuple[float, ...] = (0.0,) * 3, dvel_mps: tuple[float, ...] = (0.0,) * 3) -> None:
        raise VehicleRefused("push", "not here")

    def health(self) -> VehicleHealth:
        return VehicleHealth(self.link_ok, 0.25, 0.8, True, "offboard", None)

    def _granted(self) -> Future[None]:
        f: Future[None] = Future()
        f.set_result(None)
        return f

    arm = disarm = land = hold = _granted

    def set_mode(self, mode: str) -> Future[None]:
        return self._granted()

    def takeoff(self, z_m: float) -> Future[None]:
        return self._granted()

    def emergency_stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        pass


def test_the_simulated_quadrotor_satisfies_the_seam_and_grants_everything() -> None:
    q: Vehicle = Quadrotor()
    h = q.health()
    assert h.link_ok and h.telemetry_age_s == 0.0 and h.battery == 1.0 and h.error is None
    for fut in (q.arm(), q.disarm(), q.takeoff(1.0), q.land(), q.hold(), q.set_mode("offboard")):
        assert fut.done() and fut.result() is None
    q.emergency_stop()
    q.close()


def test_a_simulated_agent_publishes_no_vehicle_fields() -> None:
    core = AgentCore(AgentConfig(id="a", seed=1), Quadrotor())
    core.tick(0.02)
    wire = core.health_msg().model_dump()
    assert not {"vehicle_link", "battery", "telemetry_age_ms", "vehicle_error"} & set(wire)


def test_an_outside_vehicle_in_the_air_is_taken_over_at_its_altitude_and_its_health_published() -> None:
    v = Outside((4.0, -2.0, 1.5))
    core = AgentCore(AgentConfig(id="a", seed=1, x0_m=0.0, y0_m=0.0), v)
    core.tick(0.02)
    ref, motors = v.steps[0]
    assert motors and ref[0] == 4.0 and ref[1] == -2.0 and ref[2] > 1.45  # from its altitude, not from the ground
    h = core.health_msg()
    assert (h.vehicle_link, h.battery, h.telemetry_age_ms) == ("ok", 0.8, 250.0)
    v.link_ok = False
    core.tick(0.04)
    assert core.health_msg().vehicle_link == "lost" and not core.health_msg().ok


def test_a_push_to_an_outside_vehicle_is_refused_and_counted_and_an_estop_reaches_it() -> None:
    v = Outside()
    core = AgentCore(AgentConfig(id="a", seed=1), v)
    core.tick(0.02)
    key = keys.agent_cmd_key("demo", "a", "push")
    core.handle_command(key, encode(PushCmd(cmd_id="p1", dpos_m=(1.0, 0.0, 0.0))), 0.04)
    assert core.counters.rejected == 1 and core.mission.cmd_id is None
    assert core.batch.refusal[0].cmd_id == "p1" and "push refused" in core.batch.refusal[0].reason  # in its state
    core.handle_command(keys.agent_cmd_key("demo", "a", "estop"), encode(EstopCmd(cmd_id="e1")), 0.06)
    assert v.stops == 1 and core.batch.ist[0, tk.I_ESTOP] == 1


@pytest.mark.parametrize("heading", [0.0, 30.0, -90.0, 200.0])
def test_the_vehicle_frame_turns_and_shifts_both_ways(heading: float) -> None:
    f = VehicleFrame((5.0, -3.0, 0.5), heading)
    rng = np.random.default_rng(1)
    for p in rng.normal(size=(20, 3)) * 10:
        assert np.allclose(f.world_point(f.ned_point(p)), p)
        assert np.allclose(f.world_vector(f.ned_vector(p)), p)
    north_w = np.array([-math.sin(math.radians(heading)), math.cos(math.radians(heading)), 0.0])
    assert np.allclose(f.ned_vector(north_w), [1.0, 0.0, 0.0])  # the fleet's direction of the autopilot's north
    assert np.allclose(f.ned_point(np.array([5.0, -3.0, 1.5])), [0.0, 0.0, -1.0])


def test_the_attitude_comes_back_from_the_stand_ins_frames() -> None:
    """With heading 0 the fleet's frame is the stand-in's ENU: its NED attitude turns back into the model's."""
    f = VehicleFrame()
    for q in Rotation.random(25, random_state=3).as_quat(scalar_first=True):
        back = f.world_attitude(quat_enu_to_ned(q))
        assert np.allclose(back, q) or np.allclose(back, -q)
    p = np.array([1.0, 2.0, 3.0])
    assert np.allclose(f.ned_point(p), enu_to_ned(p))


def test_modes_and_vehicle_forms() -> None:
    assert mode_name(12, 6 << 16) == "offboard" and mode_name(12, (4 << 16) | (3 << 24)) == "hold"
    assert mode_name(3, 4) == "guided" and mode_request(True, "hold") == (1.0, 4.0, 3.0)
    assert mode_request(False, "offboard") == (1.0, 4.0, 0.0)
    assert parse_vehicle("mavlink:udp://127.0.0.1:14540").device == "udpin:127.0.0.1:14540"
    assert parse_vehicle("mavlink:udpout://127.0.0.1:14580").device == "udpout:127.0.0.1:14580"
    assert parse_vehicle("mavlink:serial:///dev/ttyAMA0:921600")[1:3] == ("/dev/ttyAMA0", 921600)
    for bad in ("mavlink:tcp://x:1", "mavlink:udp://127.0.0.1", "px4", "mavlink:udp://127.0.0.1:99999",
                "mavlink:serial:///dev/ttyUSB0"):  # fmt: skip
        with pytest.raises(ValueError, match="expected|port"):
            parse_vehicle(bad)
    assert parse_vehicle("mavlink:serial:///dev/ttyS0:1200").baud == 1200
    for rate in ("0", "000", "300", "5000000"):  # 0 is a hang-up on a tty, not a rate; the others are out of range
        with pytest.raises(ValueError, match=f"baud rate {int(rate)} is not 1200 to 4000000"):
            parse_vehicle(f"mavlink:serial:///dev/ttyS0:{rate}")
    with pytest.raises(ValueError, match="vehicle"):
        AgentConfig(id="a", vehicle="mavlink:udp://nowhere")
    cfg = AgentConfig(id="a", vehicle="mavlink:udp://127.0.0.1:14540", vehicle_origin_m=(1.0, 2.0, 0.0))
    assert cfg.vehicle_sysid == 1 and cfg.vehicle_estop == "land"


def test_a_neighbour_whose_vehicle_telemetry_is_old_is_as_uncertain_as_an_old_state() -> None:
    from agents.inbox import R_LAT, state_row
    from agents.uncertainty import peer_lag_s
    from swarm.wire.messages import HealthMsg

    h = HealthMsg(lateness_ms=20.0, vehicle_link="lost", telemetry_age_ms=1500.0)
    assert peer_lag_s(h, keep_s=3.0) == pytest.approx(1.52) and peer_lag_s(h, keep_s=1.0) == 1.0
    assert peer_lag_s(HealthMsg(lateness_ms=20.0), keep_s=3.0) == pytest.approx(0.02)
    core = AgentCore(AgentConfig(id="b", seed=1), Outside((1.0, 0.0, 1.0)))
    core.tick(0.02)
    st = core.state(0.0).model_copy(update={"health": h})
    assert state_row(st)[R_LAT] == pytest.approx(1520.0)


def test_launch_with_mavlink_vehicles_gives_each_agent_its_stand_in_and_the_toml_keeps_the_fields(tmp_path) -> None:
    import tomllib

    from agents.config import load_agent_config
    from swarm.run.launched import dump_toml
    from swarm.run.standins import StandIns

    cfgs = [AgentConfig(id=f"uav{i}", x0_m=float(i), y0_m=-1.0) for i in range(3)]
    standins, flying = StandIns.plan(cfgs, tmp_path)
    assert [c.vehicle_sysid for c in flying] == [1, 2, 3]
    assert [c.vehicle_origin_m for c in flying] == [(0.0, -1.0, 0.0), (1.0, -1.0, 0.0), (2.0, -1.0, 0.0)]
    for cmd, cfg in zip(standins.cmds, flying, strict=True):
        gcs = cmd[cmd.index("--port") + 1]
        assert cfg.vehicle == f"mavlink:udp://127.0.0.1:{gcs}"
        assert cmd[cmd.index("--sysid") + 1] == str(cfg.vehicle_sysid)
    ports = [int(c[c.index(o) + 1]) for c in standins.cmds for o in ("--port", "--listen-port")]
    assert len(set(ports)) == 6
    path = tmp_path / "a.toml"
    path.write_text(dump_toml(flying[2]))
    tomllib.loads(path.read_text())
    back = load_agent_config(path)
    assert dump_toml(back) == dump_toml(flying[2]) and back.vehicle_origin_m == (2.0, -1.0, 0.0)


def test_without_pymavlink_an_agent_with_a_mavlink_vehicle_names_the_extra_and_exits_1() -> None:
    import subprocess
    import sys

    code = (
        "import sys\nsys.modules['pymavlink'] = None  # as if it were not installed\n"
        "from agents.live.entry import main\n"
        "sys.exit(main(['--id', 'a', '--vehicle', 'mavlink:udp://127.0.0.1:9', '--listen', 'tcp/127.0.0.1:9']))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert "pip install 'zenoh-swarm[mavlink]'" in done.stderr


def test_a_link_that_cannot_open_is_a_clear_error_not_a_crash() -> None:
    import socket

    from agents.vehicles import make_vehicle

    with pytest.raises(RuntimeError, match="cannot open mavlink:serial:///dev/nonexistent-tty:57600: .*No such file"):
        make_vehicle(AgentConfig(id="a", vehicle="mavlink:serial:///dev/nonexistent-tty:57600"))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(RuntimeError, match="cannot open"):
            make_vehicle(AgentConfig(id="a", vehicle=f"mavlink:udp://127.0.0.1:{port}"))
