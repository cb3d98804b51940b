"""The stand-in's autopilot logic: arming, modes, takeoff, landing, offboard and its failsafe, over `sim.Quadrotor`.

No I/O and no clock: every call carries `now_s`, so the rules can be checked without a network. The
vehicle is the project's quadrotor model; each phase (sim/mavlink/modes.py) sets its position
reference in the model's world frame (ENU, home at the origin: sim/mavlink/frames.py). What an
operator should hear (PX4's STATUSTEXT lines) is queued in `notices`; `mode_changed` asks for a
HEARTBEAT at once, so that a ground station sees a failsafe within a step instead of a second.

The PX4 rules, as PX4's offboard documentation states them: Offboard engages only after setpoints
have streamed at more than 2 Hz for over a second (sim/mavlink/guidance.py), and when they stop for
COM_OF_LOSS_T the vehicle leaves Offboard for COM_OBL_RC_ACT's mode (Hold or Land). ArduPilot's
GUIDED takes setpoints without that proof of life, holds the last position target, and drops a
velocity target after 3 s (its GUID_TIMEOUT).
"""

from __future__ import annotations

import math

import numpy as np

from sim.mavlink import guidance as gd
from sim.mavlink.frames import ned_to_enu
from sim.mavlink.modes import ACCEPTED, DENIED, TEMPORARILY_REJECTED, Phase
from sim.mavlink.params import PX4_LOSS_ACTIONS, Params
from sim.quadrotor import Quadrotor

SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_INFO = 2, 4, 6
AIRBORNE_M = 0.10  # above this the vehicle has left the ground
TAKEOFF_DONE_M = 0.15  # this close to the takeoff altitude, the climb is over
GUIDED_VELOCITY_TIMEOUT_S = 3.0
_ARMABLE_APM = (Phase.STABILIZE, Phase.OFFBOARD, Phase.HOLD, Phase.POSITION)


class Flight:
    """One vehicle and its autopilot state; `step` advances both by one fixed step."""

    def __init__(self, autopilot: str, params: Params, not_ready: str | None = None, dt_s: float = 0.02) -> None:
        """A disarmed vehicle at home; `not_ready` is the reason arming is refused (None: ready)."""
        if autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot must be 'px4' or 'ardupilot', got {autopilot!r}")
        self.autopilot, self.params, self.not_ready, self.dt_s = autopilot, params, not_ready, dt_s
        self.quad = Quadrotor()
        self.quad.reset()
        self.leads = gd.Leads.of(self.quad.gains)
        self.stream = gd.SetpointStream()
        self.battery = gd.Battery(params.get("capacity_mah", 1500.0))
        self.phase = Phase.HOLD if autopilot == "px4" else Phase.STABILIZE
        self.armed = self.terminated = False
        self.landed = True
        self.hold_at = np.zeros(3)  # world: where HOLD, TAKEOFF and LAND hold
        self.ref = np.zeros(3)  # world: the reference of the last step
        self.notices: list[tuple[int, str]] = []
        self.mode_changed = False
        self._low_since = math.nan  # when the vehicle came down to the ground, for landing detection
        self._landed_at = math.nan  # when it last landed, for the disarm after landing
        self._returning_down = False

    # -- what the vehicle is ----------------------------------------------------------------
    def ready_problem(self) -> str | None:
        """Why arming would be refused now, or None."""
        if self.terminated:
            return "flight termination active"
        if self.not_ready is not None:
            return self.not_ready
        if self.params.get("not_ready", 0.0):
            return "SIM_NOT_READY set"
        if self.battery.remaining <= 0.0:
            return "battery empty"
        return None

    def notice(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT line."""
        self.notices.append((severity, text))

    def _enter(self, phase: Phase) -> None:
        if phase is not self.phase:
            self.phase = phase
            self.mode_changed = True

    def _hold_here(self, phase: Phase) -> None:
        self.hold_at = self.quad.pos_w
        self._enter(phase)

    # -- commands: each returns a MAV_RESULT ------------------------------------------------
    def arm(self, now_s: float, arm: bool, force: bool = False) -> int:
        """Arm (refused, with a STATUSTEXT, when not ready) or disarm (refused in the air); `force` skips the checks."""
        if not arm:
            if not self.armed:
                return ACCEPTED
            if not (self.landed or force or self.terminated):
                self.notice(SEVERITY_CRITICAL, "Disarming denied: not landed")
                return DENIED
            self.armed = False
            self.notice(SEVERITY_INFO, "Disarmed by external command")
            return ACCEPTED
        if self.armed:
            return ACCEPTED
        problem = self.ready_problem()
        if problem is not None and not force:
            self.notice(SEVERITY_CRITICAL, f"Preflight Fail: {problem}")
            return TEMPORARILY_REJECTED
        if self.autopilot == "ardupilot" and self.phase not in _ARMABLE_APM and not force:
            self.notice(SEVERITY_CRITICAL, "Arm: Mode not armable")
            return DENIED
        self.armed, self._landed_at = True, math.nan
        self.hold_at = self.quad.pos_w
        self.notice(SEVERITY_INFO, "Armed by external command")
        return ACCEPTED

    def takeoff(self, alt_rel_m: float | None = None) -> int:
        """Climb to `alt_rel_m` above home (None or NaN: the takeoff altitude parameter); only armed and on the ground.

        ArduPilot takes off only in GUIDED and stays in GUIDED at the top; PX4 goes to Takeoff, then Hold.
        """
        if not self.armed or self.terminated:
            self.notice(SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return DENIED
        if self.autopilot == "ardupilot" and self.phase is not Phase.OFFBOARD:
            self.notice(SEVERITY_CRITICAL, "Takeoff denied: not in GUIDED")
            return DENIED
        if not self.landed:
            return ACCEPTED if self.phase is Phase.TAKEOFF else DENIED
        alt = alt_rel_m if alt_rel_m is not None and math.isfinite(alt_rel_m) else self.params.get("takeoff_alt_m")
        if not 0.5 <= alt <= 100.0:
            return DENIED
        p = self.quad.pos_w
        self.hold_at = np.array([p[0], p[1], alt])
        if self.autopilot == "ardupilot":
            self.stream = gd.SetpointStream()  # GUIDED flies the targets that come from now on, after the climb
        self._enter(Phase.TAKEOFF)
        return ACCEPTED

    def set_phase(self, now_s: float, phase: Phase) -> int:
        """Change mode; PX4's Offboard needs the proof of life of the setpoint stream."""
        if phase is Phase.OFFBOARD and self.autopilot == "px4" and not self.stream.proven(now_s):
            self.notice(SEVERITY_CRITICAL, "Offboard denied: no setpoint stream")
            return TEMPORARILY_REJECTED
        if phase is Phase.TAKEOFF:
            return self.takeoff(None)
        if phase is self.phase:
            return ACCEPTED
        if phase is Phase.RETURN:
            self._returning_down = False
        if phase is Phase.OFFBOARD and self.autopilot == "ardupilot":
            self.stream = gd.SetpointStream()  # GUIDED holds here until a target comes
        self._hold_here(phase)
        return ACCEPTED

    def land(self) -> int:
        """Land where the vehicle is."""
        self._hold_here(Phase.LAND)
        return ACCEPTED

    def terminate(self) -> int:
        """Flight termination: the motors stop at once, and for good."""
        self.terminated = True
        self.notice(SEVERITY_CRITICAL, "Flight termination active")
        self.mode_changed = True
        return ACCEPTED

    def setpoint(self, now_s: float, pos_ned: np.ndarray | None, vel_ned: np.ndarray | None) -> None:
        """A position and/or velocity setpoint in local NED (NaN on an axis it does not set)."""
        self.stream.add(now_s, pos_ned, vel_ned)

    # -- the step ---------------------------------------------------------------------------
    def step(self, now_s: float) -> None:
        """Check the failsafes, set the reference of the phase, fly the model one step, detect landing."""
        self._failsafes(now_s)
        self.ref = self._reference(now_s)
        motors = self.armed and not self.terminated and not (self.landed and self.ref[2] <= 0.05)
        self.quad.step(self.ref, self.dt_s, motors_on=motors)
        self.battery.drain(self.dt_s, float(self.quad.last_input[0]) if motors else 0.0)
        self._ground(now_s)

    def _failsafes(self, now_s: float) -> None:
        if self.phase is Phase.OFFBOARD and self.autopilot == "px4":
            if self.stream.age_s(now_s) > self.params.get("offboard_loss_s", 1.0):
                land = self.params.get("loss_action") == PX4_LOSS_ACTIONS["land"]
                self.notice(SEVERITY_WARNING, f"Failsafe: no offboard signal, {'land' if land else 'hold'}")
                self._hold_here(Phase.LAND if land else Phase.HOLD)

    def _reference(self, now_s: float) -> np.ndarray:
        pos = self.quad.pos_w
        speed = self.params.get("speed_xy_mps", 5.0)
        if self.phase is Phase.TAKEOFF and abs(pos[2] - self.hold_at[2]) < TAKEOFF_DONE_M:
            self.notice(SEVERITY_INFO, "Takeoff complete")
            self._enter(Phase.HOLD if self.autopilot == "px4" else Phase.OFFBOARD)
        if self.phase is Phase.OFFBOARD:
            return self._offboard_reference(now_s, pos, speed)
        if self.phase is Phase.RETURN:
            return self._return_reference(pos, speed)
        if self.phase is Phase.LAND:
            return self._descend(pos, speed)
        return gd.toward(pos, self.hold_at, self.leads, speed)

    def _descend(self, pos: np.ndarray, speed: float) -> np.ndarray:
        ref = gd.toward(pos, np.array([self.hold_at[0], self.hold_at[1], pos[2]]), self.leads, speed)
        ref[2] = pos[2] - self.leads.z_s * self.params.get("land_speed_mps", 0.7)
        return ref

    def _offboard_reference(self, now_s: float, pos: np.ndarray, speed: float) -> np.ndarray:
        sp = self.stream
        if self.autopilot == "ardupilot" and self.landed:  # GUIDED flies targets only after a takeoff
            return gd.toward(pos, self.hold_at, self.leads, speed)
        if sp.pos_ned is not None:
            goal = ned_to_enu(sp.pos_ned)
            goal = np.where(np.isnan(goal), self.hold_at, goal)
            return gd.toward(pos, goal, self.leads, speed)
        if sp.vel_ned is not None:
            if self.autopilot == "ardupilot" and sp.age_s(now_s) > GUIDED_VELOCITY_TIMEOUT_S:
                self.stream = gd.SetpointStream()
                self.hold_at = pos
                return gd.toward(pos, self.hold_at, self.leads, speed)
            vel = np.nan_to_num(ned_to_enu(sp.vel_ned))
            self.hold_at = pos
            return gd.at_velocity(pos, vel, self.leads)
        return gd.toward(pos, self.hold_at, self.leads, speed)

    def _return_reference(self, pos: np.ndarray, speed: float) -> np.ndarray:
        if self._returning_down:
            return self._descend(pos, speed)
        alt = max(self.params.get("return_alt_m", 10.0), self.hold_at[2])  # climb first, then fly home level
        goal = np.array([0.0, 0.0, alt]) if pos[2] > alt - 0.3 else np.array([pos[0], pos[1], alt])
        if math.hypot(pos[0], pos[1]) < 0.3 and abs(pos[2] - alt) < 0.3:
            self._returning_down = True
            self.hold_at = np.array([0.0, 0.0, 0.0])
        return gd.toward(pos, goal, self.leads, speed)

    def _ground(self, now_s: float) -> None:
        pos, vel = self.quad.pos_w, self.quad.vel_w
        if self.landed:
            if pos[2] > AIRBORNE_M:
                self.landed, self._low_since = False, math.nan
            elif self.armed and not math.isnan(self._landed_at):
                if now_s - self._landed_at >= self.params.get("disarm_land_s", 2.0) > 0.0:
                    self.armed = False
                    self.notice(SEVERITY_INFO, "Disarmed after landing")
            return
        if pos[2] < 0.05 and abs(vel[2]) < 0.3:
            self._low_since = now_s if math.isnan(self._low_since) else self._low_since
            if now_s - self._low_since >= 0.2:
                self.landed, self._landed_at = True, now_s
                self.notice(SEVERITY_INFO, "Landing detected")
                self.hold_at = pos
        else:
            self._low_since = math.nan
