"""One MAVLink link to one autopilot: its own thread, the latest telemetry, commands and their acks.

The link keeps only the newest of each telemetry message from the target system's autopilot
(component 1), so a reader takes the latest at any time and never waits for the wire; it decodes
only the messages in WANTED, skipping the others on their headers (agents/vehicles/mavlink_io.py).
Nothing waits on the port: `poll` takes what has come, from the link's own thread on the clock of
its periodic work (the setpoints, 30 times a second), and from the agent's loop when that thread is
late (`MavlinkVehicle.pos_w`), so no thread wakes for a datagram: an autopilot sends some 35 a
second, and a wake-up cost more than its decoding.
A command is a COMMAND_LONG with a `Future`: resent (confirmation + 1) when no COMMAND_ACK comes
within ACK_TIMEOUT_S, up to ACK_TRIES; an ack other than ACCEPTED resolves it, after STATUSTEXT_GRACE_S,
with a `VehicleRefused` that carries the ack's result and the STATUSTEXT lines the autopilot said
meanwhile (PX4 gives its reason there, just after the ack). `service` does the resending and the
resolving; the vehicle's periodic work (`set_periodic`, on the link's thread) calls it. Every ack is
logged and counted.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from agents.vehicle import VehicleRefused

MISSING = "a MAVLink vehicle needs pymavlink: pip install 'zenoh-swarm[mavlink]'"
os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its protocol: MAVLink 2, as PX4 and ArduPilot speak
try:
    from pymavlink.dialects.v20 import ardupilotmega as ml

    from agents.vehicles.mavlink_io import (
        ATTITUDE_QUATERNION,
        GLOBAL_POSITION_INT,
        LOCAL_POSITION_NED,
        FrameReader,
        SerialPort,
        UdpPort,
        setpoint_frame,
    )
except ImportError as exc:  # an optional extra: say which
    raise ImportError(MISSING) from exc

log = logging.getLogger("swarm.agent.mavlink")

ACK_TIMEOUT_S, ACK_TRIES = 1.0, 3
IDLE_WAIT_S = 0.05  # the longest the link's thread sleeps between two polls
STATUSTEXT_GRACE_S = 0.25  # a refusal waits this long for the autopilot's reason in a STATUSTEXT
TEXTS_KEPT = 16
AUTOPILOT_COMPONENT = 1
# what the vehicle reads; every other message is skipped on its header
WANTED = frozenset({ml.MAVLINK_MSG_ID_HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE_QUATERNION,
                    ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, ml.MAVLINK_MSG_ID_BATTERY_STATUS,
                    ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, ml.MAVLINK_MSG_ID_STATUSTEXT,
                    ml.MAVLINK_MSG_ID_COMMAND_ACK})  # fmt: skip
SETPOINT_CRC_EXTRA = ml.MAVLink_set_position_target_local_ned_message.crc_extra
RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED", 5: "IN_PROGRESS",
           6: "CANCELLED"}  # fmt: skip


@dataclass
class Telemetry:
    """The newest of what the autopilot reports, each with the monotonic time it arrived (NaN: never)."""

    pos_ned: tuple[float, ...] = (0.0, 0.0, 0.0)
    vel_ned: tuple[float, ...] = (0.0, 0.0, 0.0)
    pos_at: float = float("nan")
    quat_ned: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z: FRD body -> NED
    heard_at: float = float("nan")  # anything from the autopilot
    autopilot: int = -1  # HEARTBEAT.autopilot: MAV_AUTOPILOT_PX4 (12), MAV_AUTOPILOT_ARDUPILOTMEGA (3)
    custom_mode: int = 0
    armed: bool = False
    battery: float | None = None
    home_amsl_m: float = float("nan")  # from GLOBAL_POSITION_INT: altitude AMSL less altitude above home
    landed_state: int = 0  # EXTENDED_SYS_STATE: 1 on the ground, 2 in the air, 3 taking off, 4 landing
    texts: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=TEXTS_KEPT))


@dataclass
class _Pending:
    name: str
    params: tuple[float, ...]
    future: Future[None]
    sent_at: float
    tries: int = 1
    refused: tuple[int, float] | None = None  # (result, when) of a refusing ack, resolved after the grace


class MavlinkLink:
    """The port, pymavlink's encoder, the receive thread, the telemetry and the commands in flight."""

    def __init__(self, device: str, baud: int, sysid: int, component: int) -> None:
        """Open `device` (pymavlink's form) as (`sysid`, `component`), talking to system `sysid`'s autopilot.

        OSError when it cannot be opened; ImportError for a serial device without pyserial.
        """
        self.sysid = sysid
        udp = device.startswith(("udpin:", "udpout:"))
        self.port: UdpPort | SerialPort = UdpPort(device) if udp else SerialPort(device, baud)
        self.mav: Any = ml.MAVLink(self.port, srcSystem=sysid, srcComponent=component)
        self.reader = FrameReader(ml.MAVLink(None), sysid, AUTOPILOT_COMPONENT, WANTED, stream=not udp)
        self.tel = Telemetry()
        self.lock = threading.Lock()  # the telemetry, the pending commands and the sends
        self.heard = threading.Condition(self.lock)  # notified at every message from the autopilot
        self.acks: Counter[tuple[str, str]] = Counter()
        self.requests = 0  # COMMAND_LONG requests made (resends not counted)
        self.answered = 0  # requests a final COMMAND_ACK (not IN_PROGRESS) answered
        self.unanswered = 0  # requests that ran out of tries without a COMMAND_ACK
        self._pending: dict[int, _Pending] = {}
        self._stop = threading.Event()
        self._periodic: Callable[[float], float] | None = None
        self._rx_lock = threading.Lock()  # the port and the frame reader: two threads poll
        self.polled_at = -math.inf  # when `poll` last read the port (monotonic)
        self._rx = threading.Thread(target=self._run, name=f"mavlink-io-{sysid}", daemon=True)
        self._rx.start()

    def set_periodic(self, fn: Callable[[float], float] | None) -> None:
        """Call `fn(now)` from the link's thread when it is due, first at once; it returns when it is due next.

        The vehicle's setpoints, HEARTBEAT and resends go this way; the thread polls the port just
        after each call, and sleeps between them (IDLE_WAIT_S at most).
        """
        self._periodic = fn

    # -- sending -----------------------------------------------------------------------------------
    def send(self, name: str, *args: Any) -> None:
        """Send one message by pymavlink's `<name>_send` (under the lock: three threads send)."""
        with self.lock:
            getattr(self.mav, f"{name}_send")(*args)

    def send_setpoint(
        self, boot_ms: int, frame: int, type_mask: int, pos: tuple[float, float, float],
        vel: tuple[float, float, float],
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED to the autopilot, packed by `setpoint_frame` in pymavlink's sequence."""
        with self.lock:
            mav = self.mav
            buf = setpoint_frame(mav.seq, self.sysid, mav.srcComponent, SETPOINT_CRC_EXTRA, boot_ms,
                                 (self.sysid, AUTOPILOT_COMPONENT), frame, type_mask, pos, vel)  # fmt: skip
            mav.seq = (mav.seq + 1) % 256
            self.port.write(buf)

    def command(self, name: str, command: int, *params: float) -> Future[None]:
        """Send a COMMAND_LONG to the autopilot; the outcome arrives with its COMMAND_ACK (see the module)."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        fut: Future[None] = Future()
        with self.lock:
            old = self._pending.pop(command, None)
            if old is not None:  # the same command again: the newer request is the one answered
                old.future.set_exception(VehicleRefused(old.name, "superseded by a newer request"))
            self._pending[command] = _Pending(name, p, fut, time.monotonic())
            self.requests += 1
            self.mav.command_long_send(self.sysid, AUTOPILOT_COMPONENT, command, 0, *p)
        return fut

    def service(self, now: float) -> None:
        """Resend the commands whose ack is late, fail those out of tries, resolve the refusals past their grace."""
        done: list[tuple[Future[None], BaseException]] = []
        with self.lock:
            for command, pend in list(self._pending.items()):
                if pend.refused is not None:
                    result, at = pend.refused
                    if now - at >= STATUSTEXT_GRACE_S:
                        del self._pending[command]
                        done.append((pend.future, VehicleRefused(pend.name, self._reason(result, pend.sent_at))))
                elif now - pend.sent_at >= ACK_TIMEOUT_S * pend.tries:
                    if pend.tries >= ACK_TRIES:
                        del self._pending[command]
                        self.unanswered += 1
                        why = f"no COMMAND_ACK in {ACK_TIMEOUT_S * ACK_TRIES:g} s"
                        done.append((pend.future, VehicleRefused(pend.name, why)))
                    else:
                        self.mav.command_long_send(self.sysid, AUTOPILOT_COMPONENT, command, pend.tries, *pend.params)
                        pend.tries += 1
        for fut, exc in done:
            fut.set_exception(exc)

    def _reason(self, result: int, since: float) -> str:
        said = [text for at, _sev, text in self.tel.texts if at >= since - 0.05]
        return ": ".join([RESULTS.get(result, f"result {result}"), *said[-3:]])

    # -- receiving -----------------------------------------------------------------------------------
    def _run(self) -> None:
        """The link's thread: make the periodic call when it is due, poll, sleep until the next call.

        The call first, then the poll: on a host where another thread holds the GIL, each system
        call of the poll may wait a switch interval (5 ms) for it, and a setpoint made to wait for
        them would come late every period.
        """
        due = -math.inf
        while not self._stop.is_set():
            fn, now = self._periodic, time.monotonic()
            if fn is None:
                due = now + IDLE_WAIT_S
            elif now >= due:
                try:
                    due = fn(now)
                except Exception:  # a bug in the caller's periodic work must not end the link
                    log.exception("system %d: periodic call failed", self.sysid)
                    due = now + IDLE_WAIT_S
            self.poll()
            wait = min(IDLE_WAIT_S, due - time.monotonic())
            if wait > 0:
                self._stop.wait(wait)

    def poll(self, unless_within_s: float = 0.0) -> None:
        """Take what has come on the port, at once (from any thread); a port's error is logged, never raised.

        `unless_within_s`: nothing when the port was polled that recently.
        """
        if unless_within_s > 0.0 and time.monotonic() - self.polled_at < unless_within_s:
            return
        with self._rx_lock:
            self.polled_at = time.monotonic()
            try:
                chunks = self.port.drain()
            except Exception as exc:  # a closed socket at the end, a serial port gone
                if not self._stop.is_set():
                    log.debug("system %d: receive failed: %s", self.sysid, exc)
                return
            taken = [m for data in chunks for m in self.reader.feed(data)]
        if taken:
            self._take(taken)

    def _take(self, taken: list[tuple[int, Any]]) -> None:
        """The messages of one poll: a tuple of values for the fast ones (`mavlink_io`), else pymavlink's."""
        now, t = time.monotonic(), self.tel
        acks: list[Future[None]] = []
        with self.lock:
            t.heard_at = now
            for msgid, msg in taken:
                try:
                    if msgid == LOCAL_POSITION_NED:
                        t.pos_ned, t.vel_ned, t.pos_at = msg[1:4], msg[4:7], now
                    elif msgid == ATTITUDE_QUATERNION:
                        t.quat_ned = msg[1:5]
                    elif msgid == GLOBAL_POSITION_INT:
                        t.home_amsl_m = (msg[3] - msg[4]) / 1000.0  # altitude AMSL less altitude above home
                    else:
                        ack = self._take_other(msg.get_type(), msg, now)
                        if ack is not None:
                            acks.append(ack)
                except Exception:  # one odd message must not end the link
                    log.exception("system %d: message %d not taken", self.sysid, msgid)
            self.heard.notify_all()
        for ack in acks:
            ack.set_result(None)

    def _take_other(self, kind: str, msg: Any, now: float) -> Future[None] | None:
        t = self.tel
        if kind == "HEARTBEAT":
            t.autopilot, t.custom_mode = msg.autopilot, msg.custom_mode
            t.armed = bool(msg.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "BATTERY_STATUS":
            t.battery = None if msg.battery_remaining < 0 else msg.battery_remaining / 100.0
        elif kind == "EXTENDED_SYS_STATE":
            t.landed_state = msg.landed_state
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            t.texts.append((now, msg.severity, text.rstrip("\x00")))
            log.info("system %d says: %s", self.sysid, text.rstrip("\x00"))
        elif kind == "COMMAND_ACK":
            return self._ack(msg, now)
        return None

    def _ack(self, msg: Any, now: float) -> Future[None] | None:
        """Count and log an ack; returns the future it grants (resolved outside the lock)."""
        pend = self._pending.get(msg.command)
        name = pend.name if pend is not None else f"command {msg.command}"
        result = RESULTS.get(msg.result, str(msg.result))
        self.acks[(name, result)] += 1
        log.info("system %d: %s: %s", self.sysid, name, result)
        if pend is None or msg.result == 5:  # not ours, or IN_PROGRESS: the final ack is still to come
            return None
        if pend.refused is None:
            self.answered += 1
        if msg.result == 0:
            del self._pending[msg.command]
            return pend.future
        pend.refused = (msg.result, now)
        return None

    def close(self) -> None:
        """End the receive thread and close the connection."""
        self._stop.set()
        self._rx.join(1.0)
        try:
            self.port.close()
        except OSError:
            pass
