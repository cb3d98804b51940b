"""Recorder cost: CPU per state, bytes per state on disk, and what a live Foxglove subscriber adds.

A synthetic fleet of N agents publishing at 10 Hz (smooth circles, states with 4 neighbours each,
encoded as the agents encode them) is fed to `swarm.recording.Recorder` as fast as it takes it, so
the CPU figure is the recorder's own work per state (envelope, batches, MCAP chunking and zstd, the
derived /tf at 5 Hz and /scene at 2 Hz), without Zenoh. As a live fleet's, each agent publishes on
its own phase of the 0.1 s period, its wake-up a little late (0.3 ms on average) and its state
delivered 0.2-0.6 ms later, so the states arrive in an order and at times that vary; `t_s` is Unix
time; the file is flushed every second of log time, as `swarm record` flushes it. Bytes per state =
file size / states. Side by side on the same stream: the raw channels alone, one message per state,
the states encoded with float64 kinematics, other file settings. The live rows serve the stream
through a `LiveSink` (the live rates: /tf 5 Hz, /scene 2.5 Hz) to a WebSocket client of another
process, unsubscribed, subscribed to the 3D and Log panels' channels, and to every channel, and
report the time per 0.1 s tick spent in the serving process (medians over the repeats, interleaved).

    python benchmarks/bench_record.py [--out FILE]   # table + benchmarks/results/bench_record.json
    python benchmarks/bench_record.py --quick        # 100 agents, 2 s streams, one repeat (JSON: "quick": true)
"""

from __future__ import annotations

import argparse
import io
import json
import math
import random
import select
import statistics
import subprocess
import sys
import time
from typing import Any

import msgpack
from harness import add_out_option, add_quick_option, run_meta, write_json

from swarm.recording import McapSink, Recorder
from swarm.recording import writer as recording_writer
from swarm.recording.live import LiveSink
from swarm.wire import keys
from swarm.wire.messages import StateMsg, encode

RATE_HZ = 10.0
THREE_D = ("/tf", "/scene", "/log")  # what Foxglove's 3D and Log panels subscribe to
FLEET = "bench"


EPOCH_S = 1_781_600_000.0  # the streams' Unix time at t = 0


def fleet_stream(n: int, duration_s: float, *, float64: bool = False, seed: int = 1) -> list[tuple[float, str, bytes]]:
    """(arrival t_s, key, payload) of n agents at 10 Hz, in arrival order: each on its own circle, ids a0..a<n-1>.

    `float64`: the kinematics packed as float64 at full precision, as a plain msgpack map of the model.
    """
    rnd = random.Random(seed)
    out = []
    ids = [f"a{i}" for i in range(n)]
    side = math.ceil(math.sqrt(n))
    phase = [rnd.random() / RATE_HZ for _ in ids]  # each agent's own phase of the period
    for k in range(round(duration_s * RATE_HZ)):
        for i, aid in enumerate(ids):
            t = k / RATE_HZ + phase[i] + rnd.expovariate(1 / 0.0003)  # its wake-up, a little late
            cx, cy = 2.0 * (i % side), 2.0 * (i // side)
            w, ph = 0.3 + 0.01 * (i % 7), 0.37 * i
            x, y = cx + 0.8 * math.cos(w * t + ph), cy + 0.8 * math.sin(w * t + ph)
            vx, vy = -0.8 * w * math.sin(w * t + ph), 0.8 * w * math.cos(w * t + ph)
            z = 1.0 + 0.01 * math.sin(3.1 * t + i)
            yaw = w * t + ph
            msg = StateMsg(
                id=aid, seq=k, t_s=EPOCH_S + t, pos_m=(x, y, z), vel_mps=(vx, vy, 0.031 * math.cos(3.1 * t + i)),
                quat_wxyz=(math.cos(yaw / 2), 0.001 * math.sin(t), 0.001 * math.cos(t), math.sin(yaw / 2)),
                ref_m=(x + 0.1 * vx, y + 0.1 * vy, 1.0), target_m=(cx, cy, 1.0), radius_m=0.8, mode="flying",
                neighbours=tuple(ids[(i + d) % n] for d in (1, 2, 3, 4) if n > d), cost=0.5 + 0.1 * math.sin(t + i),
                cmd_id="a1b2c3d4e5f60718", rejected=0, deadline_misses=0,
            )  # fmt: skip
            payload = msgpack.packb(msg.model_dump()) if float64 else encode(msg)
            delivered = t + 0.0002 + rnd.expovariate(1 / 0.0002)
            out.append((delivered, keys.state_key(FLEET, aid, keys.cell_of(x, y, 3.0)), payload))
    out.sort(key=lambda r: r[0])
    return out


def record_once(
    stream: list[tuple[float, str, bytes]],
    n: int,
    derived: bool,
    sink_kw: dict[str, Any] | None = None,
    rec_kw: dict[str, Any] | None = None,
    zstd_level: int | None = None,
    flush_every_s: float | None = 1.0,
) -> dict[str, float]:
    """One recording of `stream` to memory, flushed every `flush_every_s` of log time (None: never).

    `zstd_level`: compress the chunks at that level instead of `swarm.recording.writer.ZSTD_LEVEL`.
    """
    buf = io.BytesIO()
    default_level = recording_writer.ZSTD_LEVEL
    if zstd_level is not None:
        recording_writer.ZSTD_LEVEL = zstd_level
    try:
        sink = McapSink(buf, derived=derived, **(sink_kw or {}))
        rec = Recorder([sink], **(rec_kw or {}))
        for a in range(n):
            rec.wire(0.0, keys.alive_key(FLEET, f"a{a}"), b"")
        next_flush = math.inf if flush_every_s is None else flush_every_s
        c0, w0 = time.process_time(), time.perf_counter()
        for t, key, payload in stream:
            if t >= next_flush:
                sink.flush()
                next_flush += flush_every_s  # type: ignore[operator]
            rec.wire(t, key, payload)
        rec.close()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    finally:
        recording_writer.ZSTD_LEVEL = default_level
    states = len(stream)
    return {
        "cpu_us_per_state": cpu / states * 1e6,
        "wall_us_per_state": wall / states * 1e6,
        "bytes_per_state": len(buf.getvalue()) / states,
    }


# Other file settings, measured at 100 agents against the defaults in the same run:
# name -> (McapSink arguments, Recorder arguments, zstd level, flush every s of log time)
FILE_SETTINGS: dict[str, tuple[dict[str, Any], dict[str, Any], int | None, float | None]] = {
    "defaults": ({}, {}, None, 1.0),
    "one_message_per_state": ({"state_batch_s": 0.0}, {}, None, 1.0),
    "never_flushed": ({}, {}, None, None),
    "tf_10hz": ({}, {"tf_period_s": 0.1}, None, 1.0),
    "chunks_4mib": ({"chunk_size_b": 4 << 20}, {}, None, 1.0),
    "zstd_level_3": ({}, {}, 3, 1.0),  # zstandard's default, the mcap writer's own
}


def client(url: str, topics: str) -> None:
    """A Foxglove WebSocket client of its own process: subscribes to `topics` ("all" or "3d"), counts frames.

    Prints the count so far every 0.2 s while it grows, and the final count when the server stops.
    """
    from websockets.sync.client import connect

    frames, shown = 0, 0
    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
        try:
            while True:
                try:
                    msg = ws.recv(timeout=0.2)
                except TimeoutError:
                    if frames != shown:
                        print(frames, flush=True)
                        shown = frames
                    continue
                if isinstance(msg, bytes):
                    frames += 1
                    continue
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    wanted = [c for c in m["channels"] if topics == "all" or c["topic"] in THREE_D]
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in wanted]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        except Exception:  # the server stopped: done
            pass
    print(frames, flush=True)


def _drained(proc: subprocess.Popen[str], quiet_s: float = 1.0, timeout_s: float = 30.0) -> None:
    """Wait until the client's frame count has not grown for `quiet_s` (it received what was sent)."""
    assert proc.stdout is not None
    deadline, last = time.monotonic() + timeout_s, time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last < quiet_s:
        ready, _, _ = select.select([proc.stdout], [], [], 0.1)
        if ready and proc.stdout.readline():
            last = time.monotonic()


def live_once(
    stream: list[tuple[float, str, bytes]], n: int, subscriber: str | None, quiet_s: float = 1.0
) -> dict[str, float]:
    """Time per 0.1 s tick (n states + the derived messages) in a process serving Foxglove.

    The subscriber is another process, as the Foxglove app would be: its own CPU is not counted.
    """
    live = LiveSink("bench", port=0)
    rec = Recorder([live])
    proc = None
    if subscriber:
        cmd = [sys.executable, __file__, "--client", f"ws://127.0.0.1:{live.port}", "--topics", subscriber]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, start_new_session=True)
        deadline = time.monotonic() + 60.0
        while not (live.wants("/scene") and live.wants("/tf") and (subscriber == "3d" or live.wants("/swarm/state"))):
            if time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError("the WebSocket client did not subscribe")
            time.sleep(0.01)
    ticks: list[float] = []
    c0 = time.process_time()
    for k in range(0, len(stream), n):
        t0 = time.perf_counter()
        for t, key, payload in stream[k : k + n]:
            rec.wire(t, key, payload)
        ticks.append(time.perf_counter() - t0)
    if proc is not None:
        _drained(proc, quiet_s)  # the server sends what it queued (counted in `cpu`); stop once the client has it
    cpu = time.process_time() - c0
    rec.close()
    frames = 0
    if proc is not None:
        out, _ = proc.communicate(timeout=20)
        frames = int(out.split()[-1]) if out.split() else 0
    p90 = sorted(ticks)[int(0.9 * len(ticks))]
    return {
        "ms_per_tick_median": statistics.median(ticks) * 1e3,
        "ms_per_tick_mean": statistics.fmean(ticks) * 1e3,
        "ms_per_tick_p90": p90 * 1e3,
        "cpu_ms_per_tick": cpu / len(ticks) * 1e3,
        "frames_received": frames,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_quick_option(ap, "100 agents only, 2 s streams instead of 60 s, one repeat")
    ap.add_argument("--repeats", type=int, default=3)
    add_out_option(ap, "bench_record")
    ap.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)  # the live row's subscriber process
    ap.add_argument("--topics", default="all", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client(args.client, args.topics)
        return
    duration = 2.0 if args.quick else 60.0
    if args.quick:
        args.repeats = 1
    live_s = min(10.0, duration)  # the live rows serve the stream's first seconds
    quiet_s = 0.5 if args.quick else 1.0  # a live client has all it will get once its count stops for this
    rows = []
    for n in (100,) if args.quick else (10, 100):
        stream = fleet_stream(n, duration)
        row: dict[str, object] = {"agents": n, "rate_hz": RATE_HZ, "states": len(stream)}
        for derived in (True, False):
            runs = [record_once(stream, n, derived) for _ in range(args.repeats)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            tag = "file" if derived else "file_raw_only"
            row[f"{tag}_cpu_us_per_state"] = round(med["cpu_us_per_state"], 2)
            row[f"{tag}_bytes_per_state"] = round(med["bytes_per_state"], 1)
            row[f"{tag}_cpu_fraction_of_one_core"] = round(med["cpu_us_per_state"] * 1e-6 * n * RATE_HZ, 4)
        stream64 = fleet_stream(n, duration, float64=True)  # the same states, float64 kinematics
        row["payload_bytes_per_state"] = round(statistics.fmean(len(p) for _t, _k, p in stream), 1)
        row["float64_payload_bytes_per_state"] = round(statistics.fmean(len(p) for _t, _k, p in stream64), 1)
        row["float64_file_bytes_per_state"] = round(record_once(stream64, n, True)["bytes_per_state"], 1)
        row["float64_one_message_per_state_10hz_tf_bytes_per_state"] = round(
            record_once(stream64, n, True, {"state_batch_s": 0.0}, {"tf_period_s": 0.1})["bytes_per_state"], 1
        )
        if n == 100:  # one run each, one after the other
            for name, (sink_kw, rec_kw, level, flush_s) in FILE_SETTINGS.items():
                r = record_once(stream, n, True, sink_kw, rec_kw, level, flush_s)
                row[f"file_setting_{name}_bytes_per_state"] = round(r["bytes_per_state"], 1)
                row[f"file_setting_{name}_cpu_us_per_state"] = round(r["cpu_us_per_state"], 1)
        subs = (None, "3d", "all")
        live_runs: dict[str | None, list[dict[str, float]]] = {sub: [] for sub in subs}
        for _ in range(args.repeats):  # interleaved, so that the machine's load falls on each alike
            for sub in subs:
                live_runs[sub].append(live_once(stream[: round(live_s * RATE_HZ) * n], n, sub, quiet_s))
        for sub in subs:
            lv = {k: statistics.median(r[k] for r in live_runs[sub]) for k in live_runs[sub][0]}
            tag = {None: "live_no_subscriber", "3d": "live_3d_panel", "all": "live_subscribed"}[sub]
            row[f"{tag}_ms_per_tick"] = round(lv["ms_per_tick_median"], 3)
            row[f"{tag}_ms_per_tick_mean"] = round(lv["ms_per_tick_mean"], 3)
            row[f"{tag}_ms_per_tick_p90"] = round(lv["ms_per_tick_p90"], 3)
            row[f"{tag}_cpu_ms_per_tick"] = round(lv["cpu_ms_per_tick"], 3)
            if sub:
                row[f"{tag}_frames_received"] = round(lv["frames_received"])
        rows.append(row)
        print(
            f"N = {n:3d}: file {row['file_cpu_us_per_state']:6.1f} us/state = "
            f"{100 * row['file_cpu_fraction_of_one_core']:5.2f} % of a core at 10 Hz, "
            f"{row['file_bytes_per_state']:5.1f} B/state (raw only: {row['file_raw_only_bytes_per_state']:5.1f} B, "
            f"{100 * row['file_raw_only_cpu_fraction_of_one_core']:5.2f} %; float64 kinematics: "
            f"{row['float64_file_bytes_per_state']:5.1f} B); live per 0.1 s tick: "
            f"{row['live_no_subscriber_ms_per_tick']:.3f} ms unwatched, "
            f"{row['live_3d_panel_ms_per_tick']:.3f} ms with the 3D panel "
            f"(CPU {row['live_3d_panel_cpu_ms_per_tick']:.3f}), {row['live_subscribed_ms_per_tick']:.3f} ms "
            f"with every channel (CPU {row['live_subscribed_cpu_ms_per_tick']:.3f})"
        )
    res = {"meta": run_meta(), "quick": args.quick, "duration_s": duration, "repeats": args.repeats, "rows": rows}
    print(f"wrote {write_json(args.out, res, indent=2)}")


if __name__ == "__main__":
    main()
