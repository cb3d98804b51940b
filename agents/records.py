"""An agent core's records: views of its row of a `agents.batch.CoreBatch`, grouped by what they describe.

`flight` (what the vehicle is asked to do), `mission` (the target and the commands taken),
`picture` (what the agent knows of the others and of the world), `counters` and `loop` (how its
own loop keeps time). Other modules read them; they change only through `AgentCore`'s methods
(agents/core.py) and the batch's kernels.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from agents import tick as tk
from agents.batch import CoreBatch
from agents.uncertainty import Health
from swarm.world.neighbourhood import T_LOST, NeighbourTable
from swarm.world.obstacles import ObstacleMap


class _Row:
    """A record over row i of a batch's arrays."""

    def __init__(self, batch: CoreBatch, i: int) -> None:
        self._b, self._i = batch, i


class Flight(_Row):
    """What the vehicle is asked to do: its mode, the reference its controller tracks, its altitude."""

    @property
    def mode(self) -> str:
        """messages.Mode: "landed", "takeoff", "flying", "landing"."""
        return self._b.mode(self._i)

    @mode.setter
    def mode(self, value: str) -> None:
        self._b.ist[self._i, tk.I_MODE] = tk.MODE_NAMES.index(value)

    @property
    def ref_m(self) -> np.ndarray:
        """(3,) what the controller tracks (a view: writing it sets it)."""
        return self._b.fs[self._i, tk.F_REF : tk.F_REF + 3]

    @ref_m.setter
    def ref_m(self, value: np.ndarray) -> None:
        self._b.fs[self._i, tk.F_REF : tk.F_REF + 3] = value

    @property
    def alt_m(self) -> float:
        """The altitude in force."""
        return float(self._b.fs[self._i, tk.F_ALT])

    @alt_m.setter
    def alt_m(self, value: float) -> None:
        self._b.fs[self._i, tk.F_ALT] = value

    @property
    def z_ref_m(self) -> float:
        """The z reference, ramped towards alt_m (takeoff) or 0 (landing)."""
        return float(self._b.fs[self._i, tk.F_ZREF])

    @z_ref_m.setter
    def z_ref_m(self, value: float) -> None:
        self._b.fs[self._i, tk.F_ZREF] = value

    @property
    def hover_xy(self) -> tuple[float, float]:
        """Held when there is no target."""
        h = self._b.fs[self._i, tk.F_HOVER : tk.F_HOVER + 2]
        return float(h[0]), float(h[1])

    @hover_xy.setter
    def hover_xy(self, value: tuple[float, float]) -> None:
        self._b.fs[self._i, tk.F_HOVER : tk.F_HOVER + 2] = value

    @property
    def last_plan_s(self) -> float:
        """When it last planned (-inf: never)."""
        return float(self._b.fs[self._i, tk.F_LAST_PLAN])


class Progress(_Row):
    """How the agent advances towards its own target (``agents.goals.GoalProgress`` over the batch)."""

    @property
    def best_m(self) -> float:
        """The closest approach to the own target so far (inf before the first)."""
        return float(self._b.fs[self._i, tk.F_BEST_M])

    @property
    def best_s(self) -> float:
        """When it last shrank."""
        return float(self._b.fs[self._i, tk.F_BEST_S])

    def reset(self) -> None:
        """Progress is measured afresh."""
        self._b.fs[self._i, tk.F_BEST_M] = math.inf


class Mission(_Row):
    """The agent's own target and the commands it took."""

    @property
    def target_m(self) -> tuple[float, float, float] | None:
        """The own target, or None."""
        return self._b.target(self._i)

    @target_m.setter
    def target_m(self, value: tuple[float, float, float] | None) -> None:
        self._b.fs[self._i, tk.F_TGT : tk.F_TGT + 3] = (math.nan,) * 3 if value is None else value

    @property
    def radius_m(self) -> float:
        """dd_ip around the target."""
        return float(self._b.fs[self._i, tk.F_RADIUS])

    @radius_m.setter
    def radius_m(self, value: float) -> None:
        self._b.fs[self._i, tk.F_RADIUS] = value

    @property
    def cmd_id(self) -> str | None:
        """The last command taken (published in every state)."""
        return self._b.cmd_id[self._i]

    @property
    def seen(self) -> deque[str]:
        """Recent cmd_ids (a repeated one is ignored)."""
        return self._b.seen[self._i]

    @property
    def goal_status(self) -> str:
        """messages.GoalStatus, published in every state."""
        return self._b.goal_status(self._i)

    @property
    def progress(self) -> Progress:
        """Progress towards the own target."""
        return Progress(self._b, self._i)

    @property
    def hold_xy(self) -> tuple[float, float] | None:
        """Where an unreachable target is waited for."""
        h = self._b.fs[self._i, tk.F_HOLD : tk.F_HOLD + 2]
        return None if math.isnan(h[0]) else (float(h[0]), float(h[1]))


class Picture(_Row):
    """What the agent knows of the others and of the world, at its last plan."""

    def __init__(self, batch: CoreBatch, i: int) -> None:
        """Row i of `batch`, with its neighbour table's view."""
        super().__init__(batch, i)
        self.table = NeighbourTable(tables=batch.tables, row=i, lock=batch.lock)

    @property
    def obstacles(self) -> ObstacleMap:
        """The obstacles it heard."""
        return self._b.obstacles

    @property
    def members(self) -> set[str]:
        """Peers known alive (liveliness), excluding itself."""
        return self._b.member_set(self._i)

    @property
    def lost(self) -> dict[str, float]:
        """Peers gone from liveliness while they flew near -> when (docs/network.md)."""
        t, i = self._b.tables, self._i
        return {t.names[t.peer[i, j]]: float(t.tf[i, j, T_LOST]) for j in range(t.count[i])
                if not math.isnan(t.tf[i, j, T_LOST])}  # fmt: skip

    @property
    def neighbours(self) -> tuple[str, ...]:
        """The peers planned with at the last plan."""
        return self._b.neighbours(self._i)

    @property
    def health(self) -> Health:
        """``agents.uncertainty.Health`` at the last plan."""
        b, i = self._b, self._i
        return Health(int(b.ist[i, tk.I_LATE]), int(b.ist[i, tk.I_LOST]), float(b.fs[i, tk.F_UNC]),
                      float(b.fs[i, tk.F_SPEED]))  # fmt: skip

    @property
    def closest_m(self) -> float:
        """The closest fresh neighbour seen at any plan (its last state)."""
        return float(self._b.fs[self._i, tk.F_CLOSEST])


class Counters(_Row):
    """What the agent counts (published in its state and its stats)."""

    @property
    def seq(self) -> int:
        """The seq of the next state."""
        return self._b.seq[self._i]

    @property
    def cost(self) -> float:
        """L_i(h*) of the last plan."""
        return float(self._b.fs[self._i, tk.F_COST])

    @property
    def rejected(self) -> int:
        """Messages refused."""
        return self._b.rejected[self._i]

    @property
    def deadline_misses(self) -> int:
        """Late control periods."""
        return self._b.deadline_misses[self._i]

    @property
    def plans(self) -> int:
        """Plans made."""
        return int(self._b.ist[self._i, tk.I_PLANS])

    @property
    def kept_apart(self) -> int:
        """Plans whose step keep_apart changed."""
        return int(self._b.ist[self._i, tk.I_KEPT])

    @property
    def evictions(self) -> int:
        """... of which it stepped away from a peer on the ground."""
        return int(self._b.ist[self._i, tk.I_EVICT])

    @property
    def plan_times_us(self) -> np.ndarray:
        """Recent plan durations, oldest first (the compiled tick of a tick that planned) [us]."""
        return self._b.plan_times.recent(self._i)


class LoopHealth(_Row):
    """How the agent's own loop keeps time (the loop reports it, `agents.live.loop`)."""

    @property
    def lateness_s(self) -> float:
        """The loop's lateness at its last late period; it fades."""
        return float(self._b.fs[self._i, tk.F_LATENESS])

    @property
    def pace(self) -> int:
        """Control periods per wake-up of the loop."""
        return self._b.pace[self._i]

    @property
    def impaired(self) -> bool:
        """The receive path emulates a bad network (`swarm agent --impair`)."""
        return self._b.impaired[self._i]
