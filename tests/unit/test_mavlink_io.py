"""The agent's own MAVLink bytes (agents/vehicles/mavlink_io.py) against pymavlink's: setpoints out, frames in."""

from __future__ import annotations

import os
import random

import pytest

os.environ.setdefault("MAVLINK20", "1")
ml = pytest.importorskip("pymavlink.dialects.v20.ardupilotmega")

from agents.vehicles.frames import VehicleFrame  # noqa: E402
from agents.vehicles.mavlink_io import FrameReader, setpoint_frame  # noqa: E402
from agents.vehicles.mavlink_link import SETPOINT_CRC_EXTRA, WANTED  # noqa: E402


class _Sink:
    def __init__(self) -> None:
        self.out: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.out.append(bytes(buf))


def test_a_setpoint_frame_is_byte_for_byte_pymavlinks() -> None:
    sink = _Sink()
    mav = ml.MAVLink(sink, srcSystem=7, srcComponent=191)
    rng = random.Random(4)
    cases = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))]  # all zeros: the payload's trailing zeros dropped down to one byte
    cases += [(tuple(rng.uniform(-50, 50) for _ in range(3)), tuple(rng.uniform(-5, 5) for _ in range(3)))
              for _ in range(40)]  # fmt: skip
    for k, (pos, vel) in enumerate(cases):
        seq, boot_ms, mask = mav.seq, 1000 * k + 7, 64 | 128 | 256 | 1024 | 2048
        mav.set_position_target_local_ned_send(boot_ms, 7, 1, ml.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, 0.0, 0.0, 0.0,
                                               0.0, 0.0)  # fmt: skip
        ours = setpoint_frame(seq, 7, 191, SETPOINT_CRC_EXTRA, boot_ms, (7, 1), ml.MAV_FRAME_LOCAL_NED, mask, pos, vel)
        assert ours == sink.out[-1], k
        back = ml.MAVLink(None).decode(bytearray(ours))  # and pymavlink reads it back, CRC checked
        assert back.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and back.target_system == 7
    f = VehicleFrame((1.0, 2.0, 0.5), 30.0)
    p_ned, v_ned = f.ned_setpoint((4.0, -1.0, 2.0), (0.5, 0.25, -0.1))
    assert p_ned == pytest.approx(tuple(f.ned_point((4.0, -1.0, 2.0))))
    assert v_ned == pytest.approx(tuple(f.ned_vector((0.5, 0.25, -0.1))))


def test_a_serial_stream_cut_anywhere_gives_every_frame_once_and_skips_the_others() -> None:
    sink = _Sink()
    ap = ml.MAVLink(sink, srcSystem=3, srcComponent=1)
    other = ml.MAVLink(sink, srcSystem=4, srcComponent=1)  # another vehicle on the same line: skipped
    for k in range(30):
        ap.local_position_ned_send(k, float(k), 2.0, -1.0, 0.1, 0.0, 0.0)
        other.local_position_ned_send(k, 99.0, 99.0, 99.0, 0.0, 0.0, 0.0)
        ap.attitude_send(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)  # not read by the vehicle: skipped on its header
        ap.heartbeat_send(2, 12, 1, 393216, 4)
    stream = b"\x00\x55noise" + b"".join(sink.out)  # a line opened mid-traffic starts with junk
    rng = random.Random(9)
    for _trial in range(20):
        reader = FrameReader(ml.MAVLink(None), 3, 1, WANTED, stream=True)
        got = []
        i = 0
        while i < len(stream):
            n = rng.randint(1, 90)
            got += reader.feed(stream[i : i + n])
            i += n
        positions = [v for mid, v in got if mid == 32]
        assert [p[1] for p in positions] == [float(k) for k in range(30)]
        assert sum(mid == 0 for mid, _ in got) == 30 and reader.bad == 0
        assert reader.skipped == 60


def test_the_agents_tick_polls_the_link_only_when_the_links_thread_is_late() -> None:
    import math
    import socket
    import time

    from agents.vehicles.mavlink_link import MavlinkLink

    link = MavlinkLink("udpin:127.0.0.1:0", 57600, 1, 191)
    link._stop.set()  # the link's own thread stopped, as on a host too busy to run it: only these polls read
    link._rx.join(1.0)
    sink = _Sink()
    ap = ml.MAVLink(sink, srcSystem=1, srcComponent=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send_and_poll(x: float, unless_within_s: float) -> float:
        ap.local_position_ned_send(10, x, 0.0, -1.0, 0.0, 0.0, 0.0)
        tx.sendto(sink.out[-1], link.port.sock.getsockname())
        deadline = time.monotonic() + 2.0
        while True:
            link.poll(unless_within_s)
            if link.tel.pos_ned[0] == x or time.monotonic() > deadline:
                return float(link.tel.pos_ned[0])
            time.sleep(0.01)

    try:
        assert send_and_poll(1.0, 0.0) == 1.0 and not math.isnan(link.tel.pos_at)
        assert send_and_poll(2.0, 60.0) == 1.0  # the port was polled within 60 s: the tick leaves it
        link.polled_at = -math.inf  # ... and now it was not
        assert send_and_poll(3.0, 60.0) == 3.0  # both waiting datagrams taken, the newest kept
    finally:
        tx.close()
        link.port.close()
