"""Recordings: lockstep -> MCAP -> read back with the mcap package; determinism; bad files."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import msgpack
import pytest
from mcap.reader import breakup_chunk, make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from agents.lockstep import obstacle_msg, run_lockstep
from swarm.recording import McapSink, Recorder, RecordingError, open_recording, to_runlog
from swarm.recording.pb import SceneEncoder
from swarm.recording.scene import MODE_COLOURS, Drawn, FleetView, scene_message
from swarm.recording.topics import (
    FAMILIES,
    envelope_key,
    family_of,
    pack_batch,
    pack_envelope,
    unpack_batch,
    unpack_envelope,
    with_fleet,
)
from swarm.recording.writer import run_metadata
from swarm.run.whatif import WhatIfError, what_if
from swarm.scenario import Scenario, load_scenario
from swarm.wire import keys
from swarm.wire.grid import STATE_GRID, on_state_grid
from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg, decode_state, encode
from tests.factories import state_msg

SCENARIO = """
name = "rec-test"
duration_s = 4.0
seed = 3
fleet = "rectest"
state_rate_hz = 10.0

[params]
dd_ip_m = 1.0

[agents]
placement = "list"
list = [{id = "a0", x0_m = -1.0, y0_m = 0.0}, {id = "a1", x0_m = 1.0, y0_m = 0.0}, {id = "a2", x0_m = 0.0, y0_m = 1.5}]

[[events]]
t_s = 0.0
kind = "obstacle"
oid = "post"
shape = "circle"
centre_m = [3.0, 3.0]
radius_m = 0.3

[[events]]
t_s = 1.0
kind = "target"
x_m = 0.5
y_m = 0.5
radius_m = 1.0

[[events]]
t_s = 2.5
kind = "push"
agent = "a1"
dpos_m = [0.2, 0.0, 0.0]
"""


@pytest.fixture(scope="module")
def scn(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    p = tmp_path_factory.mktemp("scn") / "rec-test.toml"
    p.write_text(SCENARIO)
    return load_scenario(p)


def record_sim(scn: Scenario, out: Path | io.BytesIO) -> tuple[Recorder, object]:
    md = run_metadata(scn, scn.seed, fleet=scn.fleet, source="sim")
    md["agents"] = ",".join(a.id for a in scn.agents_at(scn.seed))
    rec = Recorder([McapSink(out, metadata=md)])
    res = run_lockstep(scn, tap=rec.wire)
    for ev in res.runlog.events:
        rec.event(ev["t_s"], ev)
    rec.close()
    return rec, res


@pytest.fixture(scope="module")
def recorded(scn: Scenario, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recorder, object]:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    rec, res = record_sim(scn, path)
    return path, rec, res


def test_channels_schemas_counts_and_order(recorded: tuple[Path, Recorder, object]) -> None:
    path, rec, res = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) == {
            "/swarm/state",
            "/swarm/alive",
            "/swarm/cmd",
            "/swarm/obstacle",
            "/swarm/vehicle",
            "/swarm/fence",
            "/tf",
            "/scene",
            "/log",
            "/swarm/events",
        }
        schemas = {topics[t].topic: summary.schemas[topics[t].schema_id].name for t in ("/tf", "/scene", "/log")}
        assert schemas == {"/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate", "/log": "foxglove.Log"}
        assert topics["/swarm/state"].metadata["family"] == "state"
        counts = {
            topics_by_id.topic: summary.statistics.channel_message_counts.get(cid, 0)
            for cid, topics_by_id in summary.channels.items()
        }
        n_states = sum(len(v) for v in res.runlog.t.values())
        assert topics["/swarm/state"].metadata["batch_ns"] == "1000000000"
        assert counts["/swarm/state"] == 5  # 4 s of states, one batch a second from t = 0
        assert counts["/swarm/alive"] == 3
        assert counts["/swarm/cmd"] == 2  # the fleet target, the push
        assert counts["/swarm/obstacle"] == 1 and counts["/swarm/fence"] == 0
        assert counts["/swarm/events"] == len(res.runlog.events) == 3
        assert counts["/tf"] == 21 and counts["/scene"] == 9  # 4 s at 5 Hz and at 2 Hz, from t = 0
        times, first_state = [], None
        for _schema, _ch, m in reader.iter_messages(topics=["/swarm/state"], log_time_order=True):
            rows = unpack_batch(m.data)
            times += [m.log_time + dt for dt, _env in rows]
            assert m.log_time == min(times[-len(rows) :]) and max(dt for dt, _env in rows) < 1e9
            key, payload = unpack_envelope(rows[0][1])
            if first_state is None:
                first_state = (key, msgpack.unpackb(payload))
            ids = [keys.last_chunk(unpack_envelope(env)[0]) for _dt, env in rows]
            assert ids == sorted(ids, key=["a0", "a1", "a2"].index)  # each agent's states side by side
        assert len(times) == n_states == rec.counts["state"]
        assert first_state[0].startswith("swarm/rectest/state/") and first_state[1]["t_s"] == 0.0
        assert min(times) == 0 and max(times) == round(4.0 * 1e9)  # log time is simulated time


def test_every_chunk_is_followed_by_the_message_indexes_of_its_channels(
    recorded: tuple[Path, Recorder, object],
) -> None:
    """The Foxglove app's indexed reader finds a chunk's messages through its message indexes only."""
    path, _rec, _res = recorded
    chunks: list[tuple[dict[int, list[int]], dict[int, list[int]]]] = []
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                inside: dict[int, list[int]] = {}
                for m in breakup_chunk(record):
                    if isinstance(m, Message):
                        inside.setdefault(m.channel_id, []).append(m.log_time)
                chunks.append((inside, {}))
            elif isinstance(record, MessageIndex):
                chunks[-1][1][record.channel_id] = [t for t, _offset in record.records]
    assert len(chunks) >= 1
    for inside, indexed in chunks:
        assert {c: sorted(ts) for c, ts in inside.items()} == {c: sorted(ts) for c, ts in indexed.items()}


def test_raw_payloads_are_the_wire_bytes(scn: Scenario, recorded: tuple[Path, Recorder, object]) -> None:
    path, _rec, _res = recorded
    seen: list[tuple[int, str, bytes | None]] = []
    run_lockstep(scn, tap=lambda t, k, p: seen.append((round(t * 1e9), k, p)))
    rf = open_recording(path)
    assert [(s.t_ns, s.key, s.payload) for s in rf.samples()] == sorted(seen, key=lambda x: x[0])
    assert rf.warnings == []


def test_same_seed_gives_the_same_bytes(scn: Scenario, recorded: tuple[Path, Recorder, object]) -> None:
    path, _rec, _res = recorded
    again = io.BytesIO()
    record_sim(scn, again)
    assert again.getvalue() == path.read_bytes()
    other = io.BytesIO()
    record_sim(scn.model_copy(update={"seed": 4}), other)
    assert other.getvalue() != path.read_bytes()


def _on_wire_grid(paths: dict[str, list[tuple[float, float, float]]]) -> dict[str, list[tuple[float, ...]]]:
    return {a: [tuple(on_state_grid(x, STATE_GRID["pos_m"]) for x in p) for p in ps] for a, ps in paths.items()}


def test_recording_rebuilt_from_the_file(recorded: tuple[Path, Recorder, object]) -> None:
    path, _rec, res = recorded
    rec, info = to_runlog(open_recording(path))
    assert rec.agents == res.runlog.agents
    # The file holds the states as they crossed the wire (their kinematics on its grid); the lockstep
    # recording what the vehicles did.
    assert rec.pos == _on_wire_grid(res.runlog.pos) and rec.ref == _on_wire_grid(res.runlog.ref)
    for a, ts in res.runlog.t.items():  # log times are whole nanoseconds
        assert rec.t[a] == pytest.approx(ts, abs=1e-9)
    assert [e["kind"] for e in rec.events] == [e["kind"] for e in res.runlog.events]
    assert [o[1] for o in rec.obstacles] == ["post"]
    assert info == {"title": "rec-test", "duration_s": 4.0, "dd_ij_m": 1.732, "c_m": 0.8, "seed": 3, "dt_s": 0.1}


def test_not_mcap_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello, not a recording at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(bad)
    with pytest.raises(RecordingError, match="cannot read"):
        open_recording(tmp_path / "missing.mcap")


def test_truncated_file_reads_up_to_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    sink = McapSink(path, flush_every_s=0.0, chunk_size_b=1 << 20)  # every message flushed: what a crash leaves
    rec = Recorder([sink])
    payload = b"\x80"  # not a state: the view refuses it, the raw channel keeps it
    for i in range(50):
        rec.wire(i * 0.1, "swarm/f/state/0/0/a", payload)
    sink.flush()
    data = path.read_bytes()  # never finished: no summary, no footer
    (tmp_path / "cut2.mcap").write_bytes(data[: len(data) - 7])  # and cut inside a record
    for p in (path, tmp_path / "cut2.mcap"):
        rf = open_recording(p)
        got = list(rf.samples())
        assert not rf.indexed and rf.warnings
        assert 40 <= len(got) <= 50 and all(s.payload == payload for s in got)
    sink.close()
    assert open_recording(path).indexed


def _mixed_samples(fleet: str = "b") -> list[tuple[float, str, bytes | None]]:
    """States of three agents at 10 Hz for 3 s (one changes cell, one joins late), commands and tokens between."""
    out: list[tuple[float, str, bytes | None]] = [(0.0, keys.alive_key(fleet, a), b"") for a in ("a2", "a0")]
    for i in range(30):
        t = 0.1 * i
        for k, aid in enumerate(("a2", "a0", "a1") if i >= 12 else ("a2", "a0")):
            cell = (1, 0) if aid == "a0" and i > 15 else (0, 0)
            out.append((t + 0.001 * k, keys.state_key(fleet, aid, cell), encode(state_msg(aid, seq=i, x_m=0.1 * i))))
        if i in (7, 21):
            out.append((t + 0.0015, keys.fleet_cmd_key(fleet, "target"), b"\x80"))
        if i == 12:
            out.append((t + 0.0025, keys.alive_key(fleet, "a1"), b""))
    return sorted(out, key=lambda s: s[0])  # in time order, as a recorder takes them


@pytest.mark.parametrize("batch_s", [1.0, 0.25, 0.0])
def test_batched_states_come_back_in_the_order_they_came(tmp_path: Path, batch_s: float) -> None:
    sent = _mixed_samples()
    path = tmp_path / "b.mcap"
    rec = Recorder([McapSink(path, state_batch_s=batch_s)])
    for t, key, payload in sent:
        rec.wire(t, key, payload)
    rec.close()
    rf = open_recording(path)
    want = [(round(t * 1e9), key, payload) for t, key, payload in sent]
    assert [(s.t_ns, s.key, s.payload) for s in rf.samples()] == want
    assert rf.warnings == []
    lo, hi = round(0.95e9), round(2.05e9)  # a window that starts and ends inside batches
    assert [(s.t_ns, s.key) for s in rf.samples(lo, hi)] == [(t, k) for t, k, _p in want if lo <= t < hi]
    assert rf.batch_ns == ({"/swarm/state": round(batch_s * 1e9)} if batch_s else {})
    n_states = sum("/state/" in k for _t, k, _p in sent)
    if batch_s == 0:  # one message per state, as files without batches have it
        assert rf.topics["/swarm/state"] == n_states
    else:  # a batch per batch_s at most, and one more at each command (it closes the open batch)
        assert 3.0 / (batch_s + 0.1) <= rf.topics["/swarm/state"] <= math.ceil(3.0 / batch_s) + 2  # 0.1 s apart


def test_a_batch_round_trip_xors_each_state_with_the_last_of_its_key() -> None:
    a, b = keys.state_key("f", "a", (0, 0)), keys.state_key("f", "b", (0, 0))
    rows = [
        (1_000, pack_envelope(a, encode(state_msg("a", seq=1)))),
        (2_000, pack_envelope(a, encode(state_msg("a", seq=2)))),  # same length: XORed with row 0
        (2_400, pack_envelope(b, encode(state_msg("b", seq=1)))),  # another key: as is
        (3_000, pack_envelope(a, None)),  # another length: as is
        (3_600, pack_envelope(a, encode(state_msg("a", seq=3)))),  # XORed with row 1, its length
    ]
    data = pack_batch(1_000, rows)
    stored = msgpack.unpackb(data)
    assert stored["base"] == [-1, 0, -1, -1, 1] and stored["dt_us"] == [0, 1, 1, 2, 2]  # rounded down
    assert stored["envelopes"][1].count(0) > 0.9 * len(rows[1][1])  # what did not change: zeros
    assert unpack_batch(data) == [((t - 1_000) // 1000 * 1000, env) for t, env in rows]


def test_a_batch_spans_less_than_batch_ns_even_when_states_come_out_of_order(tmp_path: Path) -> None:
    path = tmp_path / "ooo.mcap"
    key, later = keys.state_key("f", "a", (0, 0)), keys.fleet_cmd_key("f", "target")
    rec = Recorder([McapSink(path, derived=False)])
    for t_s, k in ((0.5, key), (0.3, key), (1.49, key), (1.4900016, key), (1.4900017, later), (1.4900018, key)):
        rec.wire(t_s, k, b"\x80")
    rec.close()
    rf = open_recording(path)
    got = [(s.t_ns, s.family) for s in rf.samples()]
    # in time order; a batch's times to the microsecond, rounded down, so none passes the command after it
    assert got == [(300_000_000, "state"), (500_000_000, "state"), (1_490_000_000, "state"),
                   (1_490_001_000, "state"), (1_490_001_700, "cmd"), (1_490_001_800, "state")]  # fmt: skip
    assert [t for t, _f in got if t >= 1_400_000_000] == [s.t_ns for s in rf.samples(1_400_000_000)]  # none lost
    assert rf.topics["/swarm/state"] == 3  # [0.3, 0.5], [1.49, 1.4900016], [1.4900018]: each spans < 1 s


def test_envelope_key_reads_the_head_or_refuses() -> None:
    assert envelope_key(pack_envelope("swarm/f/state/0/0/a", b"x")) == "swarm/f/state/0/0/a"
    long_key = "swarm/f/state/0/0/" + "a" * 300  # a str16 header: read by msgpack
    assert envelope_key(pack_envelope(long_key, None)) == long_key
    for bad in (b"\x82\xa3key", pack_envelope("swarm/f/alive/a", b"")[:9], b"\x80", b""):
        with pytest.raises(ValueError):
            envelope_key(bad)


def test_chunks_are_compressed_at_our_zstd_level() -> None:
    import zstandard
    from mcap import writer as mcap_writer

    from swarm.recording.writer import ZSTD_LEVEL

    McapSink(io.BytesIO()).close()
    data = json.dumps([i * i % 1009 for i in range(20_000)]).encode()
    assert mcap_writer.zstandard.compress(data) == zstandard.compress(data, ZSTD_LEVEL) != zstandard.compress(data)


def test_a_bad_batch_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "bad-batch.mcap"
    key = "swarm/f/state/0/0/a"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/swarm/state", "msgpack", 0, {"family": "state", "batch_ns": "1000000000"})
        good = pack_batch(5, [(5, pack_envelope(key, b"xx"))])
        w.add_message(cid, log_time=5, data=good, publish_time=5)
        for rows in (
            {"dt_us": [0, 1], "base": [-1, -1], "envelopes": [b"junk", b"junk"]},  # no envelopes: 2 rows
            {"dt_us": [1, 2], "base": [-1], "envelopes": [b""]},  # lists of different lengths
            {"dt_us": [0, 1], "base": [-1, 5], "envelopes": [pack_envelope(key, b"x")] * 2},  # a base after it
        ):
            w.add_message(cid, log_time=9, data=msgpack.packb(rows), publish_time=9)
        for data in (b"\x01garbage", pack_envelope(key, b"x")):  # not a batch
            w.add_message(cid, log_time=9, data=data, publish_time=9)
        w.finish()
    rf = open_recording(path)
    assert [(s.t_ns, s.key, s.payload) for s in rf.samples()] == [(5, key, b"xx")]
    assert any("skipped 6 raw message(s)" in w for w in rf.warnings)


def test_unknown_channels_are_named_and_skipped(tmp_path: Path) -> None:
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/swarm/state", "msgpack", 0)
        other = w.register_channel("/camera/image", "raw", 0)
        key = "swarm/f/state/0/0/a"
        w.add_message(cid, log_time=1, data=pack_envelope(key, b"xx"), publish_time=1)
        w.add_message(cid, log_time=2, data=b"\x01garbage", publish_time=2)
        w.add_message(other, log_time=3, data=b"img", publish_time=3)
        w.finish()
    rf = open_recording(path)
    samples = list(rf.samples())
    assert [s.key for s in samples] == [key]
    assert any("/camera/image" in w for w in rf.warnings)
    assert any("not swarm wire envelopes" in w for w in rf.warnings)
    rec, _info = to_runlog(rf)  # b"xx" is no state: skipped, not raised
    assert rec.t == {} and any("refuse" in w for w in rf.warnings)


def test_file_without_swarm_channels_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_message(w.register_channel("/imu", "json", 0), log_time=1, data=b"{}", publish_time=1)
        w.finish()
    with pytest.raises(RecordingError, match="not a fleet recording"):
        open_recording(path)


def test_view_refuses_what_the_wire_refuses() -> None:
    view = FleetView()
    assert view.apply(keys.alive_key("f", "a"), b"") == "a joined"
    view.apply("swarm/f/state/0/0/a", b"\x80")
    assert view.refresh()[0].startswith("rejected swarm/f/state/0/0/a")
    assert view.apply(keys.fleet_cmd_key("f", "target"), b"\x81\xa1v\x02").startswith("rejected")
    assert view.rejected == 2 and view.states == {}
    for _ in range(2):  # a key is judged each time it comes, whatever the view keeps of the keys seen
        assert view.apply("swarm/f/state/x/0/a", b"\x80", "state").startswith("rejected swarm/f/state/x/0/a")
        assert view.apply("swarm/f/state/1/0/a", b"\x80", "state") is None and view.pending["a"][0].endswith("1/0/a")
    assert view.rejected == 4
    assert view.apply(keys.alive_key("f", "a"), None) == "a left"
    assert "drone/a" in view.gone


class _Live:
    """A sink that stores nothing and wants the 3D panel's topics, as a live server with a 3D panel does."""

    def wants(self, topic: str) -> bool:
        return topic in ("/tf", "/scene", "/log")

    def raw(self, topic: str, t_ns: int, data: bytes) -> None:
        raise AssertionError("no raw envelope is built for a sink that does not want it")

    def derived(self, topic: str, t_ns: int, msg: object) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_file_draws_on_the_grid_and_a_live_view_exactly() -> None:
    pos, quat = (1.23456789, -2.5, 0.987654321), (0.9, 0.1, 0.2, 0.3)
    payload = encode(state_msg("a", pos_m=pos, quat_wxyz=quat, ref_m=pos, target_m=(3.0001, 0.0, 1.0)))
    for sinks, grid in (
        ([McapSink(io.BytesIO())], True),
        ([_Live()], False),
        ([_Live(), McapSink(io.BytesIO())], True),
    ):
        rec = Recorder(sinks)
        rec.wire(0.0, keys.state_key("f", "a", (0, 0)), payload)
        d = rec.view.states["a"]
        sent = decode_state(payload)  # what crossed the wire
        if grid:  # a file's display grid: 1/256 m, quaternion components 1/1024
            assert all(
                v * 256 == round(v * 256) and abs(v - e) <= 1 / 512 for v, e in zip(d.pos_m, sent.pos_m, strict=True)
            )
            assert all(
                v * 1024 == round(v * 1024) and abs(v - e) <= 1 / 2048
                for v, e in zip(d.quat_wxyz, sent.quat_wxyz, strict=True)
            )
            assert d.target_m == (3.0, 0.0, 1.0)
        else:  # a live view draws exactly what crossed the wire
            assert (d.pos_m, d.quat_wxyz, d.target_m) == (sent.pos_m, sent.quat_wxyz, sent.target_m)
        rec.close()


def _scene_view(step: int) -> FleetView:
    """A view with every kind of entity, zero and -0.0 components (left out by protobuf), long link lists."""
    view = FleetView()
    ids = [f"d{i}" for i in range(12)]
    modes = [*MODE_COLOURS, "unknown-mode"]
    for i, aid in enumerate(ids):
        x = 0.0 if i == 0 else -0.0 if i == 1 else 1e4 * (i - 6) + 0.125 * step
        view.states[aid] = Drawn(
            aid, modes[(i + step) % len(modes)], tuple(ids[: i % 12]) + ("absent",), (x, 0.5 * i, 1.0 + i % 2 - 1.0),
            (1.0, 0.0, 0.0, 0.0), (x, -1.0, 0.0 if i % 3 else 2.0), None if i % 4 == 1 else (x, 0.0, 1.0 * step),
        )  # fmt: skip
    view.obstacles["c"] = CircleObstacleMsg(kind="circle", centre_m=(1.0, 0.0), radius_m=0.25 * (step + 1))
    view.obstacles["s"] = SegmentObstacleMsg(kind="segment", a_m=(0.0, 0.0), b_m=(3.0, -4.0), radius_m=0.1)
    view.gone.update({"drone/gone", "plan/gone", f"obstacle/o{step}"})
    return view


def test_scene_encoder_writes_the_sdk_bytes() -> None:
    enc = SceneEncoder()  # one encoder over several scenes: what it keeps must follow modes and obstacles
    for step, t_ns in enumerate((0, 1_000_000_000, 999_999_999, 1_765_000_000_123_456_789)):
        view, ref = _scene_view(step), _scene_view(step)
        assert enc.encode(view, t_ns) == scene_message(ref, t_ns).encode()
        assert view.gone == set() == ref.gone


def test_envelope_round_trip_and_fleet_rename() -> None:
    key = keys.agent_cmd_key("f", "a", "land")
    assert unpack_envelope(pack_envelope(key, b"\x01\x02")) == (key, b"\x01\x02")
    assert unpack_envelope(pack_envelope(key, None)) == (key, None)
    for k in (key, "k" * 31, "k" * 300, "k" * 70_000):  # every msgpack str and bin header, twice (kept heads)
        for payload in (None, b"", b"p" * 255, b"p" * 256, b"p" * 70_000, None, b"\x00"):
            assert pack_envelope(k, payload) == msgpack.packb({"key": k, "payload": payload})
    assert with_fleet(key, "g") == keys.agent_cmd_key("g", "a", "land")
    with pytest.raises(ValueError):
        unpack_envelope(encode_list())
    assert set(FAMILIES) == {"state", "alive", "cmd", "obstacle", "fence", "vehicle"}
    assert family_of(keys.vehicle_key("f", "a")) == "vehicle"


def encode_list() -> bytes:
    return msgpack.packb([1, 2])


def test_recorder_skips_keys_outside_the_families() -> None:
    rec = Recorder([McapSink(io.BytesIO())])
    rec.wire(0.0, "swarm/f/agent/a/stats", b"")
    rec.wire(0.0, "other/key", b"")
    assert rec.skipped == 2 and sum(rec.counts.values()) == 0
    rec.close()


def test_tap_sees_the_encoded_events(scn: Scenario) -> None:
    seen = []
    run_lockstep(scn.model_copy(update={"duration_s": 0.2}), tap=lambda t, k, p: seen.append((k, p)))
    obstacles = [p for k, p in seen if "/obstacle/" in k]
    assert obstacles == [encode(obstacle_msg(scn.events[0]))]
    assert [k for k, _p in seen if "/alive/" in k] == [keys.alive_key("rectest", a) for a in ("a0", "a1", "a2")]


def test_what_if_without_change_gives_back_the_recorded_path(recorded: tuple[Path, Recorder, object]) -> None:
    path, _rec, _res = recorded
    res = what_if(open_recording(path), "a1", [], None)
    assert [(t, m.pos_m, m.neighbours) for t, m in res.replayed] == [
        (pytest.approx(t, abs=1e-9), m.pos_m, m.neighbours) for t, m in res.recorded
    ]
    assert res.stats["max_path_gap_m"] == 0.0


def test_what_if_with_a_change_is_deterministic_and_written(
    recorded: tuple[Path, Recorder, object], tmp_path: Path
) -> None:
    path, _rec, _res = recorded
    a = what_if(open_recording(path), "a1", ["dd_ij_m=2.6"], tmp_path / "wi")
    b = what_if(open_recording(path), "a1", {"dd_ij_m": 2.6}, None)
    assert [m.pos_m for _t, m in a.replayed] == [m.pos_m for _t, m in b.replayed]
    assert a.stats["max_path_gap_m"] > 0.05  # the planner now keeps 2.6 m from its neighbours
    assert a.png.stat().st_size > 10_000
    rec, _info = to_runlog(open_recording(a.mcap))  # the new path next to the recorded one
    assert set(rec.agents) == {"a0", "a1", "a2", "a1-whatif"}
    assert rec.pos["a1-whatif"] == [m.pos_m for _t, m in a.replayed]


@pytest.mark.parametrize(
    ("agent", "sets", "match"),
    [
        ("zz", [], "no state of agent"),
        ("a1", ["dd_ij_m"], "expected PARAM=VALUE"),
        ("a1", ["warp=9"], "not a planner parameter"),
        ("a1", ["c_m=-1"], "c_m"),
    ],
)
def test_what_if_refuses_bad_requests(
    recorded: tuple[Path, Recorder, object], agent: str, sets: list[str], match: str
) -> None:
    with pytest.raises(WhatIfError, match=match):
        what_if(open_recording(recorded[0]), agent, sets, None)


def test_a_recorded_state_whose_payload_names_another_agent_than_its_key_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "forged.mcap"
    rec = Recorder([McapSink(path, derived=False)])
    rec.wire(0.1, keys.state_key("f", "a1", (0, 0)), encode(state_msg("a1", 1.0)))
    rec.wire(0.2, keys.state_key("f", "a1", (0, 0)), encode(state_msg("a2", 9.0)))  # a1's key, a2's name
    rec.close()
    rf = open_recording(path)
    run, _info = to_runlog(rf)
    assert "a2" not in run.t and run.pos["a1"] == [(1.0, 0.0, 1.0)]
    assert any("1 sample(s) the wire's decoders refuse were skipped" in w for w in rf.warnings), rf.warnings


@pytest.mark.parametrize("defence", ["on", "off"])
def test_a_recorded_state_that_names_another_agent_than_its_key_is_refused(tmp_path: Path, defence: str) -> None:
    """A state on a0's key whose payload says it is a1 at x = 9: the reader takes ids from keys and skips
    it, counted; with that check off (the reader's test switch) the forged a1 would show at x = 9."""
    path = tmp_path / "forged.mcap"
    rec = Recorder([McapSink(path)])
    rec.wire(0.0, keys.state_key("f", "a1", (0, 0)), encode(state_msg("a1", seq=0, x_m=1.0)))
    rec.wire(0.1, keys.state_key("f", "a0", (0, 0)), encode(state_msg("a1", seq=1, x_m=9.0)))  # forged
    rec.close()
    rf = open_recording(path)
    run, _info = to_runlog(rf, _trust_payload_id=defence == "off")
    xs = [p[0] for p in run.pos["a1"]]
    if defence == "on":
        assert xs == [1.0] and any("skipped" in w for w in rf.warnings), rf.warnings
    else:
        assert xs == [1.0, 9.0]
