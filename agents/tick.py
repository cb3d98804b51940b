"""One control period of many agents in one compiled call: the vehicle, the modes and Algorithm 1.

`tick_agent` is `AgentCore`'s tick for agent i of a batch (`agents.batch.CoreBatch`): climb or
descend towards the altitude in force, step the simulated vehicle in its 2 ms RK4 sub-steps, change
mode at the takeoff altitude or on the ground, and plan when Algorithm 1 says so (every tau, and at
once when a fresh neighbour is closer than c): the view of the neighbour table, the obstacles
sensed, the goal and its status, the neighbours' terms and uncertainty, the PSO, the step kept out
of every guard, and the new reference x(t) + h* (eq. 8). `tick_all` runs every agent of a batch on
every core (numba's `prange`); each agent reads the shared obstacles and writes only its own rows,
and draws its random numbers from its own stream, so the result does not depend on how many
threads run it. `tick_each` is the same loop on one thread (one agent: no thread start-up).

The per-agent state is three arrays whose columns are named below: `fs` (floats), `ist` (integers)
and `cf` (the configuration's scalars); the vehicle is a row of `xs` (sim/state.py's layout).
"""

from __future__ import annotations

import math

import numpy as np

from agents.rules import (
    G_UNREACHABLE,
    goal_status,
    guard_uncertain,
    keep_apart,
    lateness_factor,
    neighbour_terms,
    pass_gain,
    shares_goal,
)
from agents.uncertainty import AIRBORNE_Z_M
from sim.params import P_BATTERY_WH, P_G, P_HOVER_W, P_MASS
from sim.quadrotor import advance
from swarm.kernels import njit, prange
from swarm.pso import kernels as pk
from swarm.world import route
from swarm.world.fence import MARGIN_M as FENCE_MARGIN_M
from swarm.world.fence import as_walls, clip_step, nearest_inside
from swarm.world.fence import signed_distance as fence_distance
from swarm.world.neighbourhood import (
    LANDED,
    T_GR,
    T_GX,
    T_GY,
    T_LOST,
    T_PX,
    T_PY,
    T_PZ,
    T_SEEN,
    T_VX,
    T_VY,
    airborne_within,
    any_within,
    around_slots,
    hold_out,
    lost_near,
    remove_slot,
)
from swarm.world.obstacle_kernels import sensed_points

# modes (messages.Mode, in this order)
M_LANDED, M_TAKEOFF, M_FLYING, M_LANDING = 0, 1, 2, 3
MODE_NAMES = ("landed", "takeoff", "flying", "landing")
LAND_Z_M = 0.03  # below this in `landing` the motors stop
TAKEOFF_TOL_M = 0.1  # `takeoff` becomes `flying` within this of the takeoff altitude
TICK_TOL = 1e-6  # swarm.pso.planner.should_plan's tolerance, in units of tau

# fs: (N, NF) float64
F_REF = 0  # 0, 1, 2: the reference the controller tracks
F_ALT = 3  # the altitude in force
F_ZREF = 4  # the z reference, ramped towards F_ALT (takeoff) or 0 (landing)
F_HOVER = 5  # 5, 6: held when there is no target
F_LAST_PLAN = 7  # -inf: never planned
F_TGT = 8  # 8, 9, 10: the own target (x NaN: none)
F_RADIUS = 11  # dd_ip around it
F_HOLD = 12  # 12, 13: where an unreachable target is waited for (x NaN: none)
F_BEST_M = 14  # closest approach to the target so far ...
F_BEST_S = 15  # ... and when it last shrank by PROGRESS_M
F_COST = 16  # L_i(h*) of the last plan
F_CLOSEST = 17  # the closest fresh neighbour seen at any plan
F_LATENESS = 18  # the loop's lateness (s), as the loop reported it
F_UNC = 19  # health: the largest uncertainty of a neighbour planned with (m)
F_SPEED = 20  # health: the step factor in force
F_WARM = 21  # 21, 22: the last h* (the PSO's warm start)
F_POS = 23  # 23, 24, 25: the vehicle's position at the last tick
F_ROUTE = 26  # the route to the target: a row of swarm.world.route (R_*), kept between plans
F_WAY = F_ROUTE + route.R_COLS  # F_WAY, +1: the point the last plan headed for (the target, or a route's point)
F_HEARD = F_WAY + 2  # the last time it heard a peer's state or the operator (-inf: never: a lone agent)
F_LOSS_AT = F_WAY + 3  # when its link loss began
F_HOME = F_WAY + 4  # F_HOME, +1: where it last took off
F_BATTERY = F_WAY + 6  # the battery's remaining charge, 0 to 1 (the simulated vehicle's; `drain`)
NF = F_WAY + 7
# ist: (N, NI) int64
I_MODE = 0
I_GOAL = 1  # rules.G_*
I_PLANS = 2
I_KEPT = 3
I_EVICT = 4
I_LATE = 5  # health: neighbours planned with whose state is older than stale_s
I_LOST = 6  # health: peers last heard within range, older than keep_s
I_HAS_WARM = 7
I_WAIT = 8  # out: the slot of a peer that flies above a takeoff (-1: none)
I_PLANNED = 9  # out: 1 if the agent planned at its last tick (P_DUE: it is to plan, `plan_due`)
P_DUE = 2
I_NNB = 10  # how many neighbours it planned with (their peer indices in `nbrs`)
I_SIM = 11  # 1: the batch steps its simulated vehicle; 0: the vehicle is outside (its state is written in)
I_ESTOP = 12  # 1: an emergency stop is in force (descend at C_ESTOP, stay down until a takeoff)
I_LOSS = 13  # link loss: L_NONE, L_HOLD (holding, or returning home) or L_LANDING (its failsafe landed it)
I_MEMBERS = 14  # how many live peers liveliness shows it (set by the batch): a live member is a working link
I_BATTERY = 15  # the battery failsafe: B_OK, B_LOW (below the warning level), B_RETURN (heading home), B_LANDING
NI = 16
L_NONE, L_HOLD, L_LANDING = 0, 1, 2
B_OK, B_LOW, B_RETURN, B_LANDING = 0, 1, 2, 3
HOME_TOL_M = 0.1  # the battery failsafe lands once within this of where it took off
A_HOLD, A_LAND, A_RETURN = 0, 1, 2  # link_loss_action
# cf: (N, NC) float64, from AgentConfig and PlannerParams
C_STALE, C_KEEP, C_LOST, C_PEER_SPEED, C_PEER_ACCEL = 0, 1, 2, 3, 4
C_SLOW_UNC, C_HOLD_UNC, C_HEAR, C_CLIMB = 5, 6, 7, 8
C_C, C_RANGE, C_TAU, C_DOBS, C_DDIJ, C_CLEAR, C_MARGIN, C_OBS_GUARD, C_HMAX, C_GAIN = (
    9,
    10,
    11,
    12,
    13,
    14,
    15,
    16,
    17,
    18,
)
C_GUARD, C_KEEP_APART, C_WARM, C_NP, C_NI, C_NPOL = 19, 20, 21, 22, 23, 24
C_ROUTE = 25  # the route's clearance (0: no route)
C_ESTOP = 26  # the emergency stop's descent rate (m/s)
C_LOSS, C_LOSS_LAND, C_LOSS_ACT = 27, 28, 29  # link_loss_s (0: off), link_loss_land_s, link_loss_action (A_*)
C_BATT_WARN, C_BATT_CRIT = 30, 31  # battery_warning, battery_critical (fractions of a full battery)
C_CHECKS = 32  # the freshness checks of a peer's state (swarm.world.neighbourhood.CHECK_*; all but in tests)
NC = 33
E_REF = 1  # tick_agent's error: the reference is not finite (the vehicle cannot step)


@njit(cache=True, nogil=True)
def _should_plan(
    i: int, now_s: float, x: float, y: float, fs: np.ndarray, cf: np.ndarray, tcount: np.ndarray, ttf: np.ndarray
) -> bool:
    """Algorithm 1's trigger (``swarm.pso.planner.should_plan``): every tau, and at once when a d_ij < c."""
    last = fs[i, F_LAST_PLAN]
    if last == -np.inf or any_within(tcount, ttf, i, x, y, cf[i, C_C], now_s, cf[i, C_STALE]):
        return True
    tau = cf[i, C_TAU]
    return math.floor(now_s / tau + TICK_TOL) > math.floor(last / tau + TICK_TOL)


@njit(cache=True, nogil=True)
def _expire_lost(
    i: int,
    now_s: float,
    cf: np.ndarray,
    tcount: np.ndarray,
    tpeer: np.ndarray,
    ttf: np.ndarray,
    tseq: np.ndarray,
    tflags: np.ndarray,
    tgone: np.ndarray,
    tngone: np.ndarray,
) -> None:
    """Forget the peers lost for longer than lost_s (held out for stale_s, as a departure)."""
    j = 0
    while j < tcount[i]:
        lost_at = ttf[i, j, T_LOST]
        if lost_at == lost_at and now_s - lost_at > cf[i, C_LOST]:
            k = tpeer[i, j]
            remove_slot(tcount, tpeer, ttf, tseq, tflags, i, k)
            if tngone[i] < tgone.shape[1]:
                hold_out(tgone, tngone, i, k, now_s, cf[i, C_STALE])
        else:
            j += 1


@njit(cache=True, nogil=True)
def _land_at(i: int, fs: np.ndarray, ist: np.ndarray, at: int) -> None:
    """A failsafe lands agent i on the point in fs columns `at`, `at` + 1: held there as it descends."""
    ist[i, I_MODE] = M_LANDING
    fs[i, F_HOVER] = fs[i, at]
    fs[i, F_HOVER + 1] = fs[i, at + 1]
    fs[i, F_REF] = fs[i, at]
    fs[i, F_REF + 1] = fs[i, at + 1]


@njit(cache=True, nogil=True)
def _link_loss(i: int, now_s: float, fs: np.ndarray, ist: np.ndarray, cf: np.ndarray, tcount: np.ndarray,
               ttf: np.ndarray) -> None:  # fmt: skip
    """The link-loss failsafe: hold (or head home) after link_loss_s without a word, land after link_loss_land_s more.

    Heard is a live peer (liveliness: wherever it flies, even out of hearing of its states), a peer's
    state (its table's receipt times) or the operator's heartbeat (F_HEARD, set by the runtime); an
    agent that never heard anyone is alone, not cut off. A word heard again ends it, and an agent its
    failsafe was landing climbs back; one already down stays down.
    """
    heard = now_s if ist[i, I_MEMBERS] > 0 else fs[i, F_HEARD]
    for j in range(tcount[i]):
        heard = max(heard, ttf[i, j, T_SEEN])
    fs[i, F_HEARD] = heard
    state, mode = ist[i, I_LOSS], ist[i, I_MODE]
    silent = cf[i, C_LOSS] > 0.0 and heard > -np.inf and now_s - heard > cf[i, C_LOSS] and ist[i, I_ESTOP] == 0
    silent = silent and ist[i, I_BATTERY] < B_RETURN  # the battery failsafe goes first: home, not where it is
    if not silent:
        if state == L_LANDING and mode == M_LANDING:  # back before it landed: fly on
            ist[i, I_MODE] = M_TAKEOFF
            fs[i, F_LAST_PLAN] = -np.inf
        ist[i, I_LOSS] = L_NONE
        return
    if state == L_NONE and (mode == M_FLYING or mode == M_TAKEOFF):
        fs[i, F_LOSS_AT] = now_s
        ist[i, I_LOSS] = L_HOLD
        at = F_HOME if cf[i, C_LOSS_ACT] == A_RETURN else F_POS
        fs[i, F_HOVER] = fs[i, at]
        fs[i, F_HOVER + 1] = fs[i, at + 1]
        fs[i, F_LAST_PLAN] = -np.inf
        if cf[i, C_LOSS_ACT] != A_LAND:
            return
    elif not (state == L_HOLD and now_s - fs[i, F_LOSS_AT] > cf[i, C_LOSS_LAND] and mode == M_FLYING):
        return
    ist[i, I_LOSS] = L_LANDING
    _land_at(i, fs, ist, F_POS)  # where it is


@njit(cache=True, nogil=True)
def drain(i: int, dt_s: float, u: np.ndarray, fs: np.ndarray, qp: np.ndarray) -> None:
    """Draw agent i's battery down for `dt_s` at the power its last thrust takes (sim/params.py, "Battery").

    Rotor-disc momentum theory: the power grows with the thrust to the power 1.5, calibrated by the
    power in hover. It only reads the thrust, so that the flight is the same with a battery or without.
    """
    thrust = max(u[i, 0], 0.0) / (qp[P_MASS] * qp[P_G])
    power_w = qp[P_HOVER_W] * thrust * math.sqrt(thrust)
    fs[i, F_BATTERY] = max(fs[i, F_BATTERY] - power_w * dt_s / (3600.0 * qp[P_BATTERY_WH]), 0.0)


@njit(cache=True, nogil=True)
def _battery(i: int, fs: np.ndarray, ist: np.ndarray, cf: np.ndarray) -> None:
    """The battery failsafe: say so below battery_warning; below battery_critical head home and land there.

    Home is where it last took off (F_HOME). It heads there as it holds a point (F_HOVER), planning
    with its neighbours all the way so that it keeps clear of them, and lands within HOME_TOL_M of
    it with its horizontal reference on it. An emergency stop overrides it; the fence still clips
    its steps; link loss yields to it. A charge does not come back: once down, it stays down (a
    takeoff lands again at once).
    """
    charge = fs[i, F_BATTERY]
    state, mode = ist[i, I_BATTERY], ist[i, I_MODE]
    if charge >= cf[i, C_BATT_CRIT]:
        ist[i, I_BATTERY] = B_LOW if charge < cf[i, C_BATT_WARN] else B_OK
        return
    if ist[i, I_ESTOP] == 1 or not (mode == M_FLYING or mode == M_TAKEOFF):
        return
    if state < B_RETURN or state == B_LANDING:  # just reached, or taken off again: home
        ist[i, I_BATTERY] = B_RETURN
        fs[i, F_HOVER] = fs[i, F_HOME]
        fs[i, F_HOVER + 1] = fs[i, F_HOME + 1]
        fs[i, F_LAST_PLAN] = -np.inf
    if np.hypot(fs[i, F_POS] - fs[i, F_HOME], fs[i, F_POS + 1] - fs[i, F_HOME + 1]) < HOME_TOL_M:
        ist[i, I_BATTERY] = B_LANDING
        _land_at(i, fs, ist, F_HOME)


@njit(cache=True, nogil=True)
def plan_agent(
    i: int,
    now_s: float,
    fs: np.ndarray,
    ist: np.ndarray,
    rng: np.ndarray,
    pp: np.ndarray,
    cf: np.ndarray,
    nbrs: np.ndarray,
    tcount: np.ndarray,
    tpeer: np.ndarray,
    ttf: np.ndarray,
    tseq: np.ndarray,
    tflags: np.ndarray,
    tgone: np.ndarray,
    tngone: np.ndarray,
    obs: np.ndarray,
    n_obs: int,
    fence: np.ndarray,
) -> None:
    """Algorithm 1's plan for agent i at its position of this tick (``AgentCore``'s docstring)."""
    x = fs[i, F_POS]
    y = fs[i, F_POS + 1]
    _expire_lost(i, now_s, cf, tcount, tpeer, ttf, tseq, tflags, tgone, tngone)
    slots = np.empty(max(tcount[i], 1), dtype=np.int64)
    q = around_slots(
        tcount,
        ttf,
        tflags,
        i,
        x,
        y,
        cf[i, C_RANGE],
        now_s,
        cf[i, C_KEEP],
        cf[i, C_PEER_SPEED],
        cf[i, C_STALE],
        cf[i, C_HEAR],
        cf[i, C_LOST],
        slots,
    )
    npos = np.empty((q, 2))
    nvel = np.empty((q, 2))
    ngoal = np.empty((q, 3))
    age = np.empty(q)
    nz = np.empty(q)
    landed = np.empty(q, dtype=np.bool_)
    for j in range(q):
        s = slots[j]
        npos[j, 0] = ttf[i, s, T_PX]
        npos[j, 1] = ttf[i, s, T_PY]
        nvel[j, 0] = ttf[i, s, T_VX]
        nvel[j, 1] = ttf[i, s, T_VY]
        ngoal[j, 0] = ttf[i, s, T_GX]
        ngoal[j, 1] = ttf[i, s, T_GY]
        ngoal[j, 2] = ttf[i, s, T_GR]
        age[j] = max(now_s - ttf[i, s, T_SEEN], 0.0)
        nz[j] = ttf[i, s, T_PZ]
        landed[j] = (tflags[i, s] & LANDED) != 0
    obs_pts = np.empty((max(n_obs, 1), 2))
    m = sensed_points(obs, n_obs, x, y, cf[i, C_DOBS], obs_pts)
    # cut off: hold, or head home; a battery at its critical level: home
    has_target = fs[i, F_TGT] == fs[i, F_TGT] and ist[i, I_LOSS] == L_NONE and ist[i, I_BATTERY] < B_RETURN
    radius = fs[i, F_RADIUS]
    way = np.empty(3)  # where to head (the target, or the farthest point of the route seen) and the way to go
    fenced = fence.shape[0] > 3
    fd = fence_distance(fence, x, y) if fenced else np.inf
    if has_target:
        walls, n_walls = obs, n_obs
        if fenced and fd >= 0.0:  # a route inside the fence: its edges are walls to it
            walls = as_walls(fence, obs, n_obs)
            n_walls = walls.shape[0]
        route.next_waypoint(fs[i, F_ROUTE:F_WAY], walls, n_walls, x, y, fs[i, F_TGT], fs[i, F_TGT + 1],
                            cf[i, C_ROUTE], now_s, fs[i, F_BEST_S], way)  # fmt: skip
    else:
        way[2] = 0.0
    status = goal_status(
        now_s,
        x,
        y,
        has_target,
        fs[i, F_TGT],
        fs[i, F_TGT + 1],
        radius,
        obs,
        n_obs,
        npos,
        landed,
        q,
        cf[i, C_C],
        fs[i, F_BEST_M : F_BEST_S + 1],
        way[2],
    )
    ist[i, I_GOAL] = status
    same = np.zeros(q, dtype=np.bool_)
    togo = np.hypot(fs[i, F_TGT] - x, fs[i, F_TGT + 1] - y) - radius
    if has_target and status != G_UNREACHABLE:
        goal_x, goal_y, dd_ip = fs[i, F_TGT], fs[i, F_TGT + 1], radius
        fs[i, F_HOLD] = np.nan
        for j in range(q):
            same[j] = shares_goal(ngoal[j, 0], ngoal[j, 1], ngoal[j, 2], goal_x, goal_y, dd_ip)
        if way[0] != goal_x or way[1] != goal_y:  # a point of the route: reached, not circled
            goal_x, goal_y, dd_ip = way[0], way[1], 0.0
            togo = way[2] - radius
    else:  # no target: hover; an unreachable one: hold where that was found, not push at it
        if has_target and fs[i, F_HOLD] != fs[i, F_HOLD]:
            fs[i, F_HOLD] = x
            fs[i, F_HOLD + 1] = y
        at = F_HOVER if not has_target else F_HOLD
        goal_x, goal_y, dd_ip = fs[i, at], fs[i, at + 1], 0.0
        togo = np.hypot(goal_x - x, goal_y - y)
    if fenced:
        back = np.empty(2)
        if fd < 0.0:  # outside the fence (it moved under the agent): back inside by the shortest way first
            nearest_inside(fence, x, y, FENCE_MARGIN_M, back)
        else:  # a point to hold or head for that the fence leaves outside its margin: the nearest inside instead
            nearest_inside(fence, goal_x, goal_y, FENCE_MARGIN_M, back)
        if back[0] != goal_x or back[1] != goal_y:
            goal_x, goal_y, dd_ip = back[0], back[1], 0.0
            togo = np.hypot(goal_x - x, goal_y - y)
    fs[i, F_WAY] = goal_x
    fs[i, F_WAY + 1] = goal_y
    for j in range(q):
        fs[i, F_CLOSEST] = min(fs[i, F_CLOSEST], np.hypot(npos[j, 0] - x, npos[j, 1] - y))
    nbr = np.empty((q, 2))
    desired = np.empty(q)
    sep = np.empty(q)
    neighbour_terms(
        npos,
        nvel,
        ngoal,
        age,
        same,
        q,
        togo,
        cf[i, C_DDIJ],
        cf[i, C_CLEAR],
        cf[i, C_TAU],
        nbr,
        desired,
        sep,
    )
    ist[i, I_LOST] = lost_near(tcount, ttf, i, x, y, cf[i, C_RANGE], now_s, cf[i, C_KEEP])
    health = np.empty(3)
    guard_uncertain(
        x,
        y,
        nbr,
        age,
        q,
        cf[i, C_PEER_SPEED],
        cf[i, C_PEER_ACCEL],
        cf[i, C_C] + cf[i, C_MARGIN],
        cf[i, C_STALE],
        cf[i, C_SLOW_UNC],
        cf[i, C_HOLD_UNC],
        health,
    )
    ist[i, I_LATE] = int(health[0])
    fs[i, F_UNC] = health[1]
    speed = health[2]
    late_loop = lateness_factor(fs[i, F_LATENESS], cf[i, C_TAU])
    if late_loop < speed:  # a loop that runs late reacts late: it steps less
        speed = late_loop
    fs[i, F_SPEED] = speed
    p = pp[i]
    p[pk.P_DD_IP] = dd_ip
    p[pk.P_PASS_GAIN] = pass_gain(now_s, status, fs[i, F_BEST_S], cf[i, C_GAIN])
    pos2 = np.empty(2)
    pos2[0] = x
    pos2[1] = y
    goal = np.empty(2)
    goal[0] = goal_x
    goal[1] = goal_y
    n_part = int(cf[i, C_NP])
    h = np.empty(2)
    use_warm = cf[i, C_WARM] > 0.0 and ist[i, I_HAS_WARM] == 1
    fs[i, F_COST] = pk.pso_solve_mixed(
        pos2,
        goal,
        nbr,
        desired,
        sep,
        q,
        obs_pts,
        m,
        p,
        n_part,
        int(cf[i, C_NI]),
        int(cf[i, C_NPOL]),
        pcg_next(rng, i),
        fs[i, F_WARM : F_WARM + 2],
        use_warm,
        np.empty((6, pk.lane_columns(q))),
        np.empty((3, pk.lane_columns(m))),
        np.empty((max(n_part, 1), 7)),
        h,
    )
    fs[i, F_WARM] = h[0]
    fs[i, F_WARM + 1] = h[1]
    ist[i, I_HAS_WARM] = 1
    ist[i, I_PLANS] += 1
    h[0] = h[0] * speed  # slow, or hold, while the picture is too uncertain
    h[1] = h[1] * speed
    if cf[i, C_GUARD] > 0.0 and cf[i, C_KEEP_APART] > 0.0:
        kept = keep_apart(
            x,
            y,
            h,
            npos,
            nvel,
            age,
            nz,
            landed,
            q,
            obs_pts,
            m,
            speed,
            cf[i, C_C],
            cf[i, C_MARGIN],
            cf[i, C_C] + 0.5 * cf[i, C_MARGIN],
            cf[i, C_OBS_GUARD],
            cf[i, C_HMAX],
            cf[i, C_TAU],
            cf[i, C_PEER_SPEED],
            cf[i, C_PEER_ACCEL],
            np.empty((max(q, 1), 2)),
        )
        if kept:
            ist[i, I_KEPT] += 1
            if kept == 2:
                ist[i, I_EVICT] += 1
    if fenced:  # never out of the fence under the neighbours' pressure: the step ends inside its margin
        clip_step(fence, x, y, h, FENCE_MARGIN_M)
    fs[i, F_REF] = x + h[0]  # eq. 8
    fs[i, F_REF + 1] = y + h[1]
    nn = 0  # the neighbours planned with; lost ones (too old, or gone from liveliness) are only kept clear of
    for j in range(q):
        s = slots[j]
        lost_at = ttf[i, s, T_LOST]
        if age[j] <= cf[i, C_KEEP] and lost_at != lost_at:
            nbrs[i, nn] = tpeer[i, s]
            nn += 1
    ist[i, I_NNB] = nn
    fs[i, F_LAST_PLAN] = now_s


@njit(cache=True, nogil=True)
def tick_agent(
    i: int,
    now_s: float,
    dt_s: float,
    n_steps: int,
    xs: np.ndarray,
    yaw: np.ndarray,
    u: np.ndarray,
    fs: np.ndarray,
    ist: np.ndarray,
    rng: np.ndarray,
    pp: np.ndarray,
    cf: np.ndarray,
    nbrs: np.ndarray,
    tcount: np.ndarray,
    tpeer: np.ndarray,
    ttf: np.ndarray,
    tseq: np.ndarray,
    tflags: np.ndarray,
    tgone: np.ndarray,
    tngone: np.ndarray,
    obs: np.ndarray,
    n_obs: int,
    fence: np.ndarray,
    qp: np.ndarray,
    gains: np.ndarray,
    sim_dt_s: float,
    plan: bool = True,
) -> int:
    """Agent i's tick of `dt_s` (`n_steps` vehicle steps of `sim_dt_s`): 0, or E_REF if it cannot fly.

    `plan`: plan at once when Algorithm 1 says so; else mark the agent (I_PLANNED = P_DUE) for
    `plan_due`, which plans it after every agent's vehicle has stepped (the same plan: an agent's
    plan reads only its own row, its table and the obstacles), so that the plans can be timed apart.
    """
    _link_loss(i, now_s, fs, ist, cf, tcount, ttf)
    _battery(i, fs, ist, cf)
    mode = ist[i, I_MODE]
    ist[i, I_WAIT] = -1
    ist[i, I_PLANNED] = 0
    climb = mode != M_TAKEOFF or fs[i, F_ZREF] > 0.0
    if not climb:  # a takeoff from the ground waits while a peer flies above
        w = airborne_within(
            tcount,
            ttf,
            tflags,
            i,
            fs[i, F_POS],
            fs[i, F_POS + 1],
            cf[i, C_C] + 0.5 * cf[i, C_MARGIN],
            now_s,
            cf[i, C_STALE],
            AIRBORNE_Z_M,
        )
        ist[i, I_WAIT] = w
        climb = w < 0
    if climb:
        goal = 0.0 if mode == M_LANDING or mode == M_LANDED else fs[i, F_ALT]
        step = (cf[i, C_ESTOP] if ist[i, I_ESTOP] == 1 else cf[i, C_CLIMB]) * dt_s
        z = fs[i, F_ZREF]
        fs[i, F_ZREF] = min(goal, z + step) if goal > z else max(goal, z - step)
    fs[i, F_REF + 2] = fs[i, F_ZREF]
    if ist[i, I_SIM] == 1:
        ref = fs[i, F_REF : F_REF + 3]
        if not (math.isfinite(ref[0]) and math.isfinite(ref[1]) and math.isfinite(ref[2])):
            return E_REF
        advance(xs[i], ref, yaw[i, 0], mode != M_LANDED, n_steps, gains, qp, sim_dt_s, u[i])
        drain(i, dt_s, u, fs, qp)
    x, y, z = xs[i, 0], xs[i, 1], xs[i, 2]
    fs[i, F_POS] = x
    fs[i, F_POS + 1] = y
    fs[i, F_POS + 2] = z
    if mode == M_TAKEOFF and abs(z - fs[i, F_ALT]) < TAKEOFF_TOL_M:
        mode = M_FLYING
        fs[i, F_LAST_PLAN] = -np.inf
    elif mode == M_LANDING and z < LAND_Z_M and fs[i, F_ZREF] <= 0.0:
        mode = M_LANDED
    ist[i, I_MODE] = mode
    if mode == M_FLYING and _should_plan(i, now_s, x, y, fs, cf, tcount, ttf):
        if not plan:
            ist[i, I_PLANNED] = P_DUE
            return 0
        plan_agent(i, now_s, fs, ist, rng, pp, cf, nbrs, tcount, tpeer, ttf, tseq, tflags, tgone, tngone, obs, n_obs,
                   fence)  # fmt: skip
        ist[i, I_PLANNED] = 1
    return 0


@njit(cache=True, nogil=True)
def plan_due_each(
    agents: np.ndarray, now_s: float, fs: np.ndarray, ist: np.ndarray, rng: np.ndarray, pp: np.ndarray,
    cf: np.ndarray, nbrs: np.ndarray, tcount: np.ndarray, tpeer: np.ndarray, ttf: np.ndarray, tseq: np.ndarray,
    tflags: np.ndarray, tgone: np.ndarray, tngone: np.ndarray, obs: np.ndarray, n_obs: int, fence: np.ndarray,
) -> None:  # fmt: skip
    """`plan_due` on one thread."""
    for k in range(agents.shape[0]):
        i = agents[k]
        if ist[i, I_PLANNED] == P_DUE:
            plan_agent(i, now_s, fs, ist, rng, pp, cf, nbrs, tcount, tpeer, ttf, tseq, tflags, tgone, tngone, obs,
                       n_obs, fence)  # fmt: skip
            ist[i, I_PLANNED] = 1


@njit(cache=True, nogil=True, parallel=True)
def plan_due(
    agents: np.ndarray, now_s: float, fs: np.ndarray, ist: np.ndarray, rng: np.ndarray, pp: np.ndarray,
    cf: np.ndarray, nbrs: np.ndarray, tcount: np.ndarray, tpeer: np.ndarray, ttf: np.ndarray, tseq: np.ndarray,
    tflags: np.ndarray, tgone: np.ndarray, tngone: np.ndarray, obs: np.ndarray, n_obs: int, fence: np.ndarray,
) -> None:  # fmt: skip
    """Plan every agent of `agents` a tick marked P_DUE, on every core (then I_PLANNED = 1)."""
    for k in prange(agents.shape[0]):
        i = agents[k]
        if ist[i, I_PLANNED] == P_DUE:
            plan_agent(i, now_s, fs, ist, rng, pp, cf, nbrs, tcount, tpeer, ttf, tseq, tflags, tgone, tngone, obs,
                       n_obs, fence)  # fmt: skip
            ist[i, I_PLANNED] = 1


@njit(cache=True, nogil=True, parallel=True)
def tick_all(
    agents: np.ndarray,
    now_s: float,
    dt_s: float,
    n_steps: int,
    xs: np.ndarray,
    yaw: np.ndarray,
    u: np.ndarray,
    fs: np.ndarray,
    ist: np.ndarray,
    rng: np.ndarray,
    pp: np.ndarray,
    cf: np.ndarray,
    nbrs: np.ndarray,
    tcount: np.ndarray,
    tpeer: np.ndarray,
    ttf: np.ndarray,
    tseq: np.ndarray,
    tflags: np.ndarray,
    tgone: np.ndarray,
    tngone: np.ndarray,
    obs: np.ndarray,
    n_obs: int,
    fence: np.ndarray,
    qp: np.ndarray,
    gains: np.ndarray,
    sim_dt_s: float,
    err: np.ndarray,
    plan: bool = True,
) -> None:
    """`tick_agent` for every agent index of `agents`, on every core; err[i] its result."""
    for k in prange(agents.shape[0]):
        i = agents[k]
        err[i] = tick_agent(
            i,
            now_s,
            dt_s,
            n_steps,
            xs,
            yaw,
            u,
            fs,
            ist,
            rng,
            pp,
            cf,
            nbrs,
            tcount,
            tpeer,
            ttf,
            tseq,
            tflags,
            tgone,
            tngone,
            obs,
            n_obs,
            fence,
            qp,
            gains,
            sim_dt_s,
            plan,
        )


@njit(cache=True, nogil=True)
def tick_each(
    agents: np.ndarray,
    now_s: float,
    dt_s: float,
    n_steps: int,
    xs: np.ndarray,
    yaw: np.ndarray,
    u: np.ndarray,
    fs: np.ndarray,
    ist: np.ndarray,
    rng: np.ndarray,
    pp: np.ndarray,
    cf: np.ndarray,
    nbrs: np.ndarray,
    tcount: np.ndarray,
    tpeer: np.ndarray,
    ttf: np.ndarray,
    tseq: np.ndarray,
    tflags: np.ndarray,
    tgone: np.ndarray,
    tngone: np.ndarray,
    obs: np.ndarray,
    n_obs: int,
    fence: np.ndarray,
    qp: np.ndarray,
    gains: np.ndarray,
    sim_dt_s: float,
    err: np.ndarray,
    plan: bool = True,
) -> None:
    """`tick_all` on one thread."""
    for k in range(agents.shape[0]):
        i = agents[k]
        err[i] = tick_agent(
            i,
            now_s,
            dt_s,
            n_steps,
            xs,
            yaw,
            u,
            fs,
            ist,
            rng,
            pp,
            cf,
            nbrs,
            tcount,
            tpeer,
            ttf,
            tseq,
            tflags,
            tgone,
            tngone,
            obs,
            n_obs,
            fence,
            qp,
            gains,
            sim_dt_s,
            plan,
        )


# -- each agent's random stream: numpy's PCG64, so a seed gives the stream PsoPlanner drew ------------
_M_HI = np.uint64(2549297995355413924)
_M_LO = np.uint64(4865540595714422341)
_MASK32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_S58 = np.uint64(58)


@njit(cache=True, nogil=True, inline="always")
def _mul64(a: np.uint64, b: np.uint64) -> tuple[np.uint64, np.uint64]:
    """(hi, lo) of the 128-bit product of two uint64."""
    a_lo, a_hi = a & _MASK32, a >> _S32
    b_lo, b_hi = b & _MASK32, b >> _S32
    p0, p1, p2, p3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    mid = (p0 >> _S32) + (p1 & _MASK32) + (p2 & _MASK32)
    return p3 + (p1 >> _S32) + (p2 >> _S32) + (mid >> _S32), (p0 & _MASK32) | (mid << _S32)


@njit(cache=True, nogil=True)
def pcg_next(rng: np.ndarray, i: int) -> np.uint64:
    """The next uint64 of row i's PCG64 stream (state hi, lo, increment hi, lo): numpy's `random_raw()`."""
    s_hi, s_lo = rng[i, 0], rng[i, 1]
    hi, lo = _mul64(s_lo, _M_LO)
    hi = hi + s_hi * _M_LO + s_lo * _M_HI
    lo2 = lo + rng[i, 3]
    hi = hi + rng[i, 2] + (np.uint64(1) if lo2 < lo else np.uint64(0))
    rng[i, 0] = hi
    rng[i, 1] = lo2
    x = hi ^ lo2
    rot = hi >> _S58
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


def pcg_state(seed: int | None) -> list[int]:
    """The PCG64 state row of `np.random.default_rng(seed)` (None: from the OS, as numpy draws it)."""
    st = np.random.default_rng(seed).bit_generator.state["state"]
    lo64 = (1 << 64) - 1
    return [st["state"] >> 64, st["state"] & lo64, st["inc"] >> 64, st["inc"] & lo64]
