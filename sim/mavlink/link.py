"""MAVLink 2 over UDP on loopback: one socket, the ground stations it sends to, pymavlink's encoder and parser.

The stand-in binds one UDP socket to 127.0.0.1 (a given port, or one the system picks) and sends
every message it emits to each fixed target (PX4 SITL's way: it sends to 14540 + i, where a ground
station listens with `udpin://`) and to every address it heard from in the last `PEER_TTL_S` (so a
ground station may instead send first, with `udpout://` to the bound port, and be answered there).
What one step sends goes out packed in one datagram (`hold`, `flush`), as PX4 packs what its MAVLink
loop sends into UDP packets; a receiver parses each datagram as a stream of messages.
Nothing here binds to or sends to another address than 127.0.0.1.
"""

from __future__ import annotations

import socket
import time
from typing import Any

MISSING = "the stand-in autopilot needs pymavlink: pip install 'zenoh-swarm[mavlink]'"
try:
    from pymavlink.dialects.v20 import ardupilotmega, common
except ImportError as exc:  # an optional extra: say which
    raise ImportError(MISSING) from exc

LOOPBACK = "127.0.0.1"
PEER_TTL_S = 10.0
MAX_PACKET = 1400  # bytes of messages packed into one datagram at most (under an Ethernet MTU)
MAX_DATAGRAMS = 256  # read per call at most, so a flood cannot starve the step
MAV_COMP_ID_AUTOPILOT1 = 1


def check_loopback(host: str) -> str:
    """`host` if it is 127.0.0.1; ValueError otherwise (the stand-in talks to this machine only)."""
    if host not in (LOOPBACK, "localhost"):
        raise ValueError(f"the stand-in sends and listens on {LOOPBACK} only, got {host!r}")
    return LOOPBACK


class _Out:
    """The file pymavlink writes an encoded message to: it goes to every target and recent peer."""

    def __init__(self, link: Link) -> None:
        self.link = link
        self.held: list[bytes] | None = None  # between `Link.hold` and `Link.flush`: the messages to send as one

    def write(self, buf: bytes) -> None:
        if self.held is not None:
            self.held.append(buf)
            return
        self.send(buf)

    def send(self, buf: bytes) -> None:
        for addr in self.link.destinations():
            try:
                self.link.sock.sendto(buf, addr)
            except OSError:  # nobody there yet (ICMP refused): UDP, try again next time
                pass


class Link:
    """The socket, the destinations and the MAVLink encoder (`mav`) of one stand-in."""

    def __init__(
        self, sysid: int, autopilot: str, listen_port: int = 0, targets: tuple[tuple[str, int], ...] = ()
    ) -> None:
        """Bind 127.0.0.1:`listen_port` (0: any free port) and send as `sysid`, component 1 (the autopilot)."""
        if not 1 <= sysid <= 255:
            raise ValueError(f"the system id must be from 1 to 255, got {sysid}")
        self.targets = [(check_loopback(h), int(p)) for h, p in targets]
        self.peers: dict[tuple[str, int], float] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, listen_port))
        self.sock.setblocking(False)
        dialect: Any = ardupilotmega if autopilot == "ardupilot" else common
        self.dialect = dialect
        self._out = _Out(self)
        self.mav = dialect.MAVLink(self._out, srcSystem=sysid, srcComponent=MAV_COMP_ID_AUTOPILOT1)
        self._parser = dialect.MAVLink(None, srcSystem=sysid, srcComponent=MAV_COMP_ID_AUTOPILOT1)
        self._parser.robust_parsing = True  # a bad datagram is dropped, not raised

    @property
    def port(self) -> int:
        """The bound UDP port."""
        return int(self.sock.getsockname()[1])

    def destinations(self) -> list[tuple[str, int]]:
        """The fixed targets and the peers heard from in the last PEER_TTL_S."""
        now = time.monotonic()
        recent = [a for a, t in self.peers.items() if now - t <= PEER_TTL_S and a not in self.targets]
        return self.targets + recent

    def receive(self) -> list[Any]:
        """The messages waiting on the socket (up to MAX_DATAGRAMS datagrams), remembering who sent them."""
        out: list[Any] = []
        for _ in range(MAX_DATAGRAMS):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on a later read
                continue
            if addr[0] != LOOPBACK:
                continue
            self.peers[addr] = time.monotonic()
            for msg in self._parser.parse_buffer(data) or ():
                if msg.get_type() != "BAD_DATA":
                    out.append(msg)
        return out

    def hold(self) -> None:
        """Keep what is sent from now on, to go in as few datagrams as `flush` can."""
        self._out.held = []

    def flush(self) -> None:
        """Send what was held since `hold`: the messages packed into datagrams of at most MAX_PACKET bytes."""
        held, self._out.held = self._out.held or [], None
        packet = b""
        for buf in held:
            if packet and len(packet) + len(buf) > MAX_PACKET:
                self._out.send(packet)
                packet = b""
            packet += buf
        if packet:
            self._out.send(packet)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
