"""Recording a live fleet, replaying over Zenoh, serving Foxglove: real processes and sessions on loopback."""

from __future__ import annotations

import json
import signal
import struct
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import msgpack
import pytest
import zenoh
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from websockets.sync.client import connect as ws_connect

from swarm.bus.zenoh_config import free_port
from swarm.recording import McapSink, Recorder, open_recording
from swarm.recording.live import LiveSink
from swarm.recording.scene import FleetView, scene_message, transforms_message
from swarm.recording.topics import unpack_batch, unpack_envelope
from swarm.run.process_groups import signal_group, spawn_group, stop_group
from swarm.testing import SwarmFleet, wait_until
from swarm.wire import keys
from swarm.wire.messages import CircleObstacleMsg, StateMsg, encode

pytestmark = [pytest.mark.integration]


def _state(aid: str, seq: int, x: float = 0.0, neighbours: tuple[str, ...] = ()) -> StateMsg:
    return StateMsg(
        id=aid, seq=seq, t_s=seq * 0.1, pos_m=(x, 0.0, 1.0), vel_mps=(0.0, 0.0, 0.0), quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        ref_m=(x, 0.0, 1.0), target_m=None, radius_m=0.0, mode="flying", neighbours=neighbours, cost=0.0,
        cmd_id=None, rejected=0, deadline_misses=0,
    )  # fmt: skip


def _record_cmd(fleet: SwarmFleet, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "swarm.cli", "record", "-o", str(out), "--fleet", fleet.fleet_name,
            "--connect", fleet.endpoints[0], *extra]  # fmt: skip


@pytest.mark.timeout(120)
def test_record_a_live_fleet_ctrl_c_and_kill_9(swarm_fleet: Callable[..., SwarmFleet], tmp_path: Path) -> None:
    swarm = swarm_fleet(n=2, positions=[(-1.0, 0.0), (1.0, 0.0)])
    clean, killed = tmp_path / "clean.mcap", tmp_path / "killed.mcap"
    # the clean one starts with SIGINT ignored, as from a non-interactive shell: Ctrl-C must still stop it
    ignoring = ["sh", "-c", 'trap "" INT; exec "$@"', "sh", *_record_cmd(swarm, clean)]
    procs = [swarm.spawn("clean", ignoring), swarm.spawn("killed", _record_cmd(swarm, killed))]
    try:
        log = swarm.tmp_dir / "clean.log"
        wait_until(lambda: "members   2" in log.read_text(), 30.0, "the recorder to see both members")
        fl = swarm.client
        fl.add_obstacle("post", CircleObstacleMsg(kind="circle", centre_m=(4.0, 4.0), radius_m=0.2))
        assert fl.set_target(0.0, 1.0, wait_s=5.0).ok
        wait_until(lambda: "commands    1" in log.read_text(), 10.0, "the recorder to see the target")
        # kill -9 once the killed recorder flushed a chunk with states (it flushes every second)
        wait_until(lambda: killed.stat().st_size > 2000, 20.0, "a flushed chunk in killed.mcap")
        signal_group(procs[1], signal.SIGKILL)
        procs[1].wait(timeout=10)
        assert stop_group(procs[0], 10.0, signal.SIGINT) is False  # stopped by Ctrl-C, not killed
        assert procs[0].returncode == 0, log.read_text()
    finally:
        for p in procs:
            stop_group(p, 5.0)

    with open(clean, "rb") as f:  # Ctrl-C: finished, indexed
        summary = make_reader(f).get_summary()
        counts = {
            ch.topic: summary.statistics.channel_message_counts.get(cid, 0) for cid, ch in summary.channels.items()
        }
    assert counts["/swarm/state"] >= 1 and counts["/swarm/cmd"] == 1 and counts["/swarm/obstacle"] == 1  # batches
    assert counts["/swarm/alive"] >= 2 and counts["/scene"] > 0 and counts["/tf"] > 0
    rf = open_recording(clean)
    assert rf.indexed and rf.metadata["fleet"] == swarm.fleet_name
    samples = list(rf.samples())
    assert sum(s.family == "state" for s in samples) > 10
    assert {keys.last_chunk(s.key) for s in samples if s.family == "alive"} == {"uav0", "uav1"}
    cmd = next(s for s in samples if s.family == "cmd")
    assert cmd.key == keys.fleet_cmd_key(swarm.fleet_name, "target") and msgpack.unpackb(cmd.payload)["x_m"] == 0.0

    n = 0
    with open(killed, "rb") as f:  # the mcap package reads the file a kill -9 left, up to its last flush
        try:
            for r in StreamReader(f).records:
                n += isinstance(r, Message)
        except EndOfFile:  # no footer: the process died before writing it
            pass
    assert n > 0
    rk = open_recording(killed)
    assert not rk.indexed and any(s.family == "state" for s in rk.samples())


def _file_with_bad_samples(path: Path, fleet: str) -> list[tuple[str, bytes]]:
    """A recording of two agents' states, with a payload the wire refuses in between; returns the good ones."""
    rec = Recorder([McapSink(path, metadata={"fleet": fleet})])
    good = []
    rec.wire(0.0, keys.alive_key(fleet, "a0"), b"")
    for i in range(10):
        for aid in ("a0", "a1"):
            key, payload = keys.state_key(fleet, aid, (0, 0)), encode(_state(aid, i, x=0.1 * i))
            rec.wire(i * 0.05, key, payload)
            good.append((key, payload))
        rec.wire(i * 0.05, keys.state_key(fleet, "a0", (0, 0)), b"\x81\xa1v\x07")  # v = 7: refused
    rec.wire(0.5, keys.alive_key(fleet, "a0"), None)
    rec.close()
    return good


@pytest.mark.timeout(60)
def test_replay_over_zenoh_seen_by_a_plain_subscriber(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    good = _file_with_bad_samples(path, "recd")
    port = free_port()
    cfg = {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    got: list[tuple[str, bytes]] = []
    tokens: list[tuple[str, str]] = []
    lock = threading.Lock()
    done = threading.Event()
    with zenoh.open(zenoh.Config.from_json5(json.dumps(cfg))) as s:

        def on_state(sample: zenoh.Sample) -> None:
            with lock:
                got.append((str(sample.key_expr), sample.payload.to_bytes()))

        def on_token(sample: zenoh.Sample) -> None:
            with lock:
                tokens.append((str(sample.key_expr), str(sample.kind)))
                if sample.kind == zenoh.SampleKind.DELETE:
                    done.set()

        s.declare_subscriber("swarm/recd-replay/**", on_state)
        s.declare_subscriber("swarm/recd/**", lambda _s: pytest.fail("the replay fed the recorded fleet"))
        s.liveliness().declare_subscriber("swarm/recd-replay/alive/*", on_token)
        cmd = [sys.executable, "-m", "swarm.cli", "replay", str(path), "--zenoh", "--rate", "2",
               "--connect", f"tcp/127.0.0.1:{port}"]  # fmt: skip
        proc = spawn_group(cmd, tmp_path / "replay.log")
        try:
            assert proc.wait(timeout=40) == 0, (tmp_path / "replay.log").read_text()
        finally:
            stop_group(proc, 5.0)
        wait_until(lambda: done.is_set() and len(got) >= len(good), 10.0, "every good state and the token's end")
    want = [(k.replace("swarm/recd/", "swarm/recd-replay/"), p) for k, p in good]
    assert got == want  # the refused payloads were not put, the others byte for byte, in order
    assert tokens == [
        ("swarm/recd-replay/alive/a0", "SampleKind.PUT"),
        ("swarm/recd-replay/alive/a0", "SampleKind.DELETE"),
    ]
    assert "10 refused and skipped" in (tmp_path / "replay.log").read_text()


class _Sent:
    """Takes what a Recorder hands the live server, on the topics the server wants: what it must send."""

    def __init__(self, live: LiveSink) -> None:
        self.live = live
        self.got: dict[str, list[tuple[int, bytes]]] = {}

    def wants(self, topic: str) -> bool:
        return self.live.wants(topic)

    def raw(self, topic: str, t_ns: int, data: bytes) -> None:
        self.got.setdefault(topic, []).append((t_ns, data))

    def derived(self, topic: str, t_ns: int, msg: object) -> None:
        self.got.setdefault(topic, []).append((t_ns, msg if isinstance(msg, bytes) else msg.encode()))  # type: ignore[attr-defined]

    def close(self) -> None:
        pass


@pytest.mark.timeout(60)
def test_live_foxglove_client_subscribes_and_decodes_a_scene() -> None:
    live = LiveSink("test", port=0)
    sent = _Sent(live)
    rec = Recorder([live, sent])  # nothing stores: the live rates, /tf at 5 Hz and /scene at 2.5 Hz
    topics = {1: "/tf", 2: "/scene", 3: "/swarm/state"}
    expected: dict[str, dict[int, bytes]] = {"/tf": {}, "/scene": {}}  # drawn here from a view of our own
    try:
        assert not live.wants("/scene")
        rec.wire(0.0, keys.state_key("lv", "a0", (0, 0)), encode(_state("a0", 0)))
        assert rec.derive_count == 0  # nobody subscribed: nothing derived
        with ws_connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            channels: dict[str, dict[str, object]] = {}
            while not set(topics.values()) <= channels.keys():
                msg = json.loads(ws.recv(timeout=10))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            for topic, schema in (("/tf", "foxglove.FrameTransforms"), ("/scene", "foxglove.SceneUpdate")):
                assert (channels[topic]["encoding"], channels[topic]["schemaName"]) == ("protobuf", schema)
            subs = [{"id": sid, "channelId": channels[topic]["id"]} for sid, topic in topics.items()]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            wait_until(lambda: all(live.wants(t) for t in topics.values()), 10.0, "the server to see the subscriptions")
            view = FleetView()
            build = {"/tf": transforms_message, "/scene": scene_message}
            for i in range(1, 13):
                for aid, x in (("a0", 0.1 * i), ("a1", 1.0 - 0.05 * i)):
                    key = keys.state_key("lv", aid, (0, 0))
                    payload = encode(_state(aid, i, x=x, neighbours=("a0", "a1")))
                    before = {t: len(sent.got.get(t, [])) for t in build}
                    rec.wire(i * 0.1, key, payload)
                    view.apply(key, payload)
                    new = [t for t in build if len(sent.got.get(t, [])) > before[t]]
                    if new:
                        view.refresh(grid=False)
                    for t in new:  # what the SDK encodes of the same view at the same instant
                        t_ns = sent.got[t][-1][0]
                        expected[t][t_ns] = build[t](view, t_ns).encode()  # type: ignore[operator]
            want = sum(len(sent.got.get(t, [])) for t in topics.values())
            frames: dict[str, list[tuple[int, bytes]]] = {t: [] for t in topics.values()}
            while sum(map(len, frames.values())) < want:
                frame = ws.recv(timeout=10)
                if isinstance(frame, bytes):
                    op, sub, log_time = struct.unpack_from("<BIQ", frame)
                    assert op == 0x01
                    frames[topics[sub]].append((log_time, frame[13:]))
    finally:
        rec.close()
    tenth = 100_000_000
    assert [t for t, _ in frames["/tf"]] == [k * 2 * tenth for k in range(1, 7)]  # 5 Hz: 0.2 s ... 1.2 s
    assert [t for t, _ in frames["/scene"]] == [k * 4 * tenth for k in range(1, 4)]  # 2.5 Hz, each with a /tf
    for topic in ("/tf", "/scene"):  # the bytes the SDK encodes for the same view (/scene comes from pb)
        assert frames[topic] == sent.got[topic] == sorted(expected[topic].items())
    assert [unpack_envelope(d) for _t, d in frames["/swarm/state"]] == [
        (keys.state_key("lv", aid, (0, 0)), encode(_state(aid, i, x=x, neighbours=("a0", "a1"))))
        for i in range(1, 13)
        for aid, x in (("a0", 0.1 * i), ("a1", 1.0 - 0.05 * i))
    ]


def test_envelopes_of_the_replay_file_are_wire_payloads(tmp_path: Path) -> None:
    good = _file_with_bad_samples(tmp_path / "x.mcap", "recd")
    with open(tmp_path / "x.mcap", "rb") as f:
        raw = [
            unpack_envelope(env)
            for _s, ch, m in make_reader(f).iter_messages()
            if ch.topic == "/swarm/state"
            for _dt, env in unpack_batch(m.data)
        ]
    bad = b"\x81\xa1v\x07"
    assert sorted(r for r in raw if r[1] != bad) == sorted(good)  # the mcap package alone finds every one
    in_order = [(s.key, s.payload) for s in open_recording(tmp_path / "x.mcap").samples() if s.family == "state"]
    assert [r for r in in_order if r[1] != bad] == good  # and the reader gives them in the order they came


@pytest.mark.timeout(60)
def test_replay_to_foxglove_plays_pauses_and_seeks(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from foxglove.websocket import PlaybackCommand

    from swarm.recording import replay

    path = tmp_path / "r.mcap"
    good = _file_with_bad_samples(path, "recd")
    rf = open_recording(path)
    window = replay.Window.of(rf, None, None)
    playback = replay.Playback(window, rate=4.0)
    live = LiveSink("replay-test", port=0, **replay.foxglove_playback_options(window, playback))
    good_times = [s.t_ns for s in rf.samples() if s.family == "state" and replay.checked(s)]
    stop = threading.Event()
    result: list[replay.ReplayStats] = []
    player = threading.Thread(target=lambda: result.append(replay.to_foxglove(rf, live, window, playback, stop=stop)))
    times: list[int] = []
    try:
        playback.playing = False  # paused until the client is subscribed (what lies at the start goes at once)
        player.start()
        with ws_connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            channels: dict[str, int] = {}
            while "/swarm/state" not in channels:
                raw = ws.recv(timeout=10)
                msg = {} if isinstance(raw, bytes) else json.loads(raw)  # binary: the server's time
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
            ws.send(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/swarm/state"]}]})
            )
            wait_until(lambda: live.wants("/swarm/state"), 10.0, "the subscription")
            play = SimpleNamespace(
                playback_command=PlaybackCommand.Play, playback_speed=4.0, seek_time=None, request_id="1"
            )
            playback.on_playback_control_request(play)

            def frames_until(done: Callable[[], bool]) -> None:
                while not done():
                    frame = ws.recv(timeout=10)
                    if isinstance(frame, bytes) and frame[0] == 1:
                        times.append(struct.unpack_from("<Q", frame, 5)[0])

            last = good_times[-1]
            frames_until(lambda: times.count(last) == 2)  # played to the end
            n_first = len(times)
            seek = SimpleNamespace(
                playback_command=PlaybackCommand.Play, playback_speed=4.0, seek_time=0, request_id="2"
            )
            playback.on_playback_control_request(seek)  # back to the start
            frames_until(lambda: len(times) >= n_first + 4)
    finally:
        stop.set()
        player.join(10)
        live.close()
    first = times[:n_first]
    assert first == sorted(first) and set(first) <= set(good_times) and n_first >= len(good) - 4
    assert times[n_first : n_first + 4] == good_times[:4]  # the seek went back to the first states
    assert result and result[0].skipped >= 10  # the refused payloads were never served
