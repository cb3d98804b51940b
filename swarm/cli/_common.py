"""What the `swarm` commands share: exit codes, errors, the console, the fleet's name, a client, a recorder.

A private module of the command line: its siblings (`fleet_cmds`, `record_cmds`, `run_cmds`,
`agent_keys`) import from here, never from each other.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad usage: exit code 2 with the message."""


def console(stderr: bool = False) -> Any:
    from rich.console import Console

    return Console(stderr=stderr, no_color=bool(os.environ.get("NO_COLOR")), highlight=False)


def fleet_name(args: argparse.Namespace) -> str:
    from swarm.wire.keys import check_name

    try:
        return check_name(args.fleet, "fleet")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def checked(args: argparse.Namespace, *names: str) -> None:
    """Refuse bad ids and non-finite numbers before anything is sent (exit code 2)."""
    import math

    from swarm.wire.keys import check_name

    for name in names:
        value = getattr(args, name, None)
        if isinstance(value, str):
            try:
                check_name(value, "agent id")
            except ValueError as exc:
                raise UsageError(str(exc)) from None
        elif isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--{name} must be a finite number, got {value}")


def secure_links(
    args: argparse.Namespace, identity: str, listen: list[str] | None, connect: list[str] | None
) -> str | None:
    """`swarm.security.checked_keys` for this command's options; UsageError (exit 2) saying why not."""
    from swarm.security import checked_keys

    fleet = fleet_name(args) if hasattr(args, "fleet") else None
    try:
        return checked_keys(args, identity, fleet, listen, connect)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def open_fleet(args: argparse.Namespace, heartbeat: bool = False) -> Any:
    """A `Fleet` for the command line's options; `heartbeat`: put the operator's heartbeat while open (`watch`).

    The one-shot commands, the recorder and the replay send none: they are no console an agent
    should count as its operator's presence (docs/contract.md, "Failsafes").
    """
    from swarm.client.fleet import Fleet, FleetError

    identity = args.as_ or "operator"
    keys_dir = secure_links(args, identity, None, args.connect)
    try:
        return Fleet.connect(
            fleet=fleet_name(args),
            connect=args.connect or None,
            zenoh_config=args.zenoh_config,
            multicast=args.multicast,
            keys_dir=keys_dir,
            identity=identity,
            heartbeat=heartbeat,
        )
    except FleetError as exc:
        raise FleetFailure(str(exc)) from None


class FleetFailure(Exception):
    """The fleet did not do what was asked: exit code 1 with the reason."""


def run_metadata(scn: Any, seed: int, fleet: str, source: str, t0_ns: int = 0) -> dict[str, str]:
    from swarm.recording.writer import run_metadata

    md = run_metadata(scn, seed, fleet=fleet, source=source, t0_ns=t0_ns)
    md["agents"] = ",".join(a.id for a in scn.agents_at(seed))
    return md


def live_sink(args: argparse.Namespace, name: str, **playback: Any) -> Any:
    """The Foxglove server of --foxglove[=[HOST:]PORT], its URL printed; None without the option."""
    from swarm.recording.live import LiveSink, parse_foxglove

    try:
        where = parse_foxglove(getattr(args, "foxglove", None))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if where is None:
        return None
    try:
        sink = LiveSink(name, host=where[0], port=where[1], **playback)
    except RuntimeError as exc:
        raise UsageError(str(exc)) from None
    print(f"Foxglove: open {sink.url} in the Foxglove app (Open connection -> Foxglove WebSocket)", file=sys.stderr)
    return sink


def recorder(
    args: argparse.Namespace,
    path: str | Path | None,
    metadata: dict[str, str],
    *,
    name: str,
    t0_ns: int = 0,
    flush_every_s: float | None = None,
) -> Any:
    """A Recorder writing `path` (MCAP) and/or serving --foxglove; None when neither is asked."""
    from swarm.recording import McapSink, Recorder

    sinks: list[Any] = []
    live = live_sink(args, name)
    if live is not None:
        sinks.append(live)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        try:
            batch_s = getattr(args, "state_batch", 1.0)
            sinks.append(McapSink(path, metadata=metadata, flush_every_s=flush_every_s, state_batch_s=batch_s))
        except OSError as exc:
            for sink in sinks:
                sink.close()
            raise UsageError(f"cannot write {path}: {exc.strerror or exc}") from None
    return Recorder(sinks, t0_ns=t0_ns) if sinks else None


def paced(tap: Any) -> Any:
    """`tap`, holding the simulation back to real time (a live viewer of `swarm sim` sees it fly)."""
    import time

    start = time.monotonic()

    def held(t_s: float, key: str, payload: bytes | None) -> None:
        ahead = t_s - (time.monotonic() - start)
        if ahead > 0:
            time.sleep(ahead)
        tap(t_s, key, payload)

    return held


