"""An agent flies `swarm sitl` over a serial line: `--vehicle mavlink:serial:///dev/pts/N:BAUD`, no hardware.

A pseudo-terminal pair stands for the wire between a companion computer and the autopilot's TELEM
port: the agent (a process of the test fleet) opens the pty's slave end as its serial device with
pyserial, and a thread of the test (`SerialWire`) carries the bytes between the master end and the
stand-in's UDP ports: what the stand-in sends to its ground-station port is written to the line, and
what comes off the line is sent to the stand-in's own port. Bytes on a line arrive in whatever
pieces the reads return, not datagrams, so frames split across reads are the normal case here. A
pymavlink ground station on the stand-in's own port (`Watch`) reports what the autopilot does.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import tty
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from agents.vehicles.frames import VehicleFrame
from swarm.bus.zenoh_config import free_port, free_udp_port
from swarm.testing import SwarmFleet
from tests.integration.test_mavlink_agent import Watch

pytestmark = [pytest.mark.integration]
ORIGIN = (2.0, 1.0, 0.0)
BAUD = 921600  # PX4's TELEM2 to a companion (SER_TEL2_BAUD); a pty takes any rate


class SerialWire:
    """A pty pair, the slave for the agent, the master bridged by a thread to a stand-in's UDP ports."""

    def __init__(self, gcs_port: int, standin_port: int) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # a line, not a terminal: no echo, no newline translation, before anyone opens it
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", gcs_port))  # where the stand-in sends
        self.standin = ("127.0.0.1", standin_port)
        self.to_line = self.from_line = 0  # bytes carried each way
        self.reads_from_line = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="serial-wire", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock, self.master], [], [], 0.05)
            if self.sock in ready:
                data = self.sock.recv(65535)
                try:
                    self.to_line += os.write(self.master, data)
                except BlockingIOError:  # nobody reading the line: its buffer is full, the bytes are lost
                    pass
            if self.master in ready:
                try:
                    data = os.read(self.master, 4096)
                except (BlockingIOError, OSError):  # OSError (EIO): no one holds the line open at the moment
                    continue
                self.from_line += len(data)
                self.reads_from_line += 1
                self.sock.sendto(data, self.standin)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def wired(swarm_fleet: Callable[..., SwarmFleet]) -> Iterator[tuple[SwarmFleet, SerialWire, Watch]]:
    import sys

    fleet = swarm_fleet(0)
    gcs, own = free_udp_port(), free_udp_port()
    wire = SerialWire(gcs, own)
    fleet.spawn("sitl-1", [sys.executable, "-m", "swarm.cli", "sitl", "--sysid", "1", "--port", str(gcs),
                           "--listen-port", str(own)])  # fmt: skip
    watch = Watch(own)
    try:
        fleet.wait_until(lambda: watch.mode is not None, 20.0, "the stand-in's first HEARTBEAT")
        yield fleet, wire, watch
    finally:
        watch.close()
        wire.close()


@pytest.mark.timeout(120)
def test_an_agent_flies_the_stand_in_over_a_serial_line(wired: tuple[SwarmFleet, SerialWire, Watch]) -> None:
    fleet, wire, watch = wired
    args = ["--vehicle", f"mavlink:serial://{wire.device}:{BAUD}", "--vehicle-sysid", "1",
            "--vehicle-origin", ",".join(map(str, ORIGIN))]  # fmt: skip
    fleet.start("uav0", ORIGIN[0], ORIGIN[1], args)
    st = fleet.states()["uav0"]
    assert math.dist(st.pos_m[:2], ORIGIN[:2]) < 0.1 and st.health.vehicle_link == "ok"
    fleet.wait_until(lambda: watch.mode == "offboard", 20.0, "the autopilot in Offboard, commanded over the line")
    target = (4.0, -1.0)
    fleet.client.set_target(*target, radius_m=0.0, agent="uav0")
    fleet.wait_arrived(["uav0"], tol_m=0.1, timeout_s=30.0)
    st = fleet.states()["uav0"]
    assert math.dist(st.pos_m, (*target, 1.0)) <= 0.1, st.pos_m
    want_ned = VehicleFrame(ORIGIN, 0.0).ned_point(np.array([*target, 1.0]))
    assert watch.pos_ned is not None and np.linalg.norm(watch.pos_ned - want_ned) <= 0.1, (watch.pos_ned, want_ned)
    assert wire.to_line > 10_000 and wire.from_line > 1_000, (wire.to_line, wire.from_line)  # it all went by the line
    print(f"serial line: {wire.to_line} bytes to the agent, {wire.from_line} from it in {wire.reads_from_line} reads")


@pytest.mark.timeout(60)
def test_a_serial_link_that_cannot_be_opened_names_the_device_and_the_reason(tmp_path: object) -> None:
    import subprocess
    import sys

    code = "from agents.live.entry import main; import sys; sys.exit(main(sys.argv[1:]))"
    for vehicle, why in (("mavlink:serial:///dev/nonexistent-tty:57600", "No such file or directory"),
                         ("mavlink:serial:///dev/null:57600", "Inappropriate ioctl")):  # fmt: skip
        done = subprocess.run([sys.executable, "-c", code, "--id", "a", "--vehicle", vehicle, "--listen",
                               f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=50)  # fmt: skip
        assert done.returncode == 1, done.stderr[-2000:]
        assert f"cannot open {vehicle}" in done.stderr and why in done.stderr, done.stderr[-2000:]
        assert "Traceback" not in done.stderr, done.stderr[-2000:]
