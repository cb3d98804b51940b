"""Vehicle parameters and controller gains as frozen dataclasses, flattened once into float64 vectors.

Kernels in this package take only arrays and scalars (docs/design.md, packages), so each dataclass
has an ``as_array()`` whose layout is fixed by the ``P_*`` / ``G_*`` index constants below. The
dataclasses are the readable, validated form; the vectors are what the kernels index.

Vehicle: a Parrot AR.Drone 2.0 class quadrotor with its indoor hull (docs/paper.md, "Control").
Where no primary identification source was checked, the value is marked *estimate*.

Battery: the AR.Drone 2.0's stock pack is 1000 mAh at 11.1 V (3 cells), 11.1 Wh, and the maker
gives about 12 minutes of flight on it (Parrot's AR.Drone 2.0 product specification), so the
vehicle draws about 11.1 Wh / 0.2 h = 55.5 W in hover. The simulated vehicle drains its battery
from its collective thrust T by rotor-disc momentum theory, P = P_hover (T / (m g))^1.5: the
power of an ideal rotor grows with the thrust to the power 1.5, and the hover figure calibrates
it. A full battery so lasts about 12 minutes in hover, less while the vehicle climbs or turns
hard, and nothing is drawn with the motors off. The drain only reads the thrust: it changes
nothing of the flight's arithmetic (the battery's levels and what the agent does at them are in
``agents.config.AgentConfig``).
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np

# ---- QuadParams.as_array() layout ------------------------------------------------------------
P_MASS = 0  # kg
P_IXX = 1  # kg m^2
P_IYY = 2  # kg m^2
P_IZZ = 3  # kg m^2
P_F_MIN = 4  # N, minimum collective thrust
P_F_MAX = 5  # N, maximum collective thrust
P_TAU_XY_MAX = 6  # N m, |roll| and |pitch| torque limit
P_TAU_Z_MAX = 7  # N m, |yaw| torque limit
P_TILT_MAX = 8  # rad, tilt limit used by the position controller
P_G = 9  # m/s^2, gravity magnitude (acts along -z world)
P_DRAG = 10  # 1/s, linear translational drag per unit mass (dv -= drag * v)
P_GROUND_FRICTION = 11  # 1/s, horizontal velocity decay rate while in ground contact
P_ARM = 12  # m, rotor-to-centre distance (documentation / torque limit derivation only)
P_BATTERY_WH = 13  # Wh, the battery's capacity when full
P_HOVER_W = 14  # W, the electrical power drawn in hover (thrust m g)
N_PARAMS = 15

# ---- ControlGains.as_array() layout ----------------------------------------------------------
G_KP_XY = 0  # 1/s^2, horizontal position stiffness (per unit mass)
G_KD_XY = 1  # 1/s, horizontal velocity damping (per unit mass)
G_KP_Z = 2  # 1/s^2
G_KD_Z = 3  # 1/s
G_KP_ATT = 4  # 1/s^2, roll/pitch stiffness on 2 ln(q_err) (per unit inertia)
G_KD_ATT = 5  # 1/s, roll/pitch rate damping (per unit inertia)
G_KP_YAW = 6  # 1/s^2
G_KD_YAW = 7  # 1/s
N_GAINS = 8

_G_MPS2 = 9.81
_MASS_KG = 0.42
_THRUST_TO_WEIGHT = 2.2
_BATTERY_WH = 1.0 * 11.1  # 1000 mAh at 11.1 V
_HOVER_MIN = 12.0  # minutes of flight on a full battery


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters of the simulated quadrotor (SI units, body frame x-forward, z-up)."""

    # Parrot AR.Drone 2.0 spec sheet: 380 g with outdoor hull, 420 g with indoor hull; docs/paper.md too.
    mass_kg: float = _MASS_KG
    # Estimate. Diagonal inertia of the order of magnitude reported for the AR.Drone 2.0 in
    # grey-box identification work (published values disagree, Izz especially); not checked
    # against a primary source here.
    ixx_kgm2: float = 2.2e-3
    iyy_kgm2: float = 2.2e-3
    izz_kgm2: float = 3.0e-3
    # Rotor centre to body centre, estimate from the ~0.52 m x 0.52 m indoor-hull footprint.
    arm_m: float = 0.18
    # Rotors cannot pull downwards.
    f_min_n: float = 0.0
    # Estimate: thrust-to-weight 2.2, typical of small indoor quadrotors.
    f_max_n: float = _THRUST_TO_WEIGHT * _MASS_KG * _G_MPS2
    # Estimate: one rotor at a quarter of f_max on the arm: 0.18 m * 2.27 N ~ 0.41 N m.
    tau_xy_max_nm: float = 0.18 * _THRUST_TO_WEIGHT * _MASS_KG * _G_MPS2 / 4.0
    # Estimate: rotor drag torque ~ 2 cm lever of the thrust change (kappa = k_m / k_f ~ 0.02 m).
    tau_z_max_nm: float = 0.02 * _THRUST_TO_WEIGHT * _MASS_KG * _G_MPS2 / 2.0
    # Design choice for gentle indoor flight (AR.Drone firmware default max tilt is of this order).
    tilt_max_rad: float = math.radians(35.0)
    g_mps2: float = _G_MPS2
    # Linear drag, 1/s. Default 0: the paper's eq. 10 has none, and tests compare against it exactly.
    drag_per_s: float = 0.0
    # Crude ground contact: horizontal speed decays as exp(-rate * t) while touching z = 0.
    ground_friction_per_s: float = 20.0
    # AR.Drone 2.0 specification: 1000 mAh, 11.1 V; about 12 minutes of flight on it (module docstring).
    battery_wh: float = _BATTERY_WH
    hover_power_w: float = _BATTERY_WH * 60.0 / _HOVER_MIN

    def __post_init__(self) -> None:
        """Reject non-physical values with ValueError naming the field."""
        for name, value in zip(self.__dataclass_fields__, astuple(self), strict=True):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        for name in ("mass_kg", "ixx_kgm2", "iyy_kgm2", "izz_kgm2", "f_max_n", "g_mps2", "battery_wh"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.f_min_n < self.f_max_n:
            raise ValueError("f_min_n must satisfy 0 <= f_min_n < f_max_n")
        if not 0.0 < self.tilt_max_rad < math.pi / 2:
            raise ValueError("tilt_max_rad must be in (0, pi/2)")
        for name in ("tau_xy_max_nm", "tau_z_max_nm", "drag_per_s", "ground_friction_per_s", "arm_m", "hover_power_w"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def as_array(self) -> np.ndarray:
        """Return the parameters as a float64 vector (N_PARAMS,) indexed by the P_* constants."""
        p = np.empty(N_PARAMS, dtype=np.float64)
        p[P_MASS] = self.mass_kg
        p[P_IXX] = self.ixx_kgm2
        p[P_IYY] = self.iyy_kgm2
        p[P_IZZ] = self.izz_kgm2
        p[P_F_MIN] = self.f_min_n
        p[P_F_MAX] = self.f_max_n
        p[P_TAU_XY_MAX] = self.tau_xy_max_nm
        p[P_TAU_Z_MAX] = self.tau_z_max_nm
        p[P_TILT_MAX] = self.tilt_max_rad
        p[P_G] = self.g_mps2
        p[P_DRAG] = self.drag_per_s
        p[P_GROUND_FRICTION] = self.ground_friction_per_s
        p[P_ARM] = self.arm_m
        p[P_BATTERY_WH] = self.battery_wh
        p[P_HOVER_W] = self.hover_power_w
        return p


@dataclass(frozen=True)
class ControlGains:
    """PD gains of the position and attitude loops (docs/paper.md eq. 11-13), normalised.

    Position gains multiply the mass (u_pos = m (-kp e - kd v) + m g e3), attitude gains multiply
    the inertia (tau = J (-kp 2 ln q_err - kd omega)), so kp = wn^2 and kd = 2 zeta wn directly.
    Defaults and the measured step response are documented in sim/controller.py.
    """

    kp_xy: float = 9.0  # 1/s^2  (wn = 3 rad/s)
    kd_xy: float = 4.8  # 1/s    (zeta = 0.8)
    kp_z: float = 4.0  # 1/s^2  (wn = 2 rad/s)
    kd_z: float = 3.6  # 1/s    (zeta = 0.9)
    kp_att: float = 400.0  # 1/s^2  (wn = 20 rad/s)
    kd_att: float = 32.0  # 1/s    (zeta = 0.8)
    kp_yaw: float = 16.0  # 1/s^2  (wn = 4 rad/s; yaw torque authority is small)
    kd_yaw: float = 8.0  # 1/s    (zeta = 1)

    def __post_init__(self) -> None:
        """Reject negative or non-finite gains with ValueError naming the field."""
        for name, value in zip(self.__dataclass_fields__, astuple(self), strict=True):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")

    def as_array(self) -> np.ndarray:
        """Return the gains as a float64 vector (N_GAINS,) indexed by the G_* constants."""
        return np.array(astuple(self), dtype=np.float64)
