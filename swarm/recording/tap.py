"""Hear every wire sample of a fleet on a Zenoh session, as a recorder needs them.

One subscriber per recorded key family (states, fleet and agent commands, obstacles, the MAVLink
vehicles' telemetry) and one on
the liveliness tokens, with history, so that the members present when the recording starts are
reported as joins. The obstacles already in the world are asked for once at the start.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import zenoh

from swarm.bus.zenoh_config import replies
from swarm.wire import keys

log = logging.getLogger("swarm.recording")
WireCallback = Callable[[str, bytes | None], None]


def tap_fleet(session: zenoh.Session, fleet: str, on_sample: WireCallback, timeout_s: float = 1.0) -> list[Any]:
    """Call `on_sample(key, payload)` for every sample of `fleet` (payload None: a delete or a token gone).

    Returns the subscribers (undeclared when the session closes). Liveliness appears as b"" on
    ``swarm/<fleet>/alive/<id>``. A callback that raises is logged, never propagated into Zenoh.
    """

    def safe(key: str, payload: bytes | None) -> None:
        try:
            on_sample(key, payload)
        except Exception:  # a recorder bug must not kill Zenoh's callback thread
            log.exception("recording a sample of %s failed", key)

    def on_put(sample: zenoh.Sample) -> None:
        deleted = sample.kind == zenoh.SampleKind.DELETE
        safe(str(sample.key_expr), None if deleted else sample.payload.to_bytes())

    def on_token(sample: zenoh.Sample) -> None:
        safe(str(sample.key_expr), None if sample.kind == zenoh.SampleKind.DELETE else b"")

    prefix = keys.fleet_prefix(fleet)
    subs = [
        session.declare_subscriber(sel, on_put)
        for sel in (keys.state_selector(fleet), keys.fleet_cmd_selector(fleet), f"{prefix}/agent/*/cmd/*")
    ]
    subs.append(session.declare_subscriber(keys.obstacle_selector(fleet), on_put))
    subs.append(session.declare_subscriber(keys.vehicle_selector(fleet), on_put))
    subs.append(session.liveliness().declare_subscriber(keys.alive_selector(fleet), on_token, history=True))
    for r in session.get(keys.obstacle_selector(fleet), replies(), timeout=timeout_s):
        if r.ok:
            safe(str(r.ok.key_expr), r.ok.payload.to_bytes())
    return subs
