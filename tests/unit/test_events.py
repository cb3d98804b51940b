"""Scenario events (swarm/scenario/events.py): every kind goes to the wire and into a recording, typed, and back."""

from __future__ import annotations

import json
import typing

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.scenario import Scenario
from swarm.scenario.events import (
    Event,
    EventRecord,
    FormationRecord,
    LandRecord,
    ObstacleRecord,
    PushRecord,
    ScenarioEvent,
    TargetRecord,
    event_messages,
    parse_record,
)
from swarm.scoring.runlog import RunLog
from swarm.wire import keys
from swarm.wire.messages import decode_command, decode_fence, decode_obstacle
from tests.strategies import coords, finite, names, radii, vec2, vec3, vel3

EVENT_MODELS = typing.get_args(typing.get_args(Event)[0])
RECORD_MODELS = typing.get_args(typing.get_args(EventRecord)[0])
KIND = {m: typing.get_args(m.model_fields["kind"].annotation)[0] for m in (*EVENT_MODELS, *RECORD_MODELS)}

ONE_OF_EACH = [
    {"t_s": 0.0, "kind": "obstacle", "oid": "post", "shape": "circle", "centre_m": [3.0, 3.0], "radius_m": 0.3},
    {"t_s": 0.5, "kind": "obstacle", "oid": "wall", "shape": "segment", "a_m": [0, 4], "b_m": [2, 4], "radius_m": 0.1},
    {"t_s": 1.0, "kind": "target", "x_m": 0.5, "y_m": 0.5, "radius_m": 1.0},
    {"t_s": 1.5, "kind": "target", "x_m": -1.0, "y_m": 2.0, "z_m": 1.5, "agent": "a2"},
    {"t_s": 2.0, "kind": "push", "agent": "a1", "dpos_m": [0.2, 0.0, 0.0]},
    {"t_s": 3.0, "kind": "formation", "shape": "ring", "pitch_m": 1.5},
    {"t_s": 4.0, "kind": "obstacle", "oid": "post", "shape": "remove"},
    {"t_s": 5.0, "kind": "land", "agent": "a0"},
    {"t_s": 6.0, "kind": "land"},
    {"t_s": 7.0, "kind": "estop", "agent": "a1"},
    {"t_s": 7.5, "kind": "fence", "polygon_m": [[-5, -5], [5, -5], [5, 5]], "z_max_m": 4.0},
    {"t_s": 7.8, "kind": "fence", "clear": True},
]


@pytest.fixture(scope="module")
def scn() -> Scenario:
    return Scenario.model_validate(
        {
            "name": "ev",
            "duration_s": 8.0,
            "fleet": "evf",
            "agents": {
                "placement": "list",
                "list": [
                    {"id": "a0", "x0_m": -1.0, "y0_m": 0.0},
                    {"id": "a1", "x0_m": 1.0, "y0_m": 0.0},
                    {"id": "a2", "x0_m": 0.0, "y0_m": 1.5},
                ],  # fmt: skip
            },
            "events": ONE_OF_EACH,
        }
    )


def recorded(scn: Scenario) -> RunLog:
    rec = RunLog(agents=[a.id for a in scn.agents_at()])
    for t_s, _key, _payload, ev in event_messages(scn, scn.fleet):
        rec.add_scenario_event(t_s, ev, scn, None)
    return rec


def test_every_scenario_event_kind_has_wire_messages_and_a_record() -> None:
    # A kind added to the scenario's union without its two translations fails here, not in a run.
    for model in EVENT_MODELS:
        assert issubclass(model, ScenarioEvent), model
        assert model.messages is not ScenarioEvent.messages, f"{model.__name__} has no messages()"
        assert model.record is not ScenarioEvent.record, f"{model.__name__} has no record()"
    assert {KIND[m] for m in EVENT_MODELS} == {KIND[m] for m in RECORD_MODELS}


def test_the_test_scenario_has_every_kind(scn: Scenario) -> None:
    assert {type(ev) for ev in scn.events} == set(EVENT_MODELS)


def test_each_event_goes_on_the_wire_as_the_commands_it_names(scn: Scenario) -> None:
    samples = event_messages(scn, "evf")
    assert [ev for *_x, ev in samples if ev is not None] == list(scn.events)  # each event rides on one sample
    by_key = [(t, key, payload) for t, key, payload, _ev in samples]
    assert by_key[0][1] == keys.obstacle_key("evf", "post")
    assert decode_obstacle(by_key[0][2]).centre_m == (3.0, 3.0)
    assert decode_obstacle(by_key[1][2]).a_m == (0.0, 4.0)
    assert by_key[2][1] == keys.fleet_cmd_key("evf", "target")
    target = decode_command("target", by_key[2][2])
    assert (target.cmd_id, target.x_m, target.radius_m) == ("ev-2", 0.5, 1.0)
    assert by_key[3][1] == keys.agent_cmd_key("evf", "a2", "target")
    assert decode_command("target", by_key[3][2]).z_m == 1.5
    assert decode_command("push", by_key[4][2]).dpos_m == (0.2, 0.0, 0.0)
    sites = {a: (x, y) for a, x, y in scn.formation(scn.events[5]).targets}
    for _t, key, payload in by_key[5:8]:  # the formation: one target per agent, to its own site
        _f, agent, verb = keys.parse_cmd_key(key)
        cmd = decode_command(verb, payload)
        assert (verb, cmd.cmd_id, (cmd.x_m, cmd.y_m), cmd.radius_m) == ("target", f"ev-5-{agent}", sites[agent], 0.0)
    assert by_key[8][1:] == (keys.obstacle_key("evf", "post"), None)  # a removal is a delete
    assert by_key[9][1] == keys.agent_cmd_key("evf", "a0", "land")
    assert by_key[10][1] == keys.fleet_cmd_key("evf", "land")
    assert by_key[11][1] == keys.agent_cmd_key("evf", "a1", "estop")
    assert decode_command("estop", by_key[11][2]).cmd_id == "ev-9"
    assert by_key[12][1] == keys.fence_key("evf") and decode_fence(by_key[12][2]).z_max_m == 4.0
    assert by_key[13][1:] == (keys.fence_key("evf"), None)  # a clear is a delete
    assert [t for t, *_x in by_key] == [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 3.0, 3.0, 4.0, 5.0, 6.0, 7.0, 7.5, 7.8]


def test_each_event_is_recorded_once_typed_and_round_trips_through_json(scn: Scenario) -> None:
    rec = recorded(scn)
    kinds = [ev.kind for ev in rec.events]
    assert kinds == [ev.kind for ev in scn.events]
    assert {type(ev) for ev in rec.events} == set(RECORD_MODELS)
    for ev in rec.events:
        obj = json.loads(json.dumps(ev.to_json(), sort_keys=True))
        assert parse_record(obj) == ev
        assert obj["kind"] == ev["kind"] == ev.kind
    assert [(o[0], o[1], o[2] is None) for o in rec.obstacles] == [
        (0.0, "post", False), (0.5, "wall", False), (4.0, "post", True)
    ]  # fmt: skip


def test_recorded_events_keep_the_json_shape_of_the_events_channel(scn: Scenario) -> None:
    rec = recorded(scn)
    shapes = {ev.kind: sorted(ev.to_json()) for ev in rec.events}
    assert shapes == {
        "obstacle": ["kind", "oid", "shape", "t_s"],
        "target": ["agent", "kind", "radius_m", "t_s", "x_m", "y_m"],
        "push": ["agent", "dpos_m", "dvel_mps", "kind", "t_s"],
        "formation": ["centre_m", "kind", "pitch_m", "shape", "sites", "t_s"],
        "land": ["agent", "kind", "t_s"],
        "estop": ["agent", "kind", "t_s"],
        "fence": ["kind", "polygon_m", "t_s", "z_max_m", "z_min_m"],
    }
    (form,) = [ev for ev in rec.events if isinstance(ev, FormationRecord)]
    assert form.to_json()["sites"] == {a: [x, y] for a, x, y in scn.formation(scn.events[5]).targets}
    assert rec.events[2].to_json() == {"t_s": 1.0, "kind": "target", "x_m": 0.5, "y_m": 0.5, "radius_m": 1.0,
                                       "agent": None}  # fmt: skip


def test_a_record_reads_like_its_json_object() -> None:
    ev = PushRecord(t_s=2.0, agent="a1")
    assert ev["agent"] == "a1" and ev.get("dpos_m") == (0.0, 0.0, 0.0)
    assert ev.get("x_m") is None and ev.get("x_m", 7) == 7
    with pytest.raises(KeyError):
        ev["x_m"]
    with pytest.raises(KeyError):
        ev["model_dump"]  # a method of the model is no field of the event


@pytest.mark.parametrize(
    "obj",
    [
        {"t_s": 1.0, "kind": "fly"},
        {"t_s": 1.0},
        {"kind": "land"},
        {"t_s": 1.0, "kind": "target", "x_m": 1.0},
        {"t_s": 1.0, "kind": "land", "extra": 1},
        {"t_s": float("nan"), "kind": "land"},
        [1, 2],
        "land",
    ],
)
def test_parse_record_refuses_what_is_not_a_recorded_event(obj: object) -> None:
    with pytest.raises(ValueError, match="not a recorded event"):
        parse_record(obj)


def test_add_event_builds_the_typed_record_and_refuses_a_bad_one() -> None:
    rec = RunLog(agents=["a0"])
    rec.add_event(1.0, "obstacle", oid="o", shape="remove")
    assert rec.events == [ObstacleRecord(t_s=1.0, oid="o", shape="remove")]
    rec.add_event(2.0, "target", x_m=1, y_m=2)
    assert rec.events[1] == TargetRecord(t_s=2.0, x_m=1.0, y_m=2.0) and isinstance(rec.events[1].x_m, float)
    with pytest.raises(ValueError):
        rec.add_event(3.0, "push")  # a push names its agent


@settings(max_examples=60, deadline=None)
@given(
    st.one_of(
        st.builds(
            TargetRecord, t_s=finite, x_m=coords, y_m=coords, radius_m=st.none() | radii, agent=st.none() | names
        ),
        st.builds(PushRecord, t_s=finite, agent=names, dpos_m=vec3, dvel_mps=vel3),
        st.builds(ObstacleRecord, t_s=finite, oid=names, shape=st.sampled_from(["circle", "segment", "remove"])),
        st.builds(LandRecord, t_s=finite, agent=st.none() | names),
        st.builds(
            FormationRecord,
            t_s=finite,
            shape=st.sampled_from(["lattice", "ring", "antipodes", "random"]),
            centre_m=vec2,
            pitch_m=radii,
            sites=st.dictionaries(names, vec2, max_size=5),
        ),
    )
)
def test_any_record_comes_back_from_its_json_the_same(ev: EventRecord) -> None:
    assert parse_record(json.loads(json.dumps(ev.to_json()))) == ev
