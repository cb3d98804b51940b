"""`swarm fence set|clear|show`: the fleet's geofence (docs/contract.md, "Fence")."""

from __future__ import annotations

import argparse
import json
import math
import re
from typing import Any

from swarm.cli._common import EXIT_FAILED, EXIT_OK, UsageError, open_fleet


def add_fence_parser(sub: Any, conn: argparse.ArgumentParser) -> None:
    """The parser of `swarm fence`."""
    p = sub.add_parser("fence", parents=[conn], help="the geofence: set X,Y X,Y X,Y ... | clear | show")
    p.add_argument("action", choices=("set", "clear", "show"))
    p.add_argument("vertices", nargs="*", metavar="X,Y", help="set: the polygon's vertices in order (at least 3) [m]")
    p.add_argument("--z-min", type=float, default=0.0, help="set: the floor [m] (default 0)")
    p.add_argument("--z-max", type=float, default=None, help="set: the ceiling [m] (default none)")
    p.add_argument("--json", action="store_true", help="show: the fence message as JSON")
    p.set_defaults(func=cmd_fence)
    # "-6,-4" is a vertex, not an option: argparse takes words that look like negative numbers as values
    p._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.\d+$|^-?[\d.]+,-?[\d.]+$")


def _vertex(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"fence: a vertex is X,Y in metres, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise UsageError(f"fence: a vertex must be finite, got {text!r}")
    return x, y


def cmd_fence(args: argparse.Namespace) -> int:
    """`swarm fence set|clear|show`: put, delete or read the fence the agents hold."""
    if args.action == "set":
        polygon = [_vertex(v) for v in args.vertices]
        if len(polygon) < 3:
            raise UsageError("fence set: at least 3 vertices X,Y")
    elif args.vertices:
        raise UsageError(f"fence {args.action}: takes no vertices")
    with open_fleet(args) as fleet:
        if args.action == "set":
            try:
                msg = fleet.set_fence(polygon, z_min_m=args.z_min, z_max_m=args.z_max)
            except ValueError as exc:  # the message's own checks: area, crossing edges, z_max above z_min
                raise UsageError(f"fence set: {exc}") from None
            print(f"fence: set, {len(msg.polygon_m)} vertices")
            return EXIT_OK
        if args.action == "clear":
            fleet.clear_fence()
            print("fence: cleared")
            return EXIT_OK
        msg = fleet.fence()
    if msg is None:
        print("null" if args.json else "fence: none held by the agents")
        return EXIT_OK if args.json else EXIT_FAILED
    if args.json:
        print(json.dumps(msg.model_dump()))
    else:
        ceiling = "none" if msg.z_max_m is None else f"{msg.z_max_m:g} m"
        pts = " ".join(f"{x:g},{y:g}" for x, y in msg.polygon_m)
        print(f"fence: {pts}  floor {msg.z_min_m:g} m, ceiling {ceiling}")
    return EXIT_OK
