"""The stand-in autopilot's pure parts: frame conversions, PX4's mode encoding, parameters, offboard's proof of life."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.mavlink import frames, modes
from sim.mavlink.flight import Flight
from sim.mavlink.guidance import SetpointStream
from sim.mavlink.modes import Phase
from sim.mavlink.params import MAV_PARAM_TYPE_INT32, Params
from sim.state import make_state

M_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
F_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def _matrix(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()  # scipy is xyzw: an independent check


def test_positions_and_velocities_go_east_north_up_to_north_east_down_and_back() -> None:
    v = np.array([1.0, 2.0, 3.0])  # 1 m east, 2 m north, 3 m up
    assert frames.enu_to_ned(v).tolist() == [2.0, 1.0, -3.0]
    assert frames.ned_to_enu(frames.enu_to_ned(v)).tolist() == v.tolist()
    assert frames.flu_to_frd(np.array([0.1, 0.2, 0.3])).tolist() == [0.1, -0.2, -0.3]


@pytest.mark.parametrize(("yaw_enu_deg", "yaw_ned_deg"), [(0.0, 90.0), (90.0, 0.0), (180.0, -90.0), (45.0, 45.0)])
def test_a_heading_in_the_model_is_the_compass_heading_in_mavlink(yaw_enu_deg: float, yaw_ned_deg: float) -> None:
    q = make_state(yaw_rad=math.radians(yaw_enu_deg))[6:10]  # the model's own attitude at that heading
    roll, pitch, yaw = frames.euler_zyx(frames.quat_enu_to_ned(q))
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert math.degrees(yaw) == pytest.approx(yaw_ned_deg, abs=1e-9)


def test_any_attitude_turns_a_body_vector_the_same_way_in_both_frames() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v_frd = rng.normal(size=3)
        expect_ned = M_ENU_TO_NED @ _matrix(q) @ F_FRD_TO_FLU @ v_frd
        q_ned = frames.quat_enu_to_ned(q)
        assert q_ned[0] >= 0.0
        assert np.allclose(_matrix(q_ned) @ v_frd, expect_ned, atol=1e-12)


def test_euler_angles_match_scipy_in_the_aerospace_order() -> None:
    rng = np.random.default_rng(4)
    for _ in range(100):
        roll, pitch, yaw = rng.uniform(-1.2, 1.2, size=3)
        x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        assert frames.euler_zyx(np.array([w, x, y, z])) == pytest.approx((roll, pitch, yaw), abs=1e-9)


def test_latitude_and_longitude_move_with_north_and_east() -> None:
    home = (47.0, 8.0, 500.0)
    lat, lon, alt = frames.ned_to_geodetic(np.array([111.32, 0.0, -10.0]), home)
    assert lat - 47.0 == pytest.approx(111.32 / 6378137.0 * 180 / math.pi)
    assert lon == 8.0 and alt == 510.0
    _, lon, _ = frames.ned_to_geodetic(np.array([0.0, 100.0, 0.0]), home)
    assert (lon - 8.0) * math.pi / 180 * 6378137.0 * math.cos(math.radians(47.0)) == pytest.approx(100.0)
    assert frames.parse_home("47.1,8.2,400") == (47.1, 8.2, 400.0)
    with pytest.raises(ValueError):
        frames.parse_home("95,8,0")


def test_px4_custom_modes_carry_the_main_mode_in_bits_16_to_23_and_the_sub_mode_above() -> None:
    assert modes.custom_mode_of(Phase.POSITION, "px4") == 196608
    assert modes.custom_mode_of(Phase.OFFBOARD, "px4") == 393216
    assert modes.custom_mode_of(Phase.HOLD, "px4") == 50593792
    assert modes.custom_mode_of(Phase.TAKEOFF, "px4") == 33816576
    assert modes.custom_mode_of(Phase.LAND, "px4") == 100925440
    assert modes.custom_mode_of(Phase.RETURN, "px4") == 84148224
    for phase in (Phase.POSITION, Phase.OFFBOARD, Phase.HOLD, Phase.TAKEOFF, Phase.LAND, Phase.RETURN):
        assert modes.phase_of("px4", *modes.px4_split(modes.custom_mode_of(phase, "px4"))) is phase
    assert modes.phase_of("px4", 9, 0) is None


def test_ardupilot_copter_modes_are_their_numbers() -> None:
    assert [modes.custom_mode_of(p, "ardupilot") for p in (Phase.STABILIZE, Phase.OFFBOARD, Phase.HOLD)] == [0, 4, 5]
    assert [modes.custom_mode_of(p, "ardupilot") for p in (Phase.RETURN, Phase.LAND, Phase.TAKEOFF)] == [6, 9, 4]
    assert modes.phase_of("ardupilot", 4) is Phase.OFFBOARD
    assert modes.phase_of("ardupilot", 2) is None


def test_px4_integers_travel_bytewise_and_ardupilot_ones_as_floats() -> None:
    px4 = Params("px4", loss_action="land")
    p = px4.find("COM_OBL_RC_ACT")
    raw, kind = px4.wire_value(p)
    assert kind == MAV_PARAM_TYPE_INT32 and raw != 4.0  # the int's four bytes, read as a float
    assert px4.from_wire(raw, kind) == 4.0
    px4.set("COM_OBL_RC_ACT", px4.wire_value(px4.find("COM_OBL_RC_ACT"))[0], kind)
    assert px4.get("loss_action") == 4
    apm = Params("ardupilot")
    assert apm.wire_value(apm.find("RTL_ALT")) == (1000.0, MAV_PARAM_TYPE_INT32)
    assert apm.get("return_alt_m") == pytest.approx(10.0)


def test_the_proof_of_life_wants_more_than_2_hz_for_more_than_a_second() -> None:
    s = SetpointStream()
    assert not s.proven(0.0)
    for k in range(12):  # 10 Hz for 1.1 s
        s.add(k * 0.1, np.zeros(3), None)
    assert s.proven(1.15)
    assert not s.proven(1.7)  # the last one is more than 0.5 s old
    s = SetpointStream()
    for t in (0.0, 0.6, 1.2, 1.8):  # 1.67 Hz: each one starts the stream again
        s.add(t, np.zeros(3), None)
    assert not s.proven(1.8)


def test_px4_refuses_offboard_before_the_proof_and_leaves_it_when_setpoints_stop() -> None:
    f = Flight("px4", Params("px4"))
    assert f.set_phase(0.0, Phase.OFFBOARD) == modes.TEMPORARILY_REJECTED
    t = last = 0.0
    while t < 1.2:
        f.setpoint(t, np.array([0.0, 0.0, -1.0]), None)
        f.step(t)
        last, t = t, t + 0.02
    assert f.set_phase(t, Phase.OFFBOARD) == modes.ACCEPTED
    while f.phase is Phase.OFFBOARD and t < 3.0:
        t += 0.02
        f.step(t)
    assert f.phase is Phase.HOLD
    assert 1.0 < t - last <= 1.0 + 0.021


def test_arming_is_refused_with_the_reason_when_not_ready() -> None:
    f = Flight("px4", Params("px4"), not_ready="gyro not calibrated")
    assert f.arm(0.0, True) == modes.TEMPORARILY_REJECTED
    assert not f.armed and f.notices[-1][1] == "Preflight Fail: gyro not calibrated"
    g = Flight("px4", Params("px4"))
    g.params.find("SIM_NOT_READY").value = 1  # the parameter a ground station can set
    assert g.arm(0.0, True) == modes.TEMPORARILY_REJECTED
    g.params.find("SIM_NOT_READY").value = 0
    assert g.arm(0.0, True) == modes.ACCEPTED


def test_without_pymavlink_the_stand_in_names_the_extra_to_install() -> None:
    code = (
        "import sys\nsys.modules['pymavlink'] = None  # as if it were not installed\n"
        "from swarm.cli import main\nsys.exit(main(['sitl', '--port', '0']))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "pip install 'zenoh-swarm[mavlink]'" in done.stderr
