"""The `swarm` commands that act on a live fleet: status, watch, target, push, takeoff, land, obstacle, router.

Each opens a `swarm.Fleet` client, does one thing and exits with `swarm`'s codes: 0 success, 1 the
fleet did not do what was asked (with the reason), 2 bad usage. `swarm.cli` builds the parser.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from swarm.cli._common import (
    EXIT_FAILED,
    EXIT_OK,
    FleetFailure,
    UsageError,
    checked,
    console,
    open_fleet,
    recorder,
    secure_links,
)


# -- fleet: agent, status, watch, target, push, takeoff, land, obstacle ----------------------------
def state_row(st: Any) -> dict[str, Any]:
    """One state as the JSON row `swarm status --json` prints."""
    return {
        "id": st.id,
        "mode": st.mode,
        "pos_m": [round(v, 3) for v in st.pos_m],
        "vel_mps": [round(v, 3) for v in st.vel_mps],
        "ref_m": [round(v, 3) for v in st.ref_m],
        "target_m": None if st.target_m is None else list(st.target_m),
        "radius_m": st.radius_m,
        "neighbours": list(st.neighbours),
        "cost": round(st.cost, 4),
        "cmd_id": st.cmd_id,
        "seq": st.seq,
        "rejected": st.rejected,
        "deadline_misses": st.deadline_misses,
        "goal_status": st.goal_status,
        "health": None if st.health is None else st.health.model_dump(),
    }


def _status_table(members: list[str], states: dict[str, Any]) -> Any:
    from rich.table import Table

    t = Table(title=f"{len(members)} member(s)")
    cols = ("id", "mode", "x [m]", "y [m]", "z [m]", "target", "goal", "neighbours", "cost", "rejected", "late")
    cols += ("health",)
    for col in cols:
        t.add_column(col, justify="right")
    for aid in sorted(set(members) | set(states)):
        st = states.get(aid)
        if st is None:
            t.add_row(aid, "(no state)", *[""] * (len(cols) - 2))
            continue
        tgt = "-" if st.target_m is None else f"({st.target_m[0]:g}, {st.target_m[1]:g})"
        t.add_row(
            aid,
            st.mode,
            f"{st.pos_m[0]:.2f}",
            f"{st.pos_m[1]:.2f}",
            f"{st.pos_m[2]:.2f}",
            tgt,
            st.goal_status,
            ",".join(st.neighbours) or "-",
            f"{st.cost:.3f}",
            str(st.rejected),
            str(st.deadline_misses),
            "-" if st.health is None else st.health.summary(),
        )
    return t


def cmd_status(args: argparse.Namespace) -> int:
    """`swarm status`: the members and their states, as a table or JSON; exit 1 when no agent is alive."""
    with open_fleet(args) as fleet:
        members, states = fleet.members(), fleet.states()
    if args.json:
        print(
            json.dumps(
                {"fleet": args.fleet, "members": members, "agents": [state_row(s) for s in states.values()]}, indent=2
            )
        )
    else:
        console().print(_status_table(members, states))
    if not members:
        print(f"no agent alive in fleet {args.fleet!r}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_watch(args: argparse.Namespace) -> int:
    """`swarm watch`: the status table, refreshed every --interval seconds until Ctrl-C."""
    import time

    from rich.live import Live


    rec = recorder(args, None, {}, name=f"swarm watch {args.fleet}", t0_ns=time.time_ns())
    with open_fleet(args) as fleet, Live(console=console(), refresh_per_second=4) as live:
        if rec is not None:
            from swarm.recording.tap import tap_fleet

            t0 = time.monotonic()
            tap_fleet(fleet.session, fleet.fleet, lambda key, payload: rec.wire(time.monotonic() - t0, key, payload))
        try:
            while True:
                live.update(_status_table(fleet.members(timeout_s=0.5), fleet.states(timeout_s=0.5)))
                time.sleep(args.interval)
        except KeyboardInterrupt:
            return EXIT_OK
        finally:
            if rec is not None:
                rec.close()


def _report(result: Any, what: str, as_json: bool, waited: bool = True) -> int:
    if not waited:  # --wait 0: sent, acceptance not checked
        print(json.dumps({"cmd_id": result.cmd_id, "sent": True}) if as_json else f"{what}: sent ({result.cmd_id})")
        return EXIT_OK
    refused = getattr(result, "refused", {})
    if as_json:
        print(json.dumps({"cmd_id": result.cmd_id, "accepted": result.accepted, "missing": result.missing,
                          "refused": refused}))  # fmt: skip
    elif result.accepted and not result.missing:
        print(f"{what}: accepted by {', '.join(result.accepted)}")
    if not result.accepted and not result.missing and not refused:
        print(f"{what}: no agent alive in the fleet", file=sys.stderr)
        return EXIT_FAILED
    for aid, why in refused.items():
        print(f"{what}: refused by {aid}: {why}", file=sys.stderr)
    if result.missing:
        print(
            f"{what}: not accepted by {', '.join(result.missing)} (no state with cmd_id {result.cmd_id} "
            "within --wait seconds)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_FAILED if refused else EXIT_OK


def _target_where(args: argparse.Namespace) -> None:
    """`swarm target X Y [--agent ID]` or `swarm target ID X Y`: sets args.agent, args.x and args.y."""
    where = list(args.where)
    if len(where) == 3:
        if args.agent is not None and args.agent != where[0]:
            raise UsageError(f"target: agent given twice ({where[0]!r} and --agent {args.agent!r})")
        args.agent = where.pop(0)
    if len(where) != 2:
        raise UsageError("target: expected X Y or ID X Y")
    try:
        args.x, args.y = float(where[0]), float(where[1])
    except ValueError:
        raise UsageError(f"target: X and Y must be numbers, got {where[0]!r} {where[1]!r}") from None


def cmd_target(args: argparse.Namespace) -> int:
    """`swarm target X Y` (the fleet) or `swarm target ID X Y` (one agent): send a target, wait for acceptance."""
    _target_where(args)
    checked(args, "agent", "x", "y", "z", "radius")
    with open_fleet(args) as fleet:
        res = fleet.set_target(args.x, args.y, z_m=args.z, radius_m=args.radius, agent=args.agent, wait_s=args.wait)
    return _report(res, f"target ({args.x:g}, {args.y:g})", args.json, waited=args.wait > 0)


def cmd_push(args: argparse.Namespace) -> int:
    """`swarm push ID`: disturb one simulated vehicle and wait for its acceptance."""
    checked(args, "id", "dx", "dy", "dz", "dvx", "dvy", "dvz")
    with open_fleet(args) as fleet:
        res = fleet.push(
            args.id, dpos_m=(args.dx, args.dy, args.dz), dvel_mps=(args.dvx, args.dvy, args.dvz), wait_s=args.wait
        )
    return _report(res, f"push {args.id}", args.json, waited=args.wait > 0)


def cmd_takeoff(args: argparse.Namespace) -> int:
    """`swarm takeoff`: take off and wait for acceptance."""
    checked(args, "agent", "z")
    with open_fleet(args) as fleet:
        res = fleet.takeoff(z_m=args.z, agent=args.agent, wait_s=args.wait)
    return _report(res, "takeoff", args.json, waited=args.wait > 0)


def cmd_land(args: argparse.Namespace) -> int:
    """`swarm land`: land and wait for acceptance."""
    checked(args, "agent")
    with open_fleet(args) as fleet:
        res = fleet.land(agent=args.agent, wait_s=args.wait)
    return _report(res, "land", args.json, waited=args.wait > 0)


def cmd_estop(args: argparse.Namespace) -> int:
    """`swarm estop [ID]`: emergency stop, and wait for acceptance."""
    checked(args, "agent")
    with open_fleet(args) as fleet:
        res = fleet.estop(agent=args.agent, wait_s=args.wait)
    return _report(res, "estop", args.json, waited=args.wait > 0)


def cmd_obstacle(args: argparse.Namespace) -> int:
    """`swarm obstacle add|rm|list`: put, delete or list the world's obstacles."""
    from swarm.wire.keys import check_name
    from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg

    if args.action == "list":
        with open_fleet(args) as fleet:
            obs = fleet.obstacles()
        print(json.dumps({oid: o.model_dump() for oid, o in obs.items()}, indent=2))
        return EXIT_OK
    try:
        raw_oid = args.shape if args.action == "rm" else args.oid
        oid = check_name(raw_oid, "obstacle id") if raw_oid else None
        if args.action == "add" and args.shape not in ("circle", "segment"):
            raise ValueError("add needs a shape: circle X Y R | segment X1 Y1 X2 Y2 [R]")
        if args.action == "add":
            vals = [float(v) for v in args.values]
            if args.shape == "circle":
                if len(vals) != 3:
                    raise ValueError("add circle needs X Y R")
                msg: Any = CircleObstacleMsg(kind="circle", centre_m=(vals[0], vals[1]), radius_m=vals[2])
            else:
                if len(vals) not in (4, 5):
                    raise ValueError("add segment needs X1 Y1 X2 Y2 [R]")
                msg = SegmentObstacleMsg(
                    kind="segment",
                    a_m=(vals[0], vals[1]),
                    b_m=(vals[2], vals[3]),
                    radius_m=vals[4] if len(vals) == 5 else 0.0,
                )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    with open_fleet(args) as fleet:
        if args.action == "add":
            from swarm.client.fleet import Fleet

            oid = oid or f"obs-{Fleet.new_cmd_id()[:8]}"
            fleet.add_obstacle(oid, msg)
            print(oid)
        else:
            if oid is None:
                raise UsageError("obstacle rm needs OID")
            fleet.remove_obstacle(oid)
    return EXIT_OK


# -- router ------------------------------------------------------------------------------------
def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router (zenoh-python in router mode) for agents started with --mode client."""
    import signal
    import threading

    from swarm.bus.zenoh_config import SEED_HOST, build_router_session, router_config
    from swarm.security import node_security

    lease = {} if args.lease_ms is None else {"lease_ms": args.lease_ms}  # else router_config's ROUTER_LEASE_MS
    identity = args.as_ or "router"
    listen = [args.listen or f"{'tls' if args.keys else 'tcp'}/{SEED_HOST}:7447"]
    keys_dir = secure_links(args, identity, listen, args.connect)
    security = node_security(keys_dir, identity) if keys_dir else None
    cfg = router_config(listen=listen, connect=args.connect, security=security, **lease)
    if args.print_config:
        print(json.dumps(cfg, indent=2))
        return EXIT_OK
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = build_router_session(cfg)
    except RuntimeError as exc:
        raise FleetFailure(str(exc)) from None
    with session:
        print(f"router {session.zid()} listening on {', '.join(cfg['listen']['endpoints'])}", file=sys.stderr)
        stop.wait()
    return EXIT_OK
