"""Where a scenario's agents start, and where a formation puts them (docs/contract.md, "Scenarios").

A scenario lists its agents one by one or places `count` of them on a grid, on a circle or at random
(seeded, at least `min_spacing_m` apart). A formation event gives each agent a site: a hexagonal
lattice, a ring, the antipode of its start through the centre, or a random goal. Both are pure
functions of the spec and the seed, so `swarm sim` and `swarm launch` fly the same starts and sites.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from swarm.wire.keys import check_name

_CFG = ConfigDict(frozen=True, extra="forbid")
Num = Annotated[float, Field(allow_inf_nan=False, ge=-10_000, le=10_000)]  # a coordinate of a scenario file (m)
FormationShape = Literal["lattice", "ring", "antipodes", "random", "mirror"]


class AgentSpec(BaseModel):
    """One agent of a listed placement: its id (a key-safe name), its start position (m) and its charge.

    `battery` (since 0.3.0): the simulated vehicle's charge at the start, 0 to 1, for this agent
    alone (None: [agent] battery_start, full by default), so that one scenario can send some agents
    up with less charge than the others.
    """

    model_config = _CFG
    id: str
    x0_m: Num
    y0_m: Num
    battery: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False)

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


class Formation(NamedTuple):
    """A formation as flown: its shape, centre (m), site spacing (m) and each agent's site (m)."""

    shape: FormationShape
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


def start_positions(a: AgentsSpec, seed: int) -> list[AgentSpec]:
    """The agents of `a` and their start positions; random placement is drawn from `seed`."""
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
    return _random_placement(a, seed)


def formation_sites(
    shape: FormationShape,
    start: np.ndarray,
    pitch_m: float,
    centre_m: tuple[float, float],
    goals: tuple[AgentsSpec, float, int],
) -> np.ndarray:
    """(n, 2) sites (m) of a formation of `shape` for agents starting at `start` (n, 2).

    `goals` is what random goals are drawn from: the placement, their least spacing (m) and the seed.
    """
    if shape == "ring":
        return ring_sites(start, pitch_m, centre_m)
    if shape == "antipodes":
        return np.round(2.0 * np.asarray(centre_m) - start, 4)
    if shape == "mirror":  # across the line x = centre's x: from one side of a wall to the other
        return np.round(np.stack([2.0 * centre_m[0] - start[:, 0], start[:, 1]], axis=1), 4)
    if shape == "random":
        spec, spacing_m, seed = goals
        return random_sites(spec, len(start), spacing_m, seed)
    return lattice_sites(len(start), pitch_m, centre_m)
