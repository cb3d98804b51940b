"""Scenario files (docs/contract.md, "Scenarios"): fleet parameters, agents, timed events, duration.

A scenario is read whole and validated before anything runs; an error names the file, the field
and the reason. The same file drives `swarm sim` (lockstep, one process) and `swarm launch` (one
process per agent), so both produce comparable metrics.

    name = "paper-4.4"
    duration_s = 80.0
    seed = 1
    [params]                      # Table 1 keys (PlannerParams)
    dd_ip_m = 1.0
    [agents]
    placement = "random"          # "list" | "random" | "grid"
    count = 3
    box_m = [-4.0, 4.0, -4.0, 4.0]
    min_spacing_m = 1.6
    [[agents.list]]               # with placement = "list"
    id = "uav0"
    x0_m = 0.0
    y0_m = 0.0
    [[events]]
    t_s = 3.0
    kind = "target"               # "target" | "push" | "obstacle" | "land" | "formation"
    x_m = 1.0
    y_m = 2.0

A `formation` event (for large fleets) gives every agent its own target: the sites of a hexagonal
lattice of pitch `pitch_m` (default dd_ij_m) centred on `centre_m` (default the centroid of the
start positions, so that the flight stays local as the fleet grows), agent i taking site i
(row-major, as many columns as the start grid). With range_m < pitch * sqrt(3) every neighbour in
range sits at exactly dd_ij in the formation, so it is a zero of the paper's cost, and the
neighbourhood stays local whatever the fleet's size.

`shape = "ring"` puts the sites on a circle instead, `pitch_m` apart along their chords (radius
pitch / (2 sin(pi / N))), the agents taking them in the order of their bearings from the centre.
A ring has no edge: for N >= 3 every agent has two neighbours at the pitch and the next site
2 pitch cos(pi / N) away, at N = 10 as at N = 1,000, so a small fleet's local density is a
large one's (a lattice of 10 is all edge).
"""

from __future__ import annotations

import logging
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from swarm.pso.params import PlannerParams
from swarm.scenario.events import (
    EstopEvent,
    Event,
    FenceEvent,
    FormationEvent,
    LandEvent,
    ObstacleEvent,
    PushEvent,
    TargetEvent,
)
from swarm.scenario.placement import (
    AgentSpec,
    AgentsSpec,
    Formation,
    formation_sites,
    lattice_sites,
    placement_box,
    random_sites,
    ring_sites,
    start_positions,
)

__all__ = [
    "AgentSpec",
    "AgentsSpec",
    "Event",
    "Formation",
    "FormationEvent",
    "EstopEvent",
    "FenceEvent",
    "LandEvent",
    "NetworkSpec",
    "ObstacleEvent",
    "PartitionEvent",
    "PushEvent",
    "Scenario",
    "TargetEvent",
    "lattice_sites",
    "load_scenario",
    "placement_box",
    "random_sites",
    "ring_sites",
    "shipped_scenario",
]

_CFG = ConfigDict(frozen=True, extra="forbid")
log = logging.getLogger("swarm.scenario")


class PartitionEvent(BaseModel):
    """From t_s for duration_s, agents in different groups hear nothing from each other (docs/network.md).

    An agent in no group hears and is heard by everyone.
    """

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["partition"]
    groups: tuple[tuple[str, ...], ...] = Field(min_length=2)
    duration_s: float = Field(gt=0.0, le=86_400.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _check(self) -> PartitionEvent:
        ids = [a for g in self.groups for a in g]
        if len(set(ids)) != len(ids):
            raise ValueError(f"an agent is in two groups of a partition: {ids}")
        return self


class NetworkSpec(BaseModel):
    """The seeded network model of the lockstep bus, and what `swarm launch` emulates (docs/network.md).

    Per state and per receiver: a delay of ``delay_s`` plus a uniform jitter in [-jitter_s, jitter_s]
    (at least one control period), lost with probability ``loss``, and heard only within
    ``radio_range_m`` of the sender (0: no radio limit). Partition events cut the fleet into groups
    for a while. The radio range was once the table's ``range_m``, a name it shared with the
    planner's range l: the old key is still read, with a warning that names its replacement.
    """

    model_config = _CFG
    delay_s: float | None = Field(None, ge=0.0, le=10.0, description="mean state delivery delay [s]")
    jitter_s: float = Field(0.0, ge=0.0, le=10.0, description="uniform delay jitter, +- this [s]")
    loss: float = Field(0.0, ge=0.0, le=1.0, description="probability that one state is lost for one receiver")
    radio_range_m: float = Field(0.0, ge=0.0, le=10_000.0, description="radio range [m]; 0 = no limit")
    events: tuple[PartitionEvent, ...] = ()

    @model_validator(mode="before")
    @classmethod
    def _old_range_key(cls, data: object) -> object:
        if isinstance(data, dict) and "range_m" in data:
            if "radio_range_m" in data:
                raise ValueError("give radio_range_m only: range_m is its old name")
            data = {("radio_range_m" if k == "range_m" else k): v for k, v in data.items()}
            log.warning("[network] range_m is now radio_range_m (the radio range; range_m is the planner's range l)")
        return data

    @property
    def impaired(self) -> bool:
        """Whether anything besides a fixed delay is modelled (loss, jitter, range or partitions)."""
        return self.loss > 0.0 or self.jitter_s > 0.0 or self.radio_range_m > 0.0 or bool(self.events)


class Scenario(BaseModel):
    """A validated scenario; `agents_at(seed)` places the agents."""

    model_config = _CFG
    name: str
    description: str = ""
    duration_s: float = Field(gt=0.0, le=86_400.0)
    seed: int = Field(0, ge=0)
    fleet: str = "sim"
    params: PlannerParams = Field(default_factory=PlannerParams)
    state_rate_hz: float = Field(20.0, gt=0.0, le=500.0)
    delay_s: float = Field(0.0, ge=0.0, le=10.0, description="lockstep: state delivery delay (or network.delay_s)")
    network: NetworkSpec = Field(default_factory=NetworkSpec)
    takeoff_z_m: float = Field(1.0, gt=0.0, le=100.0)
    cell_m: float | None = Field(None, gt=0.0, description="state key cell size (default: range_m)")
    agent: dict[str, bool | int | float | str] = Field(
        default_factory=dict,
        description="AgentConfig fields for every agent, e.g. control_rate_hz (checked when the agents are built)",
    )
    agents: AgentsSpec
    events: tuple[Event, ...] = ()

    @model_validator(mode="before")
    @classmethod
    def _fence_table(cls, data: object) -> object:
        """A `[fence]` table (polygon_m, z_min_m, z_max_m) is the fence put at t = 0, the first event."""
        if isinstance(data, dict) and "fence" in data:
            data = dict(data)
            table = data.pop("fence")
            if not isinstance(table, dict):
                raise ValueError("[fence] must be a table: polygon_m = [[x, y], ...], z_min_m, z_max_m")
            data["events"] = [{"t_s": 0.0, "kind": "fence", **table}, *data.get("events", ())]
        return data

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        fixed = {"id", "fleet", "x0_m", "y0_m", "params", "seed", "state_rate_hz", "cell_m", "takeoff_z_m"}
        if fixed & self.agent.keys():
            raise ValueError(f"[agent] cannot set {sorted(fixed & self.agent.keys())}: they come from the scenario")
        names = None if self.agents.placement != "list" else {a.id for a in self.agents.list}
        for i, ev in enumerate(self.events):
            if ev.t_s > self.duration_s:
                raise ValueError(f"events.{i}: t_s = {ev.t_s} is after duration_s = {self.duration_s}")
            agent = getattr(ev, "agent", None)
            if agent is not None and names is not None and agent not in names:
                raise ValueError(f"events.{i}: unknown agent {agent!r}")
        if list(self.events) != sorted(self.events, key=lambda e: e.t_s):
            raise ValueError("events must be in time order")
        if self.network.delay_s is not None and self.delay_s and self.delay_s != self.network.delay_s:
            raise ValueError("delay_s and network.delay_s disagree: give the delay once, in [network]")
        for i, ev in enumerate(self.network.events):
            if ev.t_s > self.duration_s:
                raise ValueError(f"network.events.{i}: t_s = {ev.t_s} is after duration_s = {self.duration_s}")
            unknown = sorted({a for g in ev.groups for a in g} - names) if names is not None else []
            if unknown:
                raise ValueError(f"network.events.{i}: unknown agents {unknown}")
        return self

    @property
    def net(self) -> NetworkSpec:
        """The network model in force: ``[network]``, its delay taken from the top-level ``delay_s`` if unset."""
        if self.network.delay_s is not None:
            return self.network
        return self.network.model_copy(update={"delay_s": self.delay_s})

    def with_network(self, **fields: object) -> Scenario:
        """The same scenario with these ``[network]`` fields replaced (delay_s, jitter_s, loss, radio_range_m ...)."""
        data = self.model_dump()
        data["delay_s"] = 0.0
        data["network"] = {**self.net.model_dump(), **fields}
        if data["agents"]["placement"] != "list":
            data["agents"].pop("list")
        return Scenario.model_validate(data)

    def with_agents(self, count: int) -> Scenario:
        """The same scenario with `count` agents (grid, random or circle placement only)."""
        if self.agents.placement == "list":
            raise ValueError(f"{self.name}: its agents are listed one by one; --agents needs grid or random placement")
        data = self.model_dump()
        data["agents"]["count"] = count
        data["agents"].pop("list")
        return Scenario.model_validate(data)

    def formation(self, ev: FormationEvent, seed: int | None = None) -> Formation:
        """The formation of `ev` as flown from the starts of `seed` (the file's by default).

        It gives the shape, centre, pitch and each agent's site.
        """
        start = self.agents_at(seed)
        ids = [a.id for a in start]
        centre = ev.centre_m or (sum(a.x0_m for a in start) / len(start), sum(a.y0_m for a in start) / len(start))
        pitch = ev.pitch_m or self.params.dd_ij_m
        xy = np.array([[a.x0_m, a.y0_m] for a in start])
        goals = (self.agents, 2.0 * self.params.c_m, self.seed if seed is None else seed)
        sites = formation_sites(ev.shape, xy, pitch, centre, goals)
        targets = [(i, float(x), float(y)) for i, (x, y) in zip(ids, sites, strict=True)]
        return Formation(ev.shape, (float(centre[0]), float(centre[1])), pitch, targets)

    @property
    def cell_size_m(self) -> float:
        """The side (m) of a state key cell: `cell_m`, or the neighbourhood range `range_m` if unset."""
        return self.cell_m if self.cell_m is not None else self.params.range_m

    def agents_at(self, seed: int | None = None) -> list[AgentSpec]:
        """The agents and their start positions; random placement is drawn from `seed` (or the file's)."""
        return start_positions(self.agents, self.seed if seed is None else seed)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML; ValueError names the file, the field and the reason."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"{p}: no such scenario file") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{p}: {exc}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        msgs = [f"{'.'.join(map(str, e['loc'])) or '(top level)'}: {e['msg']}" for e in exc.errors(include_url=False)]
        raise ValueError(f"{p}: " + "; ".join(msgs)) from None


def shipped_scenario(name: str) -> Path:
    """A scenario shipped with the package (``scenarios/<name>.toml``), from a wheel or a checkout."""
    here = Path(__file__).resolve()
    for base in (here.parent / "files", here.parents[2] / "scenarios"):
        path = base / f"{name}.toml"
        if path.is_file():
            return path
    raise ValueError(f"no shipped scenario named {name!r}")
