"""The `swarm` commands that start a node or make its identity: `agent` (one agent process) and `keys`.

`agent` runs `agents.live.entry` in this process, which makes this module part of the operator's side.
"""

from __future__ import annotations

import argparse
import json
import sys

from swarm.cli._common import EXIT_FAILED, EXIT_OK, UsageError, console, fleet_name


# -- agent ----------------------------------------------------------------------------------------
def cmd_agent(args: argparse.Namespace) -> int:
    """One agent process: runs until SIGINT / SIGTERM, then leaves cleanly (`agents.live.entry`)."""
    from agents.live.entry import run

    try:
        return run(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


# -- keys --------------------------------------------------------------------------------------
def _names(text: str, what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError(f"{what} needs at least one name (comma-separated)")
    return names


def cmd_keys(args: argparse.Namespace) -> int:
    """A fleet's keys directory: `init` (CA + identities + roster), `add` one identity, `list` them."""
    from swarm.security import KeysError, add_identity, init_keys, list_identities

    hosts = _names(args.hosts, "--hosts") if getattr(args, "hosts", None) else None
    try:
        if args.action == "init":
            roster = init_keys(args.dir, fleet_name(args), _names(args.agents, "--agents"), hosts)
            names = ", ".join(f"{m.name} ({m.role})" for m in roster.members)
            print(f"fleet {roster.fleet!r}: CA and identities {names} in {args.dir}", file=sys.stderr)
            return EXIT_OK
        if args.action == "add":
            m = add_identity(args.dir, args.name, args.role, hosts)
            print(f"added {m.name} ({m.role}) to {args.dir}", file=sys.stderr)
            return EXIT_OK
        rows = list_identities(args.dir)
    except (KeysError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        from rich.table import Table

        t = Table(title=f"identities in {args.dir}")
        for col in ("name", "role", "expires", "check"):
            t.add_column(col)
        for r in rows:
            t.add_row(r["name"], r["role"], r.get("expires", "-"), "ok" if r["ok"] else r["problem"])
        console().print(t)
    return EXIT_OK if all(r["ok"] for r in rows) else EXIT_FAILED
