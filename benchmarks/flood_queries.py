"""A stats query flood: what it costs the agents, with the stats rate bound and without it.

    python benchmarks/flood_queries.py [--agents 3] [--seconds 10] [--threads 50] [--quick] [--out FILE]

A fleet of `--agents` (3) agents with the default AgentConfig flies on loopback (a peer mesh,
`swarm.testing.SwarmFleet`, every process in its own group, stopped by pid). One client floods
`swarm/<fleet>/agent/*/stats` (full replies) from `--threads` (50) threads, each asking again as soon as
its get ends, for `--seconds` (10) s. Measured per agent over the flood: its RSS growth (VmRSS at
the end minus at the start), its CPU (% of one core), the replies it sent, the queries it refused
(`queries_refused`), and its loop lateness as its states report it (`health.lateness_ms`, p99 and
max over the states an observer received during the flood). The same run again on a fleet whose
bound is raised out of the way (`stats_replies_per_s` 1e9), one fleet at a time. Target with the
bound: RSS growth under 20 MiB and lateness p99 under 5 ms per agent. Writes
benchmarks/results/flood_queries.json (`--out`).

`--quick`: 2 agents, 2 s, 10 threads (the code path; its JSON says `"quick": true`).
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from harness import add_out_option, add_quick_option, pct, query_flood, rnd, run_meta, write_json
from procstat import proc_cpu_s

from swarm.testing.harness import SwarmFleet
from swarm.wire.messages import StateMsg

UNBOUNDED = {"stats_replies_per_s": 1e9}
MIB = 1 << 20


def rss_b(pid: int) -> int | None:
    """VmRSS of `pid` in bytes, None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def all_stats(fleet: SwarmFleet, n: int, timeout_s: float) -> dict[str, dict[str, Any]]:
    """The stats of all `n` agents, asked again until every one answers."""

    def every() -> dict[str, dict[str, Any]] | None:
        st = fleet.client.stats(timeout_s=2.0)
        return st if len(st) == n else None

    return fleet.wait_until(every, timeout_s, "stats of every agent")


def run(args: argparse.Namespace, bounded: bool, tmp: Path) -> dict[str, Any]:
    """One fleet, one flood; the figures per agent."""
    name = "bounded" if bounded else "unbounded"
    with SwarmFleet(tmp / name, config=None if bounded else UNBOUNDED) as fleet:
        ids = fleet.start_fleet(args.agents)
        fl = fleet.client
        lateness: dict[str, list[float]] = {a: [] for a in ids}
        lock = threading.Lock()
        flooding = threading.Event()

        def on_state(m: StateMsg) -> None:
            if flooding.is_set() and m.health is not None:
                with lock:
                    lateness.setdefault(m.id, []).append(m.health.lateness_ms)

        fl.subscribe(on_state)
        stats0 = all_stats(fleet, len(ids), 10.0)
        pids = {a: fleet.agent(a).pid for a in ids}
        rss0 = {a: rss_b(p) for a, p in pids.items()}
        cpu0 = {a: proc_cpu_s(p) for a, p in pids.items()}
        t0 = time.monotonic()
        flooding.set()
        got = query_flood(fl.session, f"swarm/{fleet.fleet_name}/agent/*/stats", args.threads, args.seconds)
        flooding.clear()
        dt = time.monotonic() - t0
        rss1 = {a: rss_b(p) for a, p in pids.items()}
        cpu1 = {a: proc_cpu_s(p) for a, p in pids.items()}
        stats1 = all_stats(fleet, len(ids), 15.0)  # once the bound lets our own query through again
    per = {}
    for a in ids:
        lat = lateness.get(a, [])
        r0, r1, c0, c1 = rss0[a], rss1[a], cpu0[a], cpu1[a]
        per[a] = {
            "replies": got[a],
            "replies_per_s": rnd(got[a] / dt, 1),
            "queries_refused": stats1[a].get("queries_refused", 0) - stats0[a].get("queries_refused", 0),
            "rss_growth_mib": rnd((r1 - r0) / MIB, 2) if r0 is not None and r1 is not None else None,
            "cpu_pct": rnd(100.0 * (c1 - c0) / dt, 1) if c0 is not None and c1 is not None else None,
            "lateness_ms_p99": rnd(pct(lat, 0.99), 2),
            "lateness_ms_max": rnd(max(lat), 2) if lat else None,
            "states_seen": len(lat),
        }
    worst = {k: max((p[k] for p in per.values() if p[k] is not None), default=None)
             for k in ("rss_growth_mib", "cpu_pct", "lateness_ms_p99", "lateness_ms_max")}  # fmt: skip
    out: dict[str, Any] = {"bound": name, "seconds": round(dt, 2), "per_agent": per, "worst": worst}
    if bounded:
        out["target_met"] = (worst["rss_growth_mib"] or 0) < 20 and (worst["lateness_ms_p99"] or 0) < 5
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=50, help="stats queries in flight at once")
    add_quick_option(ap, "2 agents, 2 s, 10 threads")
    add_out_option(ap, "flood_queries")
    args = ap.parse_args()
    if args.quick:
        args.agents, args.seconds, args.threads = 2, 2.0, 10
    out: dict[str, Any] = {"meta": run_meta(), "quick": args.quick, "agents": args.agents, "threads": args.threads}
    with tempfile.TemporaryDirectory(prefix="flood-") as tmp:
        for bounded in (True, False):  # one fleet at a time
            r = run(args, bounded, Path(tmp))
            out[r["bound"]] = r
            print(f"{r['bound']}: {r['seconds']} s, worst {r['worst']}", flush=True)
            for a, p in r["per_agent"].items():
                print(f"  {a}: {p}", flush=True)
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
