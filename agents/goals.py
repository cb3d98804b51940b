"""Own goals among others: who shares a goal, who has the right of way, progress and stalls (docs/goals.md).

The paper's formation term pulls every neighbour within range towards dd_ij. With goals of their own,
agents that want to pass each other would balance out in it, so an agent applies it only towards the
neighbours that share its goal (the same target and radius). Towards any other it keeps a one-sided
separation term (``clear_m``) against the neighbour extrapolated along its velocity, and two local,
deterministic rules break the symmetric jams: right of way (an agent near its goal steps aside for
one with farther to go) and a passing preference that grows while the agent makes no progress.

Pure functions of arrays and one small record of progress: no clock, no I/O. Their one implementation is
the compiled kernels of `agents.rules` (which the batch of agents runs); these are their NumPy face.
"""

from __future__ import annotations

import math

import numpy as np

from agents import rules
from agents.rules import (  # noqa: F401  (the rules' constants, named where the rules are explained)
    ARRIVE_TOL_M,
    BLOCKED_S,
    MAX_PREDICT_S,
    PROGRESS_M,
    SAME_GOAL_TOL_M,
    STALL_GROWTH_PER_S,
    STALL_MAX_FACTOR,
    STALL_S,
    YIELD_MARGIN_M,
    YIELD_NEAR_M,
    YIELD_WEIGHT,
)
from swarm.pso.params import PlannerParams
from swarm.world.neighbourhood import PeerView
from swarm.world.obstacles import ObstacleMap


def sharing(goals_m: np.ndarray, goal_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """(q,) bool: the neighbours whose target and radius (`goals_m`, NaN rows: none) are this agent's."""
    gx, gy = float(goal_xy[0]), float(goal_xy[1])
    return np.array([rules.shares_goal(g[0], g[1], g[2], gx, gy, radius_m) for g in goals_m], dtype=bool)


def neighbour_terms(
    view: PeerView, same: np.ndarray, left_m: float, params: PlannerParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per neighbour: the position planned against, dd_ij and the kernels' ``sep`` weight.

    A neighbour sharing the goal is a formation neighbour (sep 0, dd_ij, where it was heard). Any other
    is separation only (clear_m), extrapolated along its velocity to when this plan's reference is
    reached, and weighted YIELD_WEIGHT when this agent is within YIELD_NEAR_M of its goal (`left_m`)
    and the neighbour has YIELD_MARGIN_M farther to go than that.
    """
    q = len(same)
    out, desired, sep = np.empty((q, 2)), np.empty(q), np.empty(q)
    rules.neighbour_terms(
        np.ascontiguousarray(view.pos_m, dtype=float), np.ascontiguousarray(view.vel_mps, dtype=float),
        np.ascontiguousarray(view.goal_m, dtype=float), np.ascontiguousarray(view.age_s, dtype=float),
        np.asarray(same, dtype=bool), q, left_m, params.dd_ij_m, params.clear_m, params.tau_s, out, desired, sep,
    )  # fmt: skip
    return out, desired, sep


class GoalProgress:
    """How an agent advances towards its own target: its ``goal_status`` and how long it has stalled."""

    def __init__(self) -> None:
        """No target yet: no progress measured."""
        self.best = np.array([math.inf, 0.0])  # closest approach to the target so far, and when it last shrank

    @property
    def best_m(self) -> float:
        """The closest approach to the own target so far (inf before the first)."""
        return float(self.best[0])

    @property
    def best_s(self) -> float:
        """When it last shrank by PROGRESS_M."""
        return float(self.best[1])

    def reset(self) -> None:
        """A new target (or a new flight): progress is measured afresh."""
        self.best[0] = math.inf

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
        """Where the agent stands towards `target` (``messages.GoalStatus``), from what it senses.

        "arrived" within ARRIVE_TOL_M of it; "unreachable" for a point target inside an obstacle or
        taken by a landed neighbour; "blocked" when the best distance has not shrunk by PROGRESS_M for
        BLOCKED_S; else "going".
        """
        rows, n = obstacles.arrays()
        tx, ty = (math.nan, math.nan) if target is None else (target[0], target[1])
        code = rules.goal_status(
            now_s, xy[0], xy[1], target is not None, tx, ty, radius_m, rows, n,
            np.ascontiguousarray(view.pos_m, dtype=float), np.asarray(view.landed, dtype=bool), len(view.ids), c_m,
            self.best, math.hypot(tx - xy[0], ty - xy[1]),
        )  # fmt: skip
        return rules.GOAL_NAMES[code]

    def pass_gain(self, now_s: float, status: str, gain: float) -> float:
        """The passing preference's gain: `gain`, growing while the agent has made no progress."""
        return float(rules.pass_gain(now_s, rules.GOAL_NAMES.index(status), self.best[1], gain))
