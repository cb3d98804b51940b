"""The `swarm` commands that start a node or make its identity: `agent` (one agent process) and `keys`.

`agent` runs `agents.live.entry` in this process, which makes this module part of the operator's side.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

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
KEYS_HELP = """\
A fleet's keys, kept like ssh keys. DIR holds ca.pem, one NAME.pem and NAME.key (mode 0600) per
identity and roster.json; the CA's private key is kept apart, in DIR/ca/ca.key (folder 0700) or the
folder of --ca-dir, and no node ever needs it. Give each machine only what its node loads:
`swarm keys export DIR NAME OUT`. A node refuses a private key that its group or others may read
(fix: chmod 600 FILE) and warns when its keys folder holds the CA's key."""


def keys_verb(sub: Any, common: argparse.ArgumentParser) -> None:
    """The parser of `swarm keys`: init, add, export, list."""
    p = sub.add_parser(
        "keys",
        parents=[common],
        help="a fleet's CA, identities and roster: init, add, export, list",
        description=KEYS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ks = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    k = ks.add_parser("init", help="a CA (its key apart) and identities: the agents, operator, observer (--router)")
    k.add_argument("dir", help="keys directory to create (mode 0700, private keys 0600)")
    k.add_argument("--fleet", default=os.environ.get("SWARM_FLEET", "demo"), help="fleet name (env SWARM_FLEET)")
    k.add_argument("--agents", required=True, help="agent ids, comma-separated, e.g. a1,a2,a3")
    k.add_argument("--hosts", default=None, help="SANs of the certificates (default 127.0.0.1,localhost)")
    k.add_argument(
        "--router",
        nargs="?",
        const="router",
        default=None,
        metavar="NAME",
        help="also a router identity NAME (default 'router'); without it there is none, and no node trusts a relay",
    )
    k.add_argument("--ca-dir", default=None, metavar="CA_DIR", help="where the CA's key goes (default DIR/ca/)")
    k = ks.add_parser("add", help="sign one more identity with the fleet's CA key")
    k.add_argument("dir")
    k.add_argument("name", help="identity name (an agent's is its --id)")
    k.add_argument("--role", required=True, choices=("agent", "operator", "observer", "router", "host"))
    k.add_argument(
        "--speaks-for",
        default=None,
        metavar="IDS",
        help="a host's agents, comma-separated: the process of that host runs them over one session and may speak "
        "for them, and for no other agent",
    )
    k.add_argument("--hosts", default=None, help="SANs (default: the roster's hosts)")
    k.add_argument("--ca-dir", default=None, metavar="CA_DIR", help="the CA's folder (default DIR/ca/, or DIR/ca.key)")
    k = ks.add_parser("export", help="what one node needs, in a folder of its own: ca.pem, NAME.pem, NAME.key, roster")
    k.add_argument("dir")
    k.add_argument("name", help="the identity to export")
    k.add_argument("out", help="folder to write (made mode 0700; refused if not empty)")
    k.add_argument("--force", action="store_true", help="replace an earlier export in OUT (nothing else)")
    k = ks.add_parser("list", help="the identities, their roles and whether their files check out")
    k.add_argument("dir")
    k.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_keys)


def _names(text: str, what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError(f"{what} needs at least one name (comma-separated)")
    return names


def _keys_init(args: argparse.Namespace, hosts: list[str] | None) -> None:
    from swarm.security import init_keys

    roster = init_keys(
        args.dir, fleet_name(args), _names(args.agents, "--agents"), hosts, router=args.router, ca_dir=args.ca_dir
    )
    names = ", ".join(f"{m.name} ({m.role})" for m in roster.members)
    ca = args.ca_dir or f"{args.dir}/ca"
    print(f"fleet {roster.fleet!r}: identities {names} in {args.dir}; the CA's key in {ca}", file=sys.stderr)
    if args.router is None:
        print("no router identity (give --router NAME, or `swarm keys add DIR NAME --role router`)", file=sys.stderr)


def _keys_list(args: argparse.Namespace) -> int:
    from swarm.security import list_identities

    rows = list_identities(args.dir)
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


def cmd_keys(args: argparse.Namespace) -> int:
    """A fleet's keys directory: `init` (CA apart + identities + roster), `add`, `export` one node's, `list`."""
    from swarm.security import KeysError, add_identity, export_identity

    hosts = _names(args.hosts, "--hosts") if getattr(args, "hosts", None) else None
    try:
        if args.action == "init":
            _keys_init(args, hosts)
        elif args.action == "add":
            if (args.role == "host") != bool(args.speaks_for):
                raise UsageError("--speaks-for IDS goes with --role host, and a host needs it")
            agents = _names(args.speaks_for, "--speaks-for") if args.speaks_for else ()
            m = add_identity(args.dir, args.name, args.role, hosts, ca_dir=args.ca_dir, agents=tuple(agents))
            also = f", speaking for {', '.join(m.agents)}" if m.agents else ""
            print(f"added {m.name} ({m.role}{also}) to {args.dir}", file=sys.stderr)
        elif args.action == "export":
            files = export_identity(args.dir, args.name, args.out, force=args.force)
            print(f"{args.name}'s node keys in {args.out}: {', '.join(f.name for f in files)}", file=sys.stderr)
        else:
            return _keys_list(args)
    except (KeysError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    return EXIT_OK
