"""Wire types of the fleet (docs/contract.md, "Messages") and their msgpack encoding.

Validation happens once, where bytes arrive from the network: `decode_*` turns a payload into a
frozen pydantic model or raises `BadMessage` with a short reason. Everything downstream (the
neighbour table, the planner) works on plain floats and arrays and never sees a model.

The wire grows by optional fields: a receiver ignores a field it does not know (a newer sender's)
and refuses one it knows with a value out of its range, a missing required field, or another `v`
(docs/contract.md, "How the wire grows"). A state's kinematics cross on binary grids
(`swarm.wire.grid`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any, Literal

import msgpack
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    StringConstraints,
    TypeAdapter,
    ValidationError,
    model_serializer,
    model_validator,
)

from swarm.wire.grid import STATE_GRID, grid3, in_single_range, map_header, on_state_grid, packers
from swarm.wire.keys import NAME_RE, parse_state_key

MAX_PAYLOAD_B = 4096
MAX_COORD_M = 10_000.0
MAX_SPEED_MPS = 100.0
MAX_SEQ = 2**63 - 1  # a state's seq fits a signed 64-bit integer (the neighbour table stores it so)


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]  # checked in pydantic-core, not Python
Coord = Annotated[FiniteFloat, Field(ge=-MAX_COORD_M, le=MAX_COORD_M)]
Speed = Annotated[FiniteFloat, Field(ge=-MAX_SPEED_MPS, le=MAX_SPEED_MPS)]
Radius = Annotated[FiniteFloat, Field(ge=0.0, le=MAX_COORD_M)]
AgentId = Annotated[str, StringConstraints(pattern=f"^{NAME_RE.pattern}$")]
CmdId = Annotated[str, StringConstraints(min_length=1, max_length=64)]
Vec2 = tuple[Coord, Coord]
Vec3 = tuple[Coord, Coord, Coord]
Mode = Literal["landed", "takeoff", "flying", "landing"]
# How an agent stands towards its own target (docs/goals.md): "none" (no target), "going", "arrived"
# (within 0.1 m of it), "blocked" (no progress for a while; it keeps trying) or "unreachable" (the target
# is inside an obstacle or taken by a landed agent; it holds its position until that changes).
GoalStatus = Literal["none", "going", "arrived", "blocked", "unreachable"]
# The failsafe in force (HealthMsg.failsafe): "estop", an emergency stop (`swarm estop`); "link_loss", it has
# heard neither a peer nor the operator for link_loss_s (it holds, then lands); "battery", its battery fell below
# the critical level (it heads back to where it took off and lands there).
# A later version may add others: any short lower-case name is taken, so that a newer agent's state is not refused.
Failsafe = Annotated[str, StringConstraints(pattern=r"^[a-z_]{1,32}$")]

# strict: no "1" -> 1 coercion; a field this version does not know is a newer sender's, and ignored
_STRICT = ConfigDict(frozen=True, extra="ignore", strict=True)


_OPTIONAL = ("failsafe", "vehicle_link", "telemetry_age_ms", "battery", "vehicle_error")  # off the wire when None


class HealthMsg(BaseModel):
    """How an agent stands towards its own picture of the fleet (docs/network.md), in its state.

    `late`: neighbours planned with whose state arrived longer ago than stale_s; `lost`: peers last
    heard within range whose state is older than keep_s (no longer planned with); `uncertainty_m`:
    the largest radius of where a neighbour planned with could be; `speed`: the step factor in force
    (1: flying, 0: holding); `lateness_ms`: the control loop's recent lateness (it fades within about
    a second); `impaired`: the receive path emulates a bad network (`swarm agent --impair`); `pace`:
    control periods per wake-up of the loop (1; more while the host cannot keep up and the agent
    slowed its loop and its states, ``agents.live.loop.Pace``). `pace` is on the wire only when above 1.
    `failsafe` (since 0.3.0, on the wire only when set): the failsafe in force, "estop" after an
    emergency stop (the agent descends at once and stays down until a takeoff), "link_loss" while it
    hears no one (it holds, then lands), "battery" once its battery is below the critical level (it
    heads back to where it took off, keeping clear of the others, and lands there); receivers that do
    not know it ignore it, and see the mode it flies in.
    `battery` (since 0.3.0, on the wire only when set): the remaining charge, 0 to 1: the autopilot's
    report for a vehicle behind one, the simulated vehicle's own once it is no longer full.
    `battery_low` (since 0.3.0, on the wire only when true): the charge is below the warning level.
    It is a warning, not a failsafe: the agent flies on as before, and `failsafe` stays unset until
    the critical level.
    An agent that flies a vehicle behind an autopilot (since 0.3.0; absent for the simulated one):
    `vehicle_link` "ok" or "lost" (nothing heard from the autopilot for a second), `telemetry_age_ms`
    the age of the position it reports (receivers add it to the state's age, as `lateness_ms`),
    `battery` as above (when the autopilot reports it) and `vehicle_error` the autopilot's refusal in
    force, with its reason.
    """

    model_config = _STRICT
    late: Annotated[int, Field(ge=0)] = 0
    lost: Annotated[int, Field(ge=0)] = 0
    uncertainty_m: Annotated[FiniteFloat, Field(ge=0.0)] = 0.0
    speed: Annotated[FiniteFloat, Field(ge=0.0, le=1.0)] = 1.0
    lateness_ms: Annotated[FiniteFloat, Field(ge=0.0)] = 0.0
    impaired: bool = False
    pace: Annotated[int, Field(ge=1, le=500)] = 1
    failsafe: Failsafe | None = None
    vehicle_link: Literal["ok", "lost"] | None = None
    telemetry_age_ms: Annotated[FiniteFloat, Field(ge=0.0)] | None = None
    battery: Annotated[FiniteFloat, Field(ge=0.0, le=1.0)] | None = None
    vehicle_error: Annotated[str, Field(max_length=120)] | None = None
    battery_low: bool = False

    @model_serializer(mode="wrap")
    def _drop_defaults(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        if out.get("pace") == 1:
            del out["pace"]
        if out.get("battery_low") is False:
            del out["battery_low"]
        for name in _OPTIONAL:
            if out.get(name, 0) is None:
                del out[name]
        return out

    @property
    def ok(self) -> bool:
        """Nothing late, lost or slowed, the loop on time (one 50 Hz period), no failsafe nor low battery, link up."""
        bad = self.late or self.lost or self.speed < 1.0 or self.lateness_ms > 20.0 or self.impaired
        vehicle_bad = self.vehicle_link == "lost" or self.vehicle_error is not None
        return not (bad or vehicle_bad or self.battery_low or self.failsafe is not None)

    @staticmethod
    def wire_ok(fields: dict[str, Any]) -> bool:
        """`ok` of the health whose `model_dump()` is `fields` (what a batch packs), without a model."""
        f = fields
        bad = f["late"] or f["lost"] or f["speed"] < 1.0 or f["lateness_ms"] > 20.0 or f["impaired"]
        vehicle_bad = f.get("vehicle_link") == "lost" or f.get("vehicle_error") is not None
        return not (bad or vehicle_bad or f.get("battery_low", False) or f.get("failsafe") is not None)

    def summary(self) -> str:
        """A short text for tables and logs: "ok", or what is wrong."""
        if self.ok:
            return "ok" if self.pace == 1 else f"ok, paced 1/{self.pace}"
        parts = [f"{self.late} late" if self.late else "", f"{self.lost} lost" if self.lost else ""]
        parts += [f"speed {self.speed:.2f}" if self.speed < 1.0 else "", "impaired" if self.impaired else ""]
        parts += [f"loop +{self.lateness_ms:.0f} ms" if self.lateness_ms > 20.0 else ""]
        parts += [f"paced 1/{self.pace}" if self.pace > 1 else "", self.failsafe or ""]
        parts += ["vehicle link lost" if self.vehicle_link == "lost" else "", self.vehicle_error or ""]
        parts += [f"battery low {self.battery or 0.0:.0%}" if self.battery_low else ""]
        return ", ".join(p for p in parts if p)


class Refusal(BaseModel):
    """A command the agent refused (since 0.3.0): its `cmd_id` and why, e.g. a target outside the fence."""

    model_config = _STRICT
    cmd_id: CmdId
    reason: Annotated[str, StringConstraints(min_length=1, max_length=200)]


class StateMsg(BaseModel):
    """One agent's state, put at ``state_rate_hz`` on ``swarm/<fleet>/state/<cx>/<cy>/<id>``."""

    model_config = _STRICT
    v: Literal[1] = 1
    id: AgentId
    seq: Annotated[int, Field(ge=0, le=MAX_SEQ)]
    t_s: FiniteFloat
    pos_m: Vec3
    vel_mps: tuple[Speed, Speed, Speed]
    quat_wxyz: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]
    ref_m: Vec3
    target_m: Vec3 | None
    radius_m: Radius
    mode: Mode
    neighbours: tuple[AgentId, ...]
    cost: FiniteFloat
    cmd_id: CmdId | None
    rejected: Annotated[int, Field(ge=0)]
    deadline_misses: Annotated[int, Field(ge=0)]
    goal_status: GoalStatus = "none"  # optional on the wire: a state without it decodes as "none"
    health: HealthMsg | None = None  # optional on the wire: a state without it decodes as None
    refusal: Refusal | None = None  # since 0.3.0, on the wire only when set: the last command refused


class TargetCmd(BaseModel):
    """Fly to (x_m, y_m) at z_m (default: the altitude in force), radius_m = dd_ip."""

    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId
    x_m: Coord
    y_m: Coord
    z_m: Annotated[FiniteFloat, Field(gt=0.0, le=MAX_COORD_M)] | None = None
    radius_m: Radius | None = None


class PushCmd(BaseModel):
    """A simulated disturbance (paper 4.2): added to position and velocity at once."""

    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId
    dpos_m: Vec3 | None = None
    dvel_mps: tuple[Speed, Speed, Speed] | None = None


class TakeoffCmd(BaseModel):
    """Take off to z_m."""

    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId
    z_m: Annotated[FiniteFloat, Field(gt=0.0, le=MAX_COORD_M)] = 1.0


class LandCmd(BaseModel):
    """Land where the agent is."""

    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId


class EstopCmd(BaseModel):
    """Emergency stop: descend at once where the agent is, motors off on the ground, until a takeoff.

    It overtakes every other command (its own key, ``cmd/estop``, sent at Zenoh's real-time priority
    and express) and is never refused as stale: only a repeated `cmd_id` is ignored.
    """

    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId


MAX_FENCE_VERTICES = 64


class FenceMsg(BaseModel):
    """The geofence on ``swarm/<fleet>/fence`` (since 0.3.0): a keep-in polygon, a floor and a ceiling.

    `polygon_m`: 3 to 64 vertices in order (either winding), a simple polygon of at least 1 m^2;
    `z_min_m` (default 0) and `z_max_m` (default none: no ceiling) bound the altitude.
    """

    model_config = _STRICT
    v: Literal[1] = 1
    polygon_m: Annotated[tuple[Vec2, ...], Field(min_length=3, max_length=MAX_FENCE_VERTICES)]
    z_min_m: Annotated[FiniteFloat, Field(ge=0.0, le=MAX_COORD_M)] = 0.0
    z_max_m: Annotated[FiniteFloat, Field(gt=0.0, le=MAX_COORD_M)] | None = None

    @model_validator(mode="after")
    def _simple(self) -> FenceMsg:
        if self.z_max_m is not None and self.z_max_m <= self.z_min_m:
            raise ValueError(f"z_max_m {self.z_max_m} must be above z_min_m {self.z_min_m}")
        p = self.polygon_m
        area = 0.5 * abs(sum(p[i][0] * p[i - 1][1] - p[i - 1][0] * p[i][1] for i in range(len(p))))
        if area < 1.0:
            raise ValueError(f"the polygon's area is {area:.3g} m^2, below 1 m^2")
        k = len(p)
        for i in range(k):
            for j in range(i + 2, k):
                if i == 0 and j == k - 1:
                    continue  # neighbouring edges share a vertex
                if _edges_cross(p[i], p[(i + 1) % k], p[j], p[(j + 1) % k]):
                    raise ValueError(f"the polygon's edges {i} and {j} cross: it must be simple")
        return self


Pt = tuple[float, float]


def _edges_cross(a: Pt, b: Pt, c: Pt, d: Pt) -> bool:
    def side(p: Pt, q: Pt, r: Pt) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    return side(a, b, c) * side(a, b, d) < 0.0 and side(c, d, a) * side(c, d, b) < 0.0


class CircleObstacleMsg(BaseModel):
    """A round obstacle (a pillar) of radius_m around centre_m."""

    model_config = _STRICT
    v: Literal[1] = 1
    kind: Literal["circle"]
    centre_m: Vec2
    radius_m: Radius


class SegmentObstacleMsg(BaseModel):
    """A wall from a_m to b_m; radius_m is its half thickness."""

    model_config = _STRICT
    v: Literal[1] = 1
    kind: Literal["segment"]
    a_m: Vec2
    b_m: Vec2
    radius_m: Radius = 0.0


class PlanTimes(BaseModel):
    """Percentiles of an agent's recent plan times [us]; None before its first plan."""

    model_config = _STRICT
    p50: FiniteFloat | None
    p99: FiniteFloat | None


Count = Annotated[int, Field(ge=0)]


class StatsMsg(BaseModel):
    """An agent's planner and loop statistics, the reply on ``swarm/<fleet>/agent/<id>/stats``.

    A query with the parameter ``brief`` gets the counters only: the five list fields
    (`plan_times_us`, `latency_ms`, `members`, `heard`, `obstacles`) are then absent from the
    wire, and None here. Fields an agent of a later version adds are kept (``extra="allow"``), so a
    tool reads what it knows from a newer fleet.
    """

    model_config = ConfigDict(frozen=True, extra="allow", strict=True)
    v: Literal[1] = 1
    id: AgentId
    ticks: Count
    plans: Count
    plan_time_us: PlanTimes
    plan_times_us: tuple[FiniteFloat, ...] | None = None
    deadline_misses: Count
    rejected: Count
    obstacles: tuple[str, ...] | None = None
    members: tuple[AgentId, ...] | None = None
    heard: tuple[AgentId, ...] | None = None
    state_subscriptions: Count
    reconciled: Count
    rx_states: Count
    rx_bytes: Count
    latency_ms: tuple[FiniteFloat, ...] | None = None
    closest_m: FiniteFloat | None
    n_members: Count
    n_heard: Count
    kept_apart: Count = 0  # plans whose step was kept out of a neighbour's guard (agents.uncertainty.keep_apart)
    # since 0.3.0: inputs a bound refused (docs/contract.md, "Limits"); absent from older agents
    queries_refused: Count = 0  # stats and mission queries beyond their rate, left unanswered
    obstacles_refused: Count = 0  # obstacle puts beyond max_obstacles
    peers_refused: Count = 0  # states of new peers beyond max_peers

    def wire(self) -> dict[str, Any]:
        """The reply as the agent sends it: a plain map, lists as lists, the absent fields left out."""
        return _plain({"v": self.v, **self.model_dump(exclude_unset=True)})


class VehicleMsg(BaseModel):
    """A MAVLink vehicle's telemetry as its agent reads it, put on ``swarm/<fleet>/vehicle/<id>`` (since 0.4.0).

    In the autopilot's own terms and frame (local NED, body FRD), next to the agent's state in the
    fleet's frame: what the autopilot reported, what the agent last asked of it, and the link's
    counters. Fields a later version adds are kept (``extra="allow"``).
    """

    model_config = ConfigDict(frozen=True, extra="allow", strict=True)
    v: Literal[1] = 1
    id: AgentId
    t_s: FiniteFloat  # the agent's wall clock (UNIX seconds), as a state's
    sysid: Annotated[int, Field(ge=1, le=255)]
    autopilot: Annotated[str, StringConstraints(max_length=32)]  # "px4", "ardupilot", "autopilot N"
    mode: Annotated[str, StringConstraints(max_length=32)]  # in the autopilot's words: "offboard", "hold", ...
    armed: bool
    landed_state: Annotated[int, Field(ge=0, le=255)]  # MAV_LANDED_STATE (0: not reported)
    pos_ned_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat]  # LOCAL_POSITION_NED
    vel_ned_mps: tuple[FiniteFloat, FiniteFloat, FiniteFloat]
    quat_ned_frd: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]  # ATTITUDE_QUATERNION, w x y z
    setpoint_ned_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat] | None  # the last one sent (None before any)
    battery: Annotated[float, Field(ge=0.0, le=1.0)] | None  # BATTERY_STATUS (None: not reported)
    link: Literal["ok", "lost"]
    telemetry_age_ms: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    setpoints_sent: Count
    requests: Count  # COMMAND_LONG requests made
    requests_acked: Count  # of them, answered by a final COMMAND_ACK


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_plain(v) for v in x]
    return x


MISSION_IDS = 80  # command ids a mission answer hands over at most (64 fleet, 16 of the asked agent's own)
MAX_MISSION_PAYLOAD_B = 3 * MAX_PAYLOAD_B  # a state, a command and the ids


class MissionMsg(BaseModel):
    """An agent's answer to a restarted or late agent (since 0.4.0), on ``.../agent/<asked>/mission/<id>``.

    `state`: the last state of the asked agent the answerer heard (a ``swarm.state.v1`` payload), unless
    it may predate the fleet command in force; `fleet_verb` and `fleet_cmd`: the fleet command in
    force, exactly as it was put (a ``swarm.cmd.v1`` payload); `cmd_ids`: the ids of the recent fleet
    commands the answerer took and of the commands the asked agent's states showed, so that a
    restarted agent still ignores them (docs/contract.md, "Commands").
    """

    model_config = _STRICT
    v: Literal[1] = 1
    id: AgentId
    state: Annotated[bytes, Field(max_length=MAX_PAYLOAD_B)] | None = None
    fleet_verb: Literal["target", "push", "takeoff", "land", "estop"] | None = None
    fleet_cmd: Annotated[bytes, Field(max_length=MAX_PAYLOAD_B)] | None = None
    cmd_ids: Annotated[tuple[CmdId, ...], Field(max_length=MISSION_IDS)] = ()

    @model_validator(mode="after")
    def _both_or_neither(self) -> MissionMsg:
        if (self.fleet_verb is None) != (self.fleet_cmd is None):
            raise ValueError("fleet_verb and fleet_cmd come together")
        return self


Command = TargetCmd | PushCmd | TakeoffCmd | LandCmd | EstopCmd
ObstacleMsg = Annotated[CircleObstacleMsg | SegmentObstacleMsg, Field(discriminator="kind")]

COMMANDS: dict[str, type[BaseModel]] = {
    "target": TargetCmd,
    "push": PushCmd,
    "takeoff": TakeoffCmd,
    "land": LandCmd,
    "estop": EstopCmd,
}
_STATE = TypeAdapter(StateMsg)
_OBSTACLE: TypeAdapter[CircleObstacleMsg | SegmentObstacleMsg] = TypeAdapter(ObstacleMsg)
_COMMAND = {verb: TypeAdapter(model) for verb, model in COMMANDS.items()}
_STATS = TypeAdapter(StatsMsg)
_FENCE = TypeAdapter(FenceMsg)
_MISSION = TypeAdapter(MissionMsg)
_VEHICLE = TypeAdapter(VehicleMsg)

STATE_ENCODING = "application/msgpack;swarm.state.v1"
CMD_ENCODING = "application/msgpack;swarm.cmd.v1"
OBSTACLE_ENCODING = "application/msgpack;swarm.obstacle.v1"
STATS_ENCODING = "application/msgpack;swarm.stats.v1"
FENCE_ENCODING = "application/msgpack;swarm.fence.v1"
HEARTBEAT_ENCODING = "application/msgpack;swarm.heartbeat.v1"
MISSION_ENCODING = "application/msgpack;swarm.mission.v1"
VEHICLE_ENCODING = "application/msgpack;swarm.vehicle.v1"  # since 0.4.0


def encode_heartbeat() -> bytes:
    """An operator heartbeat's payload (since 0.3.0): ``{"v": 1}``; an agent reads only that it came."""
    return msgpack.packb({"v": 1})
# A full stats reply carries up to 2,000 plan times, 1,000 latencies and the member lists of a
# thousand-agent fleet: tens of kB, far above a state's limit.
MAX_STATS_PAYLOAD_B = 1 << 20


class BadMessage(ValueError):
    """A payload the contract refuses (docs/contract.md, "Bad input"). The message is short and safe to log."""


def encode_state(msg: StateMsg) -> bytes:
    """Pack a state: the contract's map in field order, pos_m .. cost as float32 (`STATE_GRID`), the rest as ever.

    Three maps are packed (msgpack's single-float switch is for a whole call) and their one-byte
    headers merged into one map's (18 fields, 19 with a refusal).
    """
    return pack_state(
        msg.id, msg.seq, msg.t_s, msg.pos_m, msg.vel_mps, msg.quat_wxyz, msg.ref_m, msg.target_m, msg.radius_m,
        msg.mode, msg.neighbours, msg.cost, msg.cmd_id, msg.rejected, msg.deadline_misses, msg.goal_status,
        None if msg.health is None else msg.health.model_dump(),
        None if msg.refusal is None else msg.refusal.model_dump(), msg.v,
    )  # fmt: skip


def pack_state(
    agent_id: str, seq: int, t_s: float, pos_m: Sequence[float], vel_mps: Sequence[float], quat_wxyz: Sequence[float],
    ref_m: Sequence[float], target_m: Sequence[float] | None, radius_m: float, mode: str, neighbours: Sequence[str],
    cost: float, cmd_id: str | None, rejected: int, deadline_misses: int, goal_status: str,
    health: dict[str, Any] | None, refusal: dict[str, Any] | None, v: int = 1,
) -> bytes:  # fmt: skip
    """`encode_state` of the state with these fields (`health` and `refusal` as their models dump them), unchecked.

    A batch of agents packs its states from its arrays with it, without a model per state.
    """
    g = STATE_GRID
    return pack_state_on_grid(
        agent_id, seq, t_s, grid3(pos_m, g["pos_m"]), grid3(vel_mps, g["vel_mps"]), grid3(quat_wxyz, g["quat_wxyz"]),
        grid3(ref_m, g["ref_m"]), grid3(target_m, g["target_m"]), on_state_grid(radius_m, g["radius_m"]), mode,
        neighbours, cost, cmd_id, rejected, deadline_misses, goal_status, health, refusal, v,
    )  # fmt: skip


def pack_state_on_grid(
    agent_id: str, seq: int, t_s: float, pos_m: Sequence[float], vel_mps: Sequence[float], quat_wxyz: Sequence[float],
    ref_m: Sequence[float], target_m: Sequence[float] | None, radius_m: float, mode: str, neighbours: Sequence[str],
    cost: float, cmd_id: str | None, rejected: int, deadline_misses: int, goal_status: str,
    health: dict[str, Any] | None, refusal: dict[str, Any] | None, v: int = 1,
) -> bytes:  # fmt: skip
    """`pack_state` of kinematics already on their grids (`on_state_grid` of each value, as a batch rounds them all)."""
    head = {"v": v, "id": agent_id, "seq": seq, "t_s": t_s}
    single = {
        "pos_m": pos_m,
        "vel_mps": vel_mps,
        "quat_wxyz": quat_wxyz,
        "ref_m": ref_m,
        "target_m": target_m,
        "radius_m": radius_m,
        "mode": mode,
        "neighbours": neighbours,
        "cost": in_single_range(cost),
    }
    tail = {
        "cmd_id": cmd_id,
        "rejected": rejected,
        "deadline_misses": deadline_misses,
        "goal_status": goal_status,
        "health": health,
    }
    if refusal is not None:  # since 0.3.0, only when set: older receivers ignore it
        tail["refusal"] = refusal
    pk = packers()
    return b"".join((
        map_header(len(head) + len(single) + len(tail)),
        pk[0].pack(head)[1:],
        pk[1].pack(single)[1:],
        pk[0].pack(tail)[1:],
    ))  # fmt: skip


def state_on_wire(msg: StateMsg) -> StateMsg:
    """`msg` as a receiver decodes it (kinematics on `STATE_GRID`); as it is if receivers would refuse it."""
    try:
        return decode_state(encode_state(msg))
    except BadMessage:
        return msg


def encode(msg: BaseModel) -> bytes:
    """Pack a wire model as a msgpack map with the contract's field names (a state by `encode_state`)."""
    if isinstance(msg, StateMsg):
        return encode_state(msg)
    return msgpack.packb(msg.model_dump(), use_bin_type=True)


def encode_stats(msg: StatsMsg) -> bytes:
    """Pack a stats reply: the fields it was built with (a brief reply leaves out the lists).

    The bytes of `msg.wire()` packed, without making its lists first: msgpack packs a tuple as it
    packs a list.
    """
    return msgpack.packb({"v": msg.v, **msg.model_dump(exclude_unset=True)}, use_bin_type=True)


def _unpack(payload: bytes, limit_b: int = MAX_PAYLOAD_B) -> Any:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise BadMessage(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > limit_b:
        raise BadMessage(f"payload of {len(payload)} B exceeds {limit_b} B")
    try:
        return msgpack.unpackb(payload, raw=False, use_list=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise BadMessage(f"not msgpack: {type(exc).__name__}") from None


def _reason(exc: ValidationError) -> str:
    err = exc.errors(include_url=False)[0]
    where = ".".join(str(p) for p in err["loc"]) or "payload"
    more = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


def _validate(adapter: TypeAdapter[Any], payload: bytes, limit_b: int = MAX_PAYLOAD_B) -> Any:
    data = _unpack(payload, limit_b)
    if not isinstance(data, dict):
        raise BadMessage(f"expected a msgpack map, got {type(data).__name__}")
    if type(data.get("v")) is not int or data["v"] != 1:  # required on the wire, though the models default it
        raise BadMessage(f"v: must be the integer 1, got {data.get('v')!r}")
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        raise BadMessage(_reason(exc)) from None


def decode_state(payload: bytes) -> StateMsg:
    """A state payload, validated (BadMessage with the reason otherwise)."""
    return _validate(_STATE, payload)


def decode_command(verb: str, payload: bytes) -> Command:
    """A command payload of `verb`, validated (BadMessage with the reason otherwise)."""
    adapter = _COMMAND.get(verb)
    if adapter is None:
        raise BadMessage(f"unknown command verb {verb!r}")
    return _validate(adapter, payload)


def decode_obstacle(payload: bytes) -> CircleObstacleMsg | SegmentObstacleMsg:
    """An obstacle payload (circle or segment), validated (BadMessage with the reason otherwise)."""
    return _validate(_OBSTACLE, payload)


def decode_fence(payload: bytes) -> FenceMsg:
    """A fence payload, validated (BadMessage with the reason otherwise)."""
    return _validate(_FENCE, payload)


def decode_vehicle(payload: bytes) -> VehicleMsg:
    """A vehicle telemetry payload, validated (BadMessage with the reason otherwise)."""
    return _validate(_VEHICLE, payload)


def decode_stats(payload: bytes) -> StatsMsg:
    """A stats reply, validated (BadMessage with the reason otherwise)."""
    return _validate(_STATS, payload, MAX_STATS_PAYLOAD_B)


def decode_mission(payload: bytes) -> MissionMsg:
    """A mission answer (since 0.4.0), validated (BadMessage with the reason otherwise)."""
    return _validate(_MISSION, payload, MAX_MISSION_PAYLOAD_B)


def parse_state(key: str, payload: bytes, fleet: str) -> StateMsg:
    """Decode a state payload and check it against its key; ValueError (BadMessage) says why not."""
    key_fleet, _cx, _cy, key_id = parse_state_key(key)
    if key_fleet != fleet:
        raise BadMessage(f"key is not of fleet {fleet!r}")
    msg = decode_state(payload)
    if msg.id != key_id:
        raise BadMessage(f"id {msg.id!r} disagrees with its key")
    return msg
