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

from swarm.cli_fleet import (  # noqa: F401  (state_row and FleetFailure: part of this module's API)
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    FleetFailure,
    UsageError,
    _console,
    _fleet_name,
    _secure_links,
    cmd_land,
    cmd_obstacle,
    cmd_push,
    cmd_router,
    cmd_status,
    cmd_takeoff,
    cmd_target,
    cmd_watch,
    state_row,
)
from swarm.cli_record import _paced, _recorder, _run_metadata, cmd_plot, cmd_record, cmd_replay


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
    scn = _scenario(args, args.scenario)
    out = Path(args.out) if args.out else Path("swarm-sim") / scn.name
    err = _console(stderr=True)
    seed = scn.seed if args.seed is None else args.seed
    rec = None  # the recording modules (mcap, foxglove) are imported only when asked for
    if args.mcap or args.foxglove is not None:
        rec = _recorder(args, args.mcap, _run_metadata(scn, seed, scn.fleet, "sim"), name=f"swarm sim {scn.name}")
    tap = None if rec is None else _paced(rec.wire) if args.foxglove is not None else rec.wire
    try:
        result = _sim(args, scn, err, tap)
        if rec is not None:
            for ev in result.recording.events:
                rec.event(ev["t_s"], ev)
    finally:
        if rec is not None:
            rec.close()
    if args.mcap:
        err.print(f"wrote {args.mcap}")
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


def _sim(args: argparse.Namespace, scn: Any, err: Any, tap: Any) -> Any:
    from agents.lockstep import run_lockstep

    if args.json:
        return run_lockstep(scn, seed=args.seed, tap=tap)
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
            return run_lockstep(
                scn,
                seed=args.seed,
                progress=lambda t, d: bar.update(task, completed=t, t=f"t = {t:5.1f} / {d:g} s"),
                tap=tap,
            )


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
        if "formation" in p:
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
    plan = m.get("plan_time_us") or {}
    rows = [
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


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:.3f}" if isinstance(x, float) else str(x)


# -- agent ----------------------------------------------------------------------------------------
def cmd_agent(args: argparse.Namespace) -> int:
    """One agent process: runs until SIGINT / SIGTERM, then leaves cleanly (`agents.entry`)."""
    from agents.entry import run

    try:
        return run(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


# -- launch, demo --------------------------------------------------------------------------------
def cmd_launch(
    args: argparse.Namespace, scenario_path: str | Path | None = None, out_default: str | None = None
) -> int:
    """One process per agent of a scenario, driven over Zenoh; metrics and plots in --out."""
    from swarm.launch import LaunchError, launch

    scn = _scenario(args, scenario_path or args.scenario)
    if args.agents_per_process < 1:
        raise UsageError("--agents-per-process must be at least 1")
    if args.secure and args.keys:
        raise UsageError("--secure makes a throwaway CA: give it or --keys DIR, not both")
    keys_dir = _secure_links(args, args.as_ or "operator", None, args.connect)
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

        import time

        fleet = _fleet_name(args)
        seed = scn.seed if args.seed is None else args.seed
        mcap_path = None if args.no_mcap else Path(args.mcap) if args.mcap else out / f"{scn.name}.mcap"
        t0_ns = time.time_ns()
        md = _run_metadata(scn, seed, fleet, args.command, t0_ns=t0_ns)
        recorder = _recorder(
            args, mcap_path, md, name=f"swarm {args.command} {scn.name}", t0_ns=t0_ns, flush_every_s=1.0
        )
        try:
            metrics, rec = launch(
                scn,
                out,
                fleet=fleet,
                seed=args.seed,
                progress=note,
                router=args.router,
                agents_per_process=args.agents_per_process,
                keys_dir=keys_dir,
                secure=args.secure,
                operator=args.as_ or "operator",
                tap=None if recorder is None else recorder.wire,
            )
            if recorder is not None:
                for ev in rec.events:
                    recorder.event(ev["t_s"], ev)
        except LaunchError as exc:
            print(f"swarm {args.command}: {exc}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            if recorder is not None:
                recorder.close()
    write_outputs(out, metrics, rec, scn)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print_metrics(metrics, out)
        if mcap_path is not None:
            print(f"recorded {mcap_path} (swarm plot / swarm replay; opens in Foxglove)")
    return EXIT_OK if passes(metrics) else EXIT_FAILED


def cmd_demo(args: argparse.Namespace) -> int:
    """Paper experiment 4.4 with 3 agent processes over real Zenoh on loopback."""
    from swarm.scenario import shipped_scenario

    return cmd_launch(args, scenario_path=shipped_scenario("paper-4.4"), out_default="swarm-demo")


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
            roster = init_keys(args.dir, _fleet_name(args), _names(args.agents, "--agents"), hosts)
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
        _console().print(t)
    return EXIT_OK if all(r["ok"] for r in rows) else EXIT_FAILED


# -- parser ------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The `swarm` command's parser: one sub-command per operation."""
    from agents.entry import add_agent_options
    from swarm.options import connection_parent, security_options, verbosity_parent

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
    p.add_argument("--mcap", metavar="FILE", help="also record the run to FILE (MCAP, log time = sim time)")
    _foxglove_option(p, "serve the run live to Foxglove (the simulation is then paced to real time)")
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
    secure_option(p)
    _mcap_options(p)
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
    secure_option(p)
    _mcap_options(p)
    p.set_defaults(func=cmd_launch)

    p = sub.add_parser("router", parents=[common], help="a Zenoh router for agents in --mode client")
    p.add_argument("--listen", metavar="ENDPOINT", default=None, help="default tcp/127.0.0.1:7447 (tls/ with --keys)")
    security_options(p.add_argument_group("security"), "--as, default 'router'")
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
    _foxglove_option(p, "also serve the fleet live to Foxglove")
    p.set_defaults(func=cmd_watch)

    p = sub.add_parser("record", parents=[conn], help="record a live fleet to MCAP until --duration or Ctrl-C")
    p.add_argument("-o", "--output", default=None, metavar="FILE", help="default ./swarm-<fleet>-<date>.mcap")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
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

    p = sub.add_parser("keys", parents=[common], help="a fleet's CA, identities and roster: init, add, list")
    ks = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    k = ks.add_parser("init", help="a CA and identities for the agents, operator, observer and router")
    k.add_argument("dir", help="keys directory to create (private keys mode 0600)")
    k.add_argument("--fleet", default=os.environ.get("SWARM_FLEET", "demo"), help="fleet name (env SWARM_FLEET)")
    k.add_argument("--agents", required=True, help="agent ids, comma-separated, e.g. a1,a2,a3")
    k.add_argument("--hosts", default=None, help="SANs of the certificates (default 127.0.0.1,localhost)")
    k = ks.add_parser("add", help="sign one more identity with the directory's CA")
    k.add_argument("dir")
    k.add_argument("name", help="identity name (an agent's is its --id)")
    k.add_argument("--role", required=True, choices=("agent", "operator", "observer", "router"))
    k.add_argument("--hosts", default=None, help="SANs (default: the roster's hosts)")
    k = ks.add_parser("list", help="the identities, their roles and whether their files check out")
    k.add_argument("dir")
    k.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_keys)
    return parser


def secure_option(p: argparse.ArgumentParser) -> None:
    """`--secure` of `swarm launch` and `swarm demo`."""
    p.add_argument(
        "--secure",
        action="store_true",
        help="make a throwaway CA in the output directory and fly the fleet over mutual TLS with access control",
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
    _foxglove_option(p, "serve the run live to Foxglove")


def main(argv: list[str] | None = None) -> int:
    """Run the `swarm` command on `argv` (default: the process's arguments); the exit code."""
    from pydantic import ValidationError

    parser = build_parser()
    args = parser.parse_args(argv)
    args.fleet_given = any(a == "--fleet" or a.startswith("--fleet=") for a in (sys.argv[1:] if argv is None else argv))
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
