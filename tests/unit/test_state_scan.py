"""The compiled state scan (`agents.state_scan`) takes only what the model takes, with the same values.

Soundness, over random states and random damage to them: whenever the scan vouches for a payload,
`decode_state` accepts it too, and the scan's row, seq, id and cmd_id are the model's. Reach: every
state this code packs is scanned, but for the rare fields the scan leaves to the model (a
failsafe, a vehicle link or error, a refusal, a cmd_id that is not ASCII). Damage: a field's value
replaced by anything msgpack carries (other types, NaN, infinities, out of range, long, negative,
non-ASCII), a field left out, an unknown or repeated key, other integer and float encodings, a
trailing byte, bytes flipped, cut or inserted.
"""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.inbox import state_row
from agents.state_scan import HEALTH, S_CMD, S_CMD_N, S_ID, S_ID_N, TOP, scan_states
from swarm.wire.messages import (
    MAX_COORD_M,
    MAX_SPEED_MPS,
    BadMessage,
    HealthMsg,
    Refusal,
    StateMsg,
    decode_state,
    encode,
)
from tests.strategies import floats, names, states

CASES = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])

healths = st.none() | st.builds(
    HealthMsg,
    late=st.integers(0, 50),
    lost=st.integers(0, 50),
    uncertainty_m=floats(0.0, 100.0),
    speed=floats(0.0, 1.0),
    lateness_ms=floats(0.0, 5e3),
    impaired=st.booleans(),
    pace=st.integers(1, 500),
    failsafe=st.none() | st.sampled_from(["estop", "link_loss", "battery"]),
    vehicle_link=st.none() | st.sampled_from(["ok", "lost"]),
    telemetry_age_ms=st.none() | floats(0.0, 1e3),
    battery=st.none() | floats(0.0, 1.0),
    vehicle_error=st.none() | st.text(max_size=20),
    battery_low=st.booleans(),
)
full_states = st.builds(
    lambda s, h, g, nb, refused: s.model_copy(
        update={"health": h, "goal_status": g, "neighbours": nb, "refusal": refused}
    ),  # fmt: skip
    states,
    healths,
    st.sampled_from(["none", "going", "arrived", "blocked", "unreachable"]),
    st.lists(names, max_size=20).map(tuple),  # 16 or more: msgpack's longer array header
    st.none() | st.just(Refusal(cmd_id="c", verb="target", reason="outside the fence")),
)

# states whose every field the scan reads (no failsafe, vehicle link or error, refusal, nor a cmd_id beyond ASCII)
plain_states = st.builds(
    lambda s, h, g, nb, cmd: s.model_copy(update={"health": h, "goal_status": g, "neighbours": nb, "cmd_id": cmd}),
    states,
    healths.map(lambda h: h and h.model_copy(update={"failsafe": None, "vehicle_link": None, "vehicle_error": None})),
    st.sampled_from(["none", "going", "arrived", "blocked", "unreachable"]),
    st.lists(names, max_size=20).map(tuple),
    st.none() | st.text(alphabet=[chr(c) for c in range(128)], min_size=1, max_size=64),
)

# what a field may be replaced by: every msgpack type, and the values at and beyond the rules' edges
anything = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=70)
    | st.binary(max_size=8) | st.sampled_from([1, 0, -1, 501, MAX_COORD_M, MAX_COORD_M * 1.01, 1.0000001, "ok"]),
    lambda kids: st.lists(kids, max_size=5).map(tuple) | st.dictionaries(st.text(max_size=12), kids, max_size=4),
    max_leaves=8,
)  # fmt: skip


# values at and just beyond each rule's edge, for the field they go in (a vector gets one such element)
_BEYOND = [math.nan, math.inf, -math.inf, 1e300]
_NAMEISH = ["a", "0", "a-b_c", "A", "_a", "-a", "a.b", "a\n", "\u00e9", "", "a" * 32, "a" * 33]
_EDGES: dict[str, list[object]] = {
    "v": [0, 1, 2, 127, True, 1.0],
    "id": _NAMEISH,
    "seq": [-1, 0, 2**63 - 1, 2**63, True, 1.0],
    "t_s": [*_BEYOND, 1],
    "radius_m": [-0.1, -0.0, 0.0, MAX_COORD_M, MAX_COORD_M * 1.001, *_BEYOND],
    "mode": ["landed", "flying", "Flying", "flyin", "", "flying ", None],
    "goal_status": ["none", "arrived", "Arrived", "", None],
    "neighbours": [(n,) for n in _NAMEISH] + [("a", "b") * 9, ["a"], "a"],
    "cost": [*_BEYOND, 0],
    "cmd_id": ["", "x", "x" * 64, "x" * 65, "\u00e9", "\x7f", 7],
    "rejected": [-1, 0, 2**63, False],
    "deadline_misses": [-1, 0, 2**64 - 1],
}
_EDGE_VECTORS = {"pos_m": (3, MAX_COORD_M), "vel_mps": (3, MAX_SPEED_MPS), "ref_m": (3, MAX_COORD_M),
                 "target_m": (3, MAX_COORD_M), "quat_wxyz": (4, 1e300)}  # fmt: skip
_HEALTH_EDGES: dict[str, list[object]] = {
    "late": [-1, 0, 1.0, True],
    "lost": [-1, 2**63, None],
    "uncertainty_m": [-0.001, 0.0, *_BEYOND],
    "speed": [-0.0, 1.0, 1.01, -0.001, 2, math.nan],
    "lateness_ms": [-0.001, 0, math.inf],
    "impaired": [0, 1, None, True],
    "pace": [0, 1, 500, 501, 2.0, True],
    "telemetry_age_ms": [-1.0, 0.0, None, 3, math.nan],
    "battery": [-0.01, 1.0, 1.01, None, math.inf],
    "battery_low": [0, False, None],
    "failsafe": ["estop", None],
}


def _edge_cases(fields: dict) -> list[dict]:
    """`fields` with one value at or beyond a rule's edge, for every field and value above."""
    out = []
    for name, values in _EDGES.items():
        out += [{**fields, name: v} for v in values]
    for name, (n, bound) in _EDGE_VECTORS.items():
        for at in range(n):
            for x in [bound, -bound, bound * 1.001, *_BEYOND]:
                vec = [0.5] * n
                vec[at] = x
                out.append({**fields, name: vec})
        out.append({**fields, name: [0.5] * (n - 1)})
    health = fields["health"] if isinstance(fields.get("health"), dict) else {}
    for name, values in _HEALTH_EDGES.items():
        out += [{**fields, "health": {**health, name: v}} for v in values]
    return out


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def check(payload: bytes) -> bool:
    """Whether the scan vouched for `payload`; if so, the model takes it, with the same values."""
    rows, seqs, spans = scan_states([payload])
    try:
        msg: StateMsg | None = decode_state(payload)
    except BadMessage:
        msg = None
    if seqs[0] < 0:
        return False
    assert msg is not None, f"the scan took a payload the model refuses: {payload!r}"
    assert all(_same(a, b) for a, b in zip(rows[0].tolist(), state_row(msg), strict=True)), (rows[0], state_row(msg))
    assert int(seqs[0]) == msg.seq
    i, n, c, m = (int(x) for x in spans[0, [S_ID, S_ID_N, S_CMD, S_CMD_N]])
    assert payload[i : i + n].decode() == msg.id
    assert (None if c < 0 else payload[c : c + m].decode()) == msg.cmd_id
    return True


def _rare(msg: StateMsg) -> bool:
    """Fields the scan leaves to the model."""
    h = msg.health
    rare_health = h is not None and any(x is not None for x in (h.failsafe, h.vehicle_link, h.vehicle_error))
    return rare_health or msg.refusal is not None or (msg.cmd_id is not None and not msg.cmd_id.isascii())


@CASES
@given(full_states)
def test_every_state_this_code_packs_is_scanned_as_the_model_decodes_it(msg: StateMsg) -> None:
    payload = encode(msg)
    assert check(payload) is not _rare(msg)


def _fields(msg: StateMsg) -> dict:
    """The state's map as msgpack gives it back, which the scan takes (or the damage done to it would go unseen)."""
    payload = encode(msg)
    assert check(payload)
    return msgpack.unpackb(payload, raw=False)


@CASES
@given(plain_states, st.data())
def test_the_scan_never_takes_what_the_model_would_refuse_or_read_otherwise(msg: StateMsg, data: st.DataObject) -> None:
    fields = _fields(msg)
    how = data.draw(st.sampled_from(["replace", "drop", "add", "health", "single", "ints"]))
    if how == "replace":
        fields[data.draw(st.sampled_from(TOP))] = data.draw(anything)
    elif how == "drop":
        fields.pop(data.draw(st.sampled_from(sorted(fields))))
    elif how == "add":
        fields[data.draw(st.text(max_size=12))] = data.draw(anything)
    elif how == "health":
        h = fields["health"] if isinstance(fields.get("health"), dict) else {}
        h[data.draw(st.sampled_from([*HEALTH, "other"]))] = data.draw(anything)
        fields["health"] = h
    elif how == "ints":  # whole numbers where floats go: a model may take them, the scan leaves them
        fields = {k: (int(v) if isinstance(v, float) and v.is_integer() and abs(v) < 2**62 else v)
                  for k, v in fields.items()}  # fmt: skip
    try:
        payload = msgpack.packb(fields, use_single_float=data.draw(st.booleans()))
    except OverflowError:  # a float beyond single range
        payload = msgpack.packb(fields)
    check(payload)


@CASES
@given(plain_states, st.data())
def test_damaged_bytes_are_never_taken_unless_the_model_takes_them(msg: StateMsg, data: st.DataObject) -> None:
    _fields(msg)
    payload = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(payload) - 1))
        how = data.draw(st.sampled_from(["flip", "cut", "insert", "truncate"]))
        if how == "flip":
            payload[at] ^= 1 << data.draw(st.integers(0, 7))
        elif how == "cut":
            del payload[at]
        elif how == "insert":
            payload.insert(at, data.draw(st.integers(0, 255)))
        else:
            del payload[at:]
        if not payload:
            break
    check(bytes(payload))


@given(plain_states)
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_values_at_and_beyond_each_rules_edge_are_taken_only_as_the_model_takes_them(msg: StateMsg) -> None:
    taken = 0
    for fields in _edge_cases(_fields(msg)):
        for single in (True, False):
            try:
                payload = msgpack.packb(fields, use_single_float=single)
            except OverflowError:  # a float beyond single range
                payload = msgpack.packb(fields)
            taken += check(payload)
    assert taken > 0  # the values within the rules are taken


def _map(*pairs: tuple[bytes, bytes]) -> bytes:
    """A msgpack map of already packed keys and values, in this order (repeats kept)."""
    return bytes([0x80 | len(pairs)]) + b"".join(k + v for k, v in pairs) if len(pairs) < 16 else (
        b"\xde" + struct.pack(">H", len(pairs)) + b"".join(k + v for k, v in pairs))  # fmt: skip


def _pairs(msg: StateMsg) -> list[tuple[bytes, bytes]]:
    fields = msgpack.unpackb(encode(msg), raw=False)
    return [(msgpack.packb(k), _packed(v)) for k, v in fields.items()]


def _packed(v: object) -> bytes:
    try:
        return msgpack.packb(v, use_single_float=True)
    except OverflowError:  # t_s and cost may be beyond single range
        return msgpack.packb(v)


@given(plain_states)
@settings(max_examples=50, deadline=None)
def test_a_repeated_key_a_trailing_byte_or_other_encodings_are_left_to_the_model(msg: StateMsg) -> None:
    pairs = _pairs(msg)
    assert check(_map(*pairs))
    repeated = _map(*pairs[:-1], pairs[2], pairs[-1])  # seq twice: msgpack keeps the last, the scan leaves it
    assert not check(repeated)
    assert not check(_map(*pairs) + b"\xc0")  # msgpack refuses extra data
    v_as_uint8 = [(k, b"\xcc\x01") if k == msgpack.packb("v") else (k, v) for k, v in pairs]
    assert not check(_map(*v_as_uint8))


def test_a_batch_scans_each_payload_as_alone() -> None:
    good = [encode(StateMsg(id=f"a{i}", seq=i, t_s=1.0 + i, pos_m=(i, 2.0, 1.0), vel_mps=(0.0, 0.0, 0.0),
                            quat_wxyz=(1.0, 0.0, 0.0, 0.0), ref_m=(0.0, 0.0, 1.0), target_m=None, radius_m=0.0,
                            mode="flying", neighbours=(), cost=0.0, cmd_id=None, rejected=0, deadline_misses=0))
            for i in range(5)]  # fmt: skip
    batch = [good[0], b"", good[1], b"\x80", good[2][:-1], good[3], good[4] + b"\x00"]
    rows, seqs, _spans = scan_states(batch)
    assert seqs.tolist() == [0, -1, 1, -1, -1, 3, -1]
    assert rows[5].tolist()[:3] == [3.0, 2.0, 1.0]
    for k, p in enumerate(batch):
        alone_rows, alone_seqs, _ = scan_states([p])
        assert alone_seqs[0] == seqs[k]
        if seqs[k] >= 0:
            assert np.array_equal(alone_rows[0], rows[k], equal_nan=True)
    assert scan_states([])[1].shape == (0,)
