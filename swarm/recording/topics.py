"""Channels of a fleet recording (docs/recording.md): raw wire channels per key family, derived ones.

A raw channel carries each Zenoh sample exactly as it crossed the wire, wrapped in a small msgpack
envelope ``{"key": <zenoh key>, "payload": <bytes> | nil}`` (nil: a delete, or a liveliness token
that went away), so that a replay puts the very same key and bytes. The derived channels use
Foxglove's schemas so that the Foxglove app draws them in its 3D and Log panels.
"""

from __future__ import annotations

from typing import Any

import msgpack

from swarm.wire import keys
from swarm.wire.messages import CMD_ENCODING, FENCE_ENCODING, OBSTACLE_ENCODING, STATE_ENCODING, VEHICLE_ENCODING

RAW_ENCODING = "msgpack"  # MCAP message encoding of the raw channels (the envelope)
RAW_SCHEMA = "swarm.wire.v1"  # schema name of the envelope

# family -> (topic, wire encoding of its payloads)
FAMILIES: dict[str, tuple[str, str]] = {
    "state": ("/swarm/state", STATE_ENCODING),
    "alive": ("/swarm/alive", ""),
    "cmd": ("/swarm/cmd", CMD_ENCODING),
    "obstacle": ("/swarm/obstacle", OBSTACLE_ENCODING),
    "fence": ("/swarm/fence", FENCE_ENCODING),  # since 0.3.0
    "vehicle": ("/swarm/vehicle", VEHICLE_ENCODING),  # since 0.4.0: a MAVLink vehicle's telemetry
}
RAW_TOPICS = {topic: family for family, (topic, _enc) in FAMILIES.items()}
STATE_TOPIC = FAMILIES["state"][0]

TF_TOPIC = "/tf"  # foxglove.FrameTransforms: world -> each drone
SCENE_TOPIC = "/scene"  # foxglove.SceneUpdate: drones, references, targets, links, obstacles
LOG_TOPIC = "/log"  # foxglove.Log: joins, leaves, commands, obstacles, rejected payloads
EVENTS_TOPIC = "/swarm/events"  # JSON: the run's scenario events as the metrics read them
EVENTS_SCHEMA = "swarm.event.v1"
DERIVED_TOPICS = (TF_TOPIC, SCENE_TOPIC, LOG_TOPIC)
KNOWN_TOPICS = frozenset(RAW_TOPICS) | frozenset(DERIVED_TOPICS) | {EVENTS_TOPIC}

RUN_METADATA = "swarm.run"  # MCAP metadata record: fleet, t0_ns, source, scenario parameters
WORLD_FRAME = "world"


class NotFleetKey(ValueError):
    """A key that is not one of the fleet's recorded key families."""


_MAX_KEPT = 4096  # keys kept per table below (a fleet's keys repeat: one per agent and cell)
_FAMILY: dict[str, str] = {}  # key -> its family, for the keys seen


def family_of(key: str) -> str:
    """The key family of a fleet key: state, alive, cmd, obstacle, fence or vehicle; NotFleetKey otherwise."""
    family = _FAMILY.get(key)
    if family is not None:
        return family
    if keys.is_fence_key(key):
        return "fence"
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != keys.ROOT:
        raise NotFleetKey(f"not a fleet key: {key!r}")
    kind = parts[2]
    if kind == "state" and len(parts) == 6:
        family = "state"
    elif kind in ("alive", "obstacle", "vehicle") and len(parts) == 4:
        family = kind
    elif (kind == "cmd" and len(parts) == 4) or (kind == "agent" and len(parts) == 6 and parts[4] == "cmd"):
        family = "cmd"
    else:
        raise NotFleetKey(f"not a recorded key family: {key!r}")
    if len(_FAMILY) >= _MAX_KEPT:  # keys the fleet no longer uses (agents gone, cells left)
        _FAMILY.clear()
    _FAMILY[key] = family
    return family


def fleet_of(key: str) -> str:
    """The fleet chunk of a ``swarm/<fleet>/...`` key."""
    return key.split("/")[1]


def with_fleet(key: str, fleet: str) -> str:
    """`key` moved under fleet `fleet` (same family, same rest of the key)."""
    parts = key.split("/")
    parts[1] = keys.check_name(fleet, "fleet")
    return "/".join(parts)


def _header(n: int, small: int, tags: tuple[int, int, int]) -> bytes:
    if n < small:
        return bytes((0xA0 | n,))
    if n < 1 << 8:
        return bytes((tags[0], n))
    if n < 1 << 16:
        return bytes((tags[1],)) + n.to_bytes(2, "big")
    return bytes((tags[2],)) + n.to_bytes(4, "big")


_KEY_TAG = b"\x82\xa3key"
_PAYLOAD_TAG = b"\xa7payload"


_HEADS: dict[str, bytes] = {}  # key -> the envelope's bytes up to its payload


def pack_envelope(key: str, payload: bytes | None) -> bytes:
    """The msgpack map ``{"key": key, "payload": payload}``, byte for byte as msgpack.packb writes it.

    Built by hand: it is the recorder's per-sample cost, and a Packer shared between threads is not safe.
    """
    head = _HEADS.get(key)
    if head is None:
        if len(_HEADS) >= _MAX_KEPT:
            _HEADS.clear()
        k = key.encode()
        head = _HEADS[key] = b"".join((_KEY_TAG, _header(len(k), 32, (0xD9, 0xDA, 0xDB)), k, _PAYLOAD_TAG))
    if payload is None:
        return head + b"\xc0"
    n = len(payload)
    return b"".join((head, bytes((0xC4, n)) if n < 256 else _header(n, 0, (0xC4, 0xC5, 0xC6)), payload))


def envelope_key(data: bytes) -> str:
    """The key of an envelope `pack_envelope` wrote (read from its head); ValueError if it is not one."""
    if data[:5] == _KEY_TAG and len(data) > 7:
        n, at = (data[5] & 0x1F, 6) if 0xA0 <= data[5] <= 0xBF else (data[6], 7) if data[5] == 0xD9 else (-1, 0)
        if n >= 0 and data[at + n : at + n + len(_PAYLOAD_TAG)] == _PAYLOAD_TAG:
            return data[at : at + n].decode()
    return unpack_envelope(data)[0]  # another header (a key of 256 B or more), or not an envelope: ValueError


# A file's state channel holds batches (docs/recording.md): one MCAP message per less than batch_ns
# of log time (the channel's metadata; 1 s by default), ``{"dt_us": [int], "base": [int], "envelopes":
# [bin]}``. Row i is a state: its log time less the message's (the earliest of the batch, exact), in
# whole microseconds (rounded down); and its envelope, as is (base -1) or XORed with the envelope of
# row base (the last earlier row of the same key and length: the agent's previous state, so that
# what did not change is zeros). The rows go agent by agent, in the order of each agent's first state
# in the file, each agent's in the order they came; read back by (time, row), the states of different
# instants come in time order and those of one microsecond agent by agent.
BATCH_DT = "dt_us"
BATCH_BASE = "base"
BATCH_ENVELOPES = "envelopes"


def _xor(a: bytes, b: bytes) -> bytes:
    return (int.from_bytes(a, "little") ^ int.from_bytes(b, "little")).to_bytes(len(a), "little")


def pack_batch(t0_ns: int, rows: list[tuple[int, bytes]], row_keys: list[str] | None = None) -> bytes:
    """A batch message of (log time >= t0_ns, envelope) rows, in their order (`t0_ns`: its log time).

    `row_keys`: each row's key when the caller has read it already (else `envelope_key` reads it).
    """
    last: dict[tuple[str, int], tuple[int, bytes]] = {}  # (key, length) -> (its last row, that row's envelope)
    dts, bases, datas = [], [], []
    for i, (t_ns, env) in enumerate(rows):
        kl = (envelope_key(env) if row_keys is None else row_keys[i], len(env))
        prev = last.get(kl)
        if prev is not None:
            bases.append(prev[0])
            datas.append(_xor(env, prev[1]))
        else:
            bases.append(-1)
            datas.append(env)
        last[kl] = (i, env)
        dts.append((t_ns - t0_ns) // 1000)  # down: a row never moves past a sample logged after it
    return msgpack.packb({BATCH_DT: dts, BATCH_BASE: bases, BATCH_ENVELOPES: datas})


def unpack_batch(data: bytes) -> list[tuple[int, bytes]]:
    """(log time offset in ns, envelope) rows of a batch message; ValueError if it is not one."""
    try:
        batch: Any = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ValueError(f"not a msgpack batch: {type(exc).__name__}") from None
    if not isinstance(batch, dict):
        raise ValueError("batch is not a map")
    dts, bases, datas = batch.get(BATCH_DT), batch.get(BATCH_BASE), batch.get(BATCH_ENVELOPES)
    if not (isinstance(dts, list) and isinstance(bases, list) and isinstance(datas, list)) or not (
        len(dts) == len(bases) == len(datas)
    ):
        raise ValueError(f"batch without {BATCH_DT}, {BATCH_BASE} and {BATCH_ENVELOPES} lists of one length")
    out: list[tuple[int, bytes]] = []
    for i, (dt, base, d) in enumerate(zip(dts, bases, datas, strict=True)):
        if type(dt) is not int or dt < 0 or type(base) is not int or not isinstance(d, bytes):
            raise ValueError(f"batch row {i} is not (offset >= 0, base, envelope bytes)")
        if base != -1:
            if not 0 <= base < i or len(out[base][1]) != len(d):
                raise ValueError(f"batch row {i}: base {base} is no earlier row of its length")
            d = _xor(d, out[base][1])
        out.append((dt * 1000, d))
    return out


def unpack_envelope(data: bytes) -> tuple[str, bytes | None]:
    """(key, payload) of a raw channel's message; ValueError if it is not an envelope."""
    try:
        env: Any = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ValueError(f"not a msgpack envelope: {type(exc).__name__}") from None
    if not isinstance(env, dict) or not isinstance(env.get("key"), str):
        raise ValueError("envelope without a string 'key'")
    payload = env.get("payload")
    if payload is not None and not isinstance(payload, bytes):
        raise ValueError("envelope 'payload' is neither bytes nor nil")
    return env["key"], payload
