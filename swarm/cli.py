"""The `swarm` command: thin over the library (swarm.*) and the agent runtimes (agents.*).

Exit codes: 0 success, 1 the fleet (or run) did not do what was asked, with the reason; 2 bad usage.
Logs go to stderr, data to stdout; `--json` prints machine-readable output; NO_COLOR is respected.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad usage: exit code 2 with the message."""


def _console(stderr: bool = False) -> Any:
    from rich.console import Console

    return Console(stderr=stderr, no_color=bool(os.environ.get("NO_COLOR")), highlight=False)


# -- sim ---------------------------------------------------------------------------------------
def _scenario(args: argparse.Namespace, path: str | Path) -> Any:
    """The scenario file, with --agents applied; a bad file or count is a usage error (exit 2)."""
    from agents.lockstep import agent_configs
    from swarm.scenario import load_scenario

    try:
        scn = load_scenario(path)
        n = getattr(args, "agents", None)
        scn = scn if n is None else scn.with_agents(n)
        agent_configs(scn, scn.seed)  # its [agent] table must make valid agents: say so now, not mid-run
        return scn
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_sim(args: argparse.Namespace) -> int:
    """Run a scenario in one process, lockstep and deterministic."""
    from agents.lockstep import run_lockstep

    scn = _scenario(args, args.scenario)
    out = Path(args.out) if args.out else Path("swarm-sim") / scn.name
    err = _console(stderr=True)
    if args.json:
        result = run_lockstep(scn, seed=args.seed)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(
            TextColumn(f"[bold]{scn.name}[/] sim"),
            BarColumn(),
            TextColumn("{task.fields[t]}"),
            TimeElapsedColumn(),
            console=err,
            transient=True,
        ) as bar:
            task = bar.add_task("sim", total=scn.duration_s, t="")
            result = run_lockstep(
                scn,
                seed=args.seed,
                progress=lambda t, d: bar.update(task, completed=t, t=f"t = {t:5.1f} / {d:g} s"),
            )
    metrics = result.metrics
    timing = {"plan_time_us": metrics["plan_time_us"]}
    # metrics.json is byte-identical for a given seed: wall-clock timing goes in timing.json.
    deterministic = {**metrics, "plan_time_us": None}
    write_outputs(out, deterministic, result.recording, scn, extra={"timing.json": timing})
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print_metrics(metrics, out)
    return EXIT_OK if passes(metrics) else EXIT_FAILED


def write_outputs(out: Path, metrics: dict, rec: Any, scn: Any, extra: dict[str, Any] | None = None) -> None:
    """metrics.json, the PNG figure and any extra JSON files in `out`."""
    from swarm.plots import plot_run

    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    for name, data in (extra or {}).items():
        (out / name).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    plot_run(
        rec,
        out / f"{scn.name}.png",
        title=scn.name,
        duration_s=scn.duration_s,
        dd_ij_m=scn.params.dd_ij_m,
        c_m=scn.params.c_m,
    )


def passes(metrics: dict) -> bool:
    """A run 'did what was asked' when no pair came closer than c."""
    return metrics["safety_violations"] == 0


def print_metrics(m: dict, out: Path | None = None) -> None:
    """The metrics as human tables on stdout."""
    from rich.table import Table

    con = _console()
    t = Table(title=f"{m['scenario']}: {m['agents']} agent(s), seed {m['seed']}, {m['duration_s']:g} s")
    for col in ("phase", "target", "settle [s]", "formation err [m]", "target err [m]"):
        t.add_column(col, justify="right")
    for i, p in enumerate(m["phases"], 1):
        if p.get("formation") in ("antipodes", "random"):
            what = f"{p['formation']}: own goals"
        elif "formation" in p:
            what = f"{p['formation']} of pitch {p['pitch_m']:g} at ({p['centre_m'][0]:g}, {p['centre_m'][1]:g})"
        else:
            what = f"({p['target_m'][0]:g}, {p['target_m'][1]:g}) r={p['radius_m']:g}"
        t.add_row(
            str(i),
            what,
            _fmt(p["settle_time_s"]),
            _fmt(p["formation_error_m"]),
            _fmt(p["target_error_m"]),
        )
    con.print(t)
    if m.get("pushes"):
        pt = Table(title="pushes")
        for col in ("t [s]", "agent", "dpos [m]", "dvel [m/s]", "peak excursion [m]", "recovery [s]"):
            pt.add_column(col, justify="right")
        for p in m["pushes"]:
            pt.add_row(
                _fmt(p["t_s"]),
                p["agent"],
                str(p["dpos_m"]),
                str(p["dvel_mps"]),
                _fmt(p["peak_excursion_m"]),
                _fmt(p["recovery_time_s"]),
            )
        con.print(pt)
    _print_goals(con, m)
    plan = m.get("plan_time_us") or {}
    with_goal = sum(a["goal_m"] is not None for a in m.get("per_agent", []))
    rows = [
        ("arrived at own goal (within 0.1 m)", f"{m.get('arrived', 0)} / {with_goal}"),
        ("makespan \\[s]", _fmt(m.get("makespan_s"))),
        ("min separation [m]", _fmt(m["min_separation_m"])),
        ("safety violations (pair-instants < c)", str(m["safety_violations"])),
        ("min obstacle clearance [m]", _fmt(m["min_obstacle_clearance_m"])),
        ("plan time p50 / p99 [us]", f"{_fmt(plan.get('p50'))} / {_fmt(plan.get('p99'))}"),
        ("deadline misses", str(m["deadline_misses"])),
        ("rejected messages", str(m["rejected"])),
    ]
    rt = Table(title="over the run", show_header=False)
    rt.add_column(justify="left")
    rt.add_column(justify="right")
    for r in rows:
        rt.add_row(*r)
    con.print(rt)
    if out is not None:
        con.print(f"wrote {out / 'metrics.json'} and {out}/*.png")


_GOAL_ROWS = 40  # a larger fleet lists only the agents that did not arrive


def _print_goals(con: Any, m: dict) -> None:
    """One row per agent with a goal: the goal, the arrival time after it was sent, the final position."""
    from rich.table import Table

    rows = [a for a in m.get("per_agent", []) if a["goal_m"] is not None]
    if not rows or all(a["goal_m"] == rows[0]["goal_m"] for a in rows):  # a fleet target: the phases say it
        return
    late = [a for a in rows if a["arrival_s"] is None]
    shown = rows if len(rows) <= _GOAL_ROWS else late
    if not shown:
        return
    t = Table(title="own goals" if shown is rows else f"own goals: the {len(late)} agent(s) that did not arrive")
    for col in ("id", "goal", "arrival \\[s]", "final x, y \\[m]", "status"):
        t.add_column(col, justify="right")
    for a in shown:
        fin = a["final_pos_m"]
        t.add_row(
            a["id"],
            f"({a['goal_m'][0]:g}, {a['goal_m'][1]:g})",
            _fmt(a["arrival_s"]),
            "-" if fin is None else f"{fin[0]:.2f}, {fin[1]:.2f}",
            a.get("status") or "-",
        )
    con.print(t)


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:.3f}" if isinstance(x, float) else str(x)


# -- fleet: agent, status, watch, target, push, takeoff, land, obstacle ----------------------------
def _fleet_name(args: argparse.Namespace) -> str:
    from swarm.keys import check_name

    try:
        return check_name(args.fleet, "fleet")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _checked(args: argparse.Namespace, *names: str) -> None:
    """Refuse bad ids and non-finite numbers before anything is sent (exit code 2)."""
    import math

    from swarm.keys import check_name

    for name in names:
        value = getattr(args, name, None)
        if isinstance(value, str):
            try:
                check_name(value, "agent id")
            except ValueError as exc:
                raise UsageError(str(exc)) from None
        elif isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--{name} must be a finite number, got {value}")


def cmd_agent(args: argparse.Namespace) -> int:
    """One agent process: runs until SIGINT / SIGTERM, then leaves cleanly (`agents.entry`)."""
    from agents.entry import run

    try:
        return run(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _open_fleet(args: argparse.Namespace) -> Any:
    from swarm.fleet import Fleet, FleetError

    try:
        return Fleet.connect(
            fleet=_fleet_name(args),
            connect=args.connect or None,
            zenoh_config=args.zenoh_config,
            multicast=args.multicast,
        )
    except FleetError as exc:
        raise FleetFailure(str(exc)) from None


class FleetFailure(Exception):
    """The fleet did not do what was asked: exit code 1 with the reason."""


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
    cols = (
        "id",
        "mode",
        "x [m]",
        "y [m]",
        "z [m]",
        "target",
        "goal",
        "neighbours",
        "cost",
        "rejected",
        "late",
        "health",
    )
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
    with _open_fleet(args) as fleet:
        members, states = fleet.members(), fleet.states()
    if args.json:
        print(
            json.dumps(
                {"fleet": args.fleet, "members": members, "agents": [state_row(s) for s in states.values()]}, indent=2
            )
        )
    else:
        _console().print(_status_table(members, states))
    if not members:
        print(f"no agent alive in fleet {args.fleet!r}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_watch(args: argparse.Namespace) -> int:
    """`swarm watch`: the status table, refreshed every --interval seconds until Ctrl-C."""
    import time

    from rich.live import Live

    with _open_fleet(args) as fleet, Live(console=_console(), refresh_per_second=4) as live:
        try:
            while True:
                live.update(_status_table(fleet.members(timeout_s=0.5), fleet.states(timeout_s=0.5)))
                time.sleep(args.interval)
        except KeyboardInterrupt:
            return EXIT_OK


def _report(result: Any, what: str, as_json: bool, waited: bool = True) -> int:
    if not waited:  # --wait 0: sent, acceptance not checked
        print(json.dumps({"cmd_id": result.cmd_id, "sent": True}) if as_json else f"{what}: sent ({result.cmd_id})")
        return EXIT_OK
    if as_json:
        print(json.dumps({"cmd_id": result.cmd_id, "accepted": result.accepted, "missing": result.missing}))
    elif result.ok and result.accepted:
        print(f"{what}: accepted by {', '.join(result.accepted)}")
    if not result.accepted and not result.missing:
        print(f"{what}: no agent alive in the fleet", file=sys.stderr)
        return EXIT_FAILED
    if result.missing:
        print(
            f"{what}: not accepted by {', '.join(result.missing)} (no state with cmd_id {result.cmd_id} "
            "within --wait seconds)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_OK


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
    """`swarm target [ID] X Y`: send a target and wait for its acceptance."""
    _target_where(args)
    _checked(args, "agent", "x", "y", "z", "radius")
    with _open_fleet(args) as fleet:
        res = fleet.set_target(args.x, args.y, z_m=args.z, radius_m=args.radius, agent=args.agent, wait_s=args.wait)
    return _report(res, f"target ({args.x:g}, {args.y:g})", args.json, waited=args.wait > 0)


def cmd_push(args: argparse.Namespace) -> int:
    """`swarm push ID`: disturb one simulated vehicle and wait for its acceptance."""
    _checked(args, "id", "dx", "dy", "dz", "dvx", "dvy", "dvz")
    with _open_fleet(args) as fleet:
        res = fleet.push(
            args.id, dpos_m=(args.dx, args.dy, args.dz), dvel_mps=(args.dvx, args.dvy, args.dvz), wait_s=args.wait
        )
    return _report(res, f"push {args.id}", args.json, waited=args.wait > 0)


def cmd_takeoff(args: argparse.Namespace) -> int:
    """`swarm takeoff`: take off and wait for acceptance."""
    _checked(args, "agent", "z")
    with _open_fleet(args) as fleet:
        res = fleet.takeoff(z_m=args.z, agent=args.agent, wait_s=args.wait)
    return _report(res, "takeoff", args.json, waited=args.wait > 0)


def cmd_land(args: argparse.Namespace) -> int:
    """`swarm land`: land and wait for acceptance."""
    _checked(args, "agent")
    with _open_fleet(args) as fleet:
        res = fleet.land(agent=args.agent, wait_s=args.wait)
    return _report(res, "land", args.json, waited=args.wait > 0)


def cmd_obstacle(args: argparse.Namespace) -> int:
    """`swarm obstacle add|rm|list`: put, delete or list the world's obstacles."""
    from swarm.keys import check_name
    from swarm.messages import CircleObstacleMsg, SegmentObstacleMsg

    if args.action == "list":
        with _open_fleet(args) as fleet:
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
    with _open_fleet(args) as fleet:
        if args.action == "add":
            from swarm.fleet import Fleet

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

    from swarm.transport import SEED_HOST, build_router_session, router_config

    lease = {} if args.lease_ms is None else {"lease_ms": args.lease_ms}  # else router_config's ROUTER_LEASE_MS
    cfg = router_config(listen=[args.listen or f"tcp/{SEED_HOST}:7447"], connect=args.connect, **lease)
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


# -- launch, demo --------------------------------------------------------------------------------
def cmd_launch(
    args: argparse.Namespace, scenario_path: str | Path | None = None, out_default: str | None = None
) -> int:
    """One process per agent of a scenario, driven over Zenoh; metrics and plots in --out."""
    from swarm.launch import LaunchError, launch

    scn = _scenario(args, scenario_path or args.scenario)
    if args.agents_per_process < 1:
        raise UsageError("--agents-per-process must be at least 1")
    out = Path(args.out or out_default or Path("swarm-launch") / scn.name)
    err = _console(stderr=True)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]{task.description}[/]"),
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=args.json,
    ) as bar:
        task = bar.add_task(f"{scn.name}: starting agents", total=1.0, info="")

        def note(what: str, done: float, total: float) -> None:
            if what == "compiling":
                info = "numba kernels (about 7 s the first time, then cached)"
            elif what == "starting":
                info = f"{done:.0f}/{total:.0f} up"
            elif what == "joining":
                info = f"{done:.0f}/{total:.0f} joined"
            else:
                info = f"t = {done:5.1f} / {total:g} s"
            bar.update(task, description=f"{scn.name}: {what}", completed=done / max(total, 1e-9), info=info)

        try:
            metrics, rec = launch(
                scn,
                out,
                fleet=_fleet_name(args),
                seed=args.seed,
                progress=note,
                router=args.router,
                agents_per_process=args.agents_per_process,
            )
        except LaunchError as exc:
            print(f"swarm {args.command}: {exc}", file=sys.stderr)
            return EXIT_FAILED
    write_outputs(out, metrics, rec, scn)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print_metrics(metrics, out)
    return EXIT_OK if passes(metrics) else EXIT_FAILED


def cmd_demo(args: argparse.Namespace) -> int:
    """Paper experiment 4.4 with 3 agent processes over real Zenoh on loopback."""
    from swarm.scenario import shipped_scenario

    return cmd_launch(args, scenario_path=shipped_scenario("paper-4.4"), out_default="swarm-demo")


# -- parser ------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The `swarm` command's parser: one sub-command per operation."""
    from agents.entry import add_agent_options
    from swarm.options import connection_parent, verbosity_parent

    parser = argparse.ArgumentParser(
        prog="swarm",
        description="zenoh-swarm: a decentralised quadrotor fleet over Eclipse Zenoh (Belkadi et al. 2017).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging on stderr")
    common = verbosity_parent()
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("sim", parents=[common], help="run a scenario in one process, lockstep and deterministic")
    p.add_argument("scenario", help="scenario TOML file, e.g. scenarios/paper-4.4.toml")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--out", default=None, help="output directory (default ./swarm-sim/<scenario>)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    p.add_argument("--agents", type=int, default=None, metavar="N", help="override the scenario's agent count")
    p.set_defaults(func=cmd_sim)

    conn = connection_parent(common)

    p = sub.add_parser("agent", parents=[conn], help="run one agent process (until SIGINT / SIGTERM)")
    add_agent_options(p)
    p.set_defaults(func=cmd_agent)

    p = sub.add_parser(
        "demo", parents=[conn], help="paper experiment 4.4: 3 agent processes over Zenoh, metrics + plot"
    )
    p.add_argument("--out", default=None, help="output directory (default ./swarm-demo/)")
    p.add_argument("--seed", type=int, default=None, help="placement and PSO seed (default: the scenario's)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    p.set_defaults(func=cmd_demo, router=False, agents=None, agents_per_process=1)  # launch's options, fixed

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
    p.set_defaults(func=cmd_launch)

    p = sub.add_parser("router", parents=[common], help="a Zenoh router for agents in --mode client")
    p.add_argument("--listen", metavar="ENDPOINT", default=None, help="default tcp/127.0.0.1:7447")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join (repeatable)")
    p.add_argument(
        "--lease-ms",
        type=int,
        default=None,
        help="how long the router's clients wait for it (default 10000, swarm/transport.py); agents keep their own",
    )
    p.add_argument("--print-config", action="store_true", help="print the JSON config (also for zenohd -c) and exit")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("status", parents=[conn], help="members and their states")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("watch", parents=[conn], help="a live table of the fleet until Ctrl-C")
    p.add_argument("--interval", type=float, default=0.5, help="refresh period [s]")
    p.set_defaults(func=cmd_watch)

    def waiting(p: argparse.ArgumentParser) -> None:
        p.add_argument("--wait", type=float, default=3.0, help="seconds to wait for acceptance (0: do not wait)")
        p.add_argument("--json", action="store_true")

    p = sub.add_parser(
        "target", parents=[conn], help="send a target (X Y: the fleet's; ID X Y: one agent's own); waits for acceptance"
    )
    p.add_argument("where", nargs="+", metavar="[ID] X Y", help="X Y for the fleet, or ID X Y for one agent")
    p.add_argument("--agent", default=None, help="only this agent (default: the whole fleet); same as the ID form")
    p.add_argument("--radius", type=float, default=None, help="desired distance to the target dd_ip [m]")
    p.add_argument("--z", type=float, default=None, help="altitude [m] (default: the altitude in force)")
    waiting(p)
    p.set_defaults(func=cmd_target)

    p = sub.add_parser("push", parents=[conn], help="disturb one simulated vehicle")
    p.add_argument("id")
    for name in ("dx", "dy", "dz", "dvx", "dvy", "dvz"):
        p.add_argument(f"--{name}", type=float, default=0.0)
    waiting(p)
    p.set_defaults(func=cmd_push)

    p = sub.add_parser("takeoff", parents=[conn], help="take off")
    p.add_argument("--agent", default=None)
    p.add_argument("--z", type=float, default=1.0, help="altitude [m]")
    waiting(p)
    p.set_defaults(func=cmd_takeoff)

    p = sub.add_parser("land", parents=[conn], help="land")
    p.add_argument("--agent", default=None)
    waiting(p)
    p.set_defaults(func=cmd_land)

    p = sub.add_parser("obstacle", parents=[conn], help="the world's obstacles: add circle|segment, rm, list")
    p.add_argument("action", choices=("add", "rm", "list"))
    p.add_argument("shape", nargs="?", help="add: circle X Y R | segment X1 Y1 X2 Y2 [R]; rm: OID")
    p.add_argument("values", nargs="*", help="coordinates [m]")
    p.add_argument("--oid", default=None, help="obstacle id for add (default: generated)")
    p.set_defaults(func=cmd_obstacle)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `swarm` command on `argv` (default: the process's arguments); the exit code."""
    from pydantic import ValidationError

    parser = build_parser()
    args = parser.parse_args(argv)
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
