"""Wire types of the fleet (CONTRACT.md sections 3-6) and their msgpack encoding.

Validation happens once, where bytes arrive from the network: `decode_*` turns a payload into a
frozen pydantic model or raises `BadMessage` with a short reason. Everything downstream (the
neighbour table, the planner) works on plain floats and arrays and never sees a model.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgpack
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    TypeAdapter,
    ValidationError,
)

from swarm.keys import NAME_RE

MAX_PAYLOAD_B = 4096
MAX_COORD_M = 10_000.0
MAX_SPEED_MPS = 100.0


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

_STRICT = ConfigDict(frozen=True, extra="forbid", strict=True)  # no "1" -> 1 coercion


class StateMsg(BaseModel):
    """One agent's state, put at ``state_rate_hz`` on ``swarm/<fleet>/state/<cx>/<cy>/<id>``."""

    model_config = _STRICT
    v: Literal[1] = 1
    id: AgentId
    seq: Annotated[int, Field(ge=0)]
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
    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId
    z_m: Annotated[FiniteFloat, Field(gt=0.0, le=MAX_COORD_M)] = 1.0


class LandCmd(BaseModel):
    model_config = _STRICT
    v: Literal[1] = 1
    cmd_id: CmdId


class CircleObstacleMsg(BaseModel):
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


Command = TargetCmd | PushCmd | TakeoffCmd | LandCmd
ObstacleMsg = Annotated[CircleObstacleMsg | SegmentObstacleMsg, Field(discriminator="kind")]

COMMANDS: dict[str, type[BaseModel]] = {
    "target": TargetCmd,
    "push": PushCmd,
    "takeoff": TakeoffCmd,
    "land": LandCmd,
}
_STATE = TypeAdapter(StateMsg)
_OBSTACLE: TypeAdapter[CircleObstacleMsg | SegmentObstacleMsg] = TypeAdapter(ObstacleMsg)
_COMMAND = {verb: TypeAdapter(model) for verb, model in COMMANDS.items()}

STATE_ENCODING = "application/msgpack;swarm.state.v1"
CMD_ENCODING = "application/msgpack;swarm.cmd.v1"
OBSTACLE_ENCODING = "application/msgpack;swarm.obstacle.v1"


class BadMessage(ValueError):
    """A payload the contract refuses (section 6). The message is short and safe to log."""


def encode(msg: BaseModel) -> bytes:
    """Pack a wire model as a msgpack map with the contract's field names."""
    return msgpack.packb(msg.model_dump(), use_bin_type=True)


def _unpack(payload: bytes) -> Any:
    if len(payload) > MAX_PAYLOAD_B:
        raise BadMessage(f"payload of {len(payload)} B exceeds {MAX_PAYLOAD_B} B")
    try:
        return msgpack.unpackb(payload, raw=False, use_list=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise BadMessage(f"not msgpack: {type(exc).__name__}") from None


def _reason(exc: ValidationError) -> str:
    err = exc.errors(include_url=False)[0]
    where = ".".join(str(p) for p in err["loc"]) or "payload"
    more = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


def _validate(adapter: TypeAdapter[Any], payload: bytes) -> Any:
    data = _unpack(payload)
    if not isinstance(data, dict):
        raise BadMessage(f"expected a msgpack map, got {type(data).__name__}")
    if type(data.get("v")) is not int or data["v"] != 1:  # required on the wire, though the models default it
        raise BadMessage(f"v: must be the integer 1, got {data.get('v')!r}")
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        raise BadMessage(_reason(exc)) from None


def decode_state(payload: bytes) -> StateMsg:
    return _validate(_STATE, payload)


def decode_command(verb: str, payload: bytes) -> Command:
    adapter = _COMMAND.get(verb)
    if adapter is None:
        raise BadMessage(f"unknown command verb {verb!r}")
    return _validate(adapter, payload)


def decode_obstacle(payload: bytes) -> CircleObstacleMsg | SegmentObstacleMsg:
    return _validate(_OBSTACLE, payload)
