"""Quadrotor simulation for zenoh-swarm: numpy + numba only (no zenoh, pydantic, swarm or agents).

How the pieces fit:
  params.py      QuadParams / ControlGains (frozen) -> float64 vectors for the kernels
  state.py       13-state layout [p, v, q_wxyz, omega_b], index constants, StateView
  dynamics.py    state_derivative (docs/paper.md eq. 10), ground_contact          @njit
  controller.py  control (eq. 11-13): position PD -> attitude ref -> torques @njit
  integrators.py rk4_step (zero-order hold on the input)                     @njit
  quadrotor.py   Quadrotor, QuadrotorBatch: stateful shells; simulate / step_many run many
                 control + RK4 + ground sub-steps in one njit call
  ready.py       what the quadrotor answers to an autopilot's requests (agents.vehicle.Vehicle):
                 always granted, link up, battery full
"""

from sim.controller import control
from sim.dynamics import ground_contact, state_derivative
from sim.integrators import rk4_step
from sim.params import ControlGains, QuadParams
from sim.quadrotor import Quadrotor, QuadrotorBatch, simulate, step_many
from sim.state import N_STATE, OMEGA, POS, QUAT, VEL, StateView, make_state

__all__ = [
    "N_STATE",
    "OMEGA",
    "POS",
    "QUAT",
    "VEL",
    "ControlGains",
    "QuadParams",
    "Quadrotor",
    "QuadrotorBatch",
    "StateView",
    "control",
    "ground_contact",
    "make_state",
    "rk4_step",
    "simulate",
    "state_derivative",
    "step_many",
]
