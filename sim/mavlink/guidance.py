"""The pieces the flight logic is built of: the setpoint stream's proof of life, references, the battery.

The quadrotor model tracks a position reference with a PD law, a = kp (ref - p) - kd v per axis
(sim/controller.py). So a reference `(kd / kp) v` ahead of the vehicle makes it fly at v once the
velocity settles, which is how the stand-in follows velocity setpoints and caps the speed towards
a far position setpoint (the reference never runs further ahead than the speed limit allows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.params import ControlGains

STREAM_GAP_S = 0.5  # setpoints further apart than this are not "more than 2 Hz"
STREAM_PROOF_S = 1.0  # PX4: the stream must have run this long before Offboard engages
CLIMB_MPS, DESCEND_MPS = 2.0, 1.5


class SetpointStream:
    """When setpoints came: the start of the current unbroken stream and the last one, and the last setpoint."""

    def __init__(self) -> None:
        """No setpoint yet."""
        self.first_s = math.nan
        self.last_s = math.nan
        self.pos_ned: np.ndarray | None = None  # (3,), NaN on an axis the setpoint does not set
        self.vel_ned: np.ndarray | None = None

    def add(self, now_s: float, pos_ned: np.ndarray | None, vel_ned: np.ndarray | None) -> None:
        """A setpoint arrived at `now_s`: it starts a new stream if the last came more than STREAM_GAP_S ago."""
        if not now_s - self.last_s <= STREAM_GAP_S:  # NaN (no setpoint yet) starts one too
            self.first_s = now_s
        self.last_s = now_s
        self.pos_ned, self.vel_ned = pos_ned, vel_ned

    def age_s(self, now_s: float) -> float:
        """Seconds since the last setpoint (inf if none came)."""
        return math.inf if math.isnan(self.last_s) else now_s - self.last_s

    def proven(self, now_s: float) -> bool:
        """PX4's proof of life: setpoints at more than 2 Hz, for more than STREAM_PROOF_S, up to now."""
        return self.age_s(now_s) <= STREAM_GAP_S and now_s - self.first_s > STREAM_PROOF_S


class StreamRate:
    """The gaps between the setpoints that came, for a figure of the stream's steadiness (`summary`)."""

    MAX_GAPS = 1 << 20  # about 9 h at 30 Hz; beyond it the oldest half is dropped

    def __init__(self) -> None:
        """No setpoint yet."""
        self.count = 0
        self.last_s = math.nan
        self.gaps_s: list[float] = []

    def add(self, now_s: float) -> None:
        """A setpoint arrived at `now_s`."""
        if self.count:
            self.gaps_s.append(now_s - self.last_s)
            if len(self.gaps_s) > self.MAX_GAPS:
                del self.gaps_s[: self.MAX_GAPS // 2]
        self.count += 1
        self.last_s = now_s

    def summary(self) -> dict[str, float | int | None]:
        """Setpoints taken, their mean rate, the 5th percentile of the rate between two of them, the longest gap."""
        gaps = sorted(self.gaps_s)
        if not gaps:
            return {"setpoints": self.count, "mean_hz": None, "p5_hz": None, "max_gap_ms": None}
        p95 = gaps[min(len(gaps) - 1, math.ceil(0.95 * len(gaps)) - 1)]
        return {
            "setpoints": self.count,
            "mean_hz": round(len(gaps) / sum(gaps), 2) if sum(gaps) > 0 else None,
            "p5_hz": round(1.0 / p95, 2) if p95 > 0 else None,
            "max_gap_ms": round(1000.0 * gaps[-1], 1),
        }


@dataclass(frozen=True)
class Leads:
    """How far ahead of the vehicle a reference goes per m/s of wanted velocity: kd / kp, per axis (s)."""

    xy_s: float
    z_s: float

    @classmethod
    def of(cls, gains: ControlGains) -> Leads:
        """The leads of the model's controller gains."""
        return cls(gains.kd_xy / gains.kp_xy, gains.kd_z / gains.kp_z)


def toward(pos: np.ndarray, goal: np.ndarray, leads: Leads, speed_xy_mps: float) -> np.ndarray:
    """A reference (world) that brings the vehicle at `pos` to `goal` at no more than the speed limits."""
    d = goal - pos
    h = d[:2].copy()
    n = math.hypot(h[0], h[1])
    cap = leads.xy_s * speed_xy_mps
    if n > cap:
        h *= cap / n
    dz = min(max(d[2], -leads.z_s * DESCEND_MPS), leads.z_s * CLIMB_MPS)
    return np.array([pos[0] + h[0], pos[1] + h[1], pos[2] + dz])


def at_velocity(pos: np.ndarray, vel: np.ndarray, leads: Leads) -> np.ndarray:
    """A reference (world) that makes the vehicle at `pos` fly at `vel` (world, m/s) once settled."""
    return np.array([pos[0] + leads.xy_s * vel[0], pos[1] + leads.xy_s * vel[1], pos[2] + leads.z_s * vel[2]])


class Battery:
    """A 3-cell pack that drains with the thrust: a little when idle, about 8 A in a hover of the model."""

    CELLS = 3
    IDLE_A = 0.5
    AMPS_PER_N = 1.9  # the model hovers on 0.42 kg x 9.81 = 4.1 N

    def __init__(self, capacity_mah: float) -> None:
        """A full pack of `capacity_mah`."""
        self.capacity_mah = capacity_mah
        self.consumed_mah = 0.0
        self.current_a = self.IDLE_A

    def drain(self, dt_s: float, thrust_n: float) -> None:
        """Draw the current of `thrust_n` (N) for `dt_s`."""
        self.current_a = self.IDLE_A + self.AMPS_PER_N * max(0.0, thrust_n)
        self.consumed_mah += self.current_a * dt_s / 3.6

    @property
    def remaining(self) -> float:
        """What is left, 0 to 1."""
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        """The pack's voltage: 4.2 V a cell full, 3.5 V empty, less a sag of 10 mOhm under load."""
        return self.CELLS * (3.5 + 0.7 * self.remaining) - 0.01 * self.current_a
