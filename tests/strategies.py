"""hypothesis strategies for the wire types, keys and obstacle geometry (shared by the property tests)."""

from __future__ import annotations

import msgpack
from hypothesis import strategies as st

from swarm.wire import keys
from swarm.wire.messages import (
    MAX_COORD_M,
    MAX_SPEED_MPS,
    CircleObstacleMsg,
    LandCmd,
    PlanTimes,
    PushCmd,
    SegmentObstacleMsg,
    StateMsg,
    StatsMsg,
    TakeoffCmd,
    TargetCmd,
)

names = st.from_regex(keys.NAME_RE, fullmatch=True)
cmd_ids = st.text(min_size=1, max_size=64)
counts = st.integers(min_value=0, max_value=2**40)


def floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Finite floats in [lo, hi]."""
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)


coords = floats(-MAX_COORD_M, MAX_COORD_M)
speeds = floats(-MAX_SPEED_MPS, MAX_SPEED_MPS)
finite = floats(-1e12, 1e12)
radii = floats(0.0, MAX_COORD_M)
vec2 = st.tuples(coords, coords)
vec3 = st.tuples(coords, coords, coords)
vel3 = st.tuples(speeds, speeds, speeds)
altitudes = floats(1e-3, MAX_COORD_M)

states = st.builds(
    StateMsg,
    id=names,
    seq=counts,
    t_s=finite,
    pos_m=vec3,
    vel_mps=vel3,
    quat_wxyz=st.tuples(finite, finite, finite, finite),
    ref_m=vec3,
    target_m=st.none() | vec3,
    radius_m=radii,
    mode=st.sampled_from(["landed", "takeoff", "flying", "landing"]),
    neighbours=st.lists(names, max_size=8).map(tuple),
    cost=finite,
    cmd_id=st.none() | cmd_ids,
    rejected=counts,
    deadline_misses=counts,
)

commands = st.one_of(
    st.builds(
        TargetCmd, cmd_id=cmd_ids, x_m=coords, y_m=coords, z_m=st.none() | altitudes, radius_m=st.none() | radii
    ).map(lambda m: ("target", m)),
    st.builds(
        PushCmd, cmd_id=cmd_ids, dpos_m=st.none() | vec3, dvel_mps=st.none() | st.tuples(speeds, speeds, speeds)
    ).map(lambda m: ("push", m)),
    st.builds(TakeoffCmd, cmd_id=cmd_ids, z_m=altitudes).map(lambda m: ("takeoff", m)),
    st.builds(LandCmd, cmd_id=cmd_ids).map(lambda m: ("land", m)),
)

circles = st.builds(CircleObstacleMsg, kind=st.just("circle"), centre_m=vec2, radius_m=radii)
segments = st.builds(SegmentObstacleMsg, kind=st.just("segment"), a_m=vec2, b_m=vec2, radius_m=radii)
obstacles = circles | segments

# Geometry on a scale where float rounding stays far below the tolerances the tests use.
small = floats(-100.0, 100.0)
small_radii = floats(0.0, 10.0)
small_obstacles = st.builds(
    CircleObstacleMsg, kind=st.just("circle"), centre_m=st.tuples(small, small), radius_m=small_radii
) | st.builds(
    SegmentObstacleMsg,
    kind=st.just("segment"),
    a_m=st.tuples(small, small),
    b_m=st.tuples(small, small),
    radius_m=small_radii,
)


@st.composite
def stats(draw: st.DrawFn) -> StatsMsg:
    """A stats reply, full or brief (the five lists left out)."""
    fields: dict[str, object] = {
        "id": draw(names),
        "ticks": draw(counts),
        "plans": draw(counts),
        "plan_time_us": PlanTimes(p50=draw(st.none() | finite), p99=draw(st.none() | finite)),
        "deadline_misses": draw(counts),
        "rejected": draw(counts),
        "state_subscriptions": draw(counts),
        "reconciled": draw(counts),
        "rx_states": draw(counts),
        "rx_bytes": draw(counts),
        "closest_m": draw(st.none() | finite),
        "n_members": draw(counts),
        "n_heard": draw(counts),
    }
    if draw(st.booleans()):
        fields |= {
            "plan_times_us": tuple(draw(st.lists(finite, max_size=20))),
            "latency_ms": tuple(draw(st.lists(finite, max_size=20))),
            "members": tuple(draw(st.lists(names, max_size=5))),
            "heard": tuple(draw(st.lists(names, max_size=5))),
            "obstacles": tuple(draw(st.lists(names, max_size=5))),
        }
    return StatsMsg.model_validate(fields)


# Anything msgpack can carry: what a confused or hostile peer may send.
msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=20,
)


def maps_like(fields: list[str]) -> st.SearchStrategy[bytes]:
    """msgpack maps with (some of) the given field names and arbitrary values, packed."""
    keys_ = st.sampled_from([*fields, "v", "zz"])
    return st.dictionaries(keys_, msgpack_values, max_size=min(len(fields) + 2, 8)).map(lambda d: msgpack.packb(d))


key_chunks = st.sampled_from(
    ["swarm", "f", "state", "obstacle", "cmd", "agent", "alive", "0", "-1", "x", "*", "**", ""]
)
key_texts = st.lists(key_chunks | st.text(max_size=6), min_size=0, max_size=8).map("/".join) | st.text(max_size=40)
