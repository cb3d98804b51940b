"""The `swarm sitl` command: one stand-in autopilot (sim/mavlink/) on loopback until SIGINT / SIGTERM.

Which side listens: like PX4's SITL, the stand-in sends to a ground station's port (`--port`,
default 14540 + sysid - 1, where MAVSDK listens with `udpin://127.0.0.1:PORT`), and it also listens
on a port of its own (`--listen-port`, default a free one; the line it prints names it), where a
ground station may send first with `udpout://127.0.0.1:PORT` and be answered. `--port 0` sends
only to those who sent first. Both sides are 127.0.0.1. On its way out it prints one line, `swarm sitl: stats
{...}`: the setpoints it took and their rates, the commands and the acks it sent (`StandIn.stats`).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import TYPE_CHECKING

from swarm.cli._common import EXIT_OK, UsageError

if TYPE_CHECKING:
    from sim.mavlink.standin import StandInConfig


def add_sitl_parser(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    """`swarm sitl`'s options."""
    p = sub.add_parser(
        "sitl", parents=[common], help="a stand-in MAVLink autopilot (PX4 or ArduPilot) over the simulated quadrotor"
    )
    p.add_argument("--sysid", type=int, default=1, help="its MAVLink system id, 1 to 255 (default 1)")
    p.add_argument(
        "--port", type=int, default=None, metavar="P",
        help="the ground station's UDP port on 127.0.0.1 it sends to (default 14540 + sysid - 1; 0: none)",
    )  # fmt: skip
    p.add_argument(
        "--listen-port", type=int, default=0, metavar="L", help="its own UDP port on 127.0.0.1 (default: a free one)"
    )
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4", help="the personality (default px4)")
    p.add_argument("--not-ready", default=None, metavar="REASON", help="refuse to arm, saying REASON")
    p.add_argument(
        "--loss-action", choices=("hold", "land"), default="hold",
        help="PX4: what it does when offboard setpoints stop (COM_OBL_RC_ACT; default hold)",
    )  # fmt: skip
    p.add_argument(
        "--home", default=None, metavar="LAT,LON,ALT",
        help="where it starts: degrees, degrees, metres above sea level (default PX4 SITL's, 47.397742,8.545594,488)",
    )  # fmt: skip
    p.set_defaults(func=cmd_sitl)


def _config(args: argparse.Namespace) -> StandInConfig:
    """The stand-in's configuration from the options; UsageError (exit 2) on a bad one."""
    from sim.mavlink.frames import parse_home
    from sim.mavlink.standin import PX4_SITL_HOME, StandInConfig

    if not 1 <= args.sysid <= 255:
        raise UsageError(f"--sysid must be from 1 to 255, got {args.sysid}")
    port = 14540 + args.sysid - 1 if args.port is None else args.port
    for name, value in (("--port", port), ("--listen-port", args.listen_port)):
        if not 0 <= value <= 65535:
            raise UsageError(f"{name} must be a UDP port (0 to 65535), got {value}")
    try:
        home = PX4_SITL_HOME if args.home is None else parse_home(args.home)
    except ValueError as exc:
        raise UsageError(f"--home: {exc}") from None
    return StandInConfig(
        sysid=args.sysid,
        autopilot=args.autopilot,
        gcs_port=port or None,
        listen_port=args.listen_port,
        home=home,
        not_ready=args.not_ready,
        loss_action=args.loss_action,
    )


def cmd_sitl(args: argparse.Namespace) -> int:
    """Run one stand-in until SIGINT or SIGTERM, then close its socket and exit 0."""
    try:
        from sim.mavlink.standin import StandIn
    except ImportError as exc:
        raise UsageError(str(exc)) from None
    config = _config(args)
    try:
        standin = StandIn(config)
    except OSError as exc:
        raise UsageError(f"cannot listen on 127.0.0.1:{config.listen_port}: {exc}") from None
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    sends = f", sending to 127.0.0.1:{config.gcs_port}" if config.gcs_port else ""
    print(
        f"swarm sitl: {config.autopilot} stand-in, system {config.sysid}, listening on udp 127.0.0.1:{standin.port}"
        f"{sends}",
        flush=True,
    )
    try:
        standin.run(stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"swarm sitl: stats {json.dumps(standin.stats())}", flush=True)
    print("swarm sitl: stopped", file=sys.stderr)
    return EXIT_OK
