"""Read a running fleet with `swarm.Fleet`: its members, and each agent's position, mode, goal and health.

`swarm.Fleet.connect(fleet=..., connect=[...])` opens a Zenoh client session attached to one agent or
router (by default the local seed range `tcp/127.0.0.1:7450-7457`, where agents started with no flags
listen); through it the client sees the whole fleet. `members()` lists the live liveliness tokens,
`states()` gets every agent's latest state, validated, as `swarm.wire.messages.StateMsg`.

Start a fleet first, then run it:

    swarm agent --id uav0 --x0 -1.5 & swarm agent --id uav1 --x0 1.5 & swarm agent --id uav2 --y0 2 &
    python examples/read_fleet.py                                  # fleet "demo", the local seed range
    python examples/read_fleet.py --fleet demo --connect tcp/127.0.0.1:7450
"""

from __future__ import annotations

import argparse
import sys

import swarm


def main(argv: list[str] | None = None) -> int:
    """Print the fleet's members and one line per agent state; exit 1 if no agent answers."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="demo", help="fleet name (default: demo)")
    ap.add_argument("--connect", action="append", metavar="ENDPOINT", help="an agent or router (repeatable)")
    args = ap.parse_args(argv)

    try:
        fleet = swarm.Fleet.connect(fleet=args.fleet, connect=args.connect)
    except swarm.FleetError as exc:  # nothing listens there: the message says what to start
        print(exc, file=sys.stderr)
        return 1
    with fleet:
        members = fleet.members(timeout_s=2.0)
        states = fleet.states(timeout_s=2.0)
    print(f"fleet {args.fleet}: {len(members)} members: {', '.join(members) or '-'}")
    for aid, st in states.items():
        x, y, z = st.pos_m
        health = "-" if st.health is None else st.health.summary()  # "ok", or what is late, lost, slowed
        print(f"  {aid}: ({x:+.2f}, {y:+.2f}, {z:.2f}) m  mode {st.mode}  goal {st.goal_status}  health {health}")
    return 0 if states else 1


if __name__ == "__main__":
    sys.exit(main())
