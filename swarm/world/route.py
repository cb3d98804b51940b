"""A route to the goal around the obstacles an agent knows: a grid search, pulled tight into straight legs.

The paper's cost senses only each obstacle's nearest point, so a wall met face-on, a U open away
from the goal or a long wall with one gap is a local minimum the PSO cannot leave. The route is the
global half of the planner: A* over a grid of the area around the agent and its goal, on the
obstacles grown by the route's clearance, then pulled tight into the fewest straight legs that keep
that clearance from the exact geometry (`leg_clear`). The agent hands its PSO the farthest point of
the route it can see (`next_waypoint`); with nothing in the way that point is the goal itself, so
the route is the straight line and the paper's behaviour is unchanged.

Everything here is a numba kernel on the obstacle rows of `swarm.world.obstacle_kernels`, with no
random draw: the same map, start and goal give the same route, so lockstep stays deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.kernels import njit
from swarm.world.obstacle_kernels import O_AX, O_AY, O_BX, O_BY, O_R

MAX_LEGS = 32  # a route keeps at most this many points (the last is the goal)
MAX_SIDE = 200  # the grid has at most this many cells a side ...
MIN_CELL_M = 0.2  # ... and cells of at least this size
MARGIN_M = 6.0  # the grid reaches this far beyond the agent and its goal ...
MARGIN_FRAC = 0.5  # ... or this fraction of the distance between them, whichever is more
HEURISTIC_W = 1.5  # A* weighs its distance estimate this much: far fewer cells searched, a route at most this
# much longer than the grid's shortest (pulled tight into straight legs afterwards, it is rarely longer at all)
FREE_SEARCH = 8  # an agent or goal in a blocked cell starts from the nearest free cell this many cells away
STALL_S = 2.0  # a route is searched again when the agent has not progressed for this long since the last
REPLAN_LOST_S = 0.5  # ... or when it sees no point of its route, at most this often
R_LEN, R_MAP, R_TX, R_TY, R_AT, R_PTS = 0, 1, 2, 3, 4, 5  # a route row: its length, map, target, time, points
R_COLS = R_PTS + 2 * MAX_LEGS
_EPS = 1e-9
_DIAG = math.sqrt(2.0)


@njit(cache=True, nogil=True, inline="always")
def _pt_seg(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from point p to segment ab (a point when a == b)."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    s = 0.0 if den == 0.0 else min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / den))
    return math.hypot(px - ax - s * dx, py - ay - s * dy)


@njit(cache=True, nogil=True, inline="always")
def _cross(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True, nogil=True)
def seg_seg(px: float, py: float, qx: float, qy: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance between segments pq and ab (0 where they cross)."""
    d1 = _cross(px, py, qx, qy, ax, ay)
    d2 = _cross(px, py, qx, qy, bx, by)
    d3 = _cross(ax, ay, bx, by, px, py)
    d4 = _cross(ax, ay, bx, by, qx, qy)
    if ((d1 > 0.0 and d2 < 0.0) or (d1 < 0.0 and d2 > 0.0)) and ((d3 > 0.0 and d4 < 0.0) or (d3 < 0.0 and d4 > 0.0)):
        return 0.0
    best = min(_pt_seg(px, py, ax, ay, bx, by), _pt_seg(qx, qy, ax, ay, bx, by))
    return min(best, min(_pt_seg(ax, ay, px, py, qx, qy), _pt_seg(bx, by, px, py, qx, qy)))


@njit(cache=True, nogil=True)
def leg_clear(obs: np.ndarray, n_obs: int, px: float, py: float, qx: float, qy: float, clear_m: float) -> bool:
    """Whether the leg p -> q keeps `clear_m` from every obstacle's surface.

    An end already closer than that (an agent pushed near a wall, a goal beside one) may be left or
    reached, but the leg may not come closer to that obstacle than its nearer end.
    """
    for k in range(n_obs):
        o = obs[k]
        need = o[O_R] + clear_m
        ax, ay, bx, by = o[O_AX], o[O_AY], o[O_BX], o[O_BY]
        if o[0] == 0.0:  # a circle: its axis is its centre
            bx, by = ax, ay
        if max(px, qx) < min(ax, bx) - need or min(px, qx) > max(ax, bx) + need:
            continue
        if max(py, qy) < min(ay, by) - need or min(py, qy) > max(ay, by) + need:
            continue
        lim = min(need, min(_pt_seg(px, py, ax, ay, bx, by), _pt_seg(qx, qy, ax, ay, bx, by))) - _EPS
        if seg_seg(px, py, qx, qy, ax, ay, bx, by) < lim:
            return False
    return True


@njit(cache=True, nogil=True)
def map_key(obs: np.ndarray, n_obs: int) -> float:
    """A number that changes when the map does (a route is searched again then)."""
    key = float(n_obs)
    for k in range(n_obs):
        for c in range(obs.shape[1]):
            key += obs[k, c] * (1.0 + 0.618034 * k + 0.381966 * c)
    return key


@njit(cache=True, nogil=True)
def _cost_grid(obs: np.ndarray, n_obs: int, x0: float, y0: float, cell: float, w: int, h: int,
               clear_m: float) -> np.ndarray:  # fmt: skip
    """Each cell's cost per unit length: 1 where the whole cell keeps the clearance, inf where it may not.

    A cell is blocked when its centre is within the clearance plus half the cell's diagonal of a
    surface. So a step between the centres of two free neighbours keeps the clearance everywhere
    (each of its points is within half a diagonal of one of the two centres), and a path of free
    cells is clear before it is pulled tight. A passage narrower than that is not taken: routing an
    agent through it would lead it closer than the clearance, or stall it there.
    """
    cost = np.ones(w * h)
    half = _DIAG * 0.5 * cell  # a cell centre this far from a surface: the cell may reach it
    for k in range(n_obs):
        o = obs[k]
        ax, ay, bx, by = o[O_AX], o[O_AY], o[O_BX], o[O_BY]
        if o[0] == 0.0:
            bx, by = ax, ay
        band = o[O_R] + clear_m + half
        i0 = max(0, int((min(ax, bx) - band - x0) / cell))
        i1 = min(w - 1, int((max(ax, bx) + band - x0) / cell) + 1)
        j0 = max(0, int((min(ay, by) - band - y0) / cell))
        j1 = min(h - 1, int((max(ay, by) + band - y0) / cell) + 1)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                if _pt_seg(x0 + i * cell, y0 + j * cell, ax, ay, bx, by) < band:
                    cost[j * w + i] = np.inf
    return cost


@njit(cache=True, nogil=True)
def _nearest_free(cost: np.ndarray, w: int, h: int, ci: int, cj: int) -> int:
    """The free (finite) cell nearest to (ci, cj) within FREE_SEARCH cells, or -1."""
    best, best_d = -1, np.inf
    for r in range(FREE_SEARCH + 1):
        for j in range(max(0, cj - r), min(h, cj + r + 1)):
            for i in range(max(0, ci - r), min(w, ci + r + 1)):
                if cost[j * w + i] < np.inf:
                    d = (i - ci) * (i - ci) + (j - cj) * (j - cj)
                    if d < best_d:
                        best, best_d = j * w + i, d
        if best >= 0:
            return best
    return -1


@njit(cache=True, nogil=True)
def _heap_push(hf: np.ndarray, hc: np.ndarray, n: int, f: float, c: int) -> int:
    k = n
    while k > 0:
        parent = (k - 1) // 2
        if hf[parent] <= f:
            break
        hf[k], hc[k] = hf[parent], hc[parent]
        k = parent
    hf[k], hc[k] = f, c
    return n + 1


@njit(cache=True, nogil=True)
def _heap_pop(hf: np.ndarray, hc: np.ndarray, n: int) -> int:
    """Remove the root (read it first); the heap's new size."""
    n -= 1
    f, c = hf[n], hc[n]
    k = 0
    while True:
        child = 2 * k + 1
        if child >= n:
            break
        if child + 1 < n and hf[child + 1] < hf[child]:
            child += 1
        if hf[child] >= f:
            break
        hf[k], hc[k] = hf[child], hc[child]
        k = child
    if n > 0:
        hf[k], hc[k] = f, c
    return n


@njit(cache=True, nogil=True)
def _astar(cost: np.ndarray, w: int, h: int, start: int, goal: int, parent: np.ndarray) -> bool:
    """A* on 8 neighbours (no corner cut past a blocked cell), octile distance; `parent` filled; found?"""
    g = np.full(w * h, np.inf)
    cap = 4 * w * h
    hf = np.empty(cap)
    hc = np.empty(cap, dtype=np.int64)
    gi, gj = goal % w, goal // w
    g[start] = 0.0
    n = _heap_push(hf, hc, 0, 0.0, start)
    while n > 0:
        c = hc[0]
        f = hf[0]
        n = _heap_pop(hf, hc, n)
        if c == goal:
            return True
        ci, cj = c % w, c // w
        dx, dy = abs(ci - gi), abs(cj - gj)
        if f > g[c] + HEURISTIC_W * (max(dx, dy) + (_DIAG - 1.0) * min(dx, dy)) + 1e-9:
            continue  # a stale entry
        for sj in range(-1, 2):
            for si in range(-1, 2):
                ni, nj = ci + si, cj + sj
                if (si == 0 and sj == 0) or ni < 0 or nj < 0 or ni >= w or nj >= h:
                    continue
                nc = nj * w + ni
                if cost[nc] == np.inf:
                    continue
                if si != 0 and sj != 0 and (cost[cj * w + ni] == np.inf or cost[nj * w + ci] == np.inf):
                    continue
                step = (_DIAG if si != 0 and sj != 0 else 1.0) * 0.5 * (cost[c] + cost[nc])
                ng = g[c] + step
                if ng < g[nc]:
                    g[nc] = ng
                    parent[nc] = c
                    ex, ey = abs(ni - gi), abs(nj - gj)
                    if n >= cap:
                        return False
                    n = _heap_push(hf, hc, n, ng + HEURISTIC_W * (max(ex, ey) + (_DIAG - 1.0) * min(ex, ey)), nc)
    return False


@njit(cache=True, nogil=True)
def _pull_tight(obs: np.ndarray, n_obs: int, sx: float, sy: float, pts: np.ndarray, m: int, clear_m: float,
                out: np.ndarray) -> int:  # fmt: skip
    """The fewest legs from (sx, sy) along the path `pts[:m]` that each keep the clearance; into `out`; how many."""
    ax, ay = sx, sy
    k, n = 0, 0
    while k < m:
        j = k
        while j + 1 < m and leg_clear(obs, n_obs, ax, ay, pts[j + 1, 0], pts[j + 1, 1], clear_m):
            j += 1
        if n == out.shape[0] - 1 and j < m - 1:
            j = m - 1  # out of room: straight to the goal, the PSO keeps clear of what is near
        out[n, 0], out[n, 1] = pts[j, 0], pts[j, 1]
        n += 1
        ax, ay = pts[j, 0], pts[j, 1]
        k = j + 1
    return n


@njit(cache=True, nogil=True)
def _grid_route(obs: np.ndarray, n_obs: int, sx: float, sy: float, gx: float, gy: float, clear_m: float,
                x0: float, y0: float, x1: float, y1: float, out: np.ndarray) -> int:  # fmt: skip
    """The route searched on a grid over the box (x0, y0)-(x1, y1); 0 when the grid holds none."""
    cell = max(MIN_CELL_M, max(x1 - x0, y1 - y0) / (MAX_SIDE - 1))
    w = int((x1 - x0) / cell) + 2
    h = int((y1 - y0) / cell) + 2
    cost = _cost_grid(obs, n_obs, x0, y0, cell, w, h, clear_m)
    s = _nearest_free(cost, w, h, int(round((sx - x0) / cell)), int(round((sy - y0) / cell)))
    g = _nearest_free(cost, w, h, int(round((gx - x0) / cell)), int(round((gy - y0) / cell)))
    if s < 0 or g < 0:
        return 0
    parent = np.full(w * h, -1, dtype=np.int64)
    if not _astar(cost, w, h, s, g, parent):
        return 0
    m = 1
    c = g
    while c != s:
        c = parent[c]
        m += 1
    pts = np.empty((m + 1, 2))  # the path's cell centres from the start's cell, then the goal itself
    c = g
    for k in range(m - 1, -1, -1):
        pts[k, 0], pts[k, 1] = x0 + (c % w) * cell, y0 + (c // w) * cell
        c = parent[c]
    pts[m, 0], pts[m, 1] = gx, gy
    return _pull_tight(obs, n_obs, sx, sy, pts[1:], m, clear_m, out)


@njit(cache=True, nogil=True)
def plan_route(obs: np.ndarray, n_obs: int, sx: float, sy: float, gx: float, gy: float, clear_m: float,
               out: np.ndarray) -> int:  # fmt: skip
    """A route from (sx, sy) to (gx, gy) keeping `clear_m` from every obstacle: its points into `out` (K, 2).

    Returns how many points (the last is the goal): 1 when the straight leg is clear, 0 when no
    route was found (the agent then heads for the goal as the paper's planner would). The grid
    covers the agent, the goal and a margin around them; when that holds no route, once more a grid
    that also covers every obstacle.
    """
    if leg_clear(obs, n_obs, sx, sy, gx, gy, clear_m):
        out[0, 0], out[0, 1] = gx, gy
        return 1
    margin = max(MARGIN_M, MARGIN_FRAC * math.hypot(gx - sx, gy - sy))
    x0, x1 = min(sx, gx) - margin, max(sx, gx) + margin
    y0, y1 = min(sy, gy) - margin, max(sy, gy) + margin
    n = _grid_route(obs, n_obs, sx, sy, gx, gy, clear_m, x0, y0, x1, y1, out)
    if n > 0 or n_obs == 0:
        return n
    for k in range(n_obs):
        reach = obs[k, O_R] + clear_m + MARGIN_M
        bx, by = (obs[k, O_AX], obs[k, O_AY]) if obs[k, 0] == 0.0 else (obs[k, O_BX], obs[k, O_BY])
        x0, x1 = min(x0, min(obs[k, O_AX], bx) - reach), max(x1, max(obs[k, O_AX], bx) + reach)
        y0, y1 = min(y0, min(obs[k, O_AY], by) - reach), max(y1, max(obs[k, O_AY], by) + reach)
    return _grid_route(obs, n_obs, sx, sy, gx, gy, clear_m, x0, y0, x1, y1, out)


@njit(cache=True, nogil=True)
def _search(rt: np.ndarray, obs: np.ndarray, n_obs: int, x: float, y: float, tx: float, ty: float,
            clear_m: float, now_s: float, key: float) -> None:  # fmt: skip
    pts = rt[R_PTS:].reshape((MAX_LEGS, 2))
    rt[R_LEN] = plan_route(obs, n_obs, x, y, tx, ty, clear_m, pts)
    rt[R_MAP], rt[R_TX], rt[R_TY], rt[R_AT] = key, tx, ty, now_s


@njit(cache=True, nogil=True)
def _farthest_visible(rt: np.ndarray, pts: np.ndarray, obs: np.ndarray, n_obs: int, x: float, y: float,
                      clear_m: float) -> int:  # fmt: skip
    """The last point of the route whose leg from (x, y) is clear, or -1."""
    k = int(rt[R_LEN]) - 1
    while k >= 0 and not leg_clear(obs, n_obs, x, y, pts[k, 0], pts[k, 1], clear_m):
        k -= 1
    return k


@njit(cache=True, nogil=True)
def next_waypoint(rt: np.ndarray, obs: np.ndarray, n_obs: int, x: float, y: float, tx: float, ty: float,
                  clear_m: float, now_s: float, stalled_since_s: float, out: np.ndarray) -> None:  # fmt: skip
    """Where the PSO is to head from (x, y) for the target (tx, ty): out = (wx, wy, distance to go along the route).

    `rt` is the agent's route row (R_*): kept between plans, searched again when the map or the
    target changed, or when the agent has not progressed since `stalled_since_s` for STALL_S since
    the last search. The point handed on is the farthest point of the route visible from (x, y);
    the target itself whenever the straight leg to it is clear (and always with no obstacle, or
    `clear_m` <= 0: the paper's planner alone).
    """
    direct = math.hypot(tx - x, ty - y)
    if n_obs == 0 or clear_m <= 0.0 or leg_clear(obs, n_obs, x, y, tx, ty, clear_m):
        rt[R_LEN] = 0.0
        out[0], out[1], out[2] = tx, ty, direct
        return
    key = map_key(obs, n_obs)
    stalled = now_s - stalled_since_s > STALL_S and now_s - rt[R_AT] > STALL_S
    if rt[R_LEN] == 0.0 or rt[R_MAP] != key or rt[R_TX] != tx or rt[R_TY] != ty or stalled:
        _search(rt, obs, n_obs, x, y, tx, ty, clear_m, now_s, key)
    pts = rt[R_PTS:].reshape((MAX_LEGS, 2))
    k = _farthest_visible(rt, pts, obs, n_obs, x, y, clear_m)
    if k < 0 and now_s - rt[R_AT] > REPLAN_LOST_S:  # pushed off the route: search from here
        _search(rt, obs, n_obs, x, y, tx, ty, clear_m, now_s, key)
        k = _farthest_visible(rt, pts, obs, n_obs, x, y, clear_m)
    n = int(rt[R_LEN])
    k = max(k, 0)
    if n == 0:
        out[0], out[1], out[2] = tx, ty, direct
        return
    togo = math.hypot(pts[k, 0] - x, pts[k, 1] - y)
    for j in range(k, n - 1):
        togo += math.hypot(pts[j + 1, 0] - pts[j, 0], pts[j + 1, 1] - pts[j, 1])
    out[0], out[1], out[2] = pts[k, 0], pts[k, 1], togo
