"""Serve a fleet live to the Foxglove app over its WebSocket protocol (foxglove-sdk).

`LiveSink` is a Recorder sink on its own foxglove Context: the raw channels carry the envelopes as
they arrive, the derived ones (`/tf`, `/scene`, `/log`) are built only while a client subscribes
to them (`has_sinks()`). The server binds 127.0.0.1 unless another host is asked for.
"""

from __future__ import annotations

import json
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, LogChannel
from foxglove.messages import SceneUpdate

from swarm.recording.topics import (
    EVENTS_SCHEMA,
    EVENTS_TOPIC,
    FAMILIES,
    LOG_TOPIC,
    RAW_ENCODING,
    RAW_SCHEMA,
    SCENE_TOPIC,
    TF_TOPIC,
)

DEFAULT_PORT = 8765


def parse_foxglove(value: str | None) -> tuple[str, int] | None:
    """`--foxglove[=[HOST:]PORT]` -> (host, port); None when the option was not given.

    Raises ValueError for a port that is not an integer in 0..65535 (0: any free port).
    """
    if value is None:
        return None
    host, port_s = "127.0.0.1", value
    if ":" in value:
        host, port_s = value.rsplit(":", 1)
    if port_s in ("", "default"):
        return host, DEFAULT_PORT
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"--foxglove: port {port_s!r} is not an integer") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--foxglove: port {port} is out of 0..65535")
    return host, port


class LiveSink:
    """A Foxglove WebSocket server fed by a Recorder.

    Args:
        name: server name shown in the app.
        host: interface to bind (127.0.0.1 by default).
        port: TCP port, 0 for any free one (read it back from `port`).
        playback: extra keyword arguments of `foxglove.start_server` (replay: capabilities,
            server_listener, playback_time_range).
    """

    def __init__(self, name: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT, **playback: Any) -> None:
        """Start the server (RuntimeError if it cannot bind)."""
        self.ctx = foxglove.Context()
        schema = foxglove.Schema(name=RAW_SCHEMA, encoding="", data=b"")
        self._ch: dict[str, Any] = {
            topic: foxglove.Channel(
                topic, schema=schema, message_encoding=RAW_ENCODING, context=self.ctx, metadata={"family": family}
            )
            for family, (topic, _enc) in FAMILIES.items()
        }
        self._ch[TF_TOPIC] = FrameTransformsChannel(TF_TOPIC, context=self.ctx)
        # the Recorder encodes the scene itself (`pb`): a channel of foxglove.SceneUpdate taking its bytes
        self._ch[SCENE_TOPIC] = foxglove.Channel(
            SCENE_TOPIC, schema=SceneUpdate.get_schema(), message_encoding="protobuf", context=self.ctx
        )
        self._ch[LOG_TOPIC] = LogChannel(LOG_TOPIC, context=self.ctx)
        self._ch[EVENTS_TOPIC] = foxglove.Channel(
            EVENTS_TOPIC,
            schema=foxglove.Schema(name=EVENTS_SCHEMA, encoding="jsonschema", data=b"{}"),
            message_encoding="json",
            context=self.ctx,
        )
        # foxglove.Channel's own channel (`base`, in foxglove-sdk 0.30), called without the wrapper's
        # checks: they run for every sample. Typed channels, or an SDK without `base`, are called as they are.
        base = {topic: getattr(ch, "base", ch) for topic, ch in self._ch.items()}
        self._has_sinks = {topic: b.has_sinks for topic, b in base.items()}
        self._log_bytes = {
            topic: b.log if b is not ch else (lambda data, t_ns, _sink, ch=ch: ch.log(data, log_time=t_ns))
            for (topic, ch), b in zip(self._ch.items(), base.values(), strict=True)
        }
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.ctx, **playback)
        except Exception as exc:  # the SDK raises its own error type for a port in use
            raise RuntimeError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.host = host

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return self.server.port

    @property
    def url(self) -> str:
        """The WebSocket URL to open in the Foxglove app (Open connection -> Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def wants(self, topic: str) -> bool:
        """True while a client is subscribed to `topic`."""
        return self._has_sinks[topic]()

    def raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Send a raw envelope to the subscribers of `topic`."""
        self._log_bytes[topic](data, t_ns, None)

    def derived(self, topic: str, t_ns: int, msg: Any) -> None:
        """Send a foxglove-sdk message (or its protobuf encoding) to the subscribers of `topic`."""
        if isinstance(msg, bytes):
            self._log_bytes[topic](msg, t_ns, None)
        else:
            self._ch[topic].log(msg, log_time=t_ns)

    def json(self, topic: str, t_ns: int, obj: dict[str, Any]) -> None:
        """Send a JSON object to the subscribers of `topic`."""
        self._ch[topic].log(json.dumps(obj, sort_keys=True).encode(), log_time=t_ns)

    def close(self) -> None:
        """Stop the server."""
        self.server.stop()
