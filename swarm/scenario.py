"""Scenario files (docs/contract.md section 8): fleet parameters, agents, timed events, duration.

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

A `formation` event (an extension of the contract, for large fleets) gives every agent its own target:
the sites of a hexagonal lattice of pitch `pitch_m` (default dd_ij_m) centred on `centre_m` (default
the centroid of the start positions, so that the flight stays local as the fleet grows), agent i
taking site i (row-major, as many columns as the start grid). With range_m < pitch * sqrt(3) every
neighbour in range sits at exactly dd_ij in the formation, so it is a zero of the paper's cost, and
the neighbourhood stays local whatever the fleet's size.

`shape = "ring"` puts the sites on a circle instead, `pitch_m` apart along their chords (radius
pitch / (2 sin(pi / N))), the agents taking them in the order of their bearings from the centre.
A ring has no edge: for N >= 3 every agent has two neighbours at the pitch and the next site
2 pitch cos(pi / N) away, at N = 10 as at N = 1,000, so a small fleet's local density is a
large one's (a lattice of 10 is all edge).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from swarm.keys import check_name
from swarm.params import PlannerParams

_CFG = ConfigDict(frozen=True, extra="forbid")
Num = Annotated[float, Field(allow_inf_nan=False, ge=-10_000, le=10_000)]


class AgentSpec(BaseModel):
    """One agent of a listed placement: its id (a key-safe name) and its start position (m)."""

    model_config = _CFG
    id: str
    x0_m: Num
    y0_m: Num

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        return check_name(v, "agent id")


class AgentsSpec(BaseModel):
    """How the agents are placed: listed one by one, or `count` of them at random, on a grid or on a circle."""

    model_config = _CFG
    placement: Literal["list", "random", "grid", "circle"] = "list"
    count: int = Field(1, ge=1, le=100_000)
    box_m: tuple[Num, Num, Num, Num] = (-3.0, 3.0, -3.0, 3.0)  # xmin, xmax, ymin, ymax
    area_per_agent_m2: float | None = Field(
        None, gt=0.0, le=1e6, description="random placement: a square box of count x this area, centred on box_m's"
    )
    min_spacing_m: float = Field(1.6, ge=0.0, le=1000.0)
    spacing_m: float = Field(2.0, gt=0.0, le=1000.0, description="grid pitch; circle: chord between neighbours")
    centre_m: tuple[Num, Num] = (0.0, 0.0)

    prefix: str = "uav"
    list: tuple[AgentSpec, ...] = ()

    @model_validator(mode="after")
    def _check(self) -> AgentsSpec:
        if self.placement == "list":
            if not self.list:
                raise ValueError("placement = 'list' needs at least one [[agents.list]] entry")
            ids = [a.id for a in self.list]
            if len(set(ids)) != len(ids):
                raise ValueError(f"agent ids repeat: {ids}")
        elif self.list:
            raise ValueError(f"[[agents.list]] given with placement = {self.placement!r}")
        if self.box_m[0] >= self.box_m[1] or self.box_m[2] >= self.box_m[3]:
            raise ValueError("box_m must be [xmin, xmax, ymin, ymax] with min < max")
        return self


class TargetEvent(BaseModel):
    """At `t_s` (s), send the fleet (or `agent` alone) to (x_m, y_m); z_m and radius_m (m) as in a target command."""

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["target"]
    x_m: Num
    y_m: Num
    z_m: float | None = Field(None, gt=0.0, le=100.0)
    radius_m: float | None = Field(None, ge=0.0, le=1000.0)
    agent: str | None = None


class PushEvent(BaseModel):
    """At `t_s` (s), displace `agent` by `dpos_m` (m) and change its velocity by `dvel_mps` (m/s): a disturbance."""

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["push"]
    agent: str
    dpos_m: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)
    dvel_mps: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)


class ObstacleEvent(BaseModel):
    """At `t_s` (s), put obstacle `oid` (a circle, or a wall of half thickness `radius_m`, in m) or remove it."""

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["obstacle"]
    oid: str
    shape: Literal["circle", "segment", "remove"]
    centre_m: tuple[Num, Num] | None = None
    a_m: tuple[Num, Num] | None = None
    b_m: tuple[Num, Num] | None = None
    radius_m: float = Field(0.0, ge=0.0, le=1000.0)

    @model_validator(mode="after")
    def _check(self) -> ObstacleEvent:
        check_name(self.oid, "obstacle id")
        if self.shape == "circle" and self.centre_m is None:
            raise ValueError("a circle obstacle needs centre_m = [x, y]")
        if self.shape == "segment" and (self.a_m is None or self.b_m is None):
            raise ValueError("a segment obstacle needs a_m = [x, y] and b_m = [x, y]")
        return self


class FormationEvent(BaseModel):
    """At `t_s` (s), give every agent its own site of a formation of `shape`, at altitude `z_m` (m)."""

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["formation"]
    shape: Literal["lattice", "ring", "antipodes", "random"] = "lattice"
    centre_m: tuple[Num, Num] | None = Field(None, description="formation centre (default: the start centroid)")
    pitch_m: float | None = Field(None, gt=0.0, le=1000.0, description="site spacing (default dd_ij_m)")
    z_m: float | None = Field(None, gt=0.0, le=100.0)


class Formation(NamedTuple):
    """A formation as flown: its shape, centre (m), site spacing (m) and each agent's site (m)."""

    shape: Literal["lattice", "ring", "antipodes", "random"]
    centre_m: tuple[float, float]
    pitch_m: float
    targets: list[tuple[str, float, float]]  # (agent id, x, y) of each agent's site


def lattice_sites(n: int, pitch_m: float, centre_m: tuple[float, float]) -> np.ndarray:
    """(n, 2) sites of a hexagonal lattice, row-major with ceil(sqrt(n)) columns, centred on `centre_m`.

    Odd rows are offset by half a pitch and rows are pitch * sqrt(3) / 2 apart, so every site's
    nearest neighbours are exactly `pitch_m` away and the next nearest pitch * sqrt(3).
    """
    side = math.ceil(math.sqrt(n))
    rows = math.ceil(n / side)
    i = np.arange(n)
    r, q = i // side, i % side
    x = (q - (side - 1) / 2 + 0.5 * (r % 2) - 0.25) * pitch_m
    y = (r - (rows - 1) / 2) * pitch_m * math.sqrt(3) / 2
    return np.round(np.stack([x + centre_m[0], y + centre_m[1]], axis=1), 4)


def ring_sites(start: np.ndarray, pitch_m: float, centre_m: tuple[float, float]) -> np.ndarray:
    """(n, 2) sites on a circle around `centre_m`, neighbouring sites `pitch_m` apart along the chord.

    For agents starting at `start` (n, 2): the agent with the k-th smallest bearing from the centre
    takes the k-th site counter-clockwise, so that paths rarely cross. The ring is turned to the agents'
    mean bearing offset, which keeps every agent's turn from its own bearing small.
    """
    n = len(start)
    if n == 1:
        return np.array([centre_m], dtype=np.float64)
    radius = pitch_m / (2.0 * math.sin(math.pi / n))
    rel = np.asarray(start, dtype=np.float64) - np.asarray(centre_m)
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    order = np.argsort(bearing, kind="stable")
    step = 2.0 * math.pi * np.arange(n) / n
    offset = np.angle(np.exp(1j * (bearing[order] - step)).mean())  # circular mean of bearing - site angle
    theta = offset + step
    sites = np.empty((n, 2))
    sites[order, 0] = centre_m[0] + radius * np.cos(theta)
    sites[order, 1] = centre_m[1] + radius * np.sin(theta)
    return np.round(sites, 4)


class LandEvent(BaseModel):
    """At `t_s` (s), land the fleet, or `agent` alone."""

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["land"]
    agent: str | None = None


Event = Annotated[TargetEvent | PushEvent | ObstacleEvent | LandEvent | FormationEvent, Field(discriminator="kind")]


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
    (at least one control period), lost with probability ``loss``, and heard only within ``range_m``
    of the sender (0: no radio limit). Partition events cut the fleet into groups for a while.
    """

    model_config = _CFG
    delay_s: float | None = Field(None, ge=0.0, le=10.0, description="mean state delivery delay [s]")
    jitter_s: float = Field(0.0, ge=0.0, le=10.0, description="uniform delay jitter, +- this [s]")
    loss: float = Field(0.0, ge=0.0, le=1.0, description="probability that one state is lost for one receiver")
    range_m: float = Field(0.0, ge=0.0, le=10_000.0, description="radio range [m]; 0 = no limit")
    events: tuple[PartitionEvent, ...] = ()

    @property
    def impaired(self) -> bool:
        """Whether anything besides a fixed delay is modelled (loss, jitter, range or partitions)."""
        return self.loss > 0.0 or self.jitter_s > 0.0 or self.range_m > 0.0 or bool(self.events)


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
        """The same scenario with these ``[network]`` fields replaced (delay_s, jitter_s, loss, range_m, events)."""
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
        if ev.shape == "ring":
            sites = ring_sites(xy, pitch, centre)
        elif ev.shape == "antipodes":
            sites = np.round(2.0 * np.asarray(centre) - xy, 4)
        elif ev.shape == "random":
            sites = random_sites(self.agents, len(ids), 2.0 * self.params.c_m, self.seed if seed is None else seed)
        else:
            sites = lattice_sites(len(ids), pitch, centre)
        targets = [(i, float(x), float(y)) for i, (x, y) in zip(ids, sites, strict=True)]
        return Formation(ev.shape, (float(centre[0]), float(centre[1])), pitch, targets)

    @property
    def cell_size_m(self) -> float:
        """The side (m) of a state key cell: `cell_m`, or the neighbourhood range `range_m` if unset."""
        return self.cell_m if self.cell_m is not None else self.params.range_m

    def agents_at(self, seed: int | None = None) -> list[AgentSpec]:
        """The agents and their start positions; random placement is drawn from `seed` (or the file's)."""
        a = self.agents
        if a.placement == "list":
            return list(a.list)
        if a.placement == "grid":
            side = math.ceil(math.sqrt(a.count))
            x0, y0 = a.box_m[0], a.box_m[2]
            return [
                AgentSpec(id=f"{a.prefix}{i}", x0_m=x0 + (i % side) * a.spacing_m, y0_m=y0 + (i // side) * a.spacing_m)
                for i in range(a.count)
            ]
        if a.placement == "circle":
            return _circle_placement(a)
        return _random_placement(a, self.seed if seed is None else seed)


def placement_box(a: AgentsSpec) -> tuple[float, float, float, float]:
    """The box (xmin, xmax, ymin, ymax, in m) random starts and random goals are drawn in.

    It is box_m, or with ``area_per_agent_m2`` a square of count x that area centred on box_m's centre
    (the density stays as ``--agents`` grows).
    """
    if a.area_per_agent_m2 is None:
        return a.box_m
    cx, cy = 0.5 * (a.box_m[0] + a.box_m[1]), 0.5 * (a.box_m[2] + a.box_m[3])
    half = 0.5 * math.sqrt(a.count * a.area_per_agent_m2)
    return (cx - half, cx + half, cy - half, cy + half)


def _draw_points(box: tuple[float, float, float, float], n: int, spacing_m: float, rng: np.random.Generator) -> list:
    pts: list[tuple[float, float]] = []
    for _ in range(100_000):
        if len(pts) == n:
            break
        p = (float(rng.uniform(box[0], box[1])), float(rng.uniform(box[2], box[3])))
        if all(math.dist(p, q) >= spacing_m for q in pts):
            pts.append(p)
    else:
        raise ValueError(f"could not place {n} points {spacing_m} m apart in box {box}")
    return pts


def random_sites(a: AgentsSpec, n: int, spacing_m: float, seed: int) -> np.ndarray:
    """(n, 2) distinct goals (m) at least `spacing_m` apart, uniform in the placement box, from `seed`.

    The goals are drawn from a stream of their own, so the same seed's starts do not shift them.
    """
    rng = np.random.default_rng([seed, 0x60A15])
    return np.round(np.array(_draw_points(placement_box(a), n, spacing_m, rng), dtype=np.float64), 3)


def _random_placement(a: AgentsSpec, seed: int) -> list[AgentSpec]:
    pts = _draw_points(placement_box(a), a.count, a.min_spacing_m, np.random.default_rng(seed))
    return [AgentSpec(id=f"{a.prefix}{i}", x0_m=round(x, 3), y0_m=round(y, 3)) for i, (x, y) in enumerate(pts)]


def _circle_placement(a: AgentsSpec) -> list[AgentSpec]:
    """`count` agents evenly on a circle around centre_m, neighbours `spacing_m` apart along the chord.

    The radius is spacing / (2 sin(pi / count)); agent i is at bearing 2 pi i / count.
    """
    n = a.count
    radius = a.spacing_m / (2.0 * math.sin(math.pi / n)) if n > 1 else 0.0
    out = []
    for i in range(n):
        th = 2.0 * math.pi * i / n
        x, y = a.centre_m[0] + radius * math.cos(th), a.centre_m[1] + radius * math.sin(th)
        out.append(AgentSpec(id=f"{a.prefix}{i}", x0_m=round(x, 4), y0_m=round(y, 4)))
    return out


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
    """A scenario shipped with the package (``scenarios/<name>.toml``), from a checkout or a wheel."""
    here = Path(__file__).resolve()
    for base in (here.parent / "scenarios", here.parents[1] / "scenarios"):
        path = base / f"{name}.toml"
        if path.is_file():
            return path
    raise ValueError(f"no shipped scenario named {name!r}")
