"""The agent's command line: `python -m agents --id uav0 ...`, also run by `swarm agent`.

The options and their parsing live here, beside the agent, so the agent process never imports the
operator's tools; `swarm agent` adds the same options to its own sub-command and calls `run`.
Exit codes as `swarm`'s: 0 after a clean stop, 1 when the agent could not run, 2 for bad usage.
"""

from __future__ import annotations

import argparse
import logging
import sys

from swarm.bus.options import connection_parent, verbosity_parent
from swarm.bus.zenoh_config import DEFAULT_LEASE_MS

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def add_agent_options(p: argparse.ArgumentParser) -> None:
    """The options of one agent (besides the connection options)."""
    p.add_argument("--id", required=True, help="agent id, e.g. uav0")
    p.add_argument("--x0", type=float, default=None, help="start x [m]")
    p.add_argument("--y0", type=float, default=None, help="start y [m]")
    p.add_argument("--config", default=None, help="agent TOML config (AgentConfig fields)")
    p.add_argument("--seed", type=int, default=None, help="PSO seed")
    p.add_argument("--no-takeoff", action="store_true", help="stay landed until a takeoff command")
    p.add_argument(
        "--all-states",
        action="store_true",
        help="subscribe to every state of the fleet instead of the 3 x 3 cells around the agent",
    )
    p.add_argument(
        "--lease-ms",
        type=int,
        default=DEFAULT_LEASE_MS,
        help=f"Zenoh lease: a frozen agent leaves after it (default {DEFAULT_LEASE_MS})",
    )
    p.add_argument(
        "--impair",
        default=None,
        metavar="SPEC",
        help="test tool: emulate a bad network on the receive path of states, e.g. delay_s=0.3,jitter_s=0.05,loss=0.2",
    )
    p.add_argument(
        "--inject",
        action="append",
        default=None,
        metavar="WHAT",
        help="test tool: fault_after_s=S (an unhandled error S s after the start) or busy=COST_S:UNTIL_S "
        "(COST_S of CPU in every step until UNTIL_S); repeatable",
    )
    p.add_argument(
        "--vehicle",
        default=None,
        metavar="SPEC",
        help="what it flies: sim (default), mavlink:udp://127.0.0.1:14540 (listen, as MAVSDK's udp://), "
        "mavlink:udpout://HOST:PORT or mavlink:serial:///dev/ttyX:BAUD (docs/vehicles.md)",
    )
    p.add_argument("--vehicle-sysid", type=int, default=None, metavar="N", help="the autopilot's system id (1)")
    p.add_argument(
        "--vehicle-origin",
        default=None,
        metavar="X,Y,Z",
        help="where the autopilot's local origin (home) is in the fleet's frame [m] (0,0,0)",
    )
    p.add_argument(
        "--vehicle-heading",
        type=float,
        default=None,
        metavar="DEG",
        help="bearing of the fleet's +y axis clockwise from the autopilot's north [deg] (0)",
    )
    p.add_argument(
        "--vehicle-estop",
        choices=("land", "terminate"),
        default=None,
        help="what an emergency stop asks of the autopilot: land (default) or terminate the flight",
    )
    p.add_argument(
        "--mode",
        choices=("peer", "client"),
        default="peer",
        help="peer (default: a mesh with the others) or client of the routers given with --connect",
    )


def parse_injections(items: list[str]) -> dict[str, object]:
    """`--inject` options as AgentConfig fields; ValueError (a usage error) naming what is wrong."""
    out: dict[str, object] = {}
    for item in items:
        name, _, value = item.partition("=")
        try:
            if name == "fault_after_s":
                out["inject_fault_after_s"] = float(value)
            elif name == "busy":
                cost, until = value.split(":")
                out["inject_busy"] = (float(cost), float(until))
            elif name == "weaken" and value:
                out["inject_weaken"] = tuple(value.split("+"))
            else:
                raise ValueError
        except ValueError:
            raise ValueError(
                f"--inject {item!r}: expected fault_after_s=S, busy=COST_S:UNTIL_S or weaken=DEFENCE[+DEFENCE...]"
            ) from None
    return out


def parse_origin(text: str | None) -> tuple[float, float, float] | None:
    """`--vehicle-origin X,Y,Z` as three floats; ValueError (a usage error) naming the form."""
    if text is None:
        return None
    try:
        x, y, z = (float(c) for c in text.split(","))
    except ValueError:
        raise ValueError(f"--vehicle-origin {text!r}: expected X,Y,Z in metres, e.g. 5,-3,0") from None
    return x, y, z


def build_parser() -> argparse.ArgumentParser:
    """The parser of `python -m agents`: the options of `swarm agent`."""
    parser = argparse.ArgumentParser(
        prog="swarm agent",
        parents=[connection_parent(verbosity_parent())],
        description="Run one agent process (until SIGINT / SIGTERM).",
    )
    add_agent_options(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run the agent that `args` describes; ValueError (bad usage, exit code 2) before it starts.

    numba imports SciPy's BLAS wrappers whenever SciPy is installed (it is, with the dev extra); an
    agent never uses them, and they cost tens of MiB of RSS per process, so SciPy is hidden from it.
    The kernels are those compiled ahead of time when the cache holds them (`agents.compiled`).
    """
    sys.modules.setdefault("scipy", None)  # type: ignore[arg-type]
    from agents.compiled import prefer_compiled
    from agents.live.footprint import lean_zenoh_runtime

    kernels = prefer_compiled()  # before any kernel module: without numba when they are compiled ahead
    logging.getLogger("swarm.agent").info("%s: kernels: %s", args.id, kernels)
    lean_zenoh_runtime()
    from agents.config import load_agent_config
    from agents.live.link import LinkOptions
    from agents.live.runtime import run_agent
    from swarm.security import checked_keys
    from swarm.wire.keys import check_name

    cfg = load_agent_config(
        args.config,
        id=args.id,
        fleet=check_name(args.fleet, "fleet"),
        x0_m=args.x0,
        y0_m=args.y0,
        seed=args.seed,
        auto_takeoff=False if args.no_takeoff else None,
        state_filter="all" if args.all_states else None,
        impair=args.impair,
        vehicle=args.vehicle,
        vehicle_sysid=args.vehicle_sysid,
        vehicle_origin_m=parse_origin(args.vehicle_origin),
        vehicle_heading_deg=args.vehicle_heading,
        vehicle_estop=args.vehicle_estop,
        **parse_injections(args.inject or []),
    )
    if args.mode == "client" and args.listen:
        raise ValueError("--listen makes no sense with --mode client (a client listens on nothing)")
    if args.as_ not in (None, args.id):
        raise ValueError(f"an agent's identity is its --id ({args.id!r}): --as {args.as_} makes no sense here")
    listen = [args.listen] if args.listen else None
    client = args.mode == "client" and not cfg.weakened("router_only")  # a client's roster must hold a router
    keys_dir = checked_keys(args, args.id, cfg.fleet, listen, args.connect, client=client)  # tls/ only, an identity
    link = LinkOptions(
        mode=args.mode,
        listen=listen,
        connect=args.connect or None,
        multicast=args.multicast,
        zenoh_config=args.zenoh_config,
        lease_ms=args.lease_ms,
        keys=keys_dir,
        identity=args.id if keys_dir else None,
    )
    try:
        return run_agent(cfg, link)
    except (RuntimeError, ValueError) as exc:  # the session could not open: not a usage error
        print(f"swarm agent: error: {exc}", file=sys.stderr)
        return EXIT_FAILED


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: the process's arguments), set up logging and run the agent."""
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * getattr(args, "verbose", 0)
    logging.basicConfig(level=level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run(args)
    except ValueError as exc:
        print(f"swarm agent: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
