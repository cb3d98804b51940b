"""The `swarm` commands and options that record, plot and replay a fleet (MCAP, Foxglove, what-if).

The recording modules (mcap, foxglove-sdk) are imported inside the functions, so that commands which
do not record never pay for them. `swarm.cli` builds the parser; the what-if replay re-flies one agent
with `swarm.run.whatif`, which makes this module part of the operator's side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from swarm.cli._common import EXIT_OK, UsageError, console, fleet_name, live_sink, open_fleet, recorder


def cmd_record(args: argparse.Namespace) -> int:
    """Record a live fleet to MCAP until --duration or Ctrl-C (the file is finished either way)."""
    import signal
    import time

    from swarm.recording.tap import tap_fleet

    name = fleet_name(args)
    if args.duration is not None and not args.duration > 0:
        raise UsageError("--duration must be a positive number of seconds")
    out = Path(args.output or f"swarm-{name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    t0_ns = time.time_ns()
    md = {"source": "record", "fleet": name, "t0_ns": str(t0_ns)}
    fleet = open_fleet(args)
    rec = None
    previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        rec = recorder(args, out, md, name=f"swarm record {name}", t0_ns=t0_ns, flush_every_s=1.0)
        t0 = time.monotonic()
        tap_fleet(fleet.session, name, lambda key, payload: rec.wire(time.monotonic() - t0, key, payload))
        err = console(stderr=True)
        err.print(f"recording fleet {name!r} to {out} (Ctrl-C to stop)")
        last = 0.0
        while args.duration is None or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
            now = time.monotonic() - t0
            if now - last >= 1.0 and not args.quiet:
                last = now
                c = rec.counts
                err.print(
                    f"t = {now:6.1f} s  members {len(rec.view.members):3d}  states {c['state']:7d}  "
                    f"commands {c['cmd']:4d}  obstacles {c['obstacle']:3d}  liveliness {c['alive']:4d}"
                )
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        fleet.close()
        if rec is not None:
            rec.close()
    print(f"wrote {out}: {sum(rec.counts.values()) if rec else 0} samples ({rec.counts if rec else {}})")
    return EXIT_OK


def _open_recording(args: argparse.Namespace) -> Any:
    """The recording of args.file; unusable input is a usage error (exit 2), warnings go to stderr."""
    from swarm.recording import RecordingError, open_recording

    try:
        rf = open_recording(args.file)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    return rf


def _warn(args: argparse.Namespace, rf: Any) -> None:
    for w in dict.fromkeys(rf.warnings):
        print(f"swarm {args.command}: warning: {w}", file=sys.stderr)
    rf.warnings.clear()


def cmd_plot(args: argparse.Namespace) -> int:
    """The paper-style figure (trajectories, distances) and metrics of a recording."""
    from swarm.recording import to_runlog
    from swarm.scoring.metrics import compute_metrics
    from swarm.scoring.plots import plot_run

    rf = _open_recording(args)
    rec, info = to_runlog(rf)
    _warn(args, rf)
    if not rec.t:
        raise UsageError(f"{args.file} holds no state the wire's decoder accepts: nothing to plot")
    out = Path(args.out) if args.out else Path(args.file).with_suffix("")
    out.mkdir(parents=True, exist_ok=True)
    png = plot_run(
        rec,
        out / f"{info['title']}.png",
        title=info["title"],
        duration_s=info["duration_s"],
        dd_ij_m=info["dd_ij_m"],
        c_m=info["c_m"],
    )
    metrics = compute_metrics(
        rec,
        scenario=info["title"],
        seed=info["seed"],
        duration_s=info["duration_s"],
        dd_ij_m=info["dd_ij_m"],
        c_m=info["c_m"],
        dt_s=info["dt_s"],
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    print(f"wrote {png} and {out / 'metrics.json'}")
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    """Play a recording to Foxglove or over Zenoh, or re-fly one agent with other parameters."""
    from swarm.recording import replay

    rf = _open_recording(args)
    _warn(args, rf)
    modes = [m for m in (args.zenoh, args.foxglove is not None, args.agent is not None) if m]
    if len(modes) != 1:
        raise UsageError("choose one of --zenoh, --foxglove[=PORT] or --agent ID (what-if)")
    if not args.rate > 0:
        raise UsageError("--rate must be positive")
    if args.agent is not None:
        from swarm.run.whatif import WhatIfError, what_if

        try:
            result = what_if(rf, args.agent, args.set or [], Path(args.out) if args.out else Path(args.file).parent)
        except WhatIfError as exc:
            raise UsageError(str(exc)) from None
        _warn(args, rf)
        print(result.summary())
        return EXIT_OK
    try:
        window = replay.Window.of(rf, args.start, args.end)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.zenoh:
        fleet = fleet_name(argparse.Namespace(fleet=args.fleet if args.fleet_given else replay.replay_fleet_name(rf)))
        with open_fleet(argparse.Namespace(**{**vars(args), "fleet": fleet})) as fl:
            print(f"replaying {args.file} over Zenoh as fleet {fleet!r} (Ctrl-C to stop)", file=sys.stderr)
            try:
                stats = replay.to_zenoh(rf, fl.session, fleet, window, rate=args.rate, loop=args.loop)
            except KeyboardInterrupt:
                stats = "interrupted"
    else:
        playback = replay.Playback(window, args.rate)
        opts = replay.foxglove_playback_options(window, playback)
        live = live_sink(args, f"swarm replay {Path(args.file).name}", **opts)
        try:
            stats = replay.to_foxglove(rf, live, window, playback, loop=args.loop, exit_at_end=args.exit_at_end)
        except KeyboardInterrupt:
            stats = "interrupted"
        finally:
            live.close()
    _warn(args, rf)
    print(f"replayed: {stats}")
    return EXIT_OK
