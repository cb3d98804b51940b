"""`MavlinkVehicle`: the `Vehicle` seam over a PX4 or ArduPilot autopilot, as the onboard computer beside it.

The agent's loop stays as it is: before a tick it reads the newest telemetry (turned into the
fleet's frame by `VehicleFrame`), after it `step` hands over the reference, which only replaces the
latest one. The link's own thread keeps the autopilot fed whatever the agent's pace, on its own
setpoint clock: SET_POSITION_TARGET_LOCAL_NED (position and velocity feed-forward) at SETPOINT_HZ,
our HEARTBEAT (an onboard controller) at 1 Hz, and the commands' resends (`MavlinkLink.service`).

Taking control (a thread of its own, started when the agent first turns its motors on):

* PX4: setpoints stream before anything else, and once they have for PROOF_S (PX4 takes Offboard
  only after a second of them), arm, then Offboard; the agent's takeoff ramp climbs it in Offboard.
* ArduPilot: GUIDED, arm, and on the ground MAV_CMD_NAV_TAKEOFF to the agent's takeoff altitude
  (GUIDED flies setpoints only once in the air); the setpoints then steer it.

A refusal (an ack other than ACCEPTED, or none) ends the attempt with a `VehicleRefused` naming the
autopilot's reason; it is logged, counted in `refusals`, shown in `health().error`, and tried again
after RETRY_S while the agent still wants to fly. When the agent lands (motors off), the autopilot
is asked to land, and it disarms on the ground as it does. If the autopilot leaves Offboard or
GUIDED by itself (a failsafe, the pilot), the vehicle does not take it back: that needs a new
takeoff after landing, or a restarted agent. An emergency stop lands at once, or terminates the
flight (`AgentConfig.vehicle_estop`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from concurrent.futures import Future
from typing import TYPE_CHECKING

import numpy as np

from agents.vehicle import VehicleHealth, VehicleRefused
from agents.vehicles.frames import VehicleFrame
from agents.vehicles.mavlink_link import MavlinkLink, ml
from agents.vehicles.modes import autopilot_name, mode_name
from agents.vehicles.requests import MavlinkRequests
from swarm.wire.messages import VehicleMsg

if TYPE_CHECKING:
    from agents.config import AgentConfig
    from agents.vehicles.spec import VehicleSpec

log = logging.getLogger("swarm.agent.mavlink")

SETPOINT_HZ = 30.0  # PX4 wants more than 2 Hz; 30 Hz leaves room for a busy host
POLL_FRESH_S = 1.5 / SETPOINT_HZ  # the agent's tick polls the link only when the link's thread is this late
HEARTBEAT_S = 1.0
LINK_LOST_S = 1.0  # nothing from the autopilot for this long: the link is lost
PROOF_S = 1.2  # setpoints streamed this long before PX4 is asked for Offboard
CONNECT_TIMEOUT_S = 30.0
RETRY_S = 5.0  # a refused attempt to take control is tried again after this
OUTCOME_S = 5.0  # a request's outcome is waited for this long (its acks' tries and grace are shorter)
MAX_FEED_FORWARD_MPS = 5.0
TELEMETRY_HZ = 30.0  # LOCAL_POSITION_NED and ATTITUDE_QUATERNION asked at this rate (PX4's onboard default)
# MAV_CMD_SET_MESSAGE_INTERVAL at connect: (message id, interval in microseconds; -1 stops it)
RATES = ((ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / TELEMETRY_HZ),
         (ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 1e6 / TELEMETRY_HZ),
         (ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6),  # only home's altitude is read from it
         (ml.MAVLINK_MSG_ID_ATTITUDE, -1.0))  # fmt: skip  # the quaternion says the same
CLOSE_ACK_S = 0.5  # at close, the Hold request's answer is waited for this long
GROUND_M = 0.2  # below this above home, with no landed state reported, the vehicle is on the ground
ONBOARD_COMPUTER = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
# position and velocity; acceleration, yaw and yaw rate ignored
TYPE_MASK = 64 | 128 | 256 | 1024 | 2048


class MavlinkVehicle(MavlinkRequests):
    """A vehicle behind a MAVLink autopilot (module docstring): the seam's properties, steps and requests."""

    def __init__(self, link: MavlinkLink, frame: VehicleFrame, estop: str = "land", takeoff_z_m: float = 1.0) -> None:
        """Fly through `link`, in `frame`; `estop`: "land" or "terminate"; `takeoff_z_m`: ArduPilot's climb [m]."""
        self.link, self.frame, self.estop_action, self.takeoff_z_m = link, frame, estop, takeoff_z_m
        self.px4 = link.tel.autopilot != ml.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.refusals = 0
        self.setpoints_sent = 0
        self._lock = threading.Lock()
        self._ref_w: tuple[float, float, float] | None = None
        self._ff_w: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._want = False  # the agent's motors_on at its last step
        self._engaged = False  # the autopilot follows our setpoints
        self._stopped = False  # an emergency stop or a landing: no taking control until the next takeoff
        self._error: str | None = None
        self._flow: threading.Thread | None = None
        self._next_try = 0.0
        self._stream_since = math.nan
        self._link_was_ok = True
        self._seen_ours = False  # a HEARTBEAT in our mode came since control was taken
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._due = self._next_beat = time.monotonic()
        link.set_periodic(self._send)

    @classmethod
    def connect(cls, spec: VehicleSpec, cfg: AgentConfig, timeout_s: float = CONNECT_TIMEOUT_S) -> MavlinkVehicle:
        """Open the link `spec` names and wait for the autopilot's HEARTBEAT and position.

        RuntimeError when the link cannot be opened or nothing comes within `timeout_s`.
        """
        try:
            link = MavlinkLink(spec.device, spec.baud, cfg.vehicle_sysid, ONBOARD_COMPUTER)
        except OSError as exc:  # a port in use, a serial device that is not there
            raise RuntimeError(f"cannot open {spec.text}: {exc}") from None
        except ImportError:  # pymavlink opens a serial port with pyserial, which the extra does not bring
            raise RuntimeError(f"{spec.text}: a serial link needs pyserial: pip install pyserial") from None
        if spec.device.startswith("udpout:"):  # the autopilot answers whoever sent first
            link.send("heartbeat", ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE)
        deadline = time.monotonic() + timeout_s
        with link.heard:
            while (link.tel.autopilot < 0 or math.isnan(link.tel.pos_at)) and time.monotonic() < deadline:
                link.heard.wait(min(0.5, max(0.0, deadline - time.monotonic())))
            ready = link.tel.autopilot >= 0 and not math.isnan(link.tel.pos_at)
        if not ready:
            link.close()
            raise RuntimeError(f"no HEARTBEAT and LOCAL_POSITION_NED from system {cfg.vehicle_sysid} on {spec.text} "
                               f"within {timeout_s:g} s")  # fmt: skip
        frame = VehicleFrame(cfg.vehicle_origin_m, cfg.vehicle_heading_deg)
        v = cls(link, frame, cfg.vehicle_estop, cfg.takeoff_z_m)
        threading.Thread(target=v._ask_rates, name="mavlink-rates", daemon=True).start()
        p = v.pos_w
        log.info("%s: vehicle: %s system %d on %s, at (%.2f, %.2f, %.2f) m in the fleet's frame", cfg.id,
                 autopilot_name(link.tel.autopilot), cfg.vehicle_sysid, spec.text, *p)  # fmt: skip
        return v

    def _ask_rates(self) -> None:
        """Ask the autopilot for the telemetry the agent reads at the rates it needs (RATES), one at a time.

        An autopilot that refuses keeps its own rates; the vehicle flies either way (the link decodes
        only what it reads).
        """
        for msg_id, interval_us in RATES:
            try:
                self.link.command("message interval", ml.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us).result(
                    OUTCOME_S
                )
            except Exception as exc:  # VehicleRefused, no answer
                log.info("system %d: message %d's interval not set: %s", self.link.sysid, msg_id, exc)

    # -- what it reports -----------------------------------------------------------------------------
    @property
    def pos_w(self) -> np.ndarray:
        """The latest LOCAL_POSITION_NED in the fleet's world frame [m]; the link polled first if it was not lately.

        The link's thread polls at each setpoint (SETPOINT_HZ); the agent's loop reads this first of the
        telemetry before each tick and polls the link itself when the thread has not for POLL_FRESH_S
        (a busy host), so no tick sees telemetry that waited on the port longer than that.
        """
        self.link.poll(POLL_FRESH_S)
        with self.link.lock:
            return self.frame.world_point(self.link.tel.pos_ned)

    @property
    def vel_w(self) -> np.ndarray:
        """The latest velocity in the fleet's world frame [m/s]."""
        with self.link.lock:
            return self.frame.world_vector(self.link.tel.vel_ned)

    @property
    def quat_wxyz(self) -> np.ndarray:
        """The latest ATTITUDE_QUATERNION as the fleet's attitude (FLU body to world)."""
        with self.link.lock:
            return self.frame.world_attitude(self.link.tel.quat_ned)

    def health(self) -> VehicleHealth:
        """Link up (heard within LINK_LOST_S), the telemetry's age, the battery, armed, mode and refusal."""
        now = time.monotonic()
        with self.link.lock:
            t = self.link.tel
            link_ok = now - t.heard_at <= LINK_LOST_S
            mode = mode_name(t.autopilot, t.custom_mode)
            return VehicleHealth(link_ok, now - t.pos_at, t.battery, t.armed, mode, self._error)

    def telemetry_msg(self, agent_id: str, t_s: float) -> VehicleMsg:
        """What the autopilot reported and what was last asked of it, as put on ``swarm/<fleet>/vehicle/<id>``.

        pydantic's ValidationError when a value is not a finite number (an autopilot that reports NaN).
        """
        with self._lock:
            ref = self._ref_w
        sp = None if ref is None else tuple(float(x) for x in self.frame.ned_point(ref))
        link = self.link
        with link.lock:
            t = link.tel
            now = time.monotonic()  # under the link's lock: no telemetry newer than it
            age = max(0.0, now - t.pos_at)
            return VehicleMsg(
                id=agent_id, t_s=t_s, sysid=link.sysid, autopilot=autopilot_name(t.autopilot)[:32],
                mode=mode_name(t.autopilot, t.custom_mode)[:32], armed=t.armed, landed_state=t.landed_state & 0xFF,
                pos_ned_m=tuple(map(float, t.pos_ned)), vel_ned_mps=tuple(map(float, t.vel_ned)),
                quat_ned_frd=tuple(map(float, t.quat_ned)), setpoint_ned_m=sp,
                battery=None if t.battery is None else min(1.0, max(0.0, t.battery)),
                link="ok" if now - t.heard_at <= LINK_LOST_S else "lost",
                telemetry_age_ms=round(1000.0 * age, 1) if math.isfinite(age) else 0.0,
                setpoints_sent=self.setpoints_sent, requests=link.requests, requests_acked=link.answered,
            )  # fmt: skip

    # -- the agent's loop ----------------------------------------------------------------------------
    def reset(self, pos_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Nothing: a real vehicle is where it is."""

    def step(self, ref_pos_w: np.ndarray, duration_s: float, motors_on: bool = True) -> None:
        """Take `ref_pos_w` as the latest reference (its change over `duration_s` as the feed-forward); never blocks.

        The first step with the motors on takes control; the first with them off after that lands.
        """
        ref = (float(ref_pos_w[0]), float(ref_pos_w[1]), float(ref_pos_w[2]))  # plain floats: this is every tick
        with self._lock:
            prev = self._ref_w
            if prev is not None and duration_s > 0:
                cap = MAX_FEED_FORWARD_MPS
                self._ff_w = tuple(min(max((a - b) / duration_s, -cap), cap) for a, b in zip(ref, prev, strict=True))
            self._ref_w = ref
            rising, falling = motors_on and not self._want, self._want and not motors_on
            self._want = motors_on
            if rising:
                self._stopped, self._next_try = False, 0.0
            land = falling and not self._stopped
            if land:
                self._stopped, self._engaged = True, False
            start = motors_on and not (self._engaged or self._stopped) and self._flow is None
            flow = None
            if start and time.monotonic() >= self._next_try:
                flow = self._flow = threading.Thread(target=self._take_control, name="mavlink-flow", daemon=True)
        if land:  # the requests outside our lock: a refusal's callback takes it
            self._outcome(self.land())
        if flow is not None:
            flow.start()
        now = time.monotonic()
        if now >= self._due and self._claim(now):  # the link's thread is late (a busy host): the loop sends it
            self._send_setpoint(now)

    def push(self, dpos_m: tuple[float, ...] = (0.0, 0.0, 0.0), dvel_mps: tuple[float, ...] = (0.0, 0.0, 0.0)) -> None:
        """Refused: a command cannot displace a real vehicle (the simulated one's test tool)."""
        raise VehicleRefused("push", "it applies to the simulated vehicle only, not to one behind an autopilot")

    def emergency_stop(self) -> None:
        """Land at once (MAV_CMD_NAV_LAND), or terminate the flight where configured; control is not taken back."""
        with self._lock:
            self._stopped, self._engaged = True, False
        if self.estop_action == "terminate":
            log.warning("system %d: emergency stop: flight termination", self.link.sysid)
            self._outcome(self.link.command("terminate", ml.MAV_CMD_DO_FLIGHTTERMINATION, 1))
        else:
            log.warning("system %d: emergency stop: land now", self.link.sysid)
            self._outcome(self.land())

    # -- taking control --------------------------------------------------------------------------------
    def _take_control(self) -> None:
        """The PX4 or ArduPilot flow of the module docstring; a refusal is kept, logged and tried again later."""
        try:
            if self.px4:
                self._wait_for_stream()
                if not self.health().armed:
                    self.arm().result(OUTCOME_S)
                self.set_mode("offboard").result(OUTCOME_S)
            else:
                self.set_mode("offboard").result(OUTCOME_S)
                if not self.health().armed:
                    self.arm().result(OUTCOME_S)
                with self.link.lock:  # EXTENDED_SYS_STATE says, or else the height above home does
                    t = self.link.tel
                    on_ground = t.landed_state == 1 if t.landed_state else -t.pos_ned[2] < GROUND_M
                if on_ground:
                    self.takeoff(max(self.takeoff_z_m, self.frame.origin_m[2] + 0.5)).result(OUTCOME_S)
            with self._lock:
                self._engaged, self._seen_ours = not self._stopped, False
                self._error = None
            log.info("system %d: in control (%s)", self.link.sysid, "Offboard" if self.px4 else "GUIDED")
        except Exception as exc:  # VehicleRefused, or an outcome that never came
            refused = exc if isinstance(exc, VehicleRefused) else VehicleRefused("take control", repr(exc))
            self._refused(refused)
            with self._lock:
                self._next_try = time.monotonic() + RETRY_S
        finally:
            with self._lock:
                self._flow = None

    def _wait_for_stream(self) -> None:
        deadline = time.monotonic() + PROOF_S + OUTCOME_S
        while not (time.monotonic() - self._stream_since >= PROOF_S):  # NaN until the first setpoint
            if time.monotonic() > deadline or self._stop.wait(0.05):
                raise VehicleRefused("offboard", "the setpoint stream did not start")

    def _refused(self, exc: VehicleRefused) -> None:
        with self._lock:
            self.refusals += 1
            self._error = str(exc)[:120]
        log.error("system %d: %s", self.link.sysid, exc)

    def _outcome(self, fut: Future[None]) -> None:
        """Log a request's refusal when it comes (a request nobody waits for)."""

        def done(f: Future[None]) -> None:
            exc = f.exception()
            if isinstance(exc, VehicleRefused):
                self._refused(exc)

        fut.add_done_callback(done)

    # -- what is sent on time (on the link's thread) ------------------------------------------------
    def _send(self, now: float) -> float:
        """The setpoint, the HEARTBEAT when due, the resends, the watch; returns when to come again."""
        if self._stop.is_set():
            return math.inf
        if self._claim(now):
            self._send_setpoint(now)
        if now >= self._next_beat:
            self.link.send("heartbeat", ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0,
                           ml.MAV_STATE_ACTIVE)  # fmt: skip
            self._next_beat = now + HEARTBEAT_S
        self.link.service(now)
        self._watch()
        return self._due

    def _claim(self, now: float) -> bool:
        """True when a setpoint is due at `now`, the next then made due (once: two threads may ask)."""
        with self._lock:
            if now < self._due:
                return False
            # a period after this one was due, so that a send late by the wake-up's usual delay (on a busy
            # host, a switch interval for the GIL) is not late again on top of it at the next; never less
            # than half a period after this send, so that one very late is not followed by a burst
            period = 1.0 / SETPOINT_HZ
            nxt = self._due + period
            self._due = nxt if nxt >= now + 0.5 * period else now + period
            return True

    def _send_setpoint(self, now: float) -> None:
        with self._lock:
            ref, ff = self._ref_w, self._ff_w
        if ref is None:
            return
        p, v = self.frame.ned_setpoint(ref, ff)
        boot_ms = int((now - self._t0) * 1000) & 0xFFFFFFFF
        self.link.send_setpoint(boot_ms, ml.MAV_FRAME_LOCAL_NED, TYPE_MASK, p, v)
        self.setpoints_sent += 1
        if math.isnan(self._stream_since):
            self._stream_since = now

    def _watch(self) -> None:
        """Log the link's loss and return, and a mode change away from ours while in control."""
        with self.link.lock:  # the two fields it needs, not a whole `health()`, 30 times a second
            t = self.link.tel
            link_ok, mode = time.monotonic() - t.heard_at <= LINK_LOST_S, mode_name(t.autopilot, t.custom_mode)
        if link_ok != self._link_was_ok:
            self._link_was_ok = link_ok
            if link_ok:
                log.warning("system %d: link back", self.link.sysid)
            else:
                log.warning("system %d: link lost: nothing heard for %.1f s", self.link.sysid, LINK_LOST_S)
        ours = mode in ("offboard", "guided")
        if self._engaged and ours:
            self._seen_ours = True
        if link_ok and self._engaged and self._seen_ours and not ours:
            with self._lock:
                self._engaged, self._stopped = False, True
                self._error = f"the autopilot left {'Offboard' if self.px4 else 'GUIDED'} for {mode}"
            log.warning("system %d: %s; control is not taken back until a new takeoff", self.link.sysid, self._error)

    def close(self) -> None:
        """Stop streaming; ask the autopilot to hold if it was following us; close the link."""
        self._stop.set()
        self.link.set_periodic(None)
        link = self.link
        if self._engaged:
            try:  # the receive thread still runs: wait a little for the answer, so the count below has it
                self.hold().result(CLOSE_ACK_S)
            except Exception as exc:  # VehicleRefused, or no answer in time
                log.warning("system %d: hold at close: %s", link.sysid, exc)
        acks = ", ".join(f"{name} {result} {n}" for (name, result), n in sorted(link.acks.items()))
        log.info("system %d: %d requests, %d answered by a COMMAND_ACK, %d without one; %d setpoints sent; "
                 "acks: %s", link.sysid, link.requests, link.answered, link.unanswered, self.setpoints_sent,
                 acks or "none")  # fmt: skip
        link.close()
