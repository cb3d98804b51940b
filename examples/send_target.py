"""Send the fleet a target with `Fleet.set_target`, then follow it until every agent has arrived.

`set_target(x_m, y_m, radius_m=...)` puts one target command on `swarm/<fleet>/cmd/target` and waits up
to `wait_s` for every member's state to show the command's id: it returns a `CommandResult` with the
`accepted` and the `missing` agents. The agents then form around the target on the circle of radius
dd_ip (by default 1 m for a fleet), each reporting `goal_status` "going", then "arrived" (within 0.1 m).

Start a fleet first (`swarm launch` with a scenario, or by hand as below), then run it:

    swarm agent --id uav0 --x0 -1.5 & swarm agent --id uav1 --x0 1.5 & swarm agent --id uav2 --y0 2 &
    python examples/send_target.py --x 1 --y 0.5 --radius 1 [--fleet demo] [--connect tcp/127.0.0.1:7450]

Exit code 1 if an agent did not accept the command, or not every agent arrived within --timeout.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import swarm


def main(argv: list[str] | None = None) -> int:
    """Send the target, report who accepted it, then poll the states until all arrived or the deadline."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="demo", help="fleet name (default: demo)")
    ap.add_argument("--connect", action="append", metavar="ENDPOINT", help="an agent or router (repeatable)")
    ap.add_argument("--x", type=float, default=0.0, help="target x [m]")
    ap.add_argument("--y", type=float, default=0.0, help="target y [m]")
    ap.add_argument("--radius", type=float, default=None, help="dd_ip [m] (default: the agents' own, 1 m)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for every agent to arrive")
    args = ap.parse_args(argv)

    try:
        fleet = swarm.Fleet.connect(fleet=args.fleet, connect=args.connect)
    except swarm.FleetError as exc:
        print(exc, file=sys.stderr)
        return 1
    with fleet:
        result = fleet.set_target(args.x, args.y, radius_m=args.radius, wait_s=5.0)
        print(f"target ({args.x:g}, {args.y:g}) cmd_id {result.cmd_id}")
        print(f"accepted: {', '.join(result.accepted) or '-'}")
        print(f"missing:  {', '.join(result.missing) or '-'}")
        if not result.ok or not result.accepted:
            return 1

        deadline = time.monotonic() + args.timeout
        last_print = -math.inf
        while True:
            states = {a: s for a, s in fleet.states().items() if a in result.accepted and s.target_m is not None}
            done = sorted(a for a, s in states.items() if s.goal_status == "arrived")
            if time.monotonic() - last_print >= 1.0 or len(done) == len(result.accepted):
                last_print = time.monotonic()
                left = {a: abs(math.dist(s.pos_m[:2], s.target_m[:2]) - s.radius_m) for a, s in states.items()}
                togo = ", ".join(f"{a} {states[a].goal_status} {d:.2f} m" for a, d in left.items())
                print(f"arrived {len(done)}/{len(result.accepted)}: {togo}", flush=True)
            if len(done) == len(result.accepted):
                return 0
            if time.monotonic() >= deadline:
                print(f"not every agent arrived within {args.timeout:g} s", file=sys.stderr)
                return 1
            time.sleep(0.2)


if __name__ == "__main__":
    sys.exit(main())
