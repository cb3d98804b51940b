"""Write a fleet's wire samples to MCAP and/or a live Foxglove server, with derived scene channels.

    rec = Recorder([McapSink("run.mcap", metadata={"fleet": "demo"})])
    rec.wire(t_s, key, payload)        # every sample seen on the wire, in time order
    rec.close()                        # an indexed, finished file

Raw channels (one per key family) keep the Zenoh key and the exact payload; the derived channels
(`/tf`, `/scene`, `/log`) are built at most once per their period of log time (a file's, or a
live view's when nothing stores: see `Recorder`), and only when a sink wants them (a file always
does; a live server only while a client subscribes). `/scene` is encoded by `pb.SceneEncoder`.
Log times are ``t0_ns + t_s * 1e9``: with simulated time and t0_ns = 0, the same run gives the
same bytes.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from pathlib import Path
from typing import IO, Any, Protocol

import zstandard
from foxglove.messages import FrameTransforms, Log, SceneUpdate
from mcap import writer as mcap_writer
from mcap.writer import CompressionType, IndexType, Writer

from swarm.recording import pb, scene
from swarm.recording.topics import (
    BATCH_BASE,
    BATCH_DT,
    BATCH_ENVELOPES,
    EVENTS_SCHEMA,
    EVENTS_TOPIC,
    FAMILIES,
    LOG_TOPIC,
    RAW_ENCODING,
    RUN_METADATA,
    SCENE_TOPIC,
    STATE_TOPIC,
    TF_TOPIC,
    NotFleetKey,
    envelope_key,
    family_of,
    pack_batch,
    pack_envelope,
)
from swarm.scenario.events import RecordedEvent
from swarm.wire import keys

log = logging.getLogger("swarm.recording")
DERIVED_TYPES = {TF_TOPIC: FrameTransforms, SCENE_TOPIC: SceneUpdate, LOG_TOPIC: Log}
ZSTD_LEVEL = 9  # the chunks': files 8 % smaller than at zstandard's default (3), for 40 % more CPU (bench_record)


class _ChunkZstd:
    """What the mcap writer calls `zstandard` for: each chunk compressed at ZSTD_LEVEL, the rest the module's.

    The writer compresses a chunk with ``zstandard.compress(data)`` (the default level) and has no
    setting for the level; `McapSink` puts this in its place once.
    """

    def compress(self, data: bytes) -> bytes:
        """`data` compressed at ZSTD_LEVEL (one compressor per call: safe from any thread)."""
        return zstandard.compress(data, ZSTD_LEVEL)

    def __getattr__(self, name: str) -> Any:  # noqa: ANN401
        return getattr(zstandard, name)


def _chunks_at_our_level() -> None:
    if getattr(mcap_writer, "zstandard", None) is zstandard:
        mcap_writer.zstandard = _ChunkZstd()  # type: ignore[assignment]


STATE_BATCH_S = 1.0  # a file's state messages: each holds the states of less than 1 s of log time
MAX_BATCH_B = 1 << 19  # ... and of at most 512 KiB of envelopes
MAX_RANKED = 1 << 16  # agent ids ranked by their first state
EVENT_JSON_SCHEMA = {"type": "object", "properties": {"t_s": {"type": "number"}, "kind": {"type": "string"}}}


class Sink(Protocol):
    """Where a Recorder's messages go: an MCAP file, a live server."""

    def wants(self, topic: str) -> bool:
        """True when the sink takes messages of `topic` now (a live server: while a client subscribes)."""
        ...

    def raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """A raw wire envelope on `topic` at log time `t_ns`."""
        ...

    def derived(self, topic: str, t_ns: int, msg: Any) -> None:
        """A foxglove-sdk message (/tf, /log) or its protobuf encoding (/scene) at log time `t_ns`."""
        ...

    def json(self, topic: str, t_ns: int, obj: dict[str, Any]) -> None:
        """A JSON object (/swarm/events) at log time `t_ns`."""
        ...

    def close(self) -> None:
        """Finish and release the sink."""
        ...


class McapSink:
    """An MCAP file: zstd chunks (ZSTD_LEVEL), every index, a summary; `flush_every_s` bounds what a kill -9 loses.

    `derived=False` writes the raw and event channels only (the derived ones can be rebuilt from them).
    With `flush_every_s` (wall clock) the open chunk is closed and written that often, so a file cut
    by a crash is readable up to the last flush. Leave it None for a deterministic file (simulation).
    `state_batch_s`: the state channel's messages are batches of less than this much log time
    (`topics.pack_batch`), which spares each state its 16 B message index and lets zstd see each
    agent's states side by side; 0 writes one message per state (the envelope alone).
    """

    def __init__(
        self,
        out: str | Path | IO[bytes],
        *,
        metadata: dict[str, str] | None = None,
        flush_every_s: float | None = None,
        chunk_size_b: int = 1 << 20,
        derived: bool = True,
        state_batch_s: float = STATE_BATCH_S,
    ) -> None:
        """Open `out` (a path or a binary file object) and write the header, metadata and channels."""
        _chunks_at_our_level()
        self._own = not hasattr(out, "write")
        self._file: IO[bytes] = open(out, "wb") if self._own else out  # type: ignore[arg-type]  # noqa: SIM115
        # Every index the format has. The message indexes (16 uncompressed bytes per message) are what
        # the indexed reader of the Foxglove app reads a chunk by: it refuses a chunk without them.
        self._w = Writer(
            self._file, chunk_size=chunk_size_b, compression=CompressionType.ZSTD, index_types=IndexType.ALL
        )
        self._w.start(profile="", library="zenoh-swarm")
        if metadata:
            self._w.add_metadata(RUN_METADATA, {k: str(v) for k, v in metadata.items()})
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._batch_ns = round(state_batch_s * 1e9)
        self._batch: list[tuple[int, int, bytes, str]] = []  # (agent's rank, log time, envelope, key), open batch
        self._batch_bytes = 0
        self._batch_lo = self._batch_hi = 0  # the open batch's earliest and latest log times
        self._rank: dict[str, int] = {}  # agent id -> the order of its first state in the file
        for family, (topic, enc) in FAMILIES.items():
            meta = {"family": family, "wire_encoding": enc, "envelope": "msgpack {key: str, payload: bin | nil}"}
            if topic == STATE_TOPIC and self._batch_ns > 0:
                meta["batch_ns"] = str(self._batch_ns)
                meta["batch"] = f"msgpack {{{BATCH_DT}: [int], {BATCH_BASE}: [int], {BATCH_ENVELOPES}: [bin]}}"
            self._channels[topic] = self._w.register_channel(topic, RAW_ENCODING, 0, meta)
        for topic, typ in DERIVED_TYPES.items():
            s = typ.get_schema()
            sid = self._w.register_schema(s.name, s.encoding, s.data)
            self._channels[topic] = self._w.register_channel(topic, "protobuf", sid)
        sid = self._w.register_schema(EVENTS_SCHEMA, "jsonschema", json.dumps(EVENT_JSON_SCHEMA).encode())
        self._channels[EVENTS_TOPIC] = self._w.register_channel(EVENTS_TOPIC, "json", sid)
        self._flush_every_s = flush_every_s
        self._last_flush = time.monotonic()
        self._closed = False
        self._derived = derived
        self.bytes_raw = 0  # payload bytes handed to the raw channels (before compression)
        self.stores = True  # what it takes is kept: the derived channels are drawn on the file's grid

    def wants(self, topic: str) -> bool:
        """Every topic until closed (the derived ones only with `derived`)."""
        return not self._closed and (self._derived or topic not in DERIVED_TYPES)

    def _add(self, topic: str, t_ns: int, data: bytes) -> None:
        cid = self._channels[topic]
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)

    def _maybe_flush(self) -> None:
        if self._flush_every_s is not None and time.monotonic() - self._last_flush >= self._flush_every_s:
            self.flush()

    def raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Write a raw envelope (a state into the open batch)."""
        self.bytes_raw += len(data)
        if topic != STATE_TOPIC or self._batch_ns <= 0:
            self._write_batch()  # the samples before it go first: a file keeps the order they came in
            self._add(topic, t_ns, data)
            self._maybe_flush()
            return
        # a batch spans less than batch_ns from its earliest state to its latest (states may come a little
        # out of order: the reader looks back batch_ns from where it starts)
        if self._batch and (
            max(self._batch_hi, t_ns) - min(self._batch_lo, t_ns) >= self._batch_ns or self._batch_bytes >= MAX_BATCH_B
        ):
            self._write_batch()
        if not self._batch:
            self._batch_lo = self._batch_hi = t_ns
            if len(self._rank) >= MAX_RANKED:  # a fleet's ids repeat; this bounds a file of many short-lived ids
                self._rank.clear()
        self._batch_lo, self._batch_hi = min(self._batch_lo, t_ns), max(self._batch_hi, t_ns)
        key = envelope_key(data)
        aid = keys.last_chunk(key)
        rank = self._rank.get(aid)
        if rank is None:
            rank = self._rank[aid] = len(self._rank)
        self._batch.append((rank, t_ns, data, key))
        self._batch_bytes += len(data)
        self._maybe_flush()

    def _write_batch(self) -> None:
        if not self._batch:
            return
        rows = sorted(self._batch, key=lambda r: r[0])  # stable: each agent's states in the order they came
        t0 = self._batch_lo
        self._batch = []
        self._batch_bytes = 0
        self._add(STATE_TOPIC, t0, pack_batch(t0, [(t, d) for _r, t, d, _k in rows], [k for *_rtd, k in rows]))

    def derived(self, topic: str, t_ns: int, msg: Any) -> None:
        """Write a foxglove-sdk message protobuf-encoded (or its encoding as it is)."""
        self._add(topic, t_ns, msg if isinstance(msg, bytes) else msg.encode())
        self._maybe_flush()

    def json(self, topic: str, t_ns: int, obj: dict[str, Any]) -> None:
        """Write a JSON object (sorted keys, compact)."""
        self._add(topic, t_ns, json.dumps(obj, sort_keys=True, separators=(",", ":")).encode())
        self._maybe_flush()

    def flush(self) -> None:
        """Write the open batch and chunk and flush the file (readable up to here even if the process dies)."""
        self._last_flush = time.monotonic()
        self._write_batch()
        self._w.flush()

    def close(self) -> None:
        """Finish the file: the last chunk, the indexes, the summary and the footer."""
        if self._closed:
            return
        self._write_batch()
        self._closed = True
        self._w.finish()
        if self._own:
            self._file.close()
        else:
            self._file.flush()


# Rates of the derived channels (docs/recording.md): in a file, and to a live view that nothing stores.
# Live, each /scene comes with a /tf, so that the states validated for one serve both.
FILE_TF_PERIOD_S = 0.2  # 5 Hz: the 3D panel interpolates a frame's pose between its transforms
FILE_SCENE_PERIOD_S = 0.5  # 2 Hz: the drones' spheres follow /tf in between
LIVE_TF_PERIOD_S = 0.2  # 5 Hz
LIVE_SCENE_PERIOD_S = 0.4  # 2.5 Hz


class Recorder:
    """Feeds every sink with raw samples and the derived channels; thread-safe.

    Args:
        sinks: where to write (McapSink, recording.live.LiveSink).
        t0_ns: log time of t_s = 0.
        tf_period_s: at most one /tf message per this much log time. Default: FILE_TF_PERIOD_S when
            a sink stores what it takes (a file), else LIVE_TF_PERIOD_S: each /tf validates every
            agent's latest state, the live view's largest cost, and a viewer that keeps nothing
            draws the same poses, each at most 0.2 s old.
        scene_period_s: at most one /scene message per this much log time (the drones' spheres are
            locked to their /tf frames, so they move smoothly in between). Default: FILE_SCENE_PERIOD_S
            or LIVE_SCENE_PERIOD_S, as for `tf_period_s`.
    """

    def __init__(
        self,
        sinks: list[Sink],
        *,
        t0_ns: int = 0,
        tf_period_s: float | None = None,
        scene_period_s: float | None = None,
    ) -> None:
        """Record into `sinks` (see the class docstring for the arguments)."""
        self.sinks = sinks
        self.t0_ns = t0_ns
        stored = any(getattr(s, "stores", False) for s in sinks)
        if tf_period_s is None:
            tf_period_s = FILE_TF_PERIOD_S if stored else LIVE_TF_PERIOD_S
        if scene_period_s is None:
            scene_period_s = FILE_SCENE_PERIOD_S if stored else LIVE_SCENE_PERIOD_S
        self.periods_s = {TF_TOPIC: tf_period_s, SCENE_TOPIC: scene_period_s}
        self.view = scene.FleetView()
        self._scene = pb.SceneEncoder()
        self._next_s = {TF_TOPIC: -math.inf, SCENE_TOPIC: -math.inf}
        self._next_due_s = -math.inf  # the earliest of _next_s, less the tolerance
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {family: 0 for family in FAMILIES}
        self.skipped = 0  # samples of keys outside the recorded families
        self.derive_s = 0.0  # time spent building and logging derived messages
        self.derive_count = 0

    def _t_ns(self, t_s: float) -> int:
        return self.t0_ns + round(t_s * 1e9)

    def wire(self, t_s: float, key: str, payload: bytes | None) -> None:
        """One sample seen on the wire at `t_s`: a put (`payload`) or a delete (None).

        Liveliness is a sample of ``swarm/<fleet>/alive/<id>``: b"" when the token appears, None when it goes.
        """
        try:
            family = family_of(key)
        except NotFleetKey:
            self.skipped += 1
            return
        with self._lock:
            t_ns = self.t0_ns + round(t_s * 1e9)
            topic = FAMILIES[family][0]
            wanting = [s for s in self.sinks if s.wants(topic)]
            if wanting:  # a live view watching only the 3D panel takes no raw envelopes
                env = pack_envelope(key, payload)
                for s in wanting:
                    s.raw(topic, t_ns, env)
            self.counts[family] += 1
            line = self.view.apply(key, payload, family)
            if line is not None:
                self._log(t_ns, line, warning=line.startswith("rejected"))
            if t_s >= self._next_due_s:
                due = [topic for topic, nxt in self._next_s.items() if t_s >= nxt - 1e-9]
                self._derive(t_ns, due)
                for topic in due:
                    p = self.periods_s[topic]
                    self._next_s[topic] = (math.floor(t_s / p + 1e-9) + 1) * p
                self._next_due_s = min(self._next_s.values()) - 1e-9

    def event(self, t_s: float, ev: RecordedEvent | dict[str, Any]) -> None:
        """A scenario event as the metrics read it (`RunLog.events`), on /swarm/events.

        `ev` is a record of `swarm.scenario.events` or its JSON object.
        """
        obj = ev.to_json() if isinstance(ev, RecordedEvent) else ev
        with self._lock:
            for s in self.sinks:
                if s.wants(EVENTS_TOPIC):
                    s.json(EVENTS_TOPIC, self._t_ns(t_s), obj)

    def note(self, t_s: float, text: str, warning: bool = False) -> None:
        """A line on /log (e.g. what the recorder itself did)."""
        with self._lock:
            self._log(self._t_ns(t_s), text, warning)

    def _log(self, t_ns: int, text: str, warning: bool) -> None:
        wanting = [s for s in self.sinks if s.wants(LOG_TOPIC)]
        if wanting:
            msg = scene.log_message(text, t_ns, warning)
            for s in wanting:
                s.derived(LOG_TOPIC, t_ns, msg)

    def _derive(self, t_ns: int, due: list[str]) -> None:
        t = time.perf_counter()
        if not any(s.wants(topic) for s in self.sinks for topic in due):
            return
        grid = any(getattr(s, "stores", False) for s in self.sinks if any(s.wants(topic) for topic in due))
        for line in self.view.refresh(grid):
            self._log(t_ns, line, warning=True)
        for topic in due:
            wanting = [s for s in self.sinks if s.wants(topic)]
            if wanting:
                msg = (
                    self._scene.encode(self.view, t_ns)
                    if topic == SCENE_TOPIC
                    else scene.transforms_message(self.view, t_ns)
                )
                for s in wanting:
                    s.derived(topic, t_ns, msg)
        self.derive_s += time.perf_counter() - t
        self.derive_count += 1

    def close(self) -> None:
        """Close every sink (a file gets its indexes and summary)."""
        with self._lock:
            for s in self.sinks:
                try:
                    s.close()
                except Exception as exc:  # one sink failing must not lose the others
                    log.warning("closing %s failed: %s", type(s).__name__, exc)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def run_metadata(scn: Any, seed: int, *, fleet: str, source: str, t0_ns: int = 0) -> dict[str, str]:
    """The swarm.run metadata of a scenario's run: what `swarm plot` needs to draw it as `swarm sim` does."""
    return {
        "source": source,
        "fleet": fleet,
        "t0_ns": str(t0_ns),
        "scenario": scn.name,
        "seed": str(seed),
        "duration_s": repr(float(scn.duration_s)),
        "dd_ij_m": repr(float(scn.params.dd_ij_m)),
        "c_m": repr(float(scn.params.c_m)),
        "state_rate_hz": repr(float(scn.state_rate_hz)),
        "params": json.dumps(scn.params.model_dump(), sort_keys=True),
        "scenario_json": scn.model_dump_json(),  # what-if replay rebuilds each agent's exact config from it
    }
