"""Loading the compiled kernels before an agent joins: a member that answers is ready to fly.

The vehicle's and the planner's numba kernels compile on a cold cache (about 7 s) or load from it
(about 0.3 s). An agent process calls `warm_up` before it declares anything, so that no kernel is
first met inside the control loop, where loading it would stall every period for that long
(tests/unit/test_footprint.py checks that flying meets no kernel the warm-up missed).
"""

from __future__ import annotations

import numpy as np

from agents.config import AgentConfig
from sim.quadrotor import Quadrotor
from swarm.pso.kernels import apart_points, apart_step
from swarm.pso.planner import PsoPlanner
from swarm.wire.messages import StateMsg
from swarm.world.neighbourhood import NeighbourTable


def warm_up(cfg: AgentConfig) -> None:
    """Compile (cold numba cache) or load (warm) every kernel an agent of `cfg` flies with."""
    Quadrotor(dt_s=cfg.sim_dt_s).step(np.array([0.0, 0.0, 1.0]), 1.0 / cfg.control_rate_hz)
    PsoPlanner(cfg.params, seed=0).solve(
        np.zeros(2), np.ones(2), np.full((1, 2), 2.0), np.ones(1), np.full((1, 2), 1.5), dd_ip_m=cfg.params.dd_ip_m
    )
    table = NeighbourTable()
    table.update(
        StateMsg.model_construct(
            id="warm-up",
            seq=0,
            t_s=0.0,
            pos_m=(1.0, 0.0, 1.0),
            vel_mps=(0.0, 0.0, 0.0),
            target_m=None,
            radius_m=0.0,
            mode="flying",
        ),
        0.0,
    )
    table.around(0.0, 0.0, 3.0, 0.0, 3.0, 1.2, stale_s=0.5, hear_m=3.0, lost_s=np.inf)
    table.any_within(0.0, 0.0, 0.8, 0.0, 0.5)
    table.airborne_within(0.0, 0.0, 0.9, 0.0, 0.5, 0.2)
    table.lost_near(0.0, 0.0, 3.0, 0.0, 3.0)
    apart = np.empty((1, 2))
    apart_points(np.zeros(2), np.ones((1, 2)), np.zeros((1, 2)), np.ones(1), 1, 0.1, 0.5, 1.0, 1.0, 0.05, apart)
    apart_step(np.zeros(2), np.full(2, 0.4), apart, 1, 1.05, np.full((1, 2), 1.5), 1, 0.45, 0.4)
