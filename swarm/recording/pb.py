"""The /scene message encoded straight to protobuf, byte for byte as foxglove-sdk encodes it.

`scene.scene_message` builds a `foxglove.messages.SceneUpdate` out of SDK objects, several
dozen per drone; building them costs about ten times their encoding. `SceneEncoder` writes the
same bytes from pieces: the protobuf wire format of the few Foxglove types the scene uses, and per
drone its `drone/<id>` entity (which changes only with the mode) and per obstacle its entity, each
encoded once by the SDK and kept. What changes every scene (timestamps, references, targets and the
neighbour links) is packed here with `struct`.

The SDK encodes with prost (proto3): fields in number order, a scalar equal to its default (0.0,
0, false, "") left out, a sub-message always written when set, even empty. `tests/unit` checks
the encoder against `scene_message(...).encode()` on views with every kind of entity.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from typing import Any, NamedTuple

from swarm.recording import scene
from swarm.recording.topics import WORLD_FRAME

_F64 = struct.Struct("<d").pack
# tags of double fields 1..4 (wire type 1): Vector3 / Point3 x, y, z; Quaternion and Color x, y, z, w / r, g, b, a
_DOUBLE_TAGS = (b"\x09", b"\x11", b"\x19", b"\x21")


def varint(n: int) -> bytes:
    """An unsigned protobuf varint."""
    if n < 0x80:
        return bytes((n,))
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def field(tag: int, body: bytes) -> bytes:
    """A length-delimited field: its tag byte (field number < 16, wire type 2), length and body."""
    n = len(body)
    return (bytes((tag, n)) if n < 0x80 else bytes((tag,)) + varint(n)) + body


def doubles(values: Iterable[float]) -> bytes:
    """The body of a message of doubles numbered 1, 2, ... (Vector3, Point3, Quaternion, Color), zeros left out."""
    return b"".join(_DOUBLE_TAGS[i] + _F64(v) for i, v in enumerate(values) if v != 0.0)


def stamp(t_ns: int) -> bytes:
    """The body of a foxglove Timestamp (sec, nsec) of `t_ns`."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return (b"\x08" + varint(sec) if sec else b"") + (b"\x10" + varint(nsec) if nsec else b"")


_IDENTITY = field(0x12, doubles((0.0, 0.0, 0.0, 1.0)))  # Pose.orientation = (0, 0, 0, 1)
_ORIGIN = field(0x0A, b"") + _IDENTITY  # Pose at the origin, unrotated
_XYZ = struct.Struct("<BdBdBd").pack  # x, y, z as doubles 1, 2, 3 with their tags


def vector(tag: int, p: tuple[float, float, float]) -> bytes:
    """`field(tag, doubles(p))`, in one `struct` call when no component is zero (the usual case)."""
    x, y, z = p
    if x and y and z:  # 0.0 and -0.0 are false, NaN is true: the same test as `v != 0.0`
        return bytes((tag, 27)) + _XYZ(0x09, x, 0x11, y, 0x19, z)
    return field(tag, doubles(p))


def _placed(tag: int, p: tuple[float, float, float], look: bytes) -> bytes:
    """A SpherePrimitive or CubePrimitive field at `p`, unrotated; `look`: its size and colour fields.

    Every length is below 128 (a pose of at most 40 bytes, a look of at most 76): one byte each.
    """
    v = vector(0x0A, p)
    n = len(v) + len(_IDENTITY)
    return b"".join((bytes((tag, 2 + n + len(look), 0x0A, n)), v, _IDENTITY, look))


_WORLD = field(0x12, WORLD_FRAME.encode())  # SceneEntity.frame_id
_REF_SIZE = field(0x12, doubles((0.1, 0.1, 0.1)))
_TARGET_LOOK = field(0x12, doubles((0.12, 0.12, 0.12))) + field(0x1A, doubles((0.1, 0.8, 0.2, 0.8)))
_LINE_HEAD = b"\x08\x02" + field(0x12, _ORIGIN) + b"\x19" + _F64(0.02)  # LineList, at the origin, 0.02 m thick


class _Kept(NamedTuple):
    drone: bytes  # entity drone/<id> without its timestamp
    plan_head: bytes  # frame_id and id of plan/<id>
    ref_look: bytes  # the reference sphere's size and colour
    line_colour: bytes  # the links' colour (LinePrimitive field 6)


class SceneEncoder:
    """Encodes `/scene` messages of a `scene.FleetView`, keeping the pieces that do not change."""

    def __init__(self) -> None:
        """An encoder with nothing kept yet."""
        self._kept: dict[tuple[str, str], _Kept] = {}  # (id, mode) -> its pieces
        self._obstacles: dict[str, tuple[Any, bytes]] = {}  # oid -> (the obstacle, its entity without timestamp)

    def _pieces(self, aid: str, mode: str) -> _Kept:
        got = self._kept.get((aid, mode))
        if got is None:
            c = scene.MODE_COLOURS.get(mode)
            faint = doubles((1.0, 1.0, 1.0, 1.0) if c is None else (*c, 0.45))
            got = self._kept[(aid, mode)] = _Kept(
                drone=scene.drone_entity(aid, mode, None).encode(),
                plan_head=_WORLD + field(0x1A, f"plan/{aid}".encode()),
                ref_look=_REF_SIZE + field(0x1A, faint),
                line_colour=field(0x32, faint),
            )
        return got

    def _obstacle(self, oid: str, obs: Any) -> bytes:  # noqa: ANN401
        got = self._obstacles.get(oid)
        if got is None or got[0] is not obs:
            got = self._obstacles[oid] = (obs, scene.obstacle_entity(oid, obs, None).encode())
        return got[1]

    def encode(self, view: scene.FleetView, t_ns: int) -> bytes:
        """The `scene.scene_message(view, t_ns)` bytes (and, like it, forget the view's deletions)."""
        ts = field(0x0A, stamp(t_ns))
        out = [field(0x0A, ts + field(0x1A, eid.encode())) for eid in sorted(view.gone)]
        view.gone.clear()
        # each drone's position as a LinePrimitive point (field 5), shared by the links to it
        points = {aid: vector(0x2A, st.pos_m) for aid, st in view.states.items()}
        kept = self._kept
        for aid, st in sorted(view.states.items()):
            k = kept.get((aid, st.mode)) or self._pieces(aid, st.mode)
            out.append(field(0x12, ts + k.drone))
            body = [ts, k.plan_head]
            if st.target_m is not None:
                body.append(_placed(0x42, st.target_m, _TARGET_LOOK))
            body.append(_placed(0x4A, st.ref_m, k.ref_look))
            others = [other for nid in st.neighbours if (other := points.get(nid)) is not None]
            if others:
                here = points[aid]  # LineList: here, other, here, other, ...
                body.append(field(0x5A, b"".join((_LINE_HEAD, here, here.join(others), k.line_colour))))
            out.append(field(0x12, b"".join(body)))
        out += [field(0x12, ts + self._obstacle(oid, obs)) for oid, obs in sorted(view.obstacles.items())]
        return b"".join(out)
