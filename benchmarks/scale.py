"""Scale benchmark: a scale scenario flown by real agent processes over Zenoh on loopback.

Each run is `swarm launch` of scenarios/scale-lattice.toml with N agents (a grid 2.5 m apart flying
to a 2 m hexagonal lattice, the same density at every N; `--scenario scale-ring`: to a ring of 2 m
chords, two neighbours each at every N, no edge), in one topology (a peer mesh, or clients
of one `swarm router`), with the states filtered by cell (the default) or not (every agent
subscribes to every state), and K agents per process. A probe on the launch measures:

  membership_s      from the last process spawned until every agent's stats report all N - 1 others
                    (polled ~2 Hz with `stats?brief`; None if not within the timeout)
  miss_ratio        deadline misses / ticks over the flight, all agents pooled (50 Hz loop)
  rx_msgs_s, rx_B_s inbound state samples (others' states, valid or not) per agent per second over
                    the flight: median over the agents
  rx_msgs_s_steady  the same over the flight's last --steady-s seconds (the formation held)
  cell_peers_*      the others in the median agent's 3 x 3 cells, on the start grid and in the
                    formation (geometry only: what the filter should deliver, times state_rate_hz)
  range_peers_*     the others within range l of the median agent, likewise: what an ideal filter
                    (one that delivered exactly the neighbours the planner may use) would deliver
  latency p50 / p99 publication (sender's wall clock in the state) to the receiver's planner view
                    (its state callback), pooled over every agent's most recent 1,000 samples (from
                    full stats replies taken just after the window, which ends on brief ones)
  cpu_pct_agent     utime + stime of every agent process over the flight / flight time / N, in % of
                    one core (the router's own CPU is reported apart)
  cpu_split_pct     the same CPU by thread name, in % of one core: "python" (the agents' own code:
                    draining, decoding, planning, stepping, putting), "rx"/"tx"/"net"/"app" (Zenoh)
  plan_us_p50       the median agent's median plan time (wall clock, over its last 20,000 plans);
                    plan_cpu_pct: that times the plans made over the flight, in % of one core (what
                    one batched planner call could save at most; on a loaded host, an upper bound)
  rss_MiB, pss_MiB  per process at the end of the flight (median); PSS shares the common pages
  min_sep_m, viol   from the launcher's recording of every state (N <= --record-max), and the
                    agents' own view (closest fresh neighbour at any plan) for every N

All traffic stays on 127.0.0.1 with multicast off. Every process is in its own process group and
is stopped by pid (launch's own cleanup), whatever happens.

Run: python benchmarks/scale.py [--quick] [--scenario scale-lattice|scale-ring|FILE]
       [--sizes 10,20,50,100] [--topologies mesh,router] [--filters cells,all]
       [--large 200x10,500x25,1000x50] [--out DIR | --out FILE.json]
Writes benchmarks/results/scale.json and scale-*.png (one figure per metric against N); with
another scenario than scale-lattice, <scenario>.json and <scenario>-*.png. `--out` a directory
puts them there; `--out FILE.json` writes that file, its figures beside it as <FILE>-*.png.
`--quick`: one launch, 4 agents in 2 processes behind a router, the flight cut to 6 s (seconds;
its JSON says "quick": true).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any, NamedTuple

from harness import RESULTS_DIR, ROOT, add_quick_option, invocation, machine, pct, write_json
from procstat import cpu_split, proc_cpu_s, proc_mem_mib, threads_cpu_s
from scale_report import plot, print_table

from swarm.client.fleet import Fleet
from swarm.run.launch import Launch, LaunchError, LaunchProbe, launch
from swarm.scenario import Scenario, load_scenario, shipped_scenario

SCENARIO = shipped_scenario("scale-lattice")
STEADY_S = 15.0  # the window at the end of the flight for the steady inbound rate
QUICK_DURATION_S, QUICK_STEADY_S = 6.0, 2.0  # --quick: the flight and its steady window


class Snapshot(NamedTuple):
    t: float
    stats: dict[str, Any]
    cpu: dict[int, float | None]
    threads: dict[tuple[int, str], tuple[str, float]]


class ScaleProbe(LaunchProbe):
    """Measures one launch at its stages (see the module docstring)."""

    def __init__(self, n: int, membership_timeout_s: float, steady_from_s: float | None = None) -> None:
        self.n = n
        self.timeout_s = membership_timeout_s
        self.steady_from_s = steady_from_s  # flight time of the steady window's first snapshot
        self.s_steady: Snapshot | None = None
        self.timer: threading.Timer | None = None  # takes s_steady, from flying() on
        self.out: dict[str, Any] = {}

    def started(self, run: Launch) -> None:
        self.t_last_start = time.monotonic()
        self.pids = [p.pid for _a, p in run.processes()]
        self.router_pid = run.router_proc.pid if run.router_proc else None

    def joined(self, fl: Fleet, run: Launch) -> None:
        deadline = self.t_last_start + self.timeout_s
        full = 0
        while time.monotonic() < deadline:
            st = fl.stats(timeout_s=2.0, brief=True)
            full = sum(1 for s in st.values() if s.get("n_members", 0) >= self.n - 1)
            if full == self.n:
                self.out["membership_s"] = round(time.monotonic() - self.t_last_start, 2)
                break
            time.sleep(0.5)
        else:
            self.out["membership_s"] = None
        self.out["agents_with_full_view"] = full

    def _snapshot(self, fl: Fleet, brief: bool) -> Snapshot:
        """The time, the CPU counters (by process and by thread), then the agents' stats: the CPU
        is read first, so that serving the stats query is not counted in the window it closes."""
        t = time.monotonic()
        cpu = {p: proc_cpu_s(p) for p in [*self.pids, *([self.router_pid] if self.router_pid else [])]}
        threads = threads_cpu_s(self.pids)
        return Snapshot(t, fl.stats(timeout_s=10.0, brief=brief), cpu, threads)

    def flying(self, fl: Fleet, run: Launch) -> None:
        if self.steady_from_s is not None and self.steady_from_s > 0:  # first: the flight clock runs

            def take() -> None:
                self.s_steady = self._snapshot(fl, brief=True)

            self.timer = threading.Timer(self.steady_from_s, take)
            self.timer.daemon = True
            self.timer.start()
        self.s0 = self._snapshot(fl, brief=True)

    def close(self) -> None:
        """Stop the steady window's snapshot if it has not run (the launch ended early)."""
        if self.timer is not None:
            self.timer.cancel()

    def finished(self, fl: Fleet, run: Launch) -> None:
        if self.timer is not None:
            self.timer.cancel()  # not started yet: it never will (no steady figure)
            self.timer.join(timeout=15.0)  # under way: it ends before the last snapshot
        # The window ends on brief replies (its counters: ticks, deadline misses, rx, plan times' p50). A
        # full reply costs an agent 0.1-0.8 ms to make (its lists), 200 ms of CPU for a host of 250 at
        # once: taken first, its stall made late periods in the agents that answered after the first
        # ones. The latencies (a list) come from full replies taken once the window is closed.
        t1, st1, cpu1, threads1 = self._snapshot(fl, brief=True)
        full = fl.stats(timeout_s=10.0)
        t0, st0, cpu0, threads0 = self.s0
        if self.s_steady is not None and self.s_steady.t < t1:
            ts, sts = self.s_steady.t, self.s_steady.stats
            rx_s = [(st1[a]["rx_states"] - sts[a]["rx_states"]) / (t1 - ts) for a in st1 if a in sts]
            self.out["rx_msgs_s_steady"] = round(statistics.median(rx_s), 1) if rx_s else None
            self.out["steady_window_s"] = round(t1 - ts, 1)
        dt = t1 - t0
        both = [a for a in st1 if a in st0]
        ticks = sum(st1[a]["ticks"] - st0[a]["ticks"] for a in both)
        misses = sum(st1[a]["deadline_misses"] - st0[a]["deadline_misses"] for a in both)
        rx = [(st1[a]["rx_states"] - st0[a]["rx_states"]) / dt for a in both]
        rxb = [(st1[a]["rx_bytes"] - st0[a]["rx_bytes"]) / dt for a in both]
        lat = [x for a in both if a in full for x in full[a].get("latency_ms", [])]
        plan_p50 = [st1[a]["plan_time_us"]["p50"] for a in both if st1[a]["plan_time_us"]["p50"] is not None]
        plans = sum(st1[a]["plans"] - st0[a]["plans"] for a in both)
        closest = [st1[a]["closest_m"] for a in both if st1[a].get("closest_m") is not None]
        agent_cpu = sum((cpu1[p] or 0) - (cpu0[p] or 0) for p in self.pids if cpu0.get(p) is not None)
        mem = [proc_mem_mib(p) for p in self.pids]
        self.out.update(
            {
                "window_s": round(dt, 1),
                "stats_answered": len(both),
                "miss_ratio": misses / ticks if ticks else None,
                "rx_msgs_s": round(statistics.median(rx), 1) if rx else None,
                "rx_msgs_s_max": round(max(rx), 1) if rx else None,
                "rx_B_s": round(statistics.median(rxb)) if rxb else None,
                "latency_ms_p50": pct(lat, 0.5),
                "latency_ms_p99": pct(lat, 0.99),
                "cpu_pct_agent": round(100 * agent_cpu / dt / self.n, 2),
                "cpu_pct_total": round(100 * agent_cpu / dt, 1),
                "router_cpu_pct": round(100 * ((cpu1[self.router_pid] or 0) - (cpu0[self.router_pid] or 0)) / dt, 1)
                if self.router_pid and cpu0.get(self.router_pid) is not None
                else None,
                "rss_MiB": round(statistics.median(m[0] for m in mem if m[0]), 1) if mem else None,
                "pss_MiB": round(statistics.median(m[1] for m in mem if m[1]), 1) if mem else None,
                "agent_view_closest_m": min(closest) if closest else None,
                "reconciled": sum(st1[a].get("reconciled", 0) for a in both),
                # all agents' processes, % of one core by thread: "python" is the agents' own code
                "cpu_split_pct": cpu_split(threads0, threads1, dt),
                # the median agent's median plan (its last PLAN_TIMES_KEPT), and what all plans cost
                "plan_us_p50": round(statistics.median(plan_p50), 1) if plan_p50 else None,
                "plan_cpu_pct": round(100 * statistics.median(plan_p50) * 1e-6 * plans / dt, 1) if plan_p50 else None,
            }
        )


def cell_peers(scn: Any) -> dict[str, float]:
    """How many others the median agent's 3 x 3 cells hold, and how many are within range l of it,
    on the start grid and in the formation (keys `*_start` and `*_lattice`; `*_lattice` is the
    formation's figure for every scenario, the ring's too).

    What a cell filter can at best deliver: the inbound rate is about this times state_rate_hz
    (the flight passes from the first figure to the second). A small fleet is all edge, so at
    N = 10 it is below the figure of an agent inside a large one, for the cells and for an ideal
    filter (the neighbours within range) alike.
    """
    import numpy as np

    cell, l_m = scn.cell_size_m, scn.params.range_m
    start = np.array([[a.x0_m, a.y0_m] for a in scn.agents_at()])
    (ev,) = [e for e in scn.events if e.kind == "formation"]
    sites = np.array([[x, y] for _i, x, y in scn.formation(ev).targets])

    def median_peers(p: np.ndarray) -> tuple[float, float]:
        c = np.floor(p / cell).astype(np.int64)
        near = np.zeros(len(p), dtype=np.int64)
        close = np.zeros(len(p), dtype=np.int64)
        for i in range(0, len(p), 256):  # chunks: bounded memory at N = 1,000
            d = np.abs(c[i : i + 256, None, :] - c[None, :, :]).max(axis=2)
            near[i : i + 256] = (d <= 1).sum(axis=1) - 1
            d2 = ((p[i : i + 256, None, :] - p[None, :, :]) ** 2).sum(axis=2)
            close[i : i + 256] = (d2 <= l_m * l_m).sum(axis=1) - 1
        return float(np.median(near)), float(np.median(close))

    (cs, rs), (cl, rl) = median_peers(start), median_peers(sites)
    return {"cell_peers_start": cs, "cell_peers_lattice": cl, "range_peers_start": rs, "range_peers_lattice": rl}


def run_one(
    n: int,
    topology: str,
    state_filter: str,
    k: int,
    record_max: int,
    tmp: Path,
    timeout_s: float,
    overrides: dict[str, Any] | None = None,
    scenario: Path = SCENARIO,
    steady_s: float = STEADY_S,
    duration_s: float | None = None,
) -> dict[str, Any]:
    """One launch of `scenario` with `n` agents (its flight cut to `duration_s` if given) and its row."""
    scn = load_scenario(scenario).with_agents(n)
    if duration_s is not None:
        scn = Scenario.model_validate({**scn.model_dump(), "duration_s": duration_s})
    probe = ScaleProbe(n, membership_timeout_s=timeout_s, steady_from_s=scn.duration_s - steady_s)
    row: dict[str, Any] = {
        "n": n,
        "scenario": scn.name,
        "topology": topology,
        "filter": state_filter,
        "agents_per_process": k,
    }
    row.update(cell_peers(scn))
    if overrides:
        row["overrides"] = overrides
    out = tmp / f"{topology}-{state_filter}-{n}x{k}"
    t = time.monotonic()
    try:
        metrics, _rec = launch(
            scn,
            out,
            fleet=f"scale-{uuid.uuid4().hex[:8]}",
            router=topology == "router",
            agents_per_process=k,
            agent_overrides={"state_filter": state_filter, **(overrides or {})},
            probe=probe,
            record=n <= record_max,
            startup_timeout_s=timeout_s,
        )
    except LaunchError as exc:
        row["error"] = str(exc).splitlines()[0]
        row["error_log"] = "\n".join(str(exc).splitlines()[1:])[-1500:]  # the failed agent's log tail
        row.update(probe.out)
        return row
    finally:
        probe.close()
    row.update(probe.out)
    row["processes"] = metrics["processes"]
    if n <= record_max:
        row["min_sep_m"] = metrics["min_separation_m"]
        row["violations"] = metrics["safety_violations"]
        (phase,) = metrics["phases"]
        row["formation_err_m"] = phase["formation_error_m"]
        row["settle_s"] = phase["settle_time_s"]
    row["wall_s"] = round(time.monotonic() - t, 1)
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_quick_option(ap, "4 agents in 2 processes behind a router, a 6 s flight")
    ap.add_argument(
        "--scenario", default="scale-lattice", help="a shipped scenario's name (scale-lattice, scale-ring) or a file"
    )
    ap.add_argument(
        "--steady-s", type=float, default=STEADY_S, help="the window at the flight's end for 'rx steady' [s]"
    )
    ap.add_argument("--sizes", default="10,20,50,100", help="agent counts with one process per agent")
    ap.add_argument("--topologies", default="mesh,router")
    ap.add_argument("--filters", default="cells,all")
    ap.add_argument(
        "--large",
        default=None,
        help="NxK runs with K agents per process (router, cells); default 200x10,500x25,1000x50 for the"
        " lattice, none for other scenarios (a ring of 1,000 has a 318 m radius and would not settle)",
    )
    ap.add_argument("--record-max", type=int, default=100, help="the launcher records every state up to this N")
    ap.add_argument("--merge", action="store_true", help="keep the other rows of an existing results file")
    ap.add_argument("--timeout", type=float, default=180.0, help="start-up and membership timeout per run [s]")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="AgentConfig override, e.g. control_rate_hz=25",
    )
    ap.add_argument("--out", default=str(RESULTS_DIR), help="a directory, or the JSON file (FILE.json)")
    a = ap.parse_args(argv)
    try:
        scenario = Path(a.scenario) if a.scenario.endswith(".toml") else shipped_scenario(a.scenario)
        duration_s = QUICK_DURATION_S if a.quick else load_scenario(scenario).duration_s
    except ValueError as exc:
        ap.error(str(exc))
    if a.quick:
        a.steady_s = min(a.steady_s, QUICK_STEADY_S)
    if not 0 < a.steady_s < duration_s:
        ap.error(f"--steady-s must be between 0 and the flight's {duration_s:g} s")
    lattice = scenario.stem == "scale-lattice"
    if a.large is None:
        a.large = "200x10,500x25,1000x50" if lattice else ""
    stem = "scale" if lattice else scenario.stem  # scale.json is the lattice's; another scenario has its own
    results = Path(a.out) / f"{stem}.json"
    if a.out.endswith(".json"):
        results = Path(a.out)
        stem = results.stem
    overrides = {
        k: json.loads(v) if v[:1].isdigit() or v in ("true", "false") else v
        for k, v in (kv.split("=", 1) for kv in a.set)
    }
    if a.quick:
        a.sizes, a.filters, a.large = "", "cells", "4x2"
    out_dir = results.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = [
        (n, topo, flt, 1)
        for flt in a.filters.split(",")
        for topo in a.topologies.split(",")
        for n in map(int, filter(None, a.sizes.split(",")))
    ]
    for spec in filter(None, a.large.split(",")):
        n, k = map(int, spec.split("x"))
        plan.append((n, "router", "cells", k))
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="swarm-scale-") as td:
        for i, (n, topo, flt, k) in enumerate(plan, 1):
            print(f"[{i}/{len(plan)}] N={n} {topo} {flt} K={k} ...", file=sys.stderr, flush=True)
            row = run_one(n, topo, flt, k, a.record_max, Path(td), a.timeout, overrides, scenario, a.steady_s,
                          QUICK_DURATION_S if a.quick else None)
            print(f"    {json.dumps(row)}", file=sys.stderr, flush=True)
            rows.append(row)
    if a.merge and results.exists():

        def key(r: dict[str, Any]) -> tuple:
            return (r["n"], r["topology"], r["filter"], r["agents_per_process"])

        new = {key(r) for r in rows}
        old = json.loads(results.read_text())["rows"]
        rows = sorted(
            [r for r in old if key(r) not in new] + rows,
            key=lambda r: (r["agents_per_process"] > 1, r["filter"] != "cells", r["topology"], r["n"]),
        )
    print_table(rows)
    res = {
        "meta": invocation(),
        "quick": a.quick,
        "machine": machine(),
        "scenario": str(scenario.resolve().relative_to(ROOT))
        if scenario.resolve().is_relative_to(ROOT)
        else str(scenario),
        "steady_s": a.steady_s,
        "overrides": overrides,
        "rows": rows,
    }
    write_json(results, res)
    pngs = plot(rows, out_dir, stem)
    print(f"wrote {results} and {len(pngs)} figures ({out_dir}/{stem}-*.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
