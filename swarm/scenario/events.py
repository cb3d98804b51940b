"""Scenario events: what a scenario file asks for, what goes on the wire, and what a recording keeps.

Each event kind is one model that knows its two translations: `messages(...)` gives the (key,
payload) puts an operator would make (docs/contract.md, "Commands" and "Obstacles"), and
`record(...)` the typed record the metrics and plots read (a `swarm.scoring.runlog.RunLog` keeps
it). The lockstep simulator and `swarm launch` both go through `event_messages` below and
`RunLog.add_scenario_event`; the recording reader validates what it reads with `parse_record`.
A new kind is one scenario model with those two methods, added to `Event`, and the record model it
writes, added to `EventRecord` (tests/unit/test_events.py checks that every kind has both).

A record is a frozen pydantic model whose fields are the JSON object of the /swarm/events channel
(docs/contract.md, "Recordings"): `to_json()` writes it, `parse_record()` validates one read back.
It can be read like that object as well (`ev["kind"]`, `ev.get("agent")`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from swarm.scenario.placement import FormationShape, Num
from swarm.wire import keys
from swarm.wire.keys import check_name
from swarm.wire.messages import (
    CircleObstacleMsg,
    EstopCmd,
    FenceMsg,
    LandCmd,
    PushCmd,
    SegmentObstacleMsg,
    TargetCmd,
    encode,
)

if TYPE_CHECKING:
    from swarm.scenario import Scenario

_CFG = ConfigDict(frozen=True, extra="forbid")
Put = tuple[str, bytes | None]  # (key, payload) as an operator would put it; payload None: a delete


# -- what a recording keeps -----------------------------------------------------------------------


class RecordedEvent(BaseModel):
    """Base of the recorded events: `t_s` (s, the observer's clock) when the event was sent."""

    model_config = _CFG
    t_s: float = Field(allow_inf_nan=False)

    def __getitem__(self, name: str) -> Any:
        """The field `name`, as in the event's JSON object (KeyError if the kind has no such field)."""
        if name not in type(self).model_fields:
            raise KeyError(name)
        return getattr(self, name)

    def get(self, name: str, default: Any = None) -> Any:
        """The field `name`, or `default` if this kind of event has no such field."""
        return getattr(self, name) if name in type(self).model_fields else default

    def to_json(self) -> dict[str, Any]:
        """The event as the JSON object of /swarm/events (lists for tuples)."""
        return self.model_dump(mode="json")


class TargetRecord(RecordedEvent):
    """A target sent to the fleet (`agent` None) or to one agent; radius_m None: the agents' default."""

    kind: Literal["target"] = "target"
    x_m: float
    y_m: float
    radius_m: float | None = None
    agent: str | None = None


class PushRecord(RecordedEvent):
    """A push of `agent`: its displacement (m) and change of velocity (m/s)."""

    kind: Literal["push"] = "push"
    agent: str
    dpos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dvel_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)


class ObstacleRecord(RecordedEvent):
    """Obstacle `oid` put (a circle or a segment) or removed; its geometry is in `RunLog.obstacles`."""

    kind: Literal["obstacle"] = "obstacle"
    oid: str
    shape: Literal["circle", "segment", "remove"]


class LandRecord(RecordedEvent):
    """A landing of the fleet (`agent` None) or of one agent."""

    kind: Literal["land"] = "land"
    agent: str | None = None


class EstopRecord(RecordedEvent):
    """An emergency stop of the fleet (`agent` None) or of one agent."""

    kind: Literal["estop"] = "estop"
    agent: str | None = None


class FenceRecord(RecordedEvent):
    """The geofence put (its polygon, floor and ceiling) or cleared (`polygon_m` None)."""

    kind: Literal["fence"] = "fence"
    polygon_m: tuple[tuple[float, float], ...] | None = None
    z_min_m: float = 0.0
    z_max_m: float | None = None


class FormationRecord(RecordedEvent):
    """A formation as flown: its shape, centre (m), site spacing (m) and each agent's site (m)."""

    kind: Literal["formation"] = "formation"
    shape: FormationShape
    centre_m: tuple[float, float]
    pitch_m: float
    sites: dict[str, tuple[float, float]]


EventRecord = Annotated[
    TargetRecord | PushRecord | ObstacleRecord | LandRecord | EstopRecord | FenceRecord | FormationRecord,
    Field(discriminator="kind"),
]
_RECORD: TypeAdapter[EventRecord] = TypeAdapter(EventRecord)


def parse_record(obj: object) -> EventRecord:
    """Validate one recorded event (a JSON object of /swarm/events); ValueError says what is wrong."""
    try:
        return _RECORD.validate_python(obj)
    except ValidationError as exc:
        raise ValueError(f"not a recorded event: {exc.errors(include_url=False)[0]['msg']}") from None


# -- what a scenario file asks for ------------------------------------------------------------------


class ScenarioEvent(BaseModel):
    """Base of the scenario's timed events: at `t_s` (s after the takeoff) something is sent."""

    model_config = _CFG
    t_s: float = Field(ge=0.0, allow_inf_nan=False)

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """The samples an operator puts for this event, in order; `cmd_id` names its commands."""
        raise NotImplementedError(f"{type(self).__name__} has no wire messages")

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """This event, sent at `t_s` (s), as the metrics read it."""
        raise NotImplementedError(f"{type(self).__name__} has no recorded form")


def _cmd_key(fleet: str, agent: str | None, verb: str) -> str:
    return keys.agent_cmd_key(fleet, agent, verb) if agent else keys.fleet_cmd_key(fleet, verb)


class TargetEvent(ScenarioEvent):
    """At `t_s` (s), send the fleet (or `agent` alone) to (x_m, y_m); z_m and radius_m (m) as in a target command."""

    kind: Literal["target"]
    x_m: Num
    y_m: Num
    z_m: float | None = Field(None, gt=0.0, le=100.0)
    radius_m: float | None = Field(None, ge=0.0, le=1000.0)
    agent: str | None = None

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """One target command, to the fleet or to `agent`."""
        cmd = TargetCmd(cmd_id=cmd_id, x_m=self.x_m, y_m=self.y_m, z_m=self.z_m, radius_m=self.radius_m)
        return [(_cmd_key(fleet, self.agent, "target"), encode(cmd))]

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """A `TargetRecord` (z_m is not scored)."""
        return TargetRecord(t_s=t_s, x_m=self.x_m, y_m=self.y_m, radius_m=self.radius_m, agent=self.agent)


class PushEvent(ScenarioEvent):
    """At `t_s` (s), displace `agent` by `dpos_m` (m) and change its velocity by `dvel_mps` (m/s): a disturbance."""

    kind: Literal["push"]
    agent: str
    dpos_m: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)
    dvel_mps: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """One push command to `agent`."""
        cmd = PushCmd(cmd_id=cmd_id, dpos_m=self.dpos_m, dvel_mps=self.dvel_mps)
        return [(keys.agent_cmd_key(fleet, self.agent, "push"), encode(cmd))]

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """A `PushRecord`."""
        return PushRecord(t_s=t_s, agent=self.agent, dpos_m=self.dpos_m, dvel_mps=self.dvel_mps)


class ObstacleEvent(ScenarioEvent):
    """At `t_s` (s), put obstacle `oid` (a circle, or a wall of half thickness `radius_m`, in m) or remove it."""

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

    def obstacle(self) -> CircleObstacleMsg | SegmentObstacleMsg | None:
        """The obstacle message an operator would put; None for a removal (the key is deleted)."""
        if self.shape == "circle":
            return CircleObstacleMsg(kind="circle", centre_m=self.centre_m, radius_m=self.radius_m)
        if self.shape == "segment":
            return SegmentObstacleMsg(kind="segment", a_m=self.a_m, b_m=self.b_m, radius_m=self.radius_m)
        return None

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """A put of the obstacle's key, or its delete (payload None) for a removal."""
        msg = self.obstacle()
        return [(keys.obstacle_key(fleet, self.oid), None if msg is None else encode(msg))]

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """An `ObstacleRecord` (its geometry is `obstacle()`)."""
        return ObstacleRecord(t_s=t_s, oid=self.oid, shape=self.shape)


class LandEvent(ScenarioEvent):
    """At `t_s` (s), land the fleet, or `agent` alone."""

    kind: Literal["land"]
    agent: str | None = None

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """One land command, to the fleet or to `agent`."""
        return [(_cmd_key(fleet, self.agent, "land"), encode(LandCmd(cmd_id=cmd_id)))]

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """A `LandRecord`."""
        return LandRecord(t_s=t_s, agent=self.agent)


class FormationEvent(ScenarioEvent):
    """At `t_s` (s), give every agent its own site of a formation of `shape`, at altitude `z_m` (m)."""

    kind: Literal["formation"]
    shape: FormationShape = "lattice"
    centre_m: tuple[Num, Num] | None = Field(None, description="formation centre (default: the start centroid)")
    pitch_m: float | None = Field(None, gt=0.0, le=1000.0, description="site spacing (default dd_ij_m)")
    z_m: float | None = Field(None, gt=0.0, le=100.0)

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """One target command per agent, to its own site (the sites follow the starts of `seed`)."""
        assert scn is not None, "a formation's sites come from its scenario"
        out = []
        for agent, x, y in scn.formation(self, seed).targets:
            cmd = TargetCmd(cmd_id=f"{cmd_id}-{agent}", x_m=x, y_m=y, z_m=self.z_m, radius_m=0.0)
            out.append((keys.agent_cmd_key(fleet, agent, "target"), encode(cmd)))
        return out

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """A `FormationRecord` with every agent's site."""
        assert scn is not None, "a formation is recorded with its scenario (for the sites)"
        f = scn.formation(self, seed)
        sites = {a: (x, y) for a, x, y in f.targets}
        centre = (round(f.centre_m[0], 4), round(f.centre_m[1], 4))
        return FormationRecord(t_s=t_s, shape=f.shape, centre_m=centre, pitch_m=f.pitch_m, sites=sites)


class EstopEvent(ScenarioEvent):
    """At `t_s` (s), an emergency stop of the fleet, or of `agent` alone (`swarm estop`)."""

    kind: Literal["estop"]
    agent: str | None = None

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """One estop command, to the fleet or to `agent`."""
        return [(_cmd_key(fleet, self.agent, "estop"), encode(EstopCmd(cmd_id=cmd_id)))]

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """An `EstopRecord`."""
        return EstopRecord(t_s=t_s, agent=self.agent)


class FenceEvent(ScenarioEvent):
    """At `t_s` (s), put the geofence (`polygon_m`, `z_min_m`, `z_max_m`) or clear it (`clear = true`)."""

    kind: Literal["fence"]
    polygon_m: tuple[tuple[Num, Num], ...] | None = None
    z_min_m: float = Field(0.0, ge=0.0, le=10_000.0)
    z_max_m: float | None = Field(None, gt=0.0, le=10_000.0)
    clear: bool = False

    @model_validator(mode="after")
    def _check(self) -> FenceEvent:
        if self.clear == (self.polygon_m is not None):
            raise ValueError("a fence event needs polygon_m = [[x, y], ...] or clear = true (not both)")
        self.fence()  # the message's own checks (vertices, area, a simple polygon, z_max above z_min)
        return self

    def fence(self) -> FenceMsg | None:
        """The fence message an operator would put; None for a clear (the key is deleted)."""
        if self.polygon_m is None:
            return None
        return FenceMsg(polygon_m=self.polygon_m, z_min_m=self.z_min_m, z_max_m=self.z_max_m)

    def messages(self, cmd_id: str, fleet: str, scn: Scenario | None, seed: int | None) -> list[Put]:
        """A put of the fleet's fence key, or its delete (payload None) for a clear."""
        msg = self.fence()
        return [(keys.fence_key(fleet), None if msg is None else encode(msg))]

    def record(self, t_s: float, scn: Scenario | None, seed: int | None) -> EventRecord:
        """A `FenceRecord` (polygon None: cleared)."""
        return FenceRecord(t_s=t_s, polygon_m=self.polygon_m, z_min_m=self.z_min_m, z_max_m=self.z_max_m)


Event = Annotated[
    TargetEvent | PushEvent | ObstacleEvent | LandEvent | EstopEvent | FenceEvent | FormationEvent,
    Field(discriminator="kind"),
]


def event_messages(
    scn: Scenario, fleet: str, seed: int | None = None
) -> list[tuple[float, str, bytes | None, ScenarioEvent | None]]:
    """The scenario's events as (t_s, key, payload, event) an operator would put (payload None: delete).

    An event of several samples (a formation: one target per agent) rides on the first of them only
    (the others carry None), so that it is recorded once.
    """
    out: list[tuple[float, str, bytes | None, ScenarioEvent | None]] = []
    for i, ev in enumerate(scn.events):
        for k, (key, payload) in enumerate(ev.messages(f"{scn.name}-{i}", fleet, scn, seed)):
            out.append((ev.t_s, key, payload, ev if k == 0 else None))
    return out


def obstacle_msg(ev: ObstacleEvent) -> CircleObstacleMsg | SegmentObstacleMsg | None:
    """The obstacle message an operator would put for `ev`; None for a removal (the key is deleted)."""
    return ev.obstacle()


def obstacle_payload(ev: ObstacleEvent) -> bytes | None:
    """`obstacle_msg(ev)` encoded as on the wire; None for a removal (a delete of the key)."""
    msg = ev.obstacle()
    return None if msg is None else encode(msg)
