"""Fleets flying MAVLink stand-ins, and what an agent's MAVLink path costs beside a simulated agent.

    python benchmarks/bench_mavlink.py [--quick] [--router] [--repeats 3] [--window-s 20] [--out FILE]

Two parts, each over real processes on loopback:

* **fleet**: `swarm launch --vehicle mavlink` in this process (`swarm.run.launch.launch`): paper-4.4 (3
  agents on 3 `swarm sitl` stand-ins) and the 16-agent circle swap (scenarios/swap-circle.toml, 16
  stand-ins). From the run's metrics: arrivals, the largest formation and target error of a phase,
  the closest pair and the violations (closer than c); from each stand-in's last line (`swarm sitl:
  stats {...}`): the setpoints it took, their mean rate, the 5th percentile of the rate between two
  of them and the longest gap; from each agent's last lines: its requests (COMMAND_LONG) and how many
  a COMMAND_ACK answered; the stand-ins count the commands they took and the acks they sent. The
  CPU of the agents and of the stand-ins over the flight (from the takeoff to the scenario's end),
  apart. The 16-agent run is behind a router (`swarm launch --router`), fewer links for 2 cores
  to carry; `--router` puts paper-4.4 there too. Targets: errors <= 0.05 m, 0 violations, 16 of 16
  arrive, every stand-in's p5 >= 20 Hz, 100 % of requests acknowledged.
* **cpu**: side by side in one fleet, `--pairs` agents flying the built-in model and as many flying a
  stand-in each, all with `adaptive_pace = false` (so that every one runs its loop at 50 Hz: with
  pacing on, the host's load decides each agent's rate and the comparison with it); the fleet is sent
  to a target and back in each of `--repeats` windows of `--window-s` s, and each process's user +
  system CPU over a window is read from /proc. The figure is the ratio of the median MAVLink agent's
  to the median simulated agent's, per window, and its median over the windows (target <= 1.3); the
  stand-ins' CPU is counted apart.

`--quick`: paper-4.4 with 2 of its agents (2 stand-ins), cut to its first target (6 s of flight after
it), and one pair over one 3 s window (seconds; its JSON says `"quick": true`).
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

from harness import add_out_option, add_quick_option, median, rnd, run_meta, write_json
from procstat import proc_cpu_s

from swarm.bus.zenoh_config import free_udp_port
from swarm.run.launch import LaunchProbe, launch
from swarm.scenario import load_scenario, shipped_scenario
from swarm.testing import SwarmFleet

STARTUP_S = 300.0  # 16 agents and 16 stand-ins starting on a shared 2-core host take minutes, not seconds
QUICK_AFTER_S = 6.0  # --quick: seconds of flight after the first target (enough to arrive from the start box)
ROUTER_FROM = 10  # fleets of this many agents fly behind a router (`--router`: every one), as on 2 cores they should
STATS = re.compile(r"^swarm sitl: stats (\{.*\})$", re.M)
SUMMARY = re.compile(r"system (\d+): (\d+) requests, (\d+) answered by a COMMAND_ACK, (\d+) without one")


def agent_pids(run: Any) -> list[int]:
    """The agent processes of a launch."""
    return [a.proc.pid for a in run.agents if a.proc is not None]


def fly(name: str, quick: bool, router: bool, tmp: Path) -> dict[str, Any]:
    """One `launch --vehicle mavlink` of the shipped scenario `name`, and its row (see the module docstring)."""
    scn = load_scenario(shipped_scenario(name))
    if quick:  # two of its agents, the first target only, and the flight ends soon after it
        first = scn.events[0]
        scn = scn.with_agents(2).model_copy(update={"events": [first], "duration_s": first.t_s + QUICK_AFTER_S})
    out = tmp / name
    probe = _Probe()
    t0 = time.monotonic()
    metrics, _rec = launch(scn, out, fleet=f"mav-{uuid.uuid4().hex[:6]}", router=router, vehicle="mavlink",
                           probe=probe, startup_timeout_s=STARTUP_S)  # fmt: skip
    wall = time.monotonic() - t0
    logs = out / "agents"
    stand = [json.loads(m.group(1)) for f in sorted(logs.glob("*.sitl.log")) for m in STATS.finditer(f.read_text())]
    summ = [m.groups() for f in sorted(logs.glob("*.log")) if not f.name.endswith(".sitl.log")
            for m in SUMMARY.finditer(f.read_text())]  # fmt: skip
    phases = metrics["phases"]
    p5s = [s["p5_hz"] for s in stand if s["p5_hz"] is not None]
    requests, answered = sum(int(s[1]) for s in summ), sum(int(s[2]) for s in summ)
    row = {
        "case": name + (" (2 agents, first target)" if quick else ""),
        "agents": metrics["agents"],
        "topology": metrics["topology"],
        "arrived": metrics["arrived"],
        "max_formation_error_m": max((p["formation_error_m"] or 0.0 for p in phases), default=None),
        "max_target_error_m": max((p["target_error_m"] or 0.0 for p in phases), default=None),
        "min_separation_m": metrics["min_separation_m"],
        "safety_violations": metrics["safety_violations"],
        "deadline_misses": metrics["deadline_misses"],
        "standins_reporting": len(stand),
        "setpoint_p5_hz_min": min(p5s, default=None),
        "setpoint_p5_hz_median": median(p5s, 2),
        "setpoint_mean_hz_median": median([s["mean_hz"] for s in stand], 2),
        "setpoint_max_gap_ms_max": max((s["max_gap_ms"] or 0.0 for s in stand), default=None),
        "agents_reporting": len(summ),
        "requests": requests,
        "requests_acked": answered,
        "acked_share": rnd(answered / requests, 4) if requests else None,
        "standin_commands": sum(s["commands"] for s in stand),
        "standin_acks": sum(s["acks"] for s in stand),
        **probe.cpu(),
        "wall_s": round(wall, 1),
    }
    row["targets_met"] = bool(
        row["arrived"] == row["agents"]
        and row["safety_violations"] == 0
        and (row["max_formation_error_m"] or 0.0) <= 0.05
        and (row["max_target_error_m"] or 0.0) <= 0.05
        and row["setpoint_p5_hz_min"] is not None
        and row["setpoint_p5_hz_min"] >= 20.0
        and row["standins_reporting"] == row["agents"] == row["agents_reporting"]
        and row["acked_share"] == 1.0
        and row["standin_commands"] == row["standin_acks"]
    )
    return row


class _Probe(LaunchProbe):
    """CPU seconds of the launch's agents and stand-ins at the takeoff and at the scenario's end."""

    def __init__(self) -> None:
        self.reads: list[tuple[float, dict[int, float], dict[int, float]]] = []

    def _read(self, run: Any) -> None:
        import psutil

        me = psutil.Process()
        agents = set(agent_pids(run))
        kids = [p for p in me.children(recursive=True) if p.pid not in agents]
        standins = [p.pid for p in kids if "sitl" in " ".join(_cmdline(p))]
        now = time.monotonic()
        self.reads.append((now, {p: proc_cpu_s(p) or 0.0 for p in agents}, {p: proc_cpu_s(p) or 0.0 for p in standins}))

    def flying(self, fl: Any, run: Any) -> None:
        """The takeoff was accepted: the first read."""
        self._read(run)

    def finished(self, fl: Any, run: Any) -> None:
        """The scenario's time is over: the second read."""
        self._read(run)

    def cpu(self) -> dict[str, float | None]:
        """Median % of a core per agent and per stand-in between the two reads."""
        if len(self.reads) < 2:
            return {"agent_cpu_pct_median": None, "standin_cpu_pct_median": None}
        (t0, a0, s0), (t1, a1, s1) = self.reads[0], self.reads[-1]
        dt = t1 - t0

        def pct(r0: dict[int, float], r1: dict[int, float]) -> float | None:
            return median([100.0 * (r1[p] - r0[p]) / dt for p in r1 if p in r0], 2)

        return {"agent_cpu_pct_median": pct(a0, a1), "standin_cpu_pct_median": pct(s0, s1)}


def _cmdline(p: Any) -> list[str]:
    try:
        return list(p.cmdline())
    except Exception:  # gone meanwhile
        return []


def cpu_side_by_side(pairs: int, repeats: int, window_s: float, tmp: Path) -> dict[str, Any]:
    """The cpu part (module docstring): per window, each process's % of a core, and the ratio of the medians."""
    fleet = SwarmFleet(tmp / "cpu", config={"adaptive_pace": False})
    windows = []
    try:
        standins, mav, sim = [], [], []
        for i in range(pairs):
            gcs, own = free_udp_port(), free_udp_port()
            argv = [sys.executable, "-m", "swarm.cli", "sitl", "--sysid", str(i + 1), "--port", str(gcs),
                    "--listen-port", str(own)]  # fmt: skip
            standins.append(fleet.spawn(f"sitl{i}", argv).pid)
            x = 3.0 * i
            args = ["--vehicle", f"mavlink:udp://127.0.0.1:{gcs}", "--vehicle-sysid", str(i + 1),
                    "--vehicle-origin", f"{x},0,0"]  # fmt: skip
            mav.append(fleet.start(f"mav{i}", x, 0.0, args, wait=False).pid)
            sim.append(fleet.start(f"sim{i}", x, 3.0, wait=False).pid)
        fleet.wait_ready(timeout_s=120.0)
        for k in range(repeats):
            fleet.client.set_target(4.0 if k % 2 == 0 else -4.0, 1.5, wait_s=5.0)
            t0 = time.monotonic()
            c0 = {p: proc_cpu_s(p) or 0.0 for p in mav + sim + standins}
            time.sleep(window_s)  # the measurement window itself: CPU is read at both ends
            c1 = {p: proc_cpu_s(p) or 0.0 for p in mav + sim + standins}
            dt = time.monotonic() - t0

            def pct(ps: list[int], c0: dict[int, float] = c0, c1: dict[int, float] = c1, dt: float = dt) -> list[float]:
                return [round(100.0 * (c1[p] - c0[p]) / dt, 2) for p in ps]

            m, s, st = pct(mav), pct(sim), pct(standins)
            ratio = rnd(statistics.median(m) / statistics.median(s), 3) if statistics.median(s) > 0 else None
            windows.append({"mavlink_agents_pct": m, "sim_agents_pct": s, "standins_pct": st, "ratio": ratio})
            print(f"  window {k + 1}: MAVLink agents {m} % of a core, simulated {s} %, stand-ins {st} %: "
                  f"ratio {windows[-1]['ratio']}", flush=True)  # fmt: skip
    finally:
        fleet.close()
    return {
        "pairs": pairs,
        "window_s": window_s,
        "windows": windows,
        "mavlink_agent_pct_median": median([statistics.median(w["mavlink_agents_pct"]) for w in windows], 2),
        "sim_agent_pct_median": median([statistics.median(w["sim_agents_pct"]) for w in windows], 2),
        "standin_pct_median": median([statistics.median(w["standins_pct"]) for w in windows], 2),
        "ratio_median": median([w["ratio"] for w in windows], 3),
        "target_met": (median([w["ratio"] for w in windows]) or 99.0) <= 1.3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--router", action="store_true", help="the fleet runs behind a router (swarm launch --router)")
    ap.add_argument("--pairs", type=int, default=2, help="cpu: simulated and MAVLink agents, as many of each")
    ap.add_argument("--repeats", type=int, default=5, help="cpu: measurement windows")
    ap.add_argument("--window-s", type=float, default=20.0, help="cpu: length of a window [s]")
    ap.add_argument("--only", choices=("fleet", "cpu"), default=None, help="run one part only")
    add_quick_option(ap, "paper-4.4's first target on 2 stand-ins, one pair over one 3 s window")
    add_out_option(ap, "bench_mavlink")
    a = ap.parse_args()
    if a.quick:
        a.pairs, a.repeats, a.window_s = 1, 1, 3.0
    rows: list[dict[str, Any]] = []
    cpu: dict[str, Any] | None = None
    with tempfile.TemporaryDirectory(prefix="bench-mavlink-") as d:
        tmp = Path(d)
        if a.only in (None, "fleet"):
            for name in ("paper-4.4",) if a.quick else ("paper-4.4", "swap-circle"):
                print(f"{name} on MAVLink stand-ins ...", flush=True)
                n = load_scenario(shipped_scenario(name)).agents.count
                rows.append(fly(name, a.quick, a.router or n >= ROUTER_FROM, tmp))
                print(json.dumps(rows[-1]), flush=True)
        if a.only in (None, "cpu"):
            print(f"cpu: {a.pairs} simulated and {a.pairs} MAVLink agents side by side ...", flush=True)
            cpu = cpu_side_by_side(a.pairs, a.repeats, a.window_s, tmp)
    for r in rows:
        print(f"{r['case']:<28} {r['arrived']}/{r['agents']} arrived, formation {r['max_formation_error_m']} m, "
              f"target {r['max_target_error_m']} m, closest {r['min_separation_m']} m, {r['safety_violations']} "
              f"violations; setpoints p5 {r['setpoint_p5_hz_min']} Hz (worst stand-in), "
              f"{r['requests_acked']}/{r['requests']} requests acked; agent {r['agent_cpu_pct_median']} %, "
              f"stand-in {r['standin_cpu_pct_median']} % of a core; targets met: {r['targets_met']}")  # fmt: skip
    if cpu is not None:
        print(f"cpu: MAVLink agent {cpu['mavlink_agent_pct_median']} % vs simulated {cpu['sim_agent_pct_median']} % "
              f"of a core (stand-in {cpu['standin_pct_median']} % apart): ratio {cpu['ratio_median']} "
              f"(median of {len(cpu['windows'])} windows; target <= 1.3: {cpu['target_met']})")  # fmt: skip
    write_json(a.out, {"meta": run_meta(), "quick": a.quick, "fleet": rows, "cpu": cpu})
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
