"""Command-line options shared by the `swarm` command and the agent entry point (`python -m agents`).

Both parse the same connection options, so they are declared once, here, in the library: the
agent's entry point then needs nothing of the operator's command.
"""

from __future__ import annotations

import argparse
import os


def verbosity_parent() -> argparse.ArgumentParser:
    """A parent parser with ``-v/--verbose`` (counted; left unset so a top-level ``-v`` still counts)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more logging on stderr (-v info, -vv debug)"
    )
    return common


def connection_parent(common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """A parent parser with the connection options: fleet, endpoints, a Zenoh config, multicast, keys."""
    conn = argparse.ArgumentParser(add_help=False, parents=[common])
    g = conn.add_argument_group("connection")
    g.add_argument(
        "--fleet", default=os.environ.get("SWARM_FLEET", "demo"), help="fleet name (env SWARM_FLEET, default 'demo')"
    )
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7450 (repeatable; default: the local seed range)",
    )
    g.add_argument("--listen", metavar="ENDPOINT", help="Zenoh endpoint to listen on (agents)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config merged under ours")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (LAN; off by default)")
    security_options(g, "operator tools: --as, default 'operator'; an agent: its --id")
    return conn


def security_options(group: argparse._ActionsContainer, whose: str) -> None:
    """`--keys`, `--as` and `--insecure` (every verb that opens a Zenoh session)."""
    group.add_argument(
        "--keys",
        metavar="DIR",
        default=None,
        help="a fleet's keys directory (`swarm keys init`): mutual TLS as this node's identity and access control",
    )
    group.add_argument("--as", dest="as_", metavar="NAME", default=None, help=f"identity in --keys ({whose})")
    group.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening on a non-loopback address without --keys (no authentication: anyone reaching it "
        "can read and command the fleet)",
    )
