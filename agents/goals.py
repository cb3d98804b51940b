"""Own goals among others: who shares a goal, who has the right of way, progress and stalls (docs/goals.md).

The paper's formation term pulls every neighbour within range towards dd_ij. With goals of their own,
agents that want to pass each other would balance out in it, so an agent applies it only towards the
neighbours that share its goal (the same target and radius). Towards any other it keeps a one-sided
separation term (``clear_m``) against the neighbour extrapolated along its velocity, and two local,
deterministic rules break the symmetric jams: right of way (an agent near its goal steps aside for
one with farther to go) and a passing preference that grows while the agent makes no progress.

Pure functions of arrays and one small record of progress: no clock, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.pso.params import PlannerParams
from swarm.world.neighbourhood import PeerView
from swarm.world.obstacles import ObstacleMap

SAME_GOAL_TOL_M = 1e-3  # two states with targets and radii this close share a goal (the formation term applies)
ARRIVE_TOL_M = 0.1  # "arrived": within this of the own target (of the circle of radius dd_ip around it)
PROGRESS_M = 0.1  # "blocked": the best distance to the target has not shrunk by this ...
BLOCKED_S = 15.0  # ... for this long
STALL_S = 2.0  # without progress for this long, the passing preference grows ...
STALL_GROWTH_PER_S = 1.0  # ... by this many times params.pass_gain per further second ...
STALL_MAX_FACTOR = 10.0  # ... up to this factor, and falls back as soon as the agent progresses again
YIELD_MARGIN_M = 1.0  # a neighbour with this much farther to go to its own target has the right of way:
YIELD_WEIGHT = 5.0  # the one-sided term towards it weighs this much, above the target term's rho,
YIELD_NEAR_M = 2.0  # when this agent is within this of its own target (far from it, it passes instead)
MAX_PREDICT_S = 0.5  # a neighbour with another goal is extrapolated along its velocity at most this far


def sharing(goals_m: np.ndarray, goal_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """(q,) bool: the neighbours whose target and radius (`goals_m`, NaN rows: none) are this agent's."""
    return np.abs(goals_m - (goal_xy[0], goal_xy[1], radius_m)).max(axis=1) <= SAME_GOAL_TOL_M


def neighbour_terms(
    view: PeerView, same: np.ndarray, left_m: float, params: PlannerParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per neighbour: the position planned against, dd_ij and the kernels' ``sep`` weight.

    A neighbour sharing the goal is a formation neighbour (sep 0, dd_ij, where it was heard). Any other
    is separation only (clear_m), extrapolated along its velocity to when this plan's reference is
    reached, and weighted YIELD_WEIGHT when this agent is within YIELD_NEAR_M of its goal (`left_m`)
    and the neighbour has YIELD_MARGIN_M farther to go than that.
    """
    nbr, goals = view.pos_m, view.goal_m
    if same.all():
        return nbr, np.full(len(same), params.dd_ij_m), np.zeros(len(same))
    left_j = np.abs(np.hypot(goals[:, 0] - nbr[:, 0], goals[:, 1] - nbr[:, 1]) - goals[:, 2])  # NaN: no target
    yields = (left_j > abs(left_m) + YIELD_MARGIN_M) & (abs(left_m) < YIELD_NEAR_M)
    sep = np.where(same, 0.0, np.where(yields, YIELD_WEIGHT, 1.0))
    desired = np.where(same, params.dd_ij_m, params.clear_m)
    ahead_s = np.minimum(view.age_s + params.tau_s, MAX_PREDICT_S)[:, None]
    return np.where(same[:, None], nbr, nbr + view.vel_mps * ahead_s), desired, sep


class GoalProgress:
    """How an agent advances towards its own target: its ``goal_status`` and how long it has stalled."""

    def __init__(self) -> None:
        """No target yet: no progress measured."""
        self.best_m = math.inf  # closest approach to the own target so far ...
        self.best_s = 0.0  # ... and when it last shrank by PROGRESS_M

    def reset(self) -> None:
        """A new target (or a new flight): progress is measured afresh."""
        self.best_m = math.inf

    def status(
        self,
        now_s: float,
        xy: tuple[float, float],
        target: tuple[float, float, float] | None,
        radius_m: float,
        obstacles: ObstacleMap,
        view: PeerView,
        c_m: float,
    ) -> str:
        """Where the agent stands towards `target` (``messages.GoalStatus``), from what it senses."""
        if target is None:
            return "none"
        tx, ty = target[0], target[1]
        err = abs(math.hypot(tx - xy[0], ty - xy[1]) - radius_m)
        if err < ARRIVE_TOL_M:
            self.best_m, self.best_s = err, now_s
            return "arrived"
        if radius_m == 0.0:  # a point target: can it be occupied at all?
            if obstacles.min_clearance(tx, ty) < 0.5 * c_m:
                return "unreachable"
            nbr, landed = view.pos_m, view.landed
            if landed.any() and np.hypot(nbr[landed, 0] - tx, nbr[landed, 1] - ty).min() < c_m:
                return "unreachable"
        if err < self.best_m - PROGRESS_M or self.best_m == math.inf:
            self.best_m, self.best_s = err, now_s
        return "blocked" if now_s - self.best_s > BLOCKED_S else "going"

    def pass_gain(self, now_s: float, status: str, gain: float) -> float:
        """The passing preference's gain: `gain`, growing while the agent has made no progress."""
        stall_s = now_s - self.best_s if status in ("going", "blocked") else 0.0
        return gain * min(STALL_MAX_FACTOR, 1.0 + STALL_GROWTH_PER_S * max(0.0, stall_s - STALL_S))
