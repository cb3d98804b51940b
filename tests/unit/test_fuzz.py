"""Property tests: every decoder and every agent input handler, with arbitrary keys, bytes and values.

No exception escapes a handler, a refused input is counted, and the agent's own state stays valid
(it still encodes into a state its peers decode). docs/contract.md, "Bad input".
"""

from __future__ import annotations

import math
import os

import msgpack
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from agents.config import AgentConfig
from agents.core import AgentCore
from agents.impair import parse_impairment
from sim.quadrotor import Quadrotor
from swarm.recording.states import accept_states
from swarm.wire.messages import (
    BadMessage,
    StateMsg,
    decode_command,
    decode_obstacle,
    decode_state,
    decode_stats,
    encode,
)
from tests.strategies import states

FLEET = "demo"
REQUIRED_WIRE_FIELDS = {"v"} | {n for n, f in StateMsg.model_fields.items() if f.is_required()}
SETTINGS = settings(
    max_examples=int(os.environ.get("SWARM_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)

# keys near the fleet's own (so that parsing gets past the prefix) and anything at all
_chunk = st.sampled_from(
    [
        "swarm",
        FLEET,
        "other",
        "state",
        "cmd",
        "agent",
        "uav0",
        "uav1",
        "obstacle",
        "0",
        "-1",
        "*",
        "target",
        "push",
        "land",
        "takeoff",
        "x",
        "",
    ]
)
keys_ = st.one_of(
    st.sampled_from(["swarm/demo/state/0/0/uav1", "swarm/demo/cmd/target", "swarm/demo/agent/uav0/cmd/push"]),
    st.sampled_from(["swarm/demo/obstacle/p1", "swarm/demo/cmd/land", "swarm/demo/cmd/takeoff"]),
    st.lists(_chunk, min_size=0, max_size=7).map("/".join),
    st.text(max_size=60),
)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.binary(max_size=20),
)
values = st.recursive(
    scalars,
    lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=8), c, max_size=4)),
    max_leaves=12,
)
FIELDS = [
    "v",
    "id",
    "seq",
    "t_s",
    "pos_m",
    "vel_mps",
    "quat_wxyz",
    "ref_m",
    "target_m",
    "radius_m",
    "mode",
    "neighbours",
    "cost",
    "cmd_id",
    "rejected",
    "deadline_misses",
    "goal_status",
    "health",
    "x_m",
    "y_m",
    "z_m",
    "dpos_m",
    "dvel_mps",
    "kind",
    "centre_m",
    "a_m",
    "b_m",
]
maps = st.dictionaries(st.sampled_from(FIELDS), values, max_size=12).map(lambda d: msgpack.packb(d, use_bin_type=True))
_VALID = msgpack.unpackb(
    encode(AgentCore(AgentConfig(id="uav1", fleet=FLEET, x0_m=1.0), Quadrotor()).state(0.5)), raw=False
)
# a valid state of uav1 with one to three fields replaced by anything: gets past the first checks
mutants = st.dictionaries(st.sampled_from(sorted(_VALID)), values, min_size=1, max_size=3).map(
    lambda d: msgpack.packb({**_VALID, **d}, use_bin_type=True)
)
payloads = st.one_of(st.binary(max_size=300), maps, mutants)


def _core() -> AgentCore:
    core = AgentCore(AgentConfig(id="uav0", fleet=FLEET, seed=1), Quadrotor())
    core.peer_joined("uav1")
    return core


def _valid(core: AgentCore, now_s: float) -> None:
    core.tick(now_s)
    assert core.flight.mode in ("landed", "takeoff", "flying", "landing")
    assert all(math.isfinite(v) for v in core.flight.ref_m)
    msg = core.state(now_s)
    if max(abs(v) for v in msg.vel_mps) < 100 and max(abs(v) for v in msg.pos_m) < 10_000:
        decode_state(encode(msg))  # the state its peers get still decodes


@pytest.mark.timeout(300)  # about 15 s on an idle 2-core machine; generous for a loaded one
@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(["state", "cmd", "obstacle", "gone"]), keys_, payloads), max_size=8))
@example([("state", "swarm/demo/state/0/0/uav1", msgpack.packb({**_VALID, "seq": 2**64 - 1}))])
@example([("state", "swarm/demo/state/0/0/uav1", msgpack.packb({**_VALID, "t_s": 1e308, "seq": 2**63 - 1}))])
def test_handlers_never_raise_and_the_state_stays_valid(inputs: list[tuple[str, str, bytes]]) -> None:
    core = _core()
    now = 0.0
    for kind, key, data in inputs:
        before = core.counters.rejected
        if kind == "state":
            core.handle_state(key, data, now)
        elif kind == "cmd":
            core.handle_command(key, data, now)
        elif kind == "obstacle":
            core.handle_obstacle(key, data, now)
        else:
            core.handle_obstacle(key, None, now)
        assert core.counters.rejected >= before
        now += core.control_dt_s
        _valid(core, now)


@SETTINGS
@given(payloads)
def test_decoders_raise_only_bad_message(data: bytes) -> None:
    for decode in (
        decode_state,
        decode_obstacle,
        decode_stats,
        lambda d: decode_command("target", d),
        lambda d: decode_command("push", d),
        lambda d: decode_command("nope", d),
    ):
        try:
            decode(data)
        except BadMessage:
            pass


def test_state_msg_has_no_validator_the_batch_would_miss() -> None:
    """accept_states validates StateMsg's field annotations; a model or field validator would escape it."""
    decorators = StateMsg.__pydantic_decorators__
    assert not (decorators.model_validators or decorators.field_validators or decorators.validators)


@SETTINGS
@given(st.lists(st.one_of(payloads, states.map(encode)), min_size=1, max_size=4))
def test_the_recorders_batch_validation_judges_as_decode_state(batch: list[bytes]) -> None:
    """`recording.states.accept_states` accepts and refuses exactly what decode_state does, with its values."""
    for data, verdict in zip(batch, accept_states(batch), strict=True):
        try:
            msg = decode_state(data)
        except BadMessage as exc:
            assert isinstance(verdict, BadMessage) and str(verdict) == str(exc)
            continue
        assert not isinstance(verdict, BadMessage), verdict
        assert REQUIRED_WIRE_FIELDS <= verdict.keys() <= set(StateMsg.model_fields)
        assert all(verdict[k] == getattr(msg, k) for k in verdict)


@SETTINGS
@given(st.text(max_size=80))
def test_the_impair_option_raises_only_value_error(text: str) -> None:
    try:
        imp = parse_impairment(text)
    except ValueError:
        return
    assert 0.0 <= imp.loss <= 1.0 and parse_impairment(imp.spec()) == imp


@SETTINGS
@given(st.sampled_from(["uav0", "uav1", "zz"]), values)
def test_a_remembered_mission_of_any_content_is_adopted_or_refused_safely(agent: str, noise: object) -> None:
    core = _core()
    other = _core()
    msg = other.state(1.0).model_copy(update={"id": agent, "cmd_id": "c1" if noise is None else str(noise)[:64] or "c"})
    core.adopt_mission(msg, 1.0)
    _valid(core, 1.02)
