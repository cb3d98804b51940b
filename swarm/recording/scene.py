"""What an observer knows of the fleet, and the Foxglove messages drawn from it.

`FleetView` follows the raw samples (states, liveliness, commands, obstacles) and keeps the latest
of each; it decodes with the wire's own decoders, so a payload an agent would reject is counted and
logged, never drawn. The `*_message` functions turn a view into foxglove-sdk messages: frame
transforms world -> drone, one scene update (a sphere with a label per drone, locked to its frame so
that it moves with /tf between scenes; its PSO reference, its target, a line to each neighbour it
plans with; the obstacles) and log lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from swarm.recording.states import accept_states
from swarm.recording.topics import WORLD_FRAME, family_of
from swarm.wire import keys
from swarm.wire.messages import (
    BadMessage,
    CircleObstacleMsg,
    SegmentObstacleMsg,
    decode_command,
    decode_fence,
    decode_obstacle,
)

DRONE_DIAMETER_M = 0.3
OBSTACLE_HEIGHT_M = 2.0
MODE_COLOURS = {  # r, g, b
    "landed": (0.5, 0.5, 0.5),
    "takeoff": (1.0, 0.75, 0.1),
    "flying": (0.1, 0.55, 1.0),
    "landing": (1.0, 0.4, 0.1),
}
# In a file, the derived channels draw positions to 1/256 m (within 2 mm) and quaternion components
# to 1/1024 (within 0.06 degrees); the raw channels keep every value as it crossed the wire. That is
# far below what a 3D view shows, and it makes /tf and /scene compress to less than half. A live
# view, which stores nothing, skips the rounding.
GRID_PER_M = 256.0
QUAT_GRID = 1024.0
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


class Drawn(NamedTuple):
    """What the scene draws of an agent's latest accepted state, positions on the derived channels' grid."""

    id: str
    mode: str
    neighbours: tuple[str, ...]
    pos_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    ref_m: tuple[float, float, float]
    target_m: tuple[float, float, float] | None


def on_grid(rows: list[Any], per_unit: Any) -> list[Any]:  # noqa: ANN401
    """Each row of floats rounded to the nearest multiple of 1/per_unit (powers of two: exact in binary).

    `per_unit`: a number, or one per column.
    """
    return (np.round(np.asarray(rows, dtype=np.float64) * per_unit) / per_unit).tolist()


_NO_TARGET = (0.0, 0.0, 0.0)
# columns of drawn(): position, reference, target (m), quaternion w, x, y, z
_PER_UNIT = np.array([GRID_PER_M] * 9 + [QUAT_GRID] * 4)


def drawn(states: list[dict[str, Any]], grid: bool = True) -> list[Drawn]:
    """The accepted states' `Drawn`, their positions and quaternions put on the grid all at once (`grid`)."""
    if not grid:
        return [
            Drawn(s["id"], s["mode"], s["neighbours"], s["pos_m"], s["quat_wxyz"], s["ref_m"], s["target_m"])
            for s in states
        ]
    if not states:
        return []
    rows = [s["pos_m"] + s["ref_m"] + (s["target_m"] or _NO_TARGET) + s["quat_wxyz"] for s in states]
    return [
        Drawn(s["id"], s["mode"], s["neighbours"], (g[0], g[1], g[2]), (g[9], g[10], g[11], g[12]), (g[3], g[4], g[5]),
              None if s["target_m"] is None else (g[6], g[7], g[8]))
        for s, g in zip(states, on_grid(rows, _PER_UNIT), strict=True)
    ]  # fmt: skip


MAX_KEYS_KEPT = 4096  # state keys remembered with their agent id (a fleet's repeat: one per agent and cell)


@dataclass
class FleetView:
    """The latest state per agent, the members, the obstacles; fed with raw samples in time order."""

    states: dict[str, Drawn] = field(default_factory=dict)
    members: set[str] = field(default_factory=set)
    obstacles: dict[str, CircleObstacleMsg | SegmentObstacleMsg] = field(default_factory=dict)
    gone: set[str] = field(default_factory=set)  # entity ids to delete in the next scene
    pending: dict[str, tuple[str, bytes]] = field(default_factory=dict)  # latest undecoded state per agent
    state_ids: dict[str, str] = field(default_factory=dict)  # state key -> agent id, for the keys seen
    rejected: int = 0

    def refresh(self, grid: bool = True) -> list[str]:
        """Decode the latest state of each agent heard since the last refresh; log lines for those refused.

        `grid`: put the positions and quaternions drawn on the grid of a file (see GRID_PER_M).

        States are decoded here, once per agent per derived message, rather than on arrival: a fleet
        at 20 Hz drawn at 10 Hz decodes half of them, and a live view nobody watches decodes none.
        Each is accepted or refused exactly as the wire's decoder does (`states.accept_states`).
        """
        lines = []
        verdicts = accept_states([payload for _key, payload in self.pending.values()])
        accepted = []
        for (aid, (key, _payload)), st in zip(self.pending.items(), verdicts, strict=True):
            if not isinstance(st, BadMessage) and st["id"] != aid:
                st = BadMessage(f"id {st['id']!r} differs from the key's {aid!r}")
            if isinstance(st, BadMessage):
                self.rejected += 1
                lines.append(f"rejected {key}: {st}")
            else:
                accepted.append(st)
        for d in drawn(accepted, grid):
            self.states[d.id] = d
        self.pending.clear()
        return lines

    def apply(self, key: str, payload: bytes | None, family: str | None = None) -> str | None:
        """Take one sample into the view; returns a log line for joins, leaves, commands and obstacles.

        `family`: the key's family when the caller has it already (`topics.family_of(key)`).
        """
        if family is None:
            family = family_of(key)
        try:
            if family == "state":
                if payload is not None:
                    aid = self.state_ids.get(key)
                    if aid is None:
                        aid = keys.parse_state_key(key)[3]
                        if len(self.state_ids) >= MAX_KEYS_KEPT:  # keys no longer used (agents gone, cells left)
                            self.state_ids.clear()
                        self.state_ids[key] = aid
                    self.pending[aid] = (key, payload)
                return None
            if family == "alive":
                aid = keys.last_chunk(key)
                if payload is None:
                    self.members.discard(aid)
                    self.states.pop(aid, None)
                    self.pending.pop(aid, None)
                    self.gone.update((f"drone/{aid}", f"plan/{aid}"))
                    return f"{aid} left"
                self.members.add(aid)
                self.gone.difference_update((f"drone/{aid}", f"plan/{aid}"))
                return f"{aid} joined"
            if family == "obstacle":
                oid = keys.last_chunk(key)
                if payload is None:
                    self.obstacles.pop(oid, None)
                    self.gone.add(f"obstacle/{oid}")
                    return f"obstacle {oid} removed"
                obs = decode_obstacle(payload)
                self.obstacles[oid] = obs
                self.gone.discard(f"obstacle/{oid}")
                return f"obstacle {oid} {obs.model_dump(exclude={'v'})}"
            if family == "fence":
                if payload is None:
                    return "fence cleared"
                fence = decode_fence(payload)
                return f"fence set: {len(fence.polygon_m)} vertices, floor {fence.z_min_m:g} m, ceiling {fence.z_max_m}"
            _fleet, agent, verb = keys.parse_cmd_key(key)
            if payload is None:
                return None
            cmd = decode_command(verb, payload)
            return f"{verb} to {agent or 'the fleet'}: {cmd.model_dump(exclude={'v'}, exclude_none=True)}"
        except (BadMessage, ValueError) as exc:
            self.rejected += 1
            return f"rejected {key}: {exc}"


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _v3(p: tuple[float, float, float]) -> Vector3:
    return Vector3(x=p[0], y=p[1], z=p[2])


def _p3(p: tuple[float, float, float]) -> Point3:
    return Point3(x=p[0], y=p[1], z=p[2])


def _pose(p: tuple[float, float, float], q: Quaternion = _IDENTITY) -> Pose:
    return Pose(position=_v3(p), orientation=q)


def _quat_xyzw(wxyz: tuple[float, float, float, float]) -> Quaternion:
    w, x, y, z = wxyz
    return Quaternion(x=x, y=y, z=z, w=w)


def transforms_message(view: FleetView, t_ns: int) -> FrameTransforms:
    """World -> <id> for every agent with a state, stamped `t_ns`."""
    ts = _stamp(t_ns)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=ts,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=aid,
                translation=_v3(st.pos_m),
                rotation=_quat_xyzw(st.quat_wxyz),
            )
            for aid, st in sorted(view.states.items())
        ]
    )


_DRONE_SIZE = Vector3(x=DRONE_DIAMETER_M, y=DRONE_DIAMETER_M, z=DRONE_DIAMETER_M)
_REF_SIZE = Vector3(x=0.1, y=0.1, z=0.1)
_TARGET_SIZE = Vector3(x=0.12, y=0.12, z=0.12)
_TARGET_COLOUR = Color(r=0.1, g=0.8, b=0.2, a=0.8)
_WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
_ORIGIN = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY)
_LABEL = Pose(position=Vector3(x=0.0, y=0.0, z=0.3), orientation=_IDENTITY)
_COLOURS = {m: (Color(r=r, g=g, b=b, a=1.0), Color(r=r, g=g, b=b, a=0.45)) for m, (r, g, b) in MODE_COLOURS.items()}


def drone_entity(aid: str, mode: str, ts: Timestamp | None) -> SceneEntity:
    """`drone/<id>`: a sphere coloured by mode and the label `<id> <mode>`, locked to the drone's frame.

    Locked to the frame, they follow /tf between scenes. `ts` None: no timestamp (`pb` adds it).
    """
    solid, _faint = _COLOURS.get(mode, (_WHITE, _WHITE))
    return SceneEntity(
        timestamp=ts,
        frame_id=aid,
        id=f"drone/{aid}",
        frame_locked=True,
        spheres=[SpherePrimitive(pose=_ORIGIN, size=_DRONE_SIZE, color=solid)],
        texts=[
            TextPrimitive(
                pose=_LABEL,
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_WHITE,
                text=f"{aid} {mode}",
            )
        ],
    )


def _plan_entity(st: Drawn, points: dict[str, Point3], ts: Timestamp) -> SceneEntity:
    """`plan/<id>`: its PSO reference, its target and a line to each neighbour it plans with."""
    _solid, faint = _COLOURS.get(st.mode, (_WHITE, _WHITE))
    target = st.target_m
    cubes = [] if target is None else [CubePrimitive(pose=_pose(target), size=_TARGET_SIZE, color=_TARGET_COLOUR)]
    here = points[st.id]
    links = []
    for nid in st.neighbours:
        other = points.get(nid)
        if other is not None:
            links += [here, other]
    lines = []
    if links:
        lines.append(
            LinePrimitive(
                type=LinePrimitiveLineType.LineList, pose=_ORIGIN, thickness=0.02, scale_invariant=False, points=links,
                color=faint,
            )
        )  # fmt: skip
    return SceneEntity(
        timestamp=ts,
        frame_id=WORLD_FRAME,
        id=f"plan/{st.id}",
        spheres=[SpherePrimitive(pose=_pose(st.ref_m), size=_REF_SIZE, color=faint)],
        cubes=cubes,
        lines=lines,
    )


def obstacle_entity(oid: str, obs: CircleObstacleMsg | SegmentObstacleMsg, ts: Timestamp | None) -> SceneEntity:
    """`obstacle/<oid>`: a cylinder for a circle, a box for a segment (`ts` None: no timestamp)."""
    grey = Color(r=0.45, g=0.45, b=0.45, a=0.7)
    h = OBSTACLE_HEIGHT_M
    if isinstance(obs, CircleObstacleMsg):
        d = 2.0 * obs.radius_m
        cyl = CylinderPrimitive(
            pose=_pose((obs.centre_m[0], obs.centre_m[1], h / 2)),
            size=Vector3(x=d, y=d, z=h),
            bottom_scale=1.0,
            top_scale=1.0,
            color=grey,
        )
        return SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=f"obstacle/{oid}", cylinders=[cyl])
    (x1, y1), (x2, y2) = obs.a_m, obs.b_m
    yaw = math.atan2(y2 - y1, x2 - x1)
    q = Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    width = max(0.05, 2.0 * obs.radius_m)
    cube = CubePrimitive(
        pose=_pose(((x1 + x2) / 2, (y1 + y2) / 2, h / 2), q),
        size=Vector3(x=math.hypot(x2 - x1, y2 - y1) + 2.0 * obs.radius_m, y=width, z=h),
        color=grey,
    )
    return SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=f"obstacle/{oid}", cubes=[cube])


def scene_message(view: FleetView, t_ns: int) -> SceneUpdate:
    """Every drone and obstacle of the view as scene entities; deletions for those gone since the last one.

    The recorder sends `pb.SceneEncoder`'s encoding of it, the same bytes built from kept pieces.
    """
    ts = _stamp(t_ns)
    deletions = [
        SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.MatchingId, id=eid) for eid in sorted(view.gone)
    ]
    view.gone.clear()
    points = {aid: _p3(st.pos_m) for aid, st in view.states.items()}  # one per drone, shared by the links
    entities = []
    for _aid, st in sorted(view.states.items()):
        entities += [drone_entity(st.id, st.mode, ts), _plan_entity(st, points, ts)]
    entities += [obstacle_entity(oid, obs, ts) for oid, obs in sorted(view.obstacles.items())]
    return SceneUpdate(deletions=deletions, entities=entities)


def log_message(text: str, t_ns: int, warning: bool = False) -> Log:
    """A foxglove Log line named "swarm" (level Warning or Info)."""
    return Log(timestamp=_stamp(t_ns), level=LogLevel.Warning if warning else LogLevel.Info, message=text, name="swarm")
