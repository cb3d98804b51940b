"""Play a recording back: over Zenoh under another fleet name, or to Foxglove with play, pause, seek.

Over Zenoh every sample is checked with the wire's own decoders before it is put (a payload an
agent would reject is skipped and counted), the fleet chunk of each key is replaced, and each
recorded liveliness token is declared and undeclared as it was. To Foxglove the raw samples go
through a Recorder, which draws the derived channels while a client subscribes.
"""

from __future__ import annotations

import bisect
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh
from foxglove.websocket import PlaybackCommand, PlaybackState, PlaybackStatus, ServerListener

from swarm.recording.reader import RecordingFile, Sample
from swarm.recording.topics import fleet_of, with_fleet
from swarm.recording.writer import Recorder
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    FENCE_ENCODING,
    OBSTACLE_ENCODING,
    STATE_ENCODING,
    VEHICLE_ENCODING,
    BadMessage,
    decode_command,
    decode_fence,
    decode_obstacle,
    decode_state,
    decode_vehicle,
)

_ENCODING = {"state": STATE_ENCODING, "cmd": CMD_ENCODING, "obstacle": OBSTACLE_ENCODING, "fence": FENCE_ENCODING,
             "vehicle": VEHICLE_ENCODING}  # fmt: skip


@dataclass(frozen=True)
class Window:
    """The part of a recording to play, as log times [start_ns, end_ns]."""

    start_ns: int
    end_ns: int

    @classmethod
    def of(cls, rf: RecordingFile, start_s: float | None, end_s: float | None) -> Window:
        """--start / --end (seconds from the first sample) on `rf`; ValueError if empty or out of range."""
        span = rf.span_ns()
        if span is None:
            raise ValueError(f"{rf.path} has no wire sample to play")
        first, last = span
        a = first if start_s is None else first + round(start_s * 1e9)
        b = last if end_s is None else first + round(end_s * 1e9)
        if (start_s is not None and start_s < 0) or b < a or a > last:
            dur = (last - first) / 1e9
            raise ValueError(f"--start {start_s} / --end {end_s} select nothing of a {dur:.1f} s recording")
        return cls(a, b)


def replay_fleet_name(rf: RecordingFile) -> str:
    """`<recorded fleet>-replay` (shortened to a valid name): a replay never feeds the live fleet by default."""
    recorded = rf.metadata.get("fleet")
    if not recorded:
        first = next(rf.samples(), None)
        recorded = fleet_of(first.key) if first else "fleet"
    return keys.check_name(f"{recorded[:25]}-replay", "fleet")


def checked(s: Sample) -> bool:
    """True when the wire's decoders accept the sample (what an agent would accept)."""
    try:
        if s.family == "state":
            _f, _cx, _cy, aid = keys.parse_state_key(s.key)
            if s.payload is None or decode_state(s.payload).id != aid:
                return False
        elif s.family == "cmd":
            _f, _agent, verb = keys.parse_cmd_key(s.key)
            if s.payload is None:
                return False
            decode_command(verb, s.payload)
        elif s.family == "obstacle":
            keys.check_name(keys.last_chunk(s.key), "obstacle id")
            if s.payload is not None:
                decode_obstacle(s.payload)
        elif s.family == "fence":
            if s.payload is not None:
                decode_fence(s.payload)
        elif s.family == "vehicle":
            if s.payload is None or decode_vehicle(s.payload).id != keys.last_chunk(s.key):
                return False
        else:
            keys.check_name(keys.last_chunk(s.key), "agent id")
        return True
    except (BadMessage, ValueError):
        return False


@dataclass
class ReplayStats:
    """What a replay put: samples per family, those refused, passes over the window."""

    published: int = 0
    skipped: int = 0  # samples the wire's decoders refuse
    loops: int = 0
    by_family: dict[str, int] = field(default_factory=dict)

    def __str__(self) -> str:
        fams = ", ".join(f"{k} {v}" for k, v in sorted(self.by_family.items()))
        return f"{self.published} sample(s) ({fams}), {self.skipped} refused and skipped, {self.loops} pass(es)"


def _sleep_until(t_wall: float, stop: threading.Event | None) -> bool:
    """Wait until monotonic time `t_wall`; False if `stop` was set meanwhile."""
    delay = t_wall - time.monotonic()
    if stop is not None:
        return not stop.wait(max(0.0, delay))
    if delay > 0:
        time.sleep(delay)
    return True


def to_zenoh(
    rf: RecordingFile,
    session: zenoh.Session,
    fleet: str,
    window: Window,
    *,
    rate: float = 1.0,
    loop: bool = False,
    stop: threading.Event | None = None,
) -> ReplayStats:
    """Put the window's samples on `session` under `fleet`, paced by their log times / `rate`."""
    keys.check_name(fleet, "fleet")
    stats = ReplayStats()
    samples = list(rf.samples(window.start_ns, window.end_ns + 1))
    tokens: dict[str, Any] = {}
    try:
        while True:
            start = time.monotonic()
            for s in samples:
                if not _sleep_until(start + (s.t_ns - window.start_ns) / 1e9 / rate, stop):
                    return stats
                if not checked(s):
                    stats.skipped += 1
                    continue
                key = with_fleet(s.key, fleet)
                if s.family == "alive":
                    if s.payload is None:
                        tok = tokens.pop(key, None)
                        if tok is not None:
                            tok.undeclare()
                    elif key not in tokens:
                        tokens[key] = session.liveliness().declare_token(key)
                elif s.payload is None:
                    session.delete(key)
                else:
                    session.put(key, s.payload, encoding=zenoh.Encoding(_ENCODING[s.family]))
                stats.published += 1
                stats.by_family[s.family] = stats.by_family.get(s.family, 0) + 1
            stats.loops += 1
            if not loop:
                return stats
            for tok in tokens.values():
                tok.undeclare()
            tokens.clear()
    finally:
        for tok in tokens.values():
            tok.undeclare()


class Playback(ServerListener):
    """Play, pause, speed and seek requested by a Foxglove client."""

    def __init__(self, window: Window, rate: float) -> None:
        """Playing at `rate` from the start of `window`."""
        self.lock = threading.Lock()
        self.playing = True
        self.speed = rate
        self.seek_ns: int | None = None
        self.window = window
        self.request_id: str | None = None

    def on_playback_control_request(self, req: Any) -> Any:
        """Take a client's play, pause, speed or seek; the player loop acts on it."""
        with self.lock:
            self.playing = req.playback_command == PlaybackCommand.Play
            if req.playback_speed and req.playback_speed > 0:
                self.speed = float(req.playback_speed)
            if req.seek_time is not None:
                self.seek_ns = min(max(int(req.seek_time), self.window.start_ns), self.window.end_ns)
            self.request_id = req.request_id
        return None  # the player loop broadcasts the new state


def foxglove_playback_options(window: Window, playback: Playback) -> dict[str, Any]:
    """The start_server keyword arguments of a replay server with playback control."""
    import foxglove

    return {
        "capabilities": [foxglove.Capability.PlaybackControl, foxglove.Capability.Time],
        "server_listener": playback,
        "playback_time_range": (window.start_ns, window.end_ns),
    }


def to_foxglove(
    rf: RecordingFile,
    live: Any,
    window: Window,
    playback: Playback,
    *,
    loop: bool = False,
    stop: threading.Event | None = None,
    exit_at_end: bool = False,
) -> ReplayStats:
    """Serve the window to Foxglove through `live` (a LiveSink) until `stop`, Ctrl-C or, with `exit_at_end`, the end."""
    samples = list(rf.samples(window.start_ns, window.end_ns + 1))
    times = [s.t_ns for s in samples]
    stats = ReplayStats()
    t0 = window.start_ns
    rec = Recorder([live], t0_ns=t0)
    head_ns, i, last_wall, ended = t0, 0, time.monotonic(), False

    def broadcast(status: Any, did_seek: bool = False) -> None:
        live.server.broadcast_playback_state(
            PlaybackState(
                status=status,
                current_time=head_ns,
                playback_speed=playback.speed,
                did_seek=did_seek,
                request_id=playback.request_id,
            )
        )

    while stop is None or not stop.is_set():
        with playback.lock:
            seek, playing, speed = playback.seek_ns, playback.playing, playback.speed
            playback.seek_ns = None
        now = time.monotonic()
        if seek is not None:  # rebuild what the viewer knew at the seek time, then go on from there
            rec = Recorder([live], t0_ns=t0)
            i = bisect.bisect_left(times, seek)  # what came before the seek time: into the view, silently
            for s in samples[:i]:
                if checked(s):
                    rec.view.apply(s.key, s.payload)
            head_ns, ended = seek, False
            broadcast(PlaybackStatus.Playing if playing else PlaybackStatus.Paused, did_seek=True)
        elif playing and not ended:
            head_ns = min(window.end_ns, head_ns + round((now - last_wall) * speed * 1e9))
        last_wall = now
        while i < len(samples) and samples[i].t_ns <= head_ns:
            s = samples[i]
            i += 1
            if not checked(s):
                stats.skipped += 1
                continue
            rec.wire((s.t_ns - t0) / 1e9, s.key, s.payload)
            stats.published += 1
            stats.by_family[s.family] = stats.by_family.get(s.family, 0) + 1
        live.server.broadcast_time(head_ns)
        if i >= len(samples) and not ended and head_ns >= window.end_ns:
            stats.loops += 1
            if loop:
                with playback.lock:
                    playback.seek_ns = window.start_ns
            else:
                ended = True
                broadcast(PlaybackStatus.Ended)
                if exit_at_end:
                    break
        time.sleep(0.02)
    return stats
