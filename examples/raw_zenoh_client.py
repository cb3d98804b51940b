"""A fleet client with plain zenoh-python and msgpack, no `swarm` import: the wire contract is all it needs.

It uses the keys and QoS of docs/contract.md, "Keys": a liveliness get on `swarm/<fleet>/alive/*` (the
members), a get on `swarm/<fleet>/state/**` (each agent's state, a msgpack map: "State"), and a target
command map ("Commands") put on `swarm/<fleet>/cmd/target` with the command QoS, from a client session
with multicast scouting off. Start a fleet first (as below, or `swarm launch`), then run it:

    swarm agent --id uav0 --x0 -1.5 & swarm agent --id uav1 --x0 1.5 & swarm agent --id uav2 --y0 2 &
    python examples/raw_zenoh_client.py --x 0.5 --y -0.5 [--fleet demo] [--connect tcp/127.0.0.1:7450]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
import uuid

import msgpack
import zenoh

SEEDS = [f"tcp/127.0.0.1:{7450 + i}" for i in range(8)]  # where agents started with no flags listen
CMD_ENCODING = zenoh.Encoding("application/msgpack;swarm.cmd.v1")
CMD_QOS = {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.INTERACTIVE_HIGH}


def _states(session: zenoh.Session, prefix: str) -> list[tuple[str, dict]]:  # (key, map): one per agent
    replies = session.get(f"{prefix}/state/**", timeout=1.0)
    return [(str(r.ok.key_expr), msgpack.unpackb(r.ok.payload.to_bytes())) for r in replies if r.ok]


def main(argv: list[str] | None = None) -> int:
    """List the members, print their states, send a target and wait until every member accepted it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="demo", help="fleet name (default: demo)")
    ap.add_argument("--connect", action="append", metavar="ENDPOINT", help="an agent or router (repeatable)")
    ap.add_argument("--x", type=float, default=0.0, help="target x [m]")
    ap.add_argument("--y", type=float, default=0.0, help="target y [m]")
    ap.add_argument("--radius", type=float, default=None, help="dd_ip [m] (default: the agents' own)")
    args = ap.parse_args(argv)
    if not re.fullmatch(r"[a-z0-9][a-z0-9_-]{0,31}", args.fleet):  # docs/contract.md, "Names": no key characters
        ap.error(f"bad fleet name {args.fleet!r}")
    prefix = f"swarm/{args.fleet}"
    endpoints = args.connect or SEEDS
    cfg = {"mode": "client", "connect": {"endpoints": endpoints}, "scouting": {"multicast": {"enabled": False}}}
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except Exception as exc:  # a client fails at once when no endpoint answers
        print(f"no agent or router reachable at {endpoints}: {exc}", file=sys.stderr)
        return 1
    with session:
        alive = session.liveliness().get(f"{prefix}/alive/*", timeout=2.0)
        members = sorted(str(r.ok.key_expr).rsplit("/", 1)[1] for r in alive if r.ok)
        print(f"members: {', '.join(members) or '-'}")
        for key, st in sorted(_states(session, prefix), key=lambda kv: kv[1]["id"]):  # key .../state/<cx>/<cy>/<id>
            x, y, z = st["pos_m"]
            print(f"  {st['id']}: pos_m ({x:+.2f}, {y:+.2f}, {z:.2f})  mode {st['mode']}  on {key}")

        cmd = {"v": 1, "cmd_id": uuid.uuid4().hex[:16], "x_m": args.x, "y_m": args.y}
        if args.radius is not None:
            cmd["radius_m"] = args.radius
        session.put(f"{prefix}/cmd/target", msgpack.packb(cmd), encoding=CMD_ENCODING, express=False, **CMD_QOS)
        print(f"sent target ({args.x:g}, {args.y:g}) cmd_id {cmd['cmd_id']}")

        deadline = time.monotonic() + 5.0  # acceptance shows in the states: poll them, with a deadline
        while True:
            accepted = sorted(st["id"] for _, st in _states(session, prefix) if st["cmd_id"] == cmd["cmd_id"])
            if set(members) <= set(accepted) or time.monotonic() >= deadline:
                break
            time.sleep(0.1)
    missing = sorted(set(members) - set(accepted))
    print(f"accepted: {', '.join(accepted) or '-'}")
    print(f"missing:  {', '.join(missing) or '-'}")
    return 0 if members and not missing else 1


if __name__ == "__main__":
    sys.exit(main())
