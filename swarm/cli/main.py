"""The `swarm` command's parser and dispatch: one sub-command per operation, thin over the library.

Exit codes: 0 success, 1 the fleet (or run) did not do what was asked, with the reason; 2 bad usage.
Logs go to stderr, data to stdout; `--json` prints machine-readable output; NO_COLOR is respected.
The verbs live by what they act on (`run_cmds`, `agent_keys`, `fleet_cmds`, `record_cmds`, `sitl_cmds`).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading
from typing import Any

from swarm.cli._common import EXIT_FAILED, EXIT_USAGE, FleetFailure, UsageError
from swarm.cli.agent_keys import cmd_agent, keys_verb
from swarm.cli.fence_cmds import add_fence_parser
from swarm.cli.fleet_cmds import (
    cmd_estop,
    cmd_land,
    cmd_obstacle,
    cmd_push,
    cmd_router,
    cmd_status,
    cmd_takeoff,
    cmd_target,
    cmd_watch,
)
from swarm.cli.record_cmds import cmd_plot, cmd_record, cmd_replay
from swarm.cli.run_cmds import cmd_demo, cmd_launch, cmd_sim
from swarm.cli.sitl_cmds import add_sitl_parser


# -- parser ------------------------------------------------------------------------------------
def _version() -> str:
    from swarm import __version__

    return __version__


def build_parser() -> argparse.ArgumentParser:
    """The `swarm` command's parser: one sub-command per operation."""
    from swarm.bus.options import connection_parent, verbosity_parent

    parser = argparse.ArgumentParser(
        prog="swarm",
        description="zenoh-swarm: a decentralised quadrotor fleet over Eclipse Zenoh (Belkadi et al. 2017).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging on stderr")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    common = verbosity_parent()
    conn = connection_parent(common)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _run_verbs(sub, common, conn)
    _node_verbs(sub, common, conn)
    _fleet_verbs(sub, conn)
    _record_verbs(sub, common, conn)
    add_sitl_parser(sub, common)
    return parser


def _run_verbs(sub: Any, common: argparse.ArgumentParser, conn: argparse.ArgumentParser) -> None:
    """`sim`, `demo`, `launch`: fly a scenario (swarm.cli.run_cmds)."""
    p = sub.add_parser("sim", parents=[common], help="run a scenario in one process, lockstep and deterministic")
    p.add_argument("scenario", help="scenario TOML file, e.g. scenarios/paper-4.4.toml")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--out", default=None, help="output directory (default ./swarm-sim/<scenario>)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    p.add_argument("--agents", type=int, default=None, metavar="N", help="override the scenario's agent count")
    p.add_argument("--mcap", metavar="FILE", help="also record the run to FILE (MCAP, log time = sim time)")
    _state_batch_option(p)
    _foxglove_option(p, "serve the run live to Foxglove (the simulation is then paced to real time)")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser(
        "demo", parents=[conn], help="paper experiment 4.4: 3 agent processes over Zenoh, metrics + plot"
    )
    p.add_argument("--out", default=None, help="output directory (default ./swarm-demo/)")
    p.add_argument("--seed", type=int, default=None, help="placement and PSO seed (default: the scenario's)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    secure_option(p)
    _mcap_options(p)
    # launch's options, fixed
    p.set_defaults(func=cmd_demo, router=False, agents=None, agents_per_process=1, vehicle="sim")
    p = sub.add_parser("launch", parents=[conn], help="one process per agent of a scenario; metrics + plot")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", default=None, help="output directory (default ./swarm-launch/<scenario>)")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    p.add_argument("--router", action="store_true", help="start a router and run the agents as its clients")
    p.add_argument("--agents", type=int, default=None, metavar="N", help="override the scenario's agent count")
    p.add_argument(
        "--agents-per-process",
        type=int,
        default=1,
        metavar="K",
        help="run K agents in each OS process (each its own session, token, planner, vehicle; default 1)",
    )
    p.add_argument(
        "--vehicle",
        choices=("sim", "mavlink"),
        default="sim",
        help="sim (default): the simulated quadrotor; mavlink: each agent flies a swarm sitl stand-in of its own",
    )
    secure_option(p)
    _mcap_options(p)
    p.set_defaults(func=cmd_launch)


def _node_verbs(sub: Any, common: argparse.ArgumentParser, conn: argparse.ArgumentParser) -> None:
    """`agent`, `router`, `keys`: start a node, or make the identities of a fleet."""
    from agents.live.entry import add_agent_options
    from swarm.bus.options import security_options

    p = sub.add_parser("agent", parents=[conn], help="run one agent process (until SIGINT / SIGTERM)")
    add_agent_options(p)
    p.set_defaults(func=cmd_agent)
    p = sub.add_parser("router", parents=[common], help="a Zenoh router for agents in --mode client")
    p.add_argument("--listen", metavar="ENDPOINT", default=None, help="default tcp/127.0.0.1:7447 (tls/ with --keys)")
    security_options(p.add_argument_group("security"), "--as, default 'router'")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join (repeatable)")
    p.add_argument(
        "--lease-ms",
        type=int,
        default=None,
        help="how long the router's clients wait for it (default 10000, swarm.bus.zenoh_config); agents keep their own",
    )
    p.add_argument("--print-config", action="store_true", help="print the JSON config (also for zenohd -c) and exit")
    p.set_defaults(func=cmd_router)
    keys_verb(sub, common)


def _waiting(p: argparse.ArgumentParser) -> None:
    p.add_argument("--wait", type=float, default=3.0, help="seconds to wait for acceptance (0: do not wait)")
    p.add_argument("--json", action="store_true")


def _fleet_verbs(sub: Any, conn: argparse.ArgumentParser) -> None:
    """`status`, `watch`, `target`, `push`, `takeoff`, `land`, `obstacle`: act on a live fleet (fleet_cmds)."""
    p = sub.add_parser("status", parents=[conn], help="members and their states")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_status)
    p = sub.add_parser("watch", parents=[conn], help="a live table of the fleet until Ctrl-C")
    p.add_argument("--interval", type=float, default=0.5, help="refresh period [s]")
    _foxglove_option(p, "also serve the fleet live to Foxglove")
    p.set_defaults(func=cmd_watch)
    p = sub.add_parser(
        "target", parents=[conn], help="send a target (X Y: the fleet's; ID X Y: one agent's own); waits for acceptance"
    )
    p.add_argument("where", nargs="+", metavar="[ID] X Y", help="X Y for the fleet, or ID X Y for one agent")
    p.add_argument("--agent", default=None, help="only this agent (default: the whole fleet); same as the ID form")
    p.add_argument("--radius", type=float, default=None, help="desired distance to the target dd_ip [m]")
    p.add_argument("--z", type=float, default=None, help="altitude [m] (default: the altitude in force)")
    _waiting(p)
    p.set_defaults(func=cmd_target)
    p = sub.add_parser("push", parents=[conn], help="disturb one simulated vehicle")
    p.add_argument("id")
    for name in ("dx", "dy", "dz", "dvx", "dvy", "dvz"):
        p.add_argument(f"--{name}", type=float, default=0.0)
    _waiting(p)
    p.set_defaults(func=cmd_push)
    p = sub.add_parser("takeoff", parents=[conn], help="take off")
    p.add_argument("--agent", default=None)
    p.add_argument("--z", type=float, default=1.0, help="altitude [m]")
    _waiting(p)
    p.set_defaults(func=cmd_takeoff)
    p = sub.add_parser("land", parents=[conn], help="land")
    p.add_argument("--agent", default=None)
    _waiting(p)
    p.set_defaults(func=cmd_land)
    p = sub.add_parser("estop", parents=[conn], help="emergency stop: descend at once, stay down until takeoff")
    p.add_argument("agent", nargs="?", default=None, metavar="ID", help="one agent (default: the whole fleet)")
    _waiting(p)
    p.set_defaults(func=cmd_estop)
    add_fence_parser(sub, conn)
    p = sub.add_parser("obstacle", parents=[conn], help="the world's obstacles: add circle|segment, rm, list")
    p.add_argument("action", choices=("add", "rm", "list"))
    p.add_argument("shape", nargs="?", help="add: circle X Y R | segment X1 Y1 X2 Y2 [R]; rm: OID")
    p.add_argument("values", nargs="*", help="coordinates [m]")
    p.add_argument("--oid", default=None, help="obstacle id for add (default: generated)")
    p.set_defaults(func=cmd_obstacle)


def _record_verbs(sub: Any, common: argparse.ArgumentParser, conn: argparse.ArgumentParser) -> None:
    """`record`, `plot`, `replay`: recordings (record_cmds)."""
    p = sub.add_parser("record", parents=[conn], help="record a live fleet to MCAP until --duration or Ctrl-C")
    p.add_argument("-o", "--output", default=None, metavar="FILE", help="default ./swarm-<fleet>-<date>.mcap")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    _state_batch_option(p)
    _foxglove_option(p, "also serve the fleet live to Foxglove")
    p.set_defaults(func=cmd_record)
    p = sub.add_parser("plot", parents=[common], help="paper-style figure and metrics of a recording")
    p.add_argument("file", help="an MCAP recording (swarm record, sim --mcap, launch, demo)")
    p.add_argument("--out", default=None, help="output directory (default: the file's name without .mcap)")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser(
        "replay", parents=[conn], help="play a recording to Foxglove or over Zenoh; what-if re-flight of an agent"
    )
    p.add_argument("file", help="an MCAP recording")
    p.add_argument("--zenoh", action="store_true", help="re-publish over Zenoh (as <fleet>-replay unless --fleet)")
    _foxglove_option(p, "serve to Foxglove with play, pause and seek")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1: real time)")
    p.add_argument("--start", type=float, default=None, metavar="S", help="from S seconds into the recording")
    p.add_argument("--end", type=float, default=None, metavar="S", help="up to S seconds into the recording")
    p.add_argument("--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    p.add_argument("--exit-at-end", action="store_true", help="--foxglove: stop serving at the end (default: Ctrl-C)")
    p.add_argument("--agent", default=None, metavar="ID", help="what-if: re-fly this agent against what it heard")
    p.add_argument(
        "--set", action="append", metavar="PARAM=VALUE", help="what-if: a planner parameter to change (repeatable)"
    )
    p.add_argument("--out", default=None, help="what-if: output directory (default: next to the file)")
    p.set_defaults(func=cmd_replay)



def secure_option(p: argparse.ArgumentParser) -> None:
    """`--secure` of `swarm launch` and `swarm demo`."""
    p.add_argument(
        "--secure",
        action="store_true",
        help="make a throwaway CA in OUT/keys and fly the fleet over mutual TLS with access control (a later run "
        "replaces only a folder an earlier --secure made)",
    )


def _foxglove_option(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--foxglove",
        nargs="?",
        const="default",
        default=None,
        metavar="[HOST:]PORT",
        help=f"{what}; WebSocket on 127.0.0.1:8765 unless given (write --foxglove=PORT before a positional)",
    )


def _mcap_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mcap", default=None, metavar="FILE", help="record the run here (default <out>/<scenario>.mcap)")
    p.add_argument("--no-mcap", action="store_true", help="do not record the run to MCAP")
    _state_batch_option(p)
    _foxglove_option(p, "serve the run live to Foxglove")


def _state_batch_s(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not 0.0 <= v <= 60.0:
        raise argparse.ArgumentTypeError(f"expected seconds from 0 to 60, got {text!r}")
    return v


def _state_batch_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--state-batch", type=_state_batch_s, default=1.0, metavar="S",
        help="the file's states in batches of up to S s of log time (default 1; 0: one MCAP message per state)",
    )  # fmt: skip


def _native_output_to_stderr() -> None:
    """What native code writes to the process's stdout (Zenoh's own log lines) goes to stderr; print keeps stdout.

    With `--json` stdout is one JSON document for a script: an error line that Zenoh's Rust side
    writes to file descriptor 1 (a dropped query, a closed link) would make it unreadable.
    """
    sys.stdout.flush()
    out = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = open(out, "w", encoding="utf-8", closefd=True)  # noqa: SIM115  # the process's stdout until exit


def main(argv: list[str] | None = None) -> int:
    """Run the `swarm` command on `argv` (default: the process's arguments); the exit code."""
    from pydantic import ValidationError

    if argv is None and threading.current_thread() is threading.main_thread():
        # a process started from a non-interactive shell inherits SIGINT ignored: Ctrl-C (and a
        # launcher's SIGINT) must still end `swarm record`, `watch`, `launch` cleanly
        signal.signal(signal.SIGINT, signal.default_int_handler)

    parser = build_parser()
    args = parser.parse_args(argv)
    args.fleet_given = any(a == "--fleet" or a.startswith("--fleet=") for a in (sys.argv[1:] if argv is None else argv))
    if argv is None and getattr(args, "json", False):
        _native_output_to_stderr()
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"swarm {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except FleetFailure as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except ValidationError as exc:  # a value the contract refuses, e.g. --radius -1
        err = exc.errors(include_url=False)[0]
        print(f"swarm {args.command}: error: {'.'.join(map(str, err['loc']))}: {err['msg']}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
