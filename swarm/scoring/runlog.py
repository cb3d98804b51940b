"""A run as an observer saw it: each agent's states and the events sent, on one time base.

`swarm sim`, `swarm launch`, a recording read back (`swarm.recording.to_runlog`) and a what-if
re-flight fill a `RunLog`; `swarm.scoring.metrics` scores it and `swarm.scoring.plots` draws it.
(It is a run in memory; the MCAP files of `swarm.recording` are something else.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from swarm.scenario.events import EventRecord, ObstacleEvent, ScenarioEvent, parse_record
from swarm.wire.messages import StateMsg
from swarm.world.obstacles import Obstacle

if TYPE_CHECKING:
    from swarm.scenario.spec import Scenario


BATTERY_EVERY_S = 1.0  # a run's battery charges are kept at most this often per agent


@dataclass
class RunLog:
    """What an observer of the fleet saw: states per agent and the events sent, on one time base."""

    agents: list[str]
    t: dict[str, list[float]] = field(default_factory=dict)
    pos: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    ref: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    last: dict[str, StateMsg] = field(default_factory=dict)
    events: list[EventRecord] = field(default_factory=list)  # typed records (swarm/scenario/events.py)
    obstacles: list[tuple[float, str, Obstacle | None]] = field(default_factory=list)
    battery: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # (t, charge), once a second

    def add_state(self, t_s: float, msg: StateMsg) -> None:
        """Record `msg` as heard at `t_s` (s, the observer's clock): its position, reference and last state."""
        self.t.setdefault(msg.id, []).append(t_s)
        self.pos.setdefault(msg.id, []).append(msg.pos_m)
        self.ref.setdefault(msg.id, []).append(msg.ref_m)
        self.last[msg.id] = msg
        if msg.health is not None and getattr(msg.health, "battery", None) is not None:
            self._battery(msg.id, t_s, float(msg.health.battery))

    def _battery(self, agent: str, t_s: float, charge: float) -> None:
        """Keep agent's battery charge at `t_s` if its last sample is a second old or more (a figure's resolution)."""
        got = self.battery.setdefault(agent, [])
        if not got or t_s - got[-1][0] >= BATTERY_EVERY_S:
            got.append((t_s, charge))

    def add_round(
        self, t_s: float, ids: list[str], pos_m: np.ndarray, ref_m: np.ndarray, battery: np.ndarray | None = None
    ) -> None:
        """Record the states of `ids` heard at `t_s`: their (n, 3) positions, references and (n,) battery charges.

        `last` is the caller's to keep.
        """
        last = next(iter(self.battery.values()))[-1][0] if self.battery else -math.inf
        if battery is not None and t_s - last >= BATTERY_EVERY_S:
            for a, c in zip(ids, battery.tolist(), strict=True):
                self._battery(a, t_s, c)
        t, pos, ref = self.t, self.pos, self.ref
        for a, p, r in zip(ids, pos_m.tolist(), ref_m.tolist(), strict=True):
            if a not in t:
                t[a], pos[a], ref[a] = [], [], []
            t[a].append(t_s)
            pos[a].append(tuple(p))
            ref[a].append(tuple(r))

    def add_record(self, ev: EventRecord) -> None:
        """Record a sent event (`swarm.scenario.events`: TargetRecord, PushRecord, ...)."""
        self.events.append(ev)

    def add_event(self, t_s: float, kind: str, **fields: Any) -> None:
        """Record an event of `kind` sent at `t_s` (s), with its fields; ValueError if they do not fit the kind."""
        self.events.append(parse_record({"t_s": t_s, "kind": kind, **fields}))

    def add_scenario_event(self, t_s: float, ev: ScenarioEvent | None, scn: Scenario | None, seed: int | None) -> None:
        """Record a scenario's event sent at `t_s` (s): its record, and an obstacle's geometry; None: nothing."""
        if ev is None:
            return
        if isinstance(ev, ObstacleEvent):
            self.add_obstacle(t_s, ev.oid, ev.obstacle())
        self.add_record(ev.record(t_s, scn, seed))

    def add_obstacle(self, t_s: float, oid: str, obs: Obstacle | None) -> None:
        """Record that obstacle `oid` became `obs` at `t_s` (s); None: it was removed."""
        self.obstacles.append((t_s, oid, obs))

    def grid(self, dt_s: float, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T,) times, (T, N, 3) positions and (T, N, 3) references on a common grid (NaN before a first state)."""
        tg = np.arange(0.0, duration_s + 1e-9, dt_s)
        pos = np.full((len(tg), len(self.agents), 3), np.nan)
        ref = np.full_like(pos, np.nan)
        for j, a in enumerate(self.agents):
            if not self.t.get(a):
                continue
            ta = np.asarray(self.t[a])
            pa, ra = np.asarray(self.pos[a]), np.asarray(self.ref[a])
            inside = (tg >= ta[0]) & (tg <= ta[-1])
            for k in range(3):
                pos[inside, j, k] = np.interp(tg[inside], ta, pa[:, k])
                ref[inside, j, k] = np.interp(tg[inside], ta, ra[:, k])
        return tg, pos, ref
