"""The bytes of one MAVLink link: a UDP port or a serial line, and a reader that decodes only what the vehicle reads.

pymavlink's connection decodes every message it receives into an object, byte by byte in Python;
at the two hundred messages a second an autopilot sends, that was the largest part of a MAVLink
agent's CPU. Here a datagram (or what a serial read returns) is cut into frames by their headers; a
frame from another system or component, or of a message the vehicle does not read (`WANTED`), is
skipped on its header alone, before its CRC. The others are checked (CRC-16/MCRF4XX with the
message's CRC extra; pymavlink's, in C by fastcrc when it is installed) and decoded:
LOCAL_POSITION_NED, ATTITUDE_QUATERNION and GLOBAL_POSITION_INT (those that come at tens of hertz)
straight into tuples of numbers, the rarer ones (HEARTBEAT, COMMAND_ACK, STATUSTEXT, ...) by
pymavlink's own `decode`. pymavlink still encodes what the vehicle sends, but for its 30 Hz
SET_POSITION_TARGET_LOCAL_NED, which `setpoint_frame` packs with one precomputed struct.

A port is read without waiting (`drain`: whatever has come): the link's own thread drains it on its
setpoint clock and the agent's loop before it reads the telemetry, so no thread wakes for a datagram.

A UDP port in (`udpin:HOST:PORT`) listens there and answers whoever sent to it last, as pymavlink's
does; out (`udpout:HOST:PORT`) sends there from a port of its own and hears the answers on it. A
serial port needs pyserial.
"""

from __future__ import annotations

import socket
import struct
from typing import Any

from pymavlink.generator import mavcrc

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
SIGNED = 0x01  # MAVLink 2 incompat flag: a 13-byte signature follows the CRC
LOCAL_POSITION_NED, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT = 32, 31, 33
_POSITION = struct.Struct("<Iffffff")  # time_boot_ms, x, y, z, vx, vy, vz
_ATTITUDE = struct.Struct("<Ifffffff")  # time_boot_ms, q1..q4, rollspeed, pitchspeed, yawspeed (no extension)
_GLOBAL = struct.Struct("<IiiiihhhH")  # time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg
_FAST = {LOCAL_POSITION_NED: _POSITION, ATTITUDE_QUATERNION: _ATTITUDE, GLOBAL_POSITION_INT: _GLOBAL}
SET_POSITION_TARGET_LOCAL_NED = 84
# time_boot_ms, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate, type_mask, target system, component, frame
_SETPOINT = struct.Struct("<I11fHBBB")
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)
MAX_DRAIN = 64  # datagrams (or serial reads) taken per drain at most, so a flood cannot hold a reader
_crc_c = mavcrc.mcrf4xx  # fastcrc's CRC-16/MCRF4XX, or None


def crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX of `data` (MAVLink's checksum), from 0xFFFF."""
    if _crc_c is not None:
        return int(_crc_c(data, 0xFFFF))
    return int(mavcrc.x25crc_slow(data).crc)


class FrameReader:
    """Cuts bytes into MAVLink frames and decodes those of (`sysid`, `compid`) whose message id is in `wanted`."""

    def __init__(self, mav: Any, sysid: int, compid: int, wanted: frozenset[int], *, stream: bool) -> None:
        """`mav`: a pymavlink `MAVLink` (its dialect's message map and `decode`); `stream`: bytes may split frames.

        A datagram holds whole frames, so without `stream` what is left of one at its end is dropped; a
        serial line's bytes are kept until the rest of the frame comes.
        """
        self.mav, self.sysid, self.compid, self.wanted, self.stream = mav, sysid, compid, wanted, stream
        self.extras = {i: t.crc_extra for i, t in mav_map(mav).items() if i in wanted}
        self.skipped = 0  # frames not for the vehicle, or of messages it does not read
        self.bad = 0  # frames whose CRC did not match (or that pymavlink could not decode)
        self._buf = b""

    def feed(self, data: bytes) -> list[tuple[int, Any]]:
        """(message id, values) of each wanted frame in `data`: a tuple for the fast ones, else a message."""
        buf = self._buf + data if self._buf else data
        out: list[tuple[int, Any]] = []
        i, n = 0, len(buf)
        while i < n:
            b0 = buf[i]
            if b0 == MAGIC_V2:
                if i + 10 > n:
                    break
                mlen, sysid, compid = buf[i + 1], buf[i + 5], buf[i + 6]
                msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
                head = 10
                end = i + head + mlen + 2 + (13 if buf[i + 2] & SIGNED else 0)
            elif b0 == MAGIC_V1:
                if i + 6 > n:
                    break
                mlen, sysid, compid, msgid = buf[i + 1], buf[i + 3], buf[i + 4], buf[i + 5]
                head = 6
                end = i + head + mlen + 2
            else:  # not a frame's start: look for the next one
                nxt = min((k for k in (buf.find(b"\xfd", i + 1), buf.find(b"\xfe", i + 1)) if k >= 0), default=n)
                i = nxt
                continue
            if end > n:
                break
            if sysid != self.sysid or compid != self.compid or msgid not in self.wanted:
                self.skipped += 1
                i = end
                continue
            crc_at = i + head + mlen
            extra = self.extras.get(msgid)
            if extra is None or crc16(buf[i + 1 : crc_at] + bytes((extra,))) != (buf[crc_at] | buf[crc_at + 1] << 8):
                self.bad += 1
                i += 1  # a false start, or a damaged frame: look again from the next byte
                continue
            fast = _FAST.get(msgid)
            if fast is not None:
                payload = buf[i + head : crc_at]
                if len(payload) < fast.size:
                    payload += bytes(fast.size - len(payload))  # MAVLink 2 drops trailing zeros
                out.append((msgid, fast.unpack_from(payload)))
            else:
                try:
                    out.append((msgid, self.mav.decode(bytearray(buf[i:end]))))
                except Exception:  # pymavlink's MAVError, struct.error: a frame we cannot read
                    self.bad += 1
            i = end
        self._buf = buf[i:] if self.stream and i < n else b""
        return out


def setpoint_frame(
    seq: int, sysid: int, compid: int, crc_extra: int, boot_ms: int, target: tuple[int, int], frame: int,
    type_mask: int, pos: tuple[float, float, float], vel: tuple[float, float, float],
) -> bytes:
    """One unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED frame, byte for byte what pymavlink's encoder makes.

    Acceleration, yaw and yaw rate are zero; `crc_extra` is the message's (pymavlink's class has it).
    """
    payload = _SETPOINT.pack(boot_ms, *pos, *vel, 0.0, 0.0, 0.0, 0.0, 0.0, type_mask, target[0], target[1], frame)
    payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 drops trailing zeros (one byte at least)
    msgid = SET_POSITION_TARGET_LOCAL_NED
    head = _HEADER_V2.pack(MAGIC_V2, len(payload), 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    body = head + payload
    return body + struct.pack("<H", crc16(body[1:] + bytes((crc_extra,))))


def mav_map(mav: Any) -> dict[int, Any]:
    """The message classes of `mav`'s dialect, by message id."""
    import sys

    return dict(sys.modules[type(mav).__module__].mavlink_map)


class UdpPort:
    """A UDP socket: `udpin:HOST:PORT` (listen there, answer the last sender) or `udpout:HOST:PORT` (send there)."""

    def __init__(self, device: str) -> None:
        """Open it; OSError when the address cannot be bound, ValueError for another form."""
        way, host, port = device.split(":")
        if way not in ("udpin", "udpout"):
            raise ValueError(f"not a UDP link: {device!r}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dest: tuple[str, int] | None = None
        if way == "udpin":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, int(port)))
        else:
            self.dest = (socket.gethostbyname(host), int(port))  # our own port: the first send picks it
        self.fixed = self.dest is not None
        self.sock.setblocking(False)

    def write(self, buf: bytes) -> None:
        """Send one encoded message (nothing before a listening port has heard anyone)."""
        if self.dest is not None:
            try:
                self.sock.sendto(buf, self.dest)
            except OSError:  # nobody there (ICMP refused), a full buffer: UDP, the next one goes
                pass

    def drain(self) -> list[bytes]:
        """The datagrams waiting (MAX_DRAIN at most), at once, noting the last sender to answer."""
        out: list[bytes] = []
        addr = None
        for _ in range(MAX_DRAIN):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error reported on this read: the next datagram may be there
                continue
            out.append(data)
        if addr is not None and not self.fixed:
            self.dest = addr
        return out

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class SerialPort:
    """A serial line (pyserial), at `baud`."""

    def __init__(self, device: str, baud: int) -> None:
        """Open it; ImportError without pyserial, OSError when the device cannot be opened."""
        import serial  # type: ignore[import-untyped]  # pyserial: not in the mavlink extra

        try:
            self.port = serial.Serial(device, baud, timeout=0.0)
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None

    def write(self, buf: bytes) -> None:
        """Send one encoded message."""
        self.port.write(buf)

    def drain(self) -> list[bytes]:
        """What has come, at once."""
        out: list[bytes] = []
        for _ in range(MAX_DRAIN):
            waiting = self.port.in_waiting
            if not waiting:
                break
            out.append(self.port.read(waiting))
        return out

    def close(self) -> None:
        """Close the device."""
        self.port.close()
