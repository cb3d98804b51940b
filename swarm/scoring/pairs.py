"""Pairs of agents close to each other, found by a grid of cells instead of all N (N - 1) / 2 pairs.

The safety metrics (the closest pair, the pairs closer than c) and a formation's pairs of
neighbouring sites only concern pairs within a few metres, so a fleet of ten thousand is scored in
seconds where all pairs would take hours. Distances are `math.hypot` of the horizontal offsets, as
the all-pairs form computes them, so the figures are the same to the bit.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.kernels import njit, prange


@njit(cache=True, nogil=True)
def _grid(xy: np.ndarray, cell_m: float) -> tuple:
    """Rows of `xy` (finite ones) by cell: (x0, y0, ny, sorted keys, rows in key order); key = cx * ny + cy."""
    n = xy.shape[0]
    x0, y0, y1 = np.inf, np.inf, -np.inf
    m = 0
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        if x == x and y == y:
            x0, y0, y1 = min(x0, x), min(y0, y), max(y1, y)
            m += 1
    rows = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n):
        if xy[i, 0] == xy[i, 0] and xy[i, 1] == xy[i, 1]:
            rows[m] = i
            m += 1
    ny = int(math.floor((y1 - y0) / cell_m)) + 3 if m else 3
    key = np.empty(m, dtype=np.int64)
    for a in range(m):
        i = rows[a]
        key[a] = int(math.floor((xy[i, 0] - x0) / cell_m)) * ny + int(math.floor((xy[i, 1] - y0) / cell_m))
    at = np.argsort(key, kind="mergesort")
    return x0, y0, ny, key[at], rows[at]


@njit(cache=True, nogil=True)
def _close_pairs(xy: np.ndarray, cutoff_m: float, c_m: float) -> tuple:
    """(closest distance below `cutoff_m` or inf, pairs closer than `c_m`) among the finite rows of `xy` (N, >=2)."""
    cell_m = cutoff_m * (1.0 + 1e-9) + 1e-9
    x0, y0, ny, keys, rows = _grid(xy, cell_m)
    best, below = np.inf, 0
    for a in range(len(rows)):
        i = rows[a]
        x, y = xy[i, 0], xy[i, 1]
        cx = int(math.floor((x - x0) / cell_m))
        cy = int(math.floor((y - y0) / cell_m))
        for ax in range(cx - 1, cx + 2):
            lo = np.searchsorted(keys, ax * ny + max(cy - 1, 0), "left")
            hi = np.searchsorted(keys, ax * ny + min(cy + 1, ny - 1), "right")
            for b in range(lo, hi):
                j = rows[b]
                if j <= i:
                    continue
                d = math.hypot(x - xy[j, 0], y - xy[j, 1])
                if d < cutoff_m and d < best:
                    best = d
                if d < c_m:
                    below += 1
    return best, below


@njit(cache=True, parallel=True)
def close_pair_stats(pos: np.ndarray, cutoff_m: float, c_m: float) -> tuple:
    """Per time step of `pos` (T, N, >=2): the closest pair's distance and the pairs closer than `c_m`.

    The distance is inf when no pair is closer than `cutoff_m` (>= c_m); agents at NaN are absent.
    """
    t = pos.shape[0]
    best = np.empty(t)
    below = np.empty(t, dtype=np.int64)
    for k in prange(t):
        best[k], below[k] = _close_pairs(pos[k, :, :2], cutoff_m, c_m)
    return best, below


@njit(cache=True, nogil=True)
def pairs_within(xy: np.ndarray, r_m: float) -> tuple:
    """The pairs (i < j) of rows of `xy` (N, 2) closer than `r_m`: two index arrays, by i then j."""
    cell_m = r_m * (1.0 + 1e-9) + 1e-9
    x0, y0, ny, keys, rows = _grid(xy, cell_m)
    n = xy.shape[0]
    out_i = np.empty(16 * n + 16, dtype=np.int64)
    out_j = np.empty(16 * n + 16, dtype=np.int64)
    m = 0
    for i in range(n):
        x, y = xy[i, 0], xy[i, 1]
        if not (x == x and y == y):
            continue
        cx = int(math.floor((x - x0) / cell_m))
        cy = int(math.floor((y - y0) / cell_m))
        found = np.empty(0, dtype=np.int64)
        for ax in range(cx - 1, cx + 2):
            lo = np.searchsorted(keys, ax * ny + max(cy - 1, 0), "left")
            hi = np.searchsorted(keys, ax * ny + min(cy + 1, ny - 1), "right")
            found = np.concatenate((found, rows[lo:hi]))
        found.sort()
        for j in found:
            if j > i and math.hypot(x - xy[j, 0], y - xy[j, 1]) < r_m:
                if m == len(out_i):
                    out_i = np.concatenate((out_i, np.empty(len(out_i), dtype=np.int64)))
                    out_j = np.concatenate((out_j, np.empty(len(out_j), dtype=np.int64)))
                out_i[m], out_j[m] = i, j
                m += 1
    return out_i[:m], out_j[:m]
