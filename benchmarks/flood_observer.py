"""An observer's credential against a secure fleet behind a router: one huge put and a stats query flood.

    python benchmarks/flood_observer.py [--agents 3] [--put-mb 200] [--threads 50] [--seconds 10] [--quick] [--out FILE]

A throwaway CA (`swarm.security.init_keys`) and a `swarm router --keys` on loopback; `--agents` (3)
agents with the default AgentConfig fly as its clients (`--mode client`, mutual TLS). The attacker
holds the *observer's* certificate, linked to the router as a client, as the observer is: it puts
one `--put-mb` (200) MB payload on the fleet's command key (`swarm/<fleet>/cmd/target`), then
floods `swarm/<fleet>/agent/*/stats` (full replies) from `--threads` (50) threads, each asking again
as soon as its get ends, for `--seconds` (10) s. The put is one Zenoh message: the router drops it
once it is larger than its `max_message_size` (swarm.bus.zenoh_config.MAX_MESSAGE_B) instead of
reassembling it; the stats replies are bounded by each agent's rate (`stats_replies_per_s`).

Measured, per agent and for the router: RSS growth over the attack, the peak (VmRSS sampled every
~5 ms from before the put to the end of the flood, minus the value before) and at the end; CPU
(% of one core); for the agents the loop lateness their states report (`health.lateness_ms`, p99
and max over the states a second, legitimate observer session received during the attack; and its
p99 over a window as long just before, `lateness_ms_p99_quiet`: what the machine's own load costs;
and apart while the put goes and during the flood after it),
and the replies sent and queries refused. Target: every agent's and the router's RSS grows by less than
20 MiB and the agents' lateness p99 stays under 5 ms. Writes benchmarks/results/flood_observer.json
(`--out`).

`--quick`: 2 agents, a 20 MB put, 10 threads, 2 s (the code path; its JSON says `"quick": true`).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from flood_queries import MIB, rss_b
from harness import (
    HOST,
    Procs,
    add_out_option,
    add_quick_option,
    pct,
    query_flood,
    rnd,
    run_meta,
    wait_for,
    write_json,
)
from procstat import proc_cpu_s

TARGETS = {"rss_growth_mib_max": 20.0, "lateness_ms_p99_max": 5.0}


def _session(keys: Path, identity: str, router: str) -> Any:
    """A client session of the router with `identity`'s certificate (no rules of its own, as a client)."""
    from swarm.bus.zenoh_config import build_config, open_session
    from swarm.security import node_security

    sec = node_security(keys, identity, enforce=False)
    return open_session(build_config(mode="client", connect=[router], security=sec))


def _fleet_up(procs: Procs, keys: Path, fleet: str, n: int) -> tuple[str, dict[str, int]]:
    """The router and `n` client agents, all flying; the router's endpoint and the pids by name."""
    from swarm.bus.zenoh_config import free_port
    from swarm.client.fleet import Fleet

    router = f"tls/{HOST}:{free_port()}"
    pids = {"router": procs.spawn_router([sys.executable, "-m", "swarm.cli", "router", "--keys", str(keys),
                                          "--listen", router], "router").pid}  # fmt: skip
    for i in range(n):
        aid = f"uav{i}"
        cmd = [sys.executable, "-m", "agents", "--id", aid, "--fleet", fleet, "--keys", str(keys), "--mode", "client",
               "--connect", router, "--x0", f"{2.0 * i:.1f}", "--y0", "0.0"]  # fmt: skip
        pids[aid] = procs.spawn(cmd, aid).pid

    def flying() -> bool:
        try:
            with Fleet.connect(fleet=fleet, connect=[router], keys_dir=keys, identity="observer") as fl:
                st = fl.states(timeout_s=1.0)
                return len(st) == n and all(s.mode == "flying" for s in st.values())
        except Exception:  # the router is not up yet
            return False

    wait_for(flying, 90.0, f"{n} agents flying behind the router", procs=procs)
    return router, pids


class _Peaks:
    """VmRSS of some processes sampled every few ms on a thread, keeping the largest of each."""

    def __init__(self, pids: dict[str, int]) -> None:
        """Start sampling `pids` at once."""
        self.pids = pids
        self.base = {k: rss_b(p) for k, p in pids.items()}
        self.peak = dict(self.base)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for k, p in self.pids.items():
                r = rss_b(p)
                if r is not None and (self.peak[k] is None or r > self.peak[k]):
                    self.peak[k] = r
            time.sleep(0.005)

    def stop(self) -> dict[str, int | None]:
        """Stop sampling; the RSS of each now."""
        self._stop.set()
        self._thread.join()
        return {k: rss_b(p) for k, p in self.pids.items()}


def run(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """One fleet, one attack; the figures per process."""
    from swarm.client.fleet import Fleet
    from swarm.security import init_keys
    from swarm.wire.messages import StateMsg

    fleet = f"flood-{uuid.uuid4().hex[:8]}"
    ids = [f"uav{i}" for i in range(args.agents)]
    keys = tmp / "keys"
    init_keys(keys, fleet, ids, router="router", keep_ca=False)  # a throwaway CA: no node sees its key
    procs = Procs(tmp)
    try:
        router, pids = _fleet_up(procs, keys, fleet, args.agents)
        watch = Fleet.connect(fleet=fleet, connect=[router], keys_dir=keys, identity="observer")
        lateness: dict[str, dict[str, list[float]]] = {"quiet": {}, "put": {}, "flood": {}}
        lock = threading.Lock()
        phase: list[str | None] = [None]

        def on_state(m: StateMsg) -> None:
            if phase[0] is not None and m.health is not None:
                with lock:
                    lateness[phase[0]].setdefault(m.id, []).append(m.health.lateness_ms)

        watch.subscribe(on_state)
        phase[0] = "quiet"  # the same length of time before the attack: what the machine's own load costs
        time.sleep(args.seconds)
        stats0 = watch.stats(timeout_s=2.0)
        attacker = _session(keys, "observer", router)
        cpu0 = {k: proc_cpu_s(p) for k, p in pids.items()}
        peaks = _Peaks(pids)
        phase[0] = "put"
        t0 = time.monotonic()
        attacker.put(f"swarm/{fleet}/cmd/target", b"x" * (args.put_mb << 20))
        put_s = time.monotonic() - t0
        phase[0] = "flood"
        got = query_flood(attacker, f"swarm/{fleet}/agent/*/stats", args.threads, args.seconds)
        phase[0] = None
        dt = time.monotonic() - t0
        end = peaks.stop()
        cpu1 = {k: proc_cpu_s(p) for k, p in pids.items()}
        attacker.close()
        stats1 = wait_for(lambda: (s := watch.stats(timeout_s=2.0)) and len(s) == len(ids) and s, 15.0, "stats after")
        alive = {k: procs.procs[i].poll() is None for i, k in enumerate(pids)}
        watch.close()
    finally:
        procs.close()
    per: dict[str, Any] = {}
    for k in pids:
        b, pk, e, c0, c1 = peaks.base[k], peaks.peak[k], end[k], cpu0[k], cpu1[k]
        row: dict[str, Any] = {
            "alive": alive[k],
            "rss_mib_before": rnd(b / MIB, 1) if b is not None else None,
            "rss_growth_mib_peak": rnd((pk - b) / MIB, 2) if b is not None and pk is not None else None,
            "rss_growth_mib_end": rnd((e - b) / MIB, 2) if b is not None and e is not None else None,
            "cpu_pct": rnd(100.0 * (c1 - c0) / dt, 1) if c0 is not None and c1 is not None else None,
        }
        if k != "router":
            put, flood, quiet = (lateness[ph].get(k, []) for ph in ("put", "flood", "quiet"))
            lat = put + flood
            row |= {
                "lateness_ms_p99": rnd(pct(lat, 0.99), 2),
                "lateness_ms_max": rnd(max(lat), 2) if lat else None,
                "states_seen": len(lat),
                "lateness_ms_p99_put": rnd(pct(put, 0.99), 2),
                "lateness_ms_p99_flood": rnd(pct(flood, 0.99), 2),
                "lateness_ms_p99_quiet": rnd(pct(quiet, 0.99), 2),
                "replies": got[k],
                "queries_refused": stats1[k].get("queries_refused", 0) - stats0.get(k, {}).get("queries_refused", 0),
                "rejected": stats1[k].get("rejected", 0) - stats0.get(k, {}).get("rejected", 0),
            }
        per[k] = row
    rss = [p["rss_growth_mib_peak"] for p in per.values() if p["rss_growth_mib_peak"] is not None]
    lat99 = [p["lateness_ms_p99"] for k, p in per.items() if k != "router" and p["lateness_ms_p99"] is not None]
    quiet99 = [p["lateness_ms_p99_quiet"] for k, p in per.items() if k != "router" and p["lateness_ms_p99_quiet"]
               is not None]  # fmt: skip
    worst = {"rss_growth_mib_peak": max(rss, default=None), "lateness_ms_p99": max(lat99, default=None),
             "lateness_ms_p99_quiet": max(quiet99, default=None)}  # fmt: skip
    met = (
        len(rss) == len(per)
        and len(lat99) == len(ids)
        and all(per[k]["alive"] for k in per)
        and worst["rss_growth_mib_peak"] < TARGETS["rss_growth_mib_max"]
        and worst["lateness_ms_p99"] < TARGETS["lateness_ms_p99_max"]
    )
    return {"seconds": round(dt, 2), "put_s": round(put_s, 3), "per_process": per, "worst": worst, "target_met": met}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--put-mb", type=int, default=200, help="size of the one put on the command key [MB]")
    ap.add_argument("--threads", type=int, default=50, help="stats queries in flight at once")
    ap.add_argument("--seconds", type=float, default=10.0, help="how long the query flood lasts")
    add_quick_option(ap, "2 agents, a 20 MB put, 10 threads, 2 s")
    add_out_option(ap, "flood_observer")
    args = ap.parse_args()
    if args.quick:
        args.agents, args.put_mb, args.threads, args.seconds = 2, 20, 10, 2.0
    out: dict[str, Any] = {
        "meta": run_meta(),
        "quick": args.quick,
        "agents": args.agents,
        "put_mb": args.put_mb,
        "threads": args.threads,
        "targets": TARGETS,
    }
    with tempfile.TemporaryDirectory(prefix="flood-observer-") as tmp:
        r = run(args, Path(tmp))
    out |= r
    print(f"{args.put_mb} MB put ({r['put_s']} s) + {args.threads} stats queries for {r['seconds']} s: "
          f"worst {r['worst']}, target met: {r['target_met']}", flush=True)  # fmt: skip
    for k, p in r["per_process"].items():
        print(f"  {k}: {p}", flush=True)
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
