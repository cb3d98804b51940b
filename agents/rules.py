"""An agent's rules as numba kernels: its goal, its neighbours' terms, their uncertainty, the guard.

These are the one implementation of the rules that `agents.goals` and `agents.uncertainty` state
(their docstrings say why each rule is what it is; their Python functions call these). The compiled
plan of every agent (`agents.tick`) calls them on arrays, with no Python per agent or neighbour.
They follow the order of operations of those modules' NumPy forms exactly, so one agent and a
batch of agents give the same bits.
"""

from __future__ import annotations

import numpy as np

from swarm.kernels import njit
from swarm.pso.kernels import apart_points, apart_step, nearest_of_disk
from swarm.world.obstacle_kernels import min_clearance

# own goals among others (agents.goals)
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
# uncertain neighbours and the guard (agents.uncertainty)
AIRBORNE_Z_M = 0.2  # a peer at least this high is in the air: no takeoff under it
EVICT_STEP = 0.5  # an agent above a peer on the ground steps away by this fraction of h_max per plan,
EVICT_MARGIN_M = 0.05  # ... down to c + this from the others
NEAREST_M = 0.05  # a disk that covers the agent itself is planned this far from it, on the neighbour's side

# goal status codes (messages.GoalStatus, in this order)
G_NONE, G_GOING, G_ARRIVED, G_BLOCKED, G_UNREACHABLE = 0, 1, 2, 3, 4
GOAL_NAMES = ("none", "going", "arrived", "blocked", "unreachable")


@njit(cache=True, nogil=True)
def goal_status(
    now_s: float,
    x: float,
    y: float,
    has_target: bool,
    tx: float,
    ty: float,
    radius_m: float,
    obs: np.ndarray,
    n_obs: int,
    npos: np.ndarray,
    landed: np.ndarray,
    q: int,
    c_m: float,
    progress: np.ndarray,
    togo_m: float,
) -> int:
    """Where the agent stands towards its target (``GoalProgress.status``); `progress` is (best_m, best_s), updated.

    Progress is measured along the way to go, `togo_m` (the route's length, the straight distance
    when nothing is in the way), so that going round a wall counts as progress.
    """
    if not has_target:
        return G_NONE
    err = abs(np.hypot(tx - x, ty - y) - radius_m)
    if err < ARRIVE_TOL_M:
        progress[0] = err
        progress[1] = now_s
        return G_ARRIVED
    if radius_m == 0.0:  # a point target: can it be occupied at all?
        if min_clearance(obs, n_obs, tx, ty) < 0.5 * c_m:
            return G_UNREACHABLE
        best = np.inf
        for j in range(q):
            if landed[j]:
                best = min(best, np.hypot(npos[j, 0] - tx, npos[j, 1] - ty))
        if best < c_m:
            return G_UNREACHABLE
    err = abs(togo_m - radius_m)
    if err < progress[0] - PROGRESS_M or progress[0] == np.inf:
        progress[0] = err
        progress[1] = now_s
    return G_BLOCKED if now_s - progress[1] > BLOCKED_S else G_GOING


@njit(cache=True, nogil=True)
def pass_gain(now_s: float, status: int, best_s: float, gain: float) -> float:
    """The passing preference's gain, growing while the agent has made no progress (``GoalProgress.pass_gain``)."""
    stall_s = now_s - best_s if status == G_GOING or status == G_BLOCKED else 0.0
    return gain * min(STALL_MAX_FACTOR, 1.0 + STALL_GROWTH_PER_S * max(0.0, stall_s - STALL_S))


@njit(cache=True, nogil=True)
def shares_goal(gx: float, gy: float, gr: float, goal_x: float, goal_y: float, radius_m: float) -> bool:
    """Whether a neighbour's target and radius (NaN: none) are this agent's (``goals.sharing``)."""
    a = abs(gx - goal_x)
    b = abs(gy - goal_y)
    c = abs(gr - radius_m)
    if a != a or b != b or c != c:
        return False
    return max(a, max(b, c)) <= SAME_GOAL_TOL_M


@njit(cache=True, nogil=True)
def neighbour_terms(
    npos: np.ndarray,
    nvel: np.ndarray,
    ngoal: np.ndarray,
    age: np.ndarray,
    same: np.ndarray,
    q: int,
    left_m: float,
    dd_ij_m: float,
    clear_m: float,
    tau_s: float,
    out_pos: np.ndarray,
    desired: np.ndarray,
    sep: np.ndarray,
) -> None:
    """Per neighbour: the position planned against, dd_ij and the PSO's ``sep`` weight (``goals.neighbour_terms``)."""
    near_goal = abs(left_m) < YIELD_NEAR_M
    for j in range(q):
        if same[j]:
            out_pos[j, 0] = npos[j, 0]
            out_pos[j, 1] = npos[j, 1]
            desired[j] = dd_ij_m
            sep[j] = 0.0
            continue
        left_j = abs(np.hypot(ngoal[j, 0] - npos[j, 0], ngoal[j, 1] - npos[j, 1]) - ngoal[j, 2])
        yields = left_j > abs(left_m) + YIELD_MARGIN_M and near_goal  # NaN (no target): False
        sep[j] = YIELD_WEIGHT if yields else 1.0
        desired[j] = clear_m
        ahead = min(age[j] + tau_s, MAX_PREDICT_S)
        out_pos[j, 0] = npos[j, 0] + nvel[j, 0] * ahead
        out_pos[j, 1] = npos[j, 1] + nvel[j, 1] * ahead


@njit(cache=True, nogil=True)
def uncertainty_m(age_s: float, speed_mps: float, accel_mps2: float) -> float:
    """The radius r(age) around a neighbour's extrapolated position within which it is now (``uncertainty``)."""
    age = max(age_s, 0.0)
    return min(0.5 * accel_mps2 * age * age, 2.0 * speed_mps * age)


@njit(cache=True, nogil=True)
def nearest_possible(ox: float, oy: float, nx: float, ny: float, r_m: float) -> tuple[float, float]:
    """The point of the disk (centre (nx, ny), radius r_m > 0) nearest to (ox, oy) (``uncertainty.nearest_possible``).

    A disk that covers (ox, oy) gives the point NEAREST_M from it towards the centre (or along +x when
    the centre is the agent's own position).
    """
    return nearest_of_disk(ox, oy, nx, ny, r_m, NEAREST_M)


@njit(cache=True, nogil=True)
def speed_factor(r_max_m: float, slow_m: float, hold_m: float) -> float:
    """The step factor for the largest uncertainty in range: 1 up to `slow_m`, 0 from `hold_m`, linear between."""
    if r_max_m <= slow_m:
        return 1.0
    return max(0.0, (hold_m - r_max_m) / (hold_m - slow_m))


@njit(cache=True, nogil=True)
def lateness_factor(lateness_s: float, tau_s: float) -> float:
    """The step factor of an agent whose own loop ran `lateness_s` late recently (``uncertainty``)."""
    return 1.0 if lateness_s <= tau_s else tau_s / lateness_s


@njit(cache=True, nogil=True)
def guard_uncertain(
    ox: float,
    oy: float,
    nbr: np.ndarray,
    age: np.ndarray,
    q: int,
    speed_mps: float,
    accel_mps2: float,
    guard_m: float,
    stale_s: float,
    slow_m: float,
    hold_m: float,
    health: np.ndarray,
) -> None:
    """Move each neighbour of `nbr` (in place) to the nearest point of where it could be; the agent's health.

    `health` gets (late count, largest uncertainty, step factor) (``uncertainty.guard_uncertain``).
    """
    late = 0
    r_all = 0.0
    r_near = 0.0
    for j in range(q):
        r = uncertainty_m(age[j], speed_mps, accel_mps2)
        if r > 0.0:
            nbr[j, 0], nbr[j, 1] = nearest_possible(ox, oy, nbr[j, 0], nbr[j, 1], r)
        if np.hypot(nbr[j, 0] - ox, nbr[j, 1] - oy) < guard_m:
            r_near = max(r_near, r)
        r_all = max(r_all, r)
        if age[j] > stale_s:
            late += 1
    health[0] = late
    health[1] = r_all
    health[2] = speed_factor(r_near, slow_m, hold_m)


@njit(cache=True, nogil=True)
def keep_apart(
    ox: float,
    oy: float,
    h: np.ndarray,
    npos: np.ndarray,
    nvel: np.ndarray,
    age: np.ndarray,
    nz: np.ndarray,
    landed: np.ndarray,
    q: int,
    obs: np.ndarray,
    m: int,
    speed: float,
    c_m: float,
    guard_margin_m: float,
    clearance_m: float,
    obstacle_guard_m: float,
    h_max_m: float,
    tau_s: float,
    peer_speed_mps: float,
    peer_accel_mps2: float,
    scratch: np.ndarray,
) -> int:
    """Keep the step `h` (in place) out of every neighbour's guard (``uncertainty.keep_apart``).

    Returns 0 when h was kept, 1 when it was moved, 2 when the agent steps away from a peer on the ground.
    """
    if q == 0:
        return 0
    gap = c_m + guard_margin_m
    evict = False
    z_min = np.inf
    for j in range(q):
        z_min = min(z_min, nz[j])
    if z_min < AIRBORNE_Z_M:
        n_below = 0
        sx = 0.0
        sy = 0.0
        for j in range(q):
            d = np.hypot(npos[j, 0] - ox, npos[j, 1] - oy)
            if d < clearance_m and nz[j] < AIRBORNE_Z_M and not landed[j]:
                sx += npos[j, 0]
                sy += npos[j, 1]
                n_below += 1
        if n_below > 0:
            ax = ox - sx / n_below
            ay = oy - sy / n_below
            n = np.hypot(ax, ay)
            step = EVICT_STEP * h_max_m * speed
            if n > 1e-9:
                h[0] = step * (ax / n)
                h[1] = step * (ay / n)
            else:
                h[0] = step * 1.0
                h[1] = step * 0.0
            gap = c_m + EVICT_MARGIN_M
            evict = True
    own = np.empty(2)
    own[0] = ox
    own[1] = oy
    apart_points(own, npos, nvel, age, q, tau_s, MAX_PREDICT_S, peer_speed_mps, peer_accel_mps2, NEAREST_M, scratch)
    moved = apart_step(own, h, scratch, q, gap, obs, m, obstacle_guard_m, h_max_m) > 0
    return 2 if evict else int(moved)
