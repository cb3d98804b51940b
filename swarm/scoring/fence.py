"""The metric of the geofence: how far any agent ever went outside the fence in force (docs/contract.md, "Metrics")."""

from __future__ import annotations

import math

import numpy as np

from swarm.scenario.events import FenceRecord
from swarm.scoring.runlog import RunLog
from swarm.wire.messages import FenceMsg
from swarm.world.fence import fence_rows, signed_distance


def fence_excursion(rec: RunLog, tg: np.ndarray, pos: np.ndarray) -> float | None:
    """The largest excursion (m) of any agent beyond the fence in force: past its polygon, or above its ceiling.

    0 when every sample was inside, None when the run never had a fence. `tg` (T,) and `pos` (T, N, 3)
    are the run's common grid (`RunLog.grid`); a sample before the first fence, or after it was
    cleared, counts nothing.
    """
    changes = sorted((e for e in rec.events if isinstance(e, FenceRecord)), key=lambda e: e.t_s)
    if not changes:
        return None
    worst, ci, rows = 0.0, 0, None
    for k, t in enumerate(tg):
        while ci < len(changes) and changes[ci].t_s <= t:
            e = changes[ci]
            msg = None if e.polygon_m is None else FenceMsg(polygon_m=e.polygon_m, z_min_m=e.z_min_m, z_max_m=e.z_max_m)
            rows = None if msg is None else fence_rows(msg)
            ci += 1
        if rows is None:
            continue
        for j in range(pos.shape[1]):
            x, y, z = pos[k, j]
            if math.isnan(x):
                continue
            worst = max(worst, -float(signed_distance(rows, x, y)), z - rows[0, 1])
    return round(worst, 4)
