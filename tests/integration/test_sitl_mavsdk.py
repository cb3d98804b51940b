"""`swarm sitl` behaves as an autopilot to MAVSDK: a real subprocess, MAVSDK 4.1 as the ground station, on loopback.

Each test starts `swarm sitl` in its own process group on free UDP ports of 127.0.0.1, waits for its
line, and stops it with SIGTERM (or SIGINT) at the end, asserting exit code 0; the group is killed by
its pid if it does not exit. MAVSDK listens (`udpin://`) on the port the stand-in sends to. Where
MAVSDK cannot do what a test needs (stop a setpoint stream without changing mode; ArduPilot's
GUIDED), a small pymavlink ground station talks to the stand-in's own port. mavsdk and pymavlink
are in the dev extra: a missing one fails these tests, it does not skip them.
"""

from __future__ import annotations

import asyncio
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.offboard import OffboardError, OffboardResult, PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode
from pymavlink.dialects.v20 import ardupilotmega as ml

from swarm.bus.zenoh_config import free_udp_port
from swarm.run.process_groups import signal_group, wait_or_kill

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]
HOME = (47.397742, 8.545594, 488.0)




class Sitl:
    """One `swarm sitl` process: the port it sends to (MAVSDK's), the port it listens on, its output."""

    def __init__(self, *options: str) -> None:
        self.gcs_port, self.own_port = free_udp_port(), free_udp_port()
        cmd = [sys.executable, "-m", "swarm.cli", "sitl", "--port", str(self.gcs_port)]
        cmd += ["--listen-port", str(self.own_port), *options]
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True,
        )  # fmt: skip
        self.line = self._first_line(timeout_s=20.0)

    def _first_line(self, timeout_s: float) -> str:
        got: list[str] = []
        reader = threading.Thread(target=lambda: got.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout_s)
        assert got and got[0], f"swarm sitl printed nothing in {timeout_s} s (exit {self.proc.poll()})"
        return got[0]

    def stop(self, sig: int = signal.SIGTERM) -> int:
        signal_group(self.proc, sig)
        killed = wait_or_kill(self.proc, 5.0)
        assert not killed, "swarm sitl did not exit within 5 s of the signal"
        return self.proc.returncode


@pytest.fixture
def sitl() -> Iterator[Any]:
    """Start stand-ins with the given options; each is stopped at the end, and must exit 0."""
    started: list[Sitl] = []

    def start(*options: str) -> Sitl:
        started.append(Sitl(*options))
        return started[-1]

    try:
        yield start
    finally:
        codes = [(s.stop() if s.proc.poll() is None else s.proc.returncode) for s in started]
        for s in started:
            s.proc.stdout.close()
            s.proc.stderr.close()
        assert codes == [0] * len(started), f"swarm sitl exit codes {codes}"


async def wait_for(probe: Any, timeout_s: float, what: str, period_s: float = 0.05) -> Any:
    """Await `probe()` until it returns something truthy; fail naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = await probe()
        if last:
            return last
        await asyncio.sleep(period_s)
    raise AssertionError(f"{what}: not within {timeout_s} s (last: {last!r})")


class Ground:
    """MAVSDK connected to one stand-in: its system and the telemetry, action and offboard plugins."""

    def __init__(self, sdk: Mavsdk, system: Any) -> None:
        self.sdk, self.system = sdk, system
        self.tel, self.act, self.off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

    async def mode_is(self, mode: Any) -> bool:
        return await self.tel.flight_mode() == mode


async def connect(port: int, body: Any) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        g = Ground(sdk, system)
        await wait_for(lambda: _armable(g), 10.0, "health all ok and armable")
        await body(g)


async def _armable(g: Ground) -> bool:
    h = await g.tel.health()
    return all(
        (h.is_gyrometer_calibration_ok, h.is_accelerometer_calibration_ok, h.is_magnetometer_calibration_ok)
        + (h.is_local_position_ok, h.is_global_position_ok, h.is_home_position_ok, h.is_armable)
    )


async def arm_and_take_off(g: Ground) -> None:
    await g.act.arm()
    await wait_for(g.tel.armed, 3.0, "armed")
    await g.act.takeoff()
    await wait_for(lambda: _altitude_above(g, 2.3), 10.0, "at the takeoff altitude (2.5 m)")
    await wait_for(lambda: g.mode_is(FlightMode.HOLD), 5.0, "Hold after the takeoff")


async def _altitude_above(g: Ground, alt_m: float) -> bool:
    return (await g.tel.position()).relative_altitude_m > alt_m


def run(coro: Any, timeout_s: float = 45.0) -> None:
    asyncio.run(asyncio.wait_for(coro, timeout_s))


# -- PX4 through MAVSDK ------------------------------------------------------------------------
def test_px4_flies_a_whole_mission_through_mavsdk(sitl: Any) -> None:
    s = sitl("--sysid", "7")
    assert f"listening on udp 127.0.0.1:{s.own_port}" in s.line and f"sending to 127.0.0.1:{s.gcs_port}" in s.line

    async def body(g: Ground) -> None:
        assert await g.system.get_system_id() == 7
        pos = await g.tel.position()
        assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx(HOME[:2], abs=1e-7)
        assert pos.absolute_altitude_m == pytest.approx(HOME[2], abs=0.01) and abs(pos.relative_altitude_m) < 0.01
        battery = await g.tel.battery()
        assert battery.remaining_percent == pytest.approx(100.0, abs=1.0) and 12.0 < battery.voltage_v < 12.7
        param = ParamAsync(g.system)
        assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        await param.set_param_float("MPC_LAND_SPEED", 1.5)  # a quicker landing, through PARAM_SET
        assert await param.get_param_float("MPC_LAND_SPEED") == pytest.approx(1.5)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 5  # an integer, bytewise as PX4 sends it
        await arm_and_take_off(g)
        await g.off.set_position_ned(PositionNedYaw(5.0, -3.0, -4.0, 0.0))  # MAVSDK streams it at 20 Hz
        await asyncio.sleep(1.2)  # PX4's rule: the stream must have run for over a second
        await g.off.start()
        await wait_for(lambda: g.mode_is(FlightMode.OFFBOARD), 3.0, "Offboard")
        await wait_for(lambda: _near(g, (5.0, -3.0, -4.0), 0.15), 15.0, "at the setpoint N 5, E -3, D -4")
        assert (await g.tel.battery()).remaining_percent < 100.0  # it drains with the thrust
        await g.act.land()
        await wait_for(lambda: g.mode_is(FlightMode.LAND), 3.0, "Land")
        await wait_for(lambda: _on_ground(g), 20.0, "landed")
        await g.act.disarm()
        await wait_for(lambda: _not(g.tel.armed), 3.0, "disarmed")

    run(connect(s.gcs_port, body))


async def _near(g: Ground, ned: tuple[float, float, float], tol_m: float) -> bool:
    p = (await g.tel.position_velocity_ned()).position
    return max(abs(p.north_m - ned[0]), abs(p.east_m - ned[1]), abs(p.down_m - ned[2])) < tol_m


async def _on_ground(g: Ground) -> bool:
    return not await g.tel.in_air()


async def _not(probe: Any) -> bool:
    return not await probe()


def test_px4_refuses_to_arm_when_not_ready_and_says_why(sitl: Any) -> None:
    s = sitl("--not-ready", "gyro not calibrated")

    async def body_unready(g: Ground) -> None:
        texts: list[str] = []

        async def listen() -> None:
            async for st in g.tel.subscribe_status_text():
                texts.append(st.text)

        task = asyncio.create_task(listen())
        await asyncio.sleep(0.1)  # the subscription is in place before the command
        with pytest.raises(ActionError) as err:
            await g.act.arm()
        assert err.value.result == ActionResult.COMMAND_DENIED
        await wait_for(lambda: _said(texts, "Preflight Fail: gyro not calibrated"), 3.0, "the reason, as STATUSTEXT")
        assert not await g.tel.armed()
        task.cancel()

    async def connect_unready() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{s.gcs_port}")
            g = Ground(sdk, await sdk.first_autopilot(timeout_s=10.0))
            await wait_for(lambda: _health_seen(g), 5.0, "health reported")
            assert not (await g.tel.health()).is_armable
            await body_unready(g)

    run(connect_unready())


async def _health_seen(g: Ground) -> bool:
    return (await g.tel.health()).is_gyrometer_calibration_ok


async def _said(texts: list[str], text: str) -> bool:
    return text in texts


def test_px4_refuses_offboard_without_a_setpoint_stream(sitl: Any) -> None:
    s = sitl()

    async def body(g: Ground) -> None:
        await arm_and_take_off(g)
        await g.off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.5, 0.0))
        with pytest.raises(OffboardError) as err:  # the stream began a moment ago: no proof of life yet
            await g.off.start()
        assert err.value.result == OffboardResult.COMMAND_DENIED
        assert await g.mode_is(FlightMode.HOLD)

    run(connect(s.gcs_port, body))
    ground = PymavlinkGround(s.own_port)  # and a bare DO_SET_MODE, no setpoint ever sent
    try:
        result = ground.command(ml.MAV_CMD_DO_SET_MODE, 1, 6, 0)  # custom mode, PX4 main mode 6 (Offboard)
        assert result == ml.MAV_RESULT_TEMPORARILY_REJECTED
    finally:
        ground.close()


# -- a bare pymavlink ground station -----------------------------------------------------------
class PymavlinkGround:
    """A ground station of a few lines: it sends first to the stand-in's own port and is answered there."""

    SYSID = 254  # not MAVSDK's 245, so each sees its own acknowledgements

    def __init__(self, port: int, target: int = 1) -> None:
        self.addr, self.target = ("127.0.0.1", port), target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = ml.MAVLink(self, srcSystem=self.SYSID, srcComponent=190)
        self.parser = ml.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # be heard: the stand-in answers

    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.addr)

    def wait(self, kind: str, cond: Any = lambda m: True, timeout_s: float = 5.0) -> Any:
        """The next message of `kind` that satisfies `cond`, received within `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for m in self.parser.parse_buffer(data) or ():
                if m.get_type() == kind and cond(m):
                    return m
        raise AssertionError(f"no {kind} as wanted within {timeout_s} s")

    def drain(self) -> None:
        """Drop what queued up unread: a full receive buffer would drop the answer to come."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65535)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def command(self, cmd: int, *params: float) -> int:
        self.drain()
        p = [*params, *[0.0] * (7 - len(params))]
        self.mav.command_long_send(self.target, 1, cmd, 0, *p)
        ok = lambda m: m.command == cmd and m.target_system == self.SYSID  # noqa: E731
        return self.wait("COMMAND_ACK", ok).result

    def position_target(self, north: float, east: float, down: float) -> None:
        mask = 0b0000_1111_1111_1000  # position only: ignore velocity, acceleration, yaw, yaw rate
        self.mav.set_position_target_local_ned_send(
            0, self.target, 1, ml.MAV_FRAME_LOCAL_NED, mask, north, east, down, *[0] * 8
        )

    def close(self) -> None:
        self.sock.close()


class Streamer:
    """Setpoints at 20 Hz from a thread until `stop`; remembers when the last one went."""

    def __init__(self, ground: PymavlinkGround, ned: tuple[float, float, float]) -> None:
        self.ground, self.ned, self.last_s = ground, ned, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.ground.position_target(*self.ned)
            self.last_s = time.monotonic()

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(2.0)
        return self.last_s


@pytest.mark.parametrize(("action", "mode"), [("hold", FlightMode.HOLD), ("land", FlightMode.LAND)])
def test_px4_leaves_offboard_within_com_of_loss_t_when_setpoints_stop(sitl: Any, action: str, mode: Any) -> None:
    s = sitl("--loss-action", action)
    ground = PymavlinkGround(s.own_port)

    async def body(g: Ground) -> None:
        await arm_and_take_off(g)
        streamer = Streamer(ground, (1.0, 1.0, -2.5))
        try:
            await asyncio.sleep(1.2)  # PX4's proof of life
            assert ground.command(ml.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ml.MAV_RESULT_ACCEPTED
            await wait_for(lambda: g.mode_is(FlightMode.OFFBOARD), 3.0, "Offboard")
            await asyncio.sleep(0.5)
        finally:
            last = streamer.stop()
        seen = await wait_for(lambda: _mode_time(g, mode), 3.0, f"{mode} after the setpoints stopped", 0.01)
        assert 1.0 - 0.05 < seen - last < 1.0 + 0.1, f"left offboard {seen - last:.3f} s after the last setpoint"

    try:
        run(connect(s.gcs_port, body))
    finally:
        ground.close()


async def _mode_time(g: Ground, mode: Any) -> float | None:
    return time.monotonic() if await g.tel.flight_mode() == mode else None


# -- ArduPilot GUIDED ----------------------------------------------------------------------------
def test_ardupilot_arms_takes_off_in_guided_and_flies_to_a_setpoint(sitl: Any) -> None:
    s = sitl("--autopilot", "ardupilot", "--sysid", "3")
    ground = PymavlinkGround(s.own_port, target=3)
    try:
        hb = ground.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 3)
        assert (hb.autopilot, hb.type, hb.custom_mode) == (ml.MAV_AUTOPILOT_ARDUPILOTMEGA, ml.MAV_TYPE_QUADROTOR, 0)
        assert ground.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ml.MAV_RESULT_DENIED  # disarmed
        assert ground.command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == ml.MAV_RESULT_ACCEPTED  # GUIDED
        ground.wait("HEARTBEAT", lambda m: m.custom_mode == 4)
        assert ground.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED
        ground.wait("HEARTBEAT", lambda m: m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
        assert ground.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ml.MAV_RESULT_ACCEPTED
        ground.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.85, timeout_s=10.0)
        ground.position_target(4.0, 2.0, -3.0)  # one target, no stream: GUIDED needs no proof of life
        near = lambda m: abs(m.x - 4.0) < 0.15 and abs(m.y - 2.0) < 0.15 and abs(m.z + 3.0) < 0.15  # noqa: E731
        ground.wait("LOCAL_POSITION_NED", near, timeout_s=10.0)
        assert ground.wait("HEARTBEAT").custom_mode == 4  # still GUIDED
    finally:
        ground.close()


def test_sitl_ends_cleanly_on_sigint(sitl: Any) -> None:
    s = sitl()
    PymavlinkGround(s.own_port).close()
    assert s.stop(signal.SIGINT) == 0
