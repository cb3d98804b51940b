"""How far a neighbour could be from where the agent plans it, and what the agent does about it.

A neighbour's state is `age_s` old when the agent plans (its transit time plus the time since it
arrived, ``swarm.world.neighbourhood``). The agent plans against the neighbour extrapolated along its last
velocity; since that state the neighbour may have turned, braked or sped up, within its bounds
(``AgentConfig.peer_speed_mps``, ``peer_accel_mps2``). Its deviation from the extrapolation is then at most

    r(age) = min(a_max age^2 / 2, 2 v_max age)

(the acceleration bound, and the two displacements of at most v_max age each). The planner keeps clear
of that whole disk: the neighbour is planned at the disk's point nearest to the agent, which enlarges its
separation guard by r. When some neighbour in range is more uncertain than ``slow_uncertainty_m``, the
step is shortened, down to a hold at ``hold_uncertainty_m`` (docs/network.md). Loop lateness counts
too: a neighbour's reported lateness adds to its state's age (``peer_lag_s``), and the agent's own
shortens its step (``lateness_factor``).

The guard in the planner's cost is steep but summed: squeezed from several sides, the cheapest plan
may trade a little intrusion on one neighbour for less on others. So the planned step is then kept
apart (``keep_apart``): it never ends within the guard of where a neighbour could be at that time, and
a step that starts within it does not get closer.

Pure functions of arrays: no clock, no I/O. Their one implementation is the compiled kernels of
`agents.rules` (which the batch of agents runs); these are their NumPy face.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from agents import rules
from agents.rules import AIRBORNE_Z_M, EVICT_MARGIN_M, EVICT_STEP, NEAREST_M  # noqa: F401  (the rules' constants)

if TYPE_CHECKING:
    from agents.config import AgentConfig
    from swarm.pso.params import PlannerParams
    from swarm.wire.messages import HealthMsg
    from swarm.world.neighbourhood import PeerView


def takeoff_clearance_m(params: PlannerParams) -> float:
    """A takeoff from the ground waits while a peer flies nearer than this; such a peer steps away.

    Half the guard margin beyond c: a crowd's members settle at the guard distance, which must not
    hold a takeoff back, and a takeoff next to a peer just beyond c would start a pass at c.
    """
    return params.c_m + 0.5 * params.guard_margin_m


class Health(NamedTuple):
    """What an agent knows of its own picture, at its last plan (published in its state)."""

    late: int  # neighbours planned with whose state arrived longer ago than stale_s
    lost: int  # peers last heard within range whose state is older than keep_s (no longer planned with)
    uncertainty_m: float  # the largest r of a neighbour planned with
    speed: float  # the step factor in force: 1 flying, 0 holding


HEALTHY = Health(0, 0, 0.0, 1.0)


def uncertainty_m(age_s: np.ndarray, speed_mps: float, accel_mps2: float) -> np.ndarray:
    """(q,) the radius r(age) around each extrapolated position within which the neighbour is now."""
    return np.array([rules.uncertainty_m(a, speed_mps, accel_mps2) for a in np.asarray(age_s, dtype=float)])


def nearest_possible(own_xy: np.ndarray, nbr_m: np.ndarray, r_m: np.ndarray) -> np.ndarray:
    """(q, 2) the point of each disk (centre `nbr_m`, radius `r_m`) nearest to `own_xy`.

    A disk that covers `own_xy` gives the point NEAREST_M from it towards the centre (or along +x when
    the centre is the agent's own position), so the guard pushes the agent away from the neighbour.
    """
    out = np.array(nbr_m, dtype=float).reshape(-1, 2)
    ox, oy = float(own_xy[0]), float(own_xy[1])
    for j, r in enumerate(np.asarray(r_m, dtype=float)):
        if r > 0.0:
            out[j] = rules.nearest_possible(ox, oy, out[j, 0], out[j, 1], r)
    return out


def speed_factor(r_max_m: float, slow_m: float, hold_m: float) -> float:
    """The step factor for the largest uncertainty in range: 1 up to `slow_m`, 0 from `hold_m`, linear between."""
    return float(rules.speed_factor(r_max_m, slow_m, hold_m))


def lateness_factor(lateness_s: float, tau_s: float) -> float:
    """The step factor of an agent whose own loop ran `lateness_s` late recently (it fades, ``agents.live.loop``).

    A plan is a step for the next tau; a loop that runs late flies it for longer before it can react
    again. So the step is shortened to what a punctual agent covers in tau: tau / lateness once the
    lateness exceeds tau (1 below: one planning period of jitter is within the guard margin).
    """
    return float(rules.lateness_factor(lateness_s, tau_s))


def peer_lag_s(health: HealthMsg | None, keep_s: float) -> float:
    """How much older than its transit a neighbour's state is to be taken: the lateness it reports.

    A neighbour whose loop runs late flies on a plan that old before it reacts again, so its state
    is as uncertain as one that much older (at most `keep_s`: a wild value does not hold its
    neighbours for longer than a silent peer would before it counts as lost). A neighbour that flies a
    vehicle behind an autopilot also reports how old its vehicle's position is (`telemetry_age_ms`):
    its state is that much older too, so a neighbour whose autopilot link is lost grows uncertain as
    a silent one would, though its states keep coming.
    """
    if health is None:
        return 0.0
    return min((health.lateness_ms + (health.telemetry_age_ms or 0.0)) * 1e-3, keep_s)


def guard_uncertain(
    own_xy: np.ndarray, nbr_m: np.ndarray, age_s: np.ndarray, lost: int, cfg: AgentConfig
) -> tuple[np.ndarray, Health]:
    """Each neighbour moved to the nearest point of where it could be, and the agent's `Health`.

    A neighbour is planned at `nbr_m`, its state `age_s` old. The step factor comes from the
    neighbours whose disk reaches the guard; `lost` (``NeighbourTable.lost_near``) is reported as is.
    """
    p = cfg.params
    nbr = np.array(nbr_m, dtype=float).reshape(-1, 2)
    health = np.empty(3)
    age = np.ascontiguousarray(age_s, dtype=float)
    rules.guard_uncertain(float(own_xy[0]), float(own_xy[1]), nbr, age, len(age), cfg.peer_speed_mps,
                          cfg.peer_accel_mps2, p.c_m + p.guard_margin_m, cfg.stale_s, cfg.slow_uncertainty_m,
                          cfg.hold_uncertainty_m, health)  # fmt: skip
    return nbr, Health(int(health[0]), lost, float(health[1]), float(health[2]))


def keep_apart(
    own_xy: np.ndarray, h: np.ndarray, view: PeerView, obs: np.ndarray, speed: float, cfg: AgentConfig
) -> int:
    """Change the step `h` (2,) in place so that it ends no nearer than the guard to any neighbour in `view`.

    Each neighbour is taken where it could be nearest to the agent when the step ends: its heard
    position followed along its velocity for its age plus tau (at most ``MAX_PREDICT_S``), then the
    point of its uncertainty disk nearest to the agent. ``swarm.pso.kernels.apart_step`` moves h to
    the nearest step that stays the guard distance (c + guard margin) from each of those points, or
    no closer to one it is already within, and as far from the sensed obstacle points `obs` (m, 2)
    as the obstacle guard. Off with the guard (``PlannerParams.guard``) or with
    ``PlannerParams.keep_apart``. Returns 0 when h was kept, 1 when it was moved, 2 when the agent
    steps away from a peer on the ground (below).

    An agent that hovers within ``takeoff_clearance_m`` of a peer on the ground that is not landed
    (one restarted beneath it waits to take off) steps straight away from it instead, by
    EVICT_STEP x h_max x `speed` (the step factor in force), as far as c + EVICT_MARGIN_M from the
    others allows: the guard's cost, balanced between that peer and a crowd around, can hold it
    there. Surrounded within the guard on every side, the kept step is 0: the agent holds.
    """
    p = cfg.params
    q = len(view.ids)
    if not (p.guard and p.keep_apart) or q == 0:
        return 0
    c = np.ascontiguousarray
    z = view.z_m if view.z_m is not None else np.full(q, np.inf)
    obs = c(obs, dtype=float).reshape(-1, 2)
    return int(rules.keep_apart(
        float(own_xy[0]), float(own_xy[1]), h, c(view.pos_m, dtype=float), c(view.vel_mps, dtype=float),
        c(view.age_s, dtype=float), c(z, dtype=float), np.asarray(view.landed, dtype=bool), q, obs, len(obs), speed,
        p.c_m, p.guard_margin_m, takeoff_clearance_m(p), p.obstacle_guard_m, p.h_max_m, p.tau_s, cfg.peer_speed_mps,
        cfg.peer_accel_mps2, np.empty((q, 2)),
    ))  # fmt: skip
