"""The `swarm` commands that fly a scenario: `sim`, `launch` and `demo`, and a run's metrics.

`sim` runs it in lockstep in one process; `launch` and `demo` run one process per agent over Zenoh.

`swarm.cli` builds the parser; these functions reach into `agents/` (lockstep) and `swarm.run.launch`, which
makes this module part of the operator's side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from swarm.cli._common import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    console,
    fleet_name,
    paced,
    recorder,
    run_metadata,
    secure_links,
)
from swarm.run.outputs import passes, write_outputs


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
    err = console(stderr=True)
    seed = scn.seed if args.seed is None else args.seed
    rec = None  # the recording modules (mcap, foxglove) are imported only when asked for
    if args.mcap or args.foxglove is not None:
        rec = recorder(args, args.mcap, run_metadata(scn, seed, scn.fleet, "sim"), name=f"swarm sim {scn.name}")
    tap = None if rec is None else paced(rec.wire) if args.foxglove is not None else rec.wire
    try:
        result = _sim(args, scn, err, tap)
        if rec is not None:
            for ev in result.runlog.events:
                rec.event(ev.t_s, ev)
    finally:
        if rec is not None:
            rec.close()
    if args.mcap:
        err.print(f"wrote {args.mcap}")
    metrics = result.metrics
    timing = {"plan_time_us": metrics["plan_time_us"]}
    # metrics.json is byte-identical for a given seed: wall-clock timing goes in timing.json.
    deterministic = {**metrics, "plan_time_us": None}
    write_outputs(out, deterministic, result.runlog, scn, extra={"timing.json": timing})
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


def print_metrics(m: dict, out: Path | None = None) -> None:
    """The metrics as human tables on stdout."""
    from rich.table import Table

    con = console()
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


# -- launch, demo --------------------------------------------------------------------------------
def cmd_launch(
    args: argparse.Namespace, scenario_path: str | Path | None = None, out_default: str | None = None
) -> int:
    """One process per agent of a scenario, driven over Zenoh; metrics and plots in --out."""
    from swarm.run.launch import LaunchError, launch

    scn = _scenario(args, scenario_path or args.scenario)
    if args.agents_per_process < 1:
        raise UsageError("--agents-per-process must be at least 1")
    if args.vehicle == "mavlink" and args.agents_per_process != 1:
        raise UsageError("--vehicle mavlink needs one agent per process (--agents-per-process 1)")
    if args.secure and args.keys:
        raise UsageError("--secure makes a throwaway CA: give it or --keys DIR, not both")
    keys_dir = secure_links(args, args.as_ or "operator", None, args.connect)
    out = Path(args.out or out_default or Path("swarm-launch") / scn.name)
    err = console(stderr=True)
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

        fleet = fleet_name(args)
        seed = scn.seed if args.seed is None else args.seed
        mcap_path = None if args.no_mcap else Path(args.mcap) if args.mcap else out / f"{scn.name}.mcap"
        t0_ns = time.time_ns()
        md = run_metadata(scn, seed, fleet, args.command, t0_ns=t0_ns)
        rec_sink = recorder(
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
                tap=None if rec_sink is None else rec_sink.wire,
                vehicle=args.vehicle,
            )
            if rec_sink is not None:
                for ev in rec.events:
                    rec_sink.event(ev.t_s, ev)
        except LaunchError as exc:
            print(f"swarm {args.command}: {exc}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            if rec_sink is not None:
                rec_sink.close()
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
