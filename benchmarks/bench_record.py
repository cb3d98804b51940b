"""Recorder cost: CPU per state, bytes per state on disk, and what a live Foxglove subscriber adds.

A synthetic fleet of N agents publishing at 10 Hz (smooth circles, full float64 states with 4
neighbours each, as the agents put them) is fed to `swarm.recording.Recorder` as fast as it takes
it, so the CPU figure is the recorder's own work per state (envelope, MCAP chunking and zstd, the
derived /tf at 10 Hz and /scene at 2 Hz), without Zenoh. Bytes per state = file size / states. The
live rows serve the same stream through a `LiveSink` (the live rates: /tf 5 Hz, /scene 2.5 Hz) to a
WebSocket client of another process, unsubscribed, subscribed to the 3D and Log panels' channels,
and to every channel, and report the time per 0.1 s tick spent in the serving process (medians
over the repeats, interleaved).

    python benchmarks/bench_record.py            # table + benchmarks/results/bench_record.json
    python benchmarks/bench_record.py --quick    # shorter streams
"""

from __future__ import annotations

import argparse
import io
import json
import lzma
import math
import select
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import zstandard
from mcap import writer as mcap_writer

from swarm import keys
from swarm.messages import StateMsg, encode
from swarm.recording import McapSink, Recorder
from swarm.recording.live import LiveSink

RATE_HZ = 10.0
THREE_D = ("/tf", "/scene", "/log")  # what Foxglove's 3D and Log panels subscribe to
FLEET = "bench"


def fleet_stream(n: int, duration_s: float) -> list[tuple[float, str, bytes]]:
    """(t_s, key, payload) of n agents at 10 Hz: each on its own circle, ids a0..a<n-1>."""
    out = []
    ids = [f"a{i}" for i in range(n)]
    side = math.ceil(math.sqrt(n))
    for k in range(round(duration_s * RATE_HZ)):
        t = k / RATE_HZ
        for i, aid in enumerate(ids):
            cx, cy = 2.0 * (i % side), 2.0 * (i // side)
            w, ph = 0.3 + 0.01 * (i % 7), 0.37 * i
            x, y = cx + 0.8 * math.cos(w * t + ph), cy + 0.8 * math.sin(w * t + ph)
            vx, vy = -0.8 * w * math.sin(w * t + ph), 0.8 * w * math.cos(w * t + ph)
            z = 1.0 + 0.01 * math.sin(3.1 * t + i)
            yaw = w * t + ph
            msg = StateMsg(
                id=aid, seq=k, t_s=t, pos_m=(x, y, z), vel_mps=(vx, vy, 0.031 * math.cos(3.1 * t + i)),
                quat_wxyz=(math.cos(yaw / 2), 0.001 * math.sin(t), 0.001 * math.cos(t), math.sin(yaw / 2)),
                ref_m=(x + 0.1 * vx, y + 0.1 * vy, 1.0), target_m=(cx, cy, 1.0), radius_m=0.8, mode="flying",
                neighbours=tuple(ids[(i + d) % n] for d in (1, 2, 3, 4) if n > d), cost=0.5 + 0.1 * math.sin(t + i),
                cmd_id="a1b2c3d4e5f60718", rejected=0, deadline_misses=0,
            )  # fmt: skip
            out.append((t, keys.state_key(FLEET, aid, keys.cell_of(x, y, 3.0)), encode(msg)))
    return out


def record_once(
    stream: list[tuple[float, str, bytes]],
    n: int,
    derived: bool,
    sink_kw: dict[str, Any] | None = None,
    rec_kw: dict[str, Any] | None = None,
    zstd_level: int | None = None,
) -> dict[str, float]:
    """One recording of `stream` to memory. `zstd_level`: compress the chunks at that level instead of
    the `mcap` writer's (zstandard's default, 3), by replacing its compress function for this run."""
    buf = io.BytesIO()
    default_compress = mcap_writer.zstandard.compress
    if zstd_level is not None:
        mcap_writer.zstandard.compress = zstandard.ZstdCompressor(level=zstd_level).compress
    try:
        rec = Recorder([McapSink(buf, derived=derived, **(sink_kw or {}))], **(rec_kw or {}))
        for a in range(n):
            rec.wire(0.0, keys.alive_key(FLEET, f"a{a}"), b"")
        c0, w0 = time.process_time(), time.perf_counter()
        for t, key, payload in stream:
            rec.wire(t, key, payload)
        rec.close()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    finally:
        mcap_writer.zstandard.compress = default_compress
    states = len(stream)
    return {
        "cpu_us_per_state": cpu / states * 1e6,
        "wall_us_per_state": wall / states * 1e6,
        "bytes_per_state": len(buf.getvalue()) / states,
    }


# Other file settings, measured at 100 agents against the defaults in the same run:
# name -> (McapSink arguments, Recorder arguments, zstd level)
FILE_SETTINGS: dict[str, tuple[dict[str, Any], dict[str, Any], int | None]] = {
    "defaults": ({}, {}, None),
    "chunks_4mib": ({"chunk_size_b": 4 << 20}, {}, None),
    "chunks_256kib": ({"chunk_size_b": 256 << 10}, {}, None),
    "zstd_level_9": ({}, {}, 9),
    "zstd_level_19": ({}, {}, 19),
    "tf_5hz": ({}, {"tf_period_s": 0.2}, None),
    "tf_5hz_scene_1hz": ({}, {"tf_period_s": 0.2, "scene_period_s": 1.0}, None),
}


def floats_floor(stream: list[tuple[float, str, bytes]]) -> float:
    """Bytes per state of the states' float fields alone (float64) through xz -9: about the least any
    lossless compressor without a model of the flight reaches for the raw channel."""
    fields = ("pos_m", "vel_mps", "quat_wxyz", "ref_m", "target_m")
    out = bytearray()
    for _t, _key, payload in stream:
        d = msgpack.unpackb(payload)
        vals = [d["t_s"], d["radius_m"], d["cost"], *(v for f in fields for v in (d[f] or ()))]
        out += struct.pack(f"<{len(vals)}d", *vals)
    return len(lzma.compress(bytes(out), preset=9)) / len(stream)


KINEMATIC = ("pos_m", "vel_mps", "quat_wxyz", "ref_m", "target_m", "radius_m", "cost")  # NOT t_s


def as_float32_payload(payload: bytes) -> bytes:
    """WHAT-IF re-encoding (not a wire format): the state's map with its kinematic floats as msgpack
    float32 and every other field (t_s among them) packed as the wire packs it."""
    d = msgpack.unpackb(payload)
    out = bytearray()
    n = len(d)
    out += bytes((0x80 | n,)) if n < 16 else b"\xde" + n.to_bytes(2, "big")
    for k, v in d.items():
        out += msgpack.packb(k)
        out += msgpack.packb(v, use_single_float=k in KINEMATIC)
    return bytes(out)


def float32_what_if(stream: list[tuple[float, str, bytes]], n: int) -> float:
    """WHAT-IF: bytes per state of the raw channel alone (same chunks, zstd, indexes) if the kinematic
    floats crossed the wire as IEEE single precision. A figure for a wire decision, not what is written."""
    stream32 = [(t, key, as_float32_payload(p)) for t, key, p in stream]
    return record_once(stream32, n, derived=False)["bytes_per_state"]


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


def live_once(stream: list[tuple[float, str, bytes]], n: int, subscriber: str | None) -> dict[str, float]:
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
        _drained(proc)  # the server sends what it queued (counted in `cpu`); stop it once the client has it all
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
    ap.add_argument("--quick", action="store_true", help="20 s streams instead of 60 s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)  # the live row's subscriber process
    ap.add_argument("--topics", default="all", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client(args.client, args.topics)
        return
    duration = 20.0 if args.quick else 60.0
    rows = []
    for n in (10, 100):
        stream = fleet_stream(n, duration)
        row: dict[str, object] = {"agents": n, "rate_hz": RATE_HZ, "states": len(stream)}
        for derived in (True, False):
            runs = [record_once(stream, n, derived) for _ in range(args.repeats)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            tag = "file" if derived else "file_raw_only"
            row[f"{tag}_cpu_us_per_state"] = round(med["cpu_us_per_state"], 2)
            row[f"{tag}_bytes_per_state"] = round(med["bytes_per_state"], 1)
            row[f"{tag}_cpu_fraction_of_one_core"] = round(med["cpu_us_per_state"] * 1e-6 * n * RATE_HZ, 4)
        row["file_floats_xz_floor_bytes_per_state"] = round(floats_floor(stream), 1)
        row["what_if_file_raw_only_float32_bytes_per_state"] = round(float32_what_if(stream, n), 1)
        if n == 100:  # one run each, one after the other
            for name, (sink_kw, rec_kw, level) in FILE_SETTINGS.items():
                r = record_once(stream, n, True, sink_kw, rec_kw, level)
                row[f"file_setting_{name}_bytes_per_state"] = round(r["bytes_per_state"], 1)
                row[f"file_setting_{name}_cpu_us_per_state"] = round(r["cpu_us_per_state"], 1)
        subs = (None, "3d", "all")
        live_runs: dict[str | None, list[dict[str, float]]] = {sub: [] for sub in subs}
        for _ in range(args.repeats):  # interleaved, so that the machine's load falls on each alike
            for sub in subs:
                live_runs[sub].append(live_once(stream[: round(10 * RATE_HZ) * n], n, sub))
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
            f"{100 * row['file_raw_only_cpu_fraction_of_one_core']:5.2f} %; what-if float32 kinematics: "
            f"{row['what_if_file_raw_only_float32_bytes_per_state']:5.1f} B); live per 0.1 s tick: "
            f"{row['live_no_subscriber_ms_per_tick']:.3f} ms unwatched, "
            f"{row['live_3d_panel_ms_per_tick']:.3f} ms with the 3D panel "
            f"(CPU {row['live_3d_panel_cpu_ms_per_tick']:.3f}), {row['live_subscribed_ms_per_tick']:.3f} ms "
            f"with every channel (CPU {row['live_subscribed_cpu_ms_per_tick']:.3f})"
        )
    out = Path(__file__).resolve().parent / "results" / "bench_record.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"duration_s": duration, "repeats": args.repeats, "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
