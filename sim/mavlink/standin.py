"""`StandIn`: one stand-in autopilot in real time, its flight logic and telemetry on a fixed 50 Hz step.

One thread (the caller's, or one `start` makes) waits on the socket with `select` until the next
step is due, so commands are answered as they arrive and an idle stand-in sleeps between steps (a
few per cent of a core). A step flies the model 20 ms and sends the telemetry streams whose time
came (`telemetry.Streams`: 50 Hz, 5 Hz and 1 Hz by default, each settable), packed in one datagram,
and the HEARTBEAT every fiftieth step, or at once after a mode change.
When the host falls more than five steps behind, the schedule restarts from now instead of racing
to catch up, so the model never runs faster than the wall clock.
"""

from __future__ import annotations

import logging
import select
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.mavlink import telemetry
from sim.mavlink.flight import Flight
from sim.mavlink.handlers import Dispatcher
from sim.mavlink.link import Link
from sim.mavlink.params import Params
from sim.quadrotor import Quadrotor

log = logging.getLogger(__name__)
PX4_SITL_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich), lat, lon, alt AMSL


@dataclass(frozen=True)
class StandInConfig:
    """What makes one stand-in: its identity, personality, ports, home and the knobs tests turn."""

    sysid: int = 1
    autopilot: str = "px4"  # or "ardupilot"
    gcs_port: int | None = 14540  # where it sends (a ground station's udpin port); None: only to who sent first
    listen_port: int = 0  # where it listens (0: a free port the system picks)
    home: tuple[float, float, float] = PX4_SITL_HOME
    not_ready: str | None = None  # arming is refused with this reason
    loss_action: str = "hold"  # PX4's COM_OBL_RC_ACT: "hold" or "land"
    rate_hz: float = 50.0


class StandIn:
    """One stand-in autopilot: the flight logic, the link and the real-time loop."""

    HEARTBEAT_EVERY = 50

    def __init__(self, config: StandInConfig) -> None:
        """Bind the socket and make the model ready (its kernels compiled), but send nothing yet."""
        self.config = config
        self.params = Params(config.autopilot, config.loss_action)
        self.flight = Flight(config.autopilot, self.params, config.not_ready, dt_s=1.0 / config.rate_hz)
        targets = () if config.gcs_port is None else (("127.0.0.1", config.gcs_port),)
        self.link = Link(config.sysid, config.autopilot, config.listen_port, targets)
        self.streams = telemetry.Streams()
        self.dispatch = Dispatcher(self.flight, self.params, self.link.mav, config.sysid, config.home, self.streams)
        Quadrotor().step(np.zeros(3), 0.02)  # compile (or load) the model's kernel before the clock starts
        self._t0 = time.monotonic()
        self._steps = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The UDP port it listens on (127.0.0.1)."""
        return self.link.port

    def now_s(self) -> float:
        """Seconds since the stand-in was made: its boot time."""
        return time.monotonic() - self._t0

    def run(self, stop: threading.Event | None = None) -> None:
        """Run until `stop` (default: this stand-in's own, set by `stop()`) is set; then close the socket."""
        stop = stop or self._stop
        period = 1.0 / self.config.rate_hz
        due = time.monotonic()
        try:
            while not stop.is_set():
                wait = max(0.0, due - time.monotonic())
                select.select([self.link.sock], [], [], min(wait, period))
                for msg in self.link.receive():
                    self._handle(msg)
                now = time.monotonic()
                if now >= due:
                    self._step()
                    due = now + period if now - due > 5 * period else due + period
        finally:
            self.link.close()

    def _handle(self, msg: object) -> None:
        try:
            self.dispatch.handle(msg, self.now_s())
        except Exception:  # one malformed message must not bring the vehicle down
            log.exception("stand-in %d: message %s not handled", self.config.sysid, msg)

    def _step(self) -> None:
        f, mav, home = self.flight, self.link.mav, self.config.home
        now = self.now_s()
        f.step(now)
        boot_ms = int(now * 1000)
        self.link.hold()
        try:
            self._send_step(f, mav, home, boot_ms)
        finally:
            self.link.flush()
        self._steps += 1

    def _send_step(self, f: Flight, mav: Any, home: tuple[float, float, float], boot_ms: int) -> None:
        if self._steps % self.HEARTBEAT_EVERY == 0 or f.mode_changed:
            f.mode_changed = False
            telemetry.heartbeat(mav, f)
        for send in self.streams.due(boot_ms / 1000.0, self.flight.dt_s):
            send(mav, f, boot_ms, home)
        while f.notices:
            severity, text = f.notices.pop(0)
            mav.statustext_send(severity, text.encode()[:50])

    def stats(self) -> dict[str, object]:
        """What it took: the setpoint stream's figures (`StreamRate.summary`), the commands and the acks sent."""
        d = self.dispatch
        return {"sysid": self.config.sysid, **d.rate.summary(), "commands": d.commands, "acks": d.acks}

    def start(self) -> StandIn:
        """Run in a thread of its own (a daemon); `stop()` ends it."""
        self._thread = threading.Thread(target=self.run, name=f"sitl-{self.config.sysid}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """End the loop `start` began and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
