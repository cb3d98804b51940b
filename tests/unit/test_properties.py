"""Property tests (hypothesis): every wire decoder and key parser, and the obstacle geometry.

A decoder, given any bytes, returns a message or raises BadMessage (a ValueError), nothing else;
decode(encode(m)) == m for every valid message (a state:
with its kinematics on the wire's grid). A key parser, given any text, returns its parts or
raises ValueError. The obstacle geometry agrees with a brute-force search over the obstacle.
"""

from __future__ import annotations

import math
import struct

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.wire import keys
from swarm.wire.grid import F32_MAX, STATE_GRID, in_single_range, on_state_grid
from swarm.wire.messages import (
    COMMANDS,
    BadMessage,
    CircleObstacleMsg,
    SegmentObstacleMsg,
    StateMsg,
    StatsMsg,
    decode_command,
    decode_obstacle,
    decode_state,
    decode_stats,
    encode,
    encode_stats,
    parse_state,
)
from swarm.world.obstacles import edge_distance, surface_point
from tests import strategies as strat

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])  # costly draws
DECODERS = [
    ("state", decode_state, list(StateMsg.model_fields)),
    ("obstacle", decode_obstacle, ["kind", "centre_m", "a_m", "b_m", "radius_m"]),
    ("stats", decode_stats, list(StatsMsg.model_fields)),
    *[
        (f"cmd-{verb}", lambda p, verb=verb: decode_command(verb, p), list(model.model_fields))
        for verb, model in COMMANDS.items()
    ],
]


def _only_bad_message(decode, payload: bytes) -> None:  # noqa: ANN001
    try:
        decode(payload)
    except BadMessage:
        pass


@pytest.mark.parametrize(("name", "decode", "fields"), DECODERS, ids=[d[0] for d in DECODERS])
@FUZZ
@given(data=st.data())
def test_decoders_refuse_anything_with_bad_message_only(name: str, decode, fields: list[str], data) -> None:  # noqa: ANN001
    payload = data.draw(st.binary(max_size=200) | strat.maps_like(fields) | strat.msgpack_values.map(msgpack.packb))
    _only_bad_message(decode, payload)


def _single(x: float) -> float:
    return struct.unpack(">f", struct.pack(">f", x))[0]


@FAST
@given(strat.states)
def test_state_round_trip_puts_the_kinematics_on_the_wire_grid(msg: StateMsg) -> None:
    payload = encode(msg)
    back = decode_state(payload)
    assert encode(back) == payload  # a state heard and handed on crosses the wire unchanged
    for name, per_unit in STATE_GRID.items():
        sent, got = getattr(msg, name), getattr(back, name)
        if sent is None:
            assert got is None
            continue
        one = isinstance(sent, float)
        for x, y in zip((sent,) if one else sent, (got,) if one else got, strict=True):
            assert y == _single(on_state_grid(x, per_unit)), name
            if abs(x) * per_unit < 2**24:  # on the grid: half a step at most (all of the wire's ranges)
                assert abs(y - x) <= 0.5 / per_unit, name
            elif abs(x) <= F32_MAX:  # beyond: single precision's rounding
                assert abs(y - x) <= 2.0**-24 * abs(x), name
    assert back.cost == _single(in_single_range(msg.cost))
    assert abs(back.cost - msg.cost) <= max(2.0**-24 * abs(msg.cost), 2.0**-150) or abs(msg.cost) > F32_MAX
    unchanged = {name: getattr(msg, name) for name in (*STATE_GRID, "cost")}
    assert back.model_copy(update=unchanged) == msg  # every other field exactly as sent


@pytest.mark.parametrize("field", [*STATE_GRID, "cost"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300, -1e39, 3e4])
def test_an_agents_own_wild_state_encodes_and_never_turns_finite_into_inf(field: str, bad: float) -> None:
    base = decode_state(encode(StateMsg(
        id="a", seq=0, t_s=1.0, pos_m=(0.0, 0.0, 1.0), vel_mps=(0.0, 0.0, 0.0), quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        ref_m=(0.0, 0.0, 1.0), target_m=(1.0, 1.0, 1.0), radius_m=0.5, mode="flying", neighbours=(), cost=0.0,
        cmd_id=None, rejected=0, deadline_misses=0,
    )))  # fmt: skip
    value = bad if field in ("radius_m", "cost") else (bad, *getattr(base, field)[1:])
    wild = StateMsg.model_construct(**{**dict(base), field: value})  # an agent's output is not validated
    got = msgpack.unpackb(encode(wild))[field]  # never raises
    first = got if isinstance(got, float) else got[0]
    if math.isnan(bad):
        assert math.isnan(first)
    elif math.isinf(bad):
        assert first == bad
    else:
        assert math.isfinite(first) and abs(first) <= max(abs(bad), F32_MAX) and (first > 0) == (bad > 0)
    try:
        StateMsg.model_validate(dict(wild))
        valid = True
    except ValueError:
        valid = False
    try:
        decode_state(encode(wild))
        heard = True
    except BadMessage:
        heard = False
    assert heard == valid  # receivers refuse what they refused before the grids, and only that


@FAST
@given(strat.commands)
def test_command_round_trip(verb_msg) -> None:  # noqa: ANN001
    verb, msg = verb_msg
    assert decode_command(verb, encode(msg)) == msg


@FAST
@given(strat.obstacles)
def test_obstacle_round_trip(msg: CircleObstacleMsg | SegmentObstacleMsg) -> None:
    assert decode_obstacle(encode(msg)) == msg


@FUZZ
@given(strat.stats())
def test_stats_round_trip_keeps_brief_replies_brief(msg: StatsMsg) -> None:
    back = decode_stats(encode_stats(msg))
    assert back == msg and back.wire() == msg.wire()
    assert ("members" in msg.wire()) == (msg.members is not None)


@FAST
@given(key=strat.key_texts, payload=st.binary(max_size=64), fleet=strat.names)
def test_the_agents_state_parser_refuses_with_value_error_only(key: str, payload: bytes, fleet: str) -> None:
    try:
        parse_state(key, payload, fleet)
    except ValueError:
        pass


@FAST
@given(strat.key_texts)
def test_key_parsers_refuse_with_value_error_only(key: str) -> None:
    for parse in (keys.parse_state_key, keys.parse_cmd_key, keys.parse_obstacle_key):
        try:
            parse(key)
        except ValueError:
            pass
    keys.is_obstacle_key(key)
    keys.last_chunk(key)


@FAST
@given(fleet=strat.names, aid=strat.names, cx=st.integers(-(10**6), 10**6), cy=st.integers(-(10**6), 10**6))
def test_keys_round_trip(fleet: str, aid: str, cx: int, cy: int) -> None:
    assert keys.parse_state_key(keys.state_key(fleet, aid, (cx, cy))) == (fleet, cx, cy, aid)
    assert keys.parse_obstacle_key(keys.obstacle_key(fleet, aid), fleet) == aid
    for verb in keys.VERBS:
        assert keys.parse_cmd_key(keys.agent_cmd_key(fleet, aid, verb)) == (fleet, aid, verb)
        assert keys.parse_cmd_key(keys.fleet_cmd_key(fleet, verb)) == (fleet, None, verb)
    key = keys.state_key(fleet, aid, (cx, cy))
    assert keys.intersects(keys.state_selector(fleet), key)
    assert keys.intersects(keys.state_cell_selector(fleet, (cx, cy)), key)
    assert not keys.intersects(keys.state_cell_selector(fleet, (cx + 1, cy)), key)
    assert keys.intersects(keys.stats_selector(fleet), keys.stats_key(fleet, aid))


@FAST
@given(a=strat.key_texts, b=strat.key_texts)
def test_intersection_is_symmetric_and_a_key_meets_itself(a: str, b: str) -> None:
    assert keys.intersects(a, b) == keys.intersects(b, a)
    assert keys.intersects(a, a)
    assert keys.intersects("**", a)


def _brute_edge(obs: CircleObstacleMsg | SegmentObstacleMsg, x: float, y: float, n: int = 401) -> float:
    """Distance to the obstacle's axis by sampling it, minus its radius (an upper bound of the true one)."""
    if isinstance(obs, CircleObstacleMsg):
        return math.hypot(x - obs.centre_m[0], y - obs.centre_m[1]) - obs.radius_m
    (ax, ay), (bx, by) = obs.a_m, obs.b_m
    return min(math.hypot(x - (ax + k / (n - 1) * (bx - ax)), y - (ay + k / (n - 1) * (by - ay))) for k in range(n)) - (
        obs.radius_m
    )


@FAST
@given(obs=strat.small_obstacles, x=strat.small, y=strat.small)
def test_edge_distance_is_the_distance_to_the_nearest_point_of_the_axis_minus_the_radius(
    obs, x: float, y: float
) -> None:  # noqa: ANN001
    d = edge_distance(obs, x, y)
    brute = _brute_edge(obs, x, y)
    if isinstance(obs, SegmentObstacleMsg):
        length = math.hypot(obs.b_m[0] - obs.a_m[0], obs.b_m[1] - obs.a_m[1])
        step = length / 400
        assert d <= brute + 1e-9  # never farther than a sampled point of the axis
        assert brute - d <= step / 2 + 1e-9  # and no nearer than the sampling allows
    else:
        assert d == pytest.approx(brute, abs=1e-9)
    assert d >= -obs.radius_m - 1e-9


@FAST
@given(obs=strat.small_obstacles, x=strat.small, y=strat.small)
def test_the_surface_point_is_on_the_surface_and_at_the_edge_distance(obs, x: float, y: float) -> None:  # noqa: ANN001
    px, py = surface_point(obs, x, y)
    assert edge_distance(obs, px, py) == pytest.approx(0.0, abs=1e-7)
    assert math.hypot(x - px, y - py) == pytest.approx(abs(edge_distance(obs, x, y)), abs=1e-7)


@FAST
@given(c=st.tuples(strat.small, strat.small), r=strat.small_radii, x=strat.small, y=strat.small)
def test_a_segment_of_zero_length_is_a_circle(c: tuple[float, float], r: float, x: float, y: float) -> None:
    seg = SegmentObstacleMsg(kind="segment", a_m=c, b_m=c, radius_m=r)
    circ = CircleObstacleMsg(kind="circle", centre_m=c, radius_m=r)
    assert edge_distance(seg, x, y) == edge_distance(circ, x, y)
    assert surface_point(seg, x, y) == surface_point(circ, x, y)


@pytest.fixture(scope="module")
def core():  # noqa: ANN201
    from agents.config import AgentConfig
    from agents.core import AgentCore
    from sim.quadrotor import Quadrotor

    return AgentCore(AgentConfig(id="a0", fleet="f"), Quadrotor())


@FAST
@given(
    key=strat.key_texts | st.sampled_from(["swarm/f/cmd/target", "swarm/f/obstacle/o1", "swarm/f/state/0/0/b"]),
    payload=st.binary(max_size=64) | strat.msgpack_values.map(msgpack.packb),
)
def test_an_agent_refuses_any_input_without_raising(core, key: str, payload: bytes) -> None:  # noqa: ANN001
    """Whatever arrives on whatever key: counted as rejected (or taken, if valid), never an exception."""
    core.handle_command(key, payload, 1.0)
    core.handle_obstacle(key, payload, 1.0)
    core.handle_obstacle(key, None, 1.0)
    try:
        decode_state(payload)
        valid = True
    except BadMessage:
        valid = False
    before = core.counters.rejected
    core.handle_state(key, payload, 1.0)
    if not valid:  # a payload that is no state is refused and counted once, whatever its key
        assert core.counters.rejected == before + 1
