"""Read a fleet recording back: its metadata, its raw samples, its RunLog for plots and metrics.

A finished file is read through its index; a file without one (the recorder was killed) is read
record by record up to where it stops, with a warning. A file that is not MCAP, or has nothing we
can use, raises `RecordingError` (the CLI exits 2 with its message). Channels we do not know are
skipped with a warning naming them; raw samples that the wire's decoders refuse are counted.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from swarm.recording.topics import (
    EVENTS_TOPIC,
    KNOWN_TOPICS,
    RAW_TOPICS,
    RUN_METADATA,
    family_of,
    unpack_batch,
    unpack_envelope,
)
from swarm.scenario.events import EstopRecord, FenceRecord, LandRecord, PushRecord, TargetRecord, parse_record
from swarm.scoring.runlog import RunLog
from swarm.wire import keys
from swarm.wire.messages import BadMessage, decode_command, decode_fence, decode_obstacle, decode_state

MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A file that cannot be used as a recording; the message says why."""


@dataclass(frozen=True)
class RecordedSample:
    """One raw wire sample of a recording."""

    t_ns: int
    family: str
    key: str
    payload: bytes | None


def _sample(row: tuple[int, int, str, str, bytes | None]) -> RecordedSample:
    return RecordedSample(row[0], row[2], row[3], row[4])


@dataclass
class RecordingFile:
    """An opened recording; `warnings` lists what was skipped or cut (for the user, never fatal)."""

    path: Path
    metadata: dict[str, str] = field(default_factory=dict)
    topics: dict[str, int] = field(default_factory=dict)  # message count per channel topic (a batch is one)
    batch_ns: dict[str, int] = field(default_factory=dict)  # batched raw channels: the longest span of a batch
    indexed: bool = True
    warnings: list[str] = field(default_factory=list)
    _stream: list[tuple[str, Message]] | None = None  # unindexed files: every message, sorted

    @property
    def t0_ns(self) -> int:
        """Log time of t = 0 (the swarm.run metadata's t0_ns; 0 without it)."""
        return int(self.metadata.get("t0_ns", "0"))

    def messages(
        self, topics: set[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[str, Message]]:
        """(topic, message) in log-time order, within [start_ns, end_ns) when given."""
        if self._stream is not None:
            for topic, m in self._stream:
                if topics is not None and topic not in topics:
                    continue
                if (start_ns is not None and m.log_time < start_ns) or (end_ns is not None and m.log_time >= end_ns):
                    continue
                yield topic, m
            return
        with open(self.path, "rb") as f:
            try:
                for _s, ch, m in SeekingReader(f).iter_messages(
                    topics=list(topics) if topics is not None else None, starting_at=start_ns, ending_before=end_ns
                ):
                    yield ch.topic, m
            except (McapError, ValueError, EOFError) as exc:
                self.warnings.append(f"{self.path}: read stopped early: {exc}")

    def samples(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[RecordedSample]:
        """The raw wire samples in log-time order, those of one instant in the order they came.

        A batched state channel's messages are unpacked and merged with the other channels' samples
        (a batch's states of one microsecond come agent by agent: `topics.pack_batch`).
        Malformed envelopes and batches are skipped, with one warning.
        """
        bad = 0
        lead = max(self.batch_ns.values(), default=0)  # a batch's states come up to this much after its log time
        first = None if start_ns is None else start_ns - lead
        pending: list[tuple[int, int, str, str, bytes | None]] = []  # heap: (t_ns, order, family, key, payload)
        order = 0
        for topic, m in self.messages(set(RAW_TOPICS), first, end_ns):
            while pending and pending[0][0] < m.log_time:  # every later message's samples come at or after it
                yield _sample(heapq.heappop(pending))
            rows = [(0, m.data)]
            if topic in self.batch_ns:
                try:
                    rows = unpack_batch(m.data)
                except ValueError:
                    bad += 1
                    continue
            for dt, data in rows:
                try:
                    key, payload = unpack_envelope(data)
                    family = family_of(key)
                    if family != RAW_TOPICS[topic]:
                        raise ValueError(f"key {key!r} on channel {topic}")
                except ValueError:
                    bad += 1
                    continue
                t = m.log_time + dt
                if (start_ns is None or t >= start_ns) and (end_ns is None or t < end_ns):
                    heapq.heappush(pending, (t, order, family, key, payload))
                    order += 1
        while pending:
            yield _sample(heapq.heappop(pending))
        if bad:
            self.warnings.append(f"{self.path}: skipped {bad} raw message(s) that are not swarm wire envelopes")

    def span_ns(self) -> tuple[int, int] | None:
        """(first, last) log time of the raw samples; None if there are none."""
        first = last = None
        for s in self.samples():
            first = s.t_ns if first is None else first
            last = s.t_ns
        return None if first is None else (first, last)


def open_recording(path: str | Path) -> RecordingFile:
    """Open `path`; raises RecordingError if it is missing, not MCAP, or holds no swarm channel."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordingError(f"cannot read {p}: {exc.strerror or exc}") from None
    if head != MCAP_MAGIC:
        raise RecordingError(f"{p} is not an MCAP file (it does not start with the MCAP magic bytes)")
    rf = RecordingFile(p)
    try:
        with open(p, "rb") as f:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            rf.topics = {
                ch.topic: summary.statistics.channel_message_counts.get(cid, 0) if summary.statistics else 0
                for cid, ch in summary.channels.items()
            }
            rf.batch_ns = _batched(summary.channels.values())
            for md in reader.iter_metadata():
                if md.name == RUN_METADATA:
                    rf.metadata = dict(md.metadata)
    except (McapError, ValueError, EOFError, OSError, KeyError) as exc:
        _read_unindexed(rf, exc)
    unknown = sorted(t for t in rf.topics if t not in KNOWN_TOPICS)
    if unknown:
        rf.warnings.append(f"{p}: skipped channel(s) we do not know: {', '.join(unknown)}")
    if not any(t in RAW_TOPICS for t in rf.topics):
        why = f" ({'; '.join(rf.warnings)})" if not rf.indexed else ""
        raise RecordingError(
            f"{p} has no swarm wire channel ({', '.join(sorted(RAW_TOPICS))}): not a fleet recording{why}"
        )
    return rf


def _batched(channels: Iterable[Channel]) -> dict[str, int]:
    """The raw channels whose messages are batches, with their batch_ns (docs/recording.md)."""
    out = {}
    for ch in channels:
        span = ch.metadata.get("batch_ns", "")
        if ch.topic in RAW_TOPICS and span.isdigit():
            out[ch.topic] = int(span)
    return out


def _read_unindexed(rf: RecordingFile, why: Exception) -> None:
    """Read a file without a usable index record by record, up to where it is cut."""
    channels: dict[int, Channel] = {}
    msgs: list[tuple[str, Message]] = []
    counts: Counter[str] = Counter()
    try:
        with open(rf.path, "rb") as f:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                    counts.setdefault(rec.topic, 0)
                    rf.batch_ns.update(_batched([rec]))
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    topic = channels[rec.channel_id].topic
                    counts[topic] += 1
                    msgs.append((topic, rec))
                elif isinstance(rec, Metadata) and rec.name == RUN_METADATA:
                    rf.metadata = dict(rec.metadata)
        rf.warnings.append(f"{rf.path}: no index ({why}); read record by record")
    except Exception as exc:  # mcap raises EndOfFile, struct.error, zstd errors... on a cut file
        rf.warnings.append(
            f"{rf.path}: the file is cut ({type(exc).__name__}); read {len(msgs)} message(s) before the cut"
        )
    msgs.sort(key=lambda tm: tm[1].log_time)  # stable: file order within one instant
    rf.indexed = False
    rf._stream = msgs
    rf.topics = dict(counts)


def to_runlog(rf: RecordingFile, *, _trust_payload_id: bool = False) -> tuple[RunLog, dict[str, Any]]:
    """The RunLog (states, events, obstacles; t in s from t0_ns) and the run's figure parameters.

    Events come from /swarm/events when the file has it (sim, launch); otherwise they are rebuilt from
    the commands sent (a live recording). A state whose payload names another agent than its key is
    refused and counted (`_trust_payload_id`: a test's switch that turns that defence off, so that an
    attack test shows the forgery would show without it).
    """
    t0 = rf.t0_ns
    agents_md = [a for a in rf.metadata.get("agents", "").split(",") if a]
    rec = RunLog(agents=list(agents_md))
    has_events = rf.topics.get(EVENTS_TOPIC, 0) > 0
    rejected = 0
    last_t = 0.0
    for s in rf.samples():
        t_s = (s.t_ns - t0) / 1e9
        last_t = max(last_t, t_s)
        try:
            if s.family == "state" and s.payload is not None:
                msg = decode_state(s.payload)
                # the id is the key's: a payload naming another is refused
                if msg.id != keys.last_chunk(s.key) and not _trust_payload_id:
                    raise BadMessage(f"id {msg.id!r} disagrees with its key {s.key}")
                if msg.id not in rec.agents:
                    rec.agents.append(msg.id)
                rec.add_state(t_s, msg)
            elif s.family == "obstacle":
                rec.add_obstacle(t_s, keys.last_chunk(s.key), None if s.payload is None else decode_obstacle(s.payload))
            elif s.family == "fence" and not has_events:
                rec.add_record(_fence_record(t_s, s.payload))
            elif s.family == "cmd" and not has_events and s.payload is not None:
                _add_command_event(rec, t_s, s.key, s.payload)
        except (BadMessage, ValueError):
            rejected += 1
    if has_events:
        import json

        for _topic, m in rf.messages({EVENTS_TOPIC}):
            try:
                rec.add_record(parse_record(json.loads(m.data)))
            except ValueError:  # not JSON, or not an event of a known kind
                rejected += 1
    if rejected:
        rf.warnings.append(f"{rf.path}: {rejected} sample(s) the wire's decoders refuse were skipped")
    md = rf.metadata
    info = {
        "title": md.get("scenario") or md.get("fleet") or rf.path.stem,
        "duration_s": float(md["duration_s"]) if "duration_s" in md else math.ceil(last_t * 10) / 10 or 0.1,
        "dd_ij_m": float(md.get("dd_ij_m", 1.732)),
        "c_m": float(md.get("c_m", 0.8)),
        "seed": int(md["seed"]) if md.get("seed", "").isdigit() else None,
        "dt_s": 1.0 / float(md["state_rate_hz"]) if "state_rate_hz" in md else 0.05,  # the metrics' grid
    }
    return rec, info


def _add_command_event(rec: RunLog, t_s: float, key: str, payload: bytes) -> None:
    """A command seen on the wire as the event the metrics and plots read (target, push, land, estop)."""
    _fleet, agent, verb = keys.parse_cmd_key(key)
    cmd = decode_command(verb, payload)
    if verb == "target":
        rec.add_record(TargetRecord(t_s=t_s, x_m=cmd.x_m, y_m=cmd.y_m, radius_m=cmd.radius_m, agent=agent))
    elif verb == "push" and agent is not None:
        zero = (0.0, 0.0, 0.0)
        rec.add_record(PushRecord(t_s=t_s, agent=agent, dpos_m=cmd.dpos_m or zero, dvel_mps=cmd.dvel_mps or zero))
    elif verb == "land":
        rec.add_record(LandRecord(t_s=t_s, agent=agent))
    elif verb == "estop":
        rec.add_record(EstopRecord(t_s=t_s, agent=agent))


def _fence_record(t_s: float, payload: bytes | None) -> FenceRecord:
    """A fence put (or cleared: None) seen on the wire, as the event the metrics and plots read."""
    if payload is None:
        return FenceRecord(t_s=t_s)
    msg = decode_fence(payload)
    return FenceRecord(t_s=t_s, polygon_m=msg.polygon_m, z_min_m=msg.z_min_m, z_max_m=msg.z_max_m)


# Old names, still importing (docs/contract.md, "Python API"): a run in memory is a RunLog, and a
# sample of a file a RecordedSample, apart from the bus's Sample.
to_recording = to_runlog
Sample = RecordedSample
