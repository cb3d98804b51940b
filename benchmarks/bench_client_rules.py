"""What a client-mode agent's own access rules cost: two secure fleets behind routers, side by side.

Both fleets fly over mutual TLS behind a `swarm router --keys` of their own (the router holds the
fleet's rules), N client-mode agents each. In one the agents hold the client's rules (only the
routers' certificates carry the fleet, `swarm.security.acl.client_access_control`: the default);
in the other they hold none (`--inject weaken=router_only`, as before those rules). Both fly at the
same time on the same machine and are measured over one window (on a shared machine two windows
one after the other differ more than the rules do); the ratios are taken run by run (rules over
none), then their medians.

Figures: CPU per agent (% of one core over the window, from /proc), the routers' CPU, and the state
latency p50/p99 that the agents measured (their stats' `latency_ms`, the recent states' transit from
the sender's `t_s`, pooled over the fleet).

    python benchmarks/bench_client_rules.py [--quick] [--agents 6] [--seconds 20] [--repeats 3]

Writes benchmarks/results/bench_client_rules.json. `--quick`: 2 agents a fleet, one 3 s window
(seconds; its JSON says `"quick": true`).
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

from harness import (
    HOST,
    Procs,
    add_out_option,
    add_quick_option,
    median,
    pct,
    ratio,
    rnd,
    run_meta,
    wait_for,
    write_json,
)

KINDS = ("rules", "none")
SPACING_M = 3.0
SETTLE_S = 3.0


def start(procs: Procs, kind: str, n: int, tmp: Path) -> dict[str, Any]:
    """A router with the fleet's keys and `n` client-mode agents on a grid; `kind` "none" weakens their rules."""
    from swarm.bus.zenoh_config import free_port
    from swarm.security import init_keys

    fleet = f"bench-{uuid.uuid4().hex[:8]}"
    ids = [f"uav{i}" for i in range(n)]
    keys = tmp / f"keys-{fleet}"
    init_keys(keys, fleet, ids, router="router", keep_ca=False)  # no CA key: nobody signs more
    ep = f"tls/{HOST}:{free_port()}"
    router = procs.spawn_router([sys.executable, "-m", "swarm.cli", "router", "--keys", str(keys), "--listen", ep],
                                "router")  # fmt: skip
    agents = {}
    cols = max(1, int(n**0.5 + 0.999))
    for i, aid in enumerate(ids):
        x, y = (i % cols) * SPACING_M, (i // cols) * SPACING_M
        cmd = [sys.executable, "-P", "-m", "agents", "--id", aid, "--fleet", fleet, "--keys", str(keys)]
        cmd += ["--x0", f"{x:.3f}", "--y0", f"{y:.3f}", "--mode", "client", "--connect", ep]
        if kind == "none":
            cmd += ["--inject", "weaken=router_only"]
        agents[aid] = procs.spawn(cmd, f"{kind}-{aid}")
    return {"kind": kind, "fleet": fleet, "keys": keys, "endpoint": ep, "router": router, "agents": agents}


def connect(fl: dict[str, Any]) -> Any:
    """An operator `swarm.Fleet` through the fleet's router; None while it is not up."""
    from swarm.client.fleet import Fleet

    try:
        return Fleet.connect(fleet=fl["fleet"], connect=[fl["endpoint"]], keys_dir=fl["keys"])
    except Exception:
        return None


def flying(client: Any, n: int) -> bool:
    st = client.states(timeout_s=1.0)
    return len(st) == n and all(s.mode == "flying" for s in st.values())


def measure(fl: dict[str, Any], client: Any, seconds: float, out: dict[str, Any]) -> None:
    """CPU of the agents and of the router over `seconds`, then the agents' latency samples."""
    import psutil

    ps = {k: psutil.Process(p.pid) for k, p in fl["agents"].items()}
    rp = psutil.Process(fl["router"].pid)
    cpu0 = {k: sum(p.cpu_times()[:2]) for k, p in ps.items()}
    r0, t0 = sum(rp.cpu_times()[:2]), time.monotonic()
    time.sleep(seconds)  # the measured window: the fleet flies on its own
    cpu1 = {k: sum(p.cpu_times()[:2]) for k, p in ps.items()}
    r1, t1 = sum(rp.cpu_times()[:2]), time.monotonic()
    stats = client.stats(timeout_s=3.0)
    lat = [x for s in stats.values() for x in s.get("latency_ms", ())]
    dt = t1 - t0
    out[fl["kind"]] = {
        "cpu_pct_per_agent": rnd(100.0 * sum(cpu1[k] - cpu0[k] for k in ps) / dt / len(ps), 3),
        "router_cpu_pct": rnd(100.0 * (r1 - r0) / dt, 3),
        "latency_ms": {"p50": rnd(pct(lat, 0.5), 3), "p99": rnd(pct(lat, 0.99), 3), "samples": len(lat)},
        "stats_from": len(stats),
    }


def run_pair(n: int, seconds: float, tmp: Path) -> dict[str, Any]:
    """Both fleets flying together, measured over one window; their figures by kind."""
    procs = Procs(tmp)
    clients: dict[str, Any] = {}
    try:
        fleets = {k: start(procs, k, n, tmp) for k in KINDS}
        for k, fl in fleets.items():
            clients[k] = wait_for(lambda fl=fl: connect(fl), 60.0, f"an operator of the {k} fleet", procs=procs)
        for k in KINDS:
            wait_for(lambda k=k: flying(clients[k], n), 120.0, f"the {k} fleet flying", procs=procs)
        time.sleep(SETTLE_S)  # take-off transients pass
        out: dict[str, Any] = {}
        threads = [threading.Thread(target=measure, args=(fleets[k], clients[k], seconds, out)) for k in KINDS]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return out
    finally:
        for c in clients.values():
            c.close()
        procs.close()


def main(argv: list[str] | None = None) -> int:
    """Run the pairs, print the ratios and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=6, help="agents per fleet (default 6)")
    ap.add_argument("--seconds", type=float, default=20.0, help="the measured window (default 20 s)")
    ap.add_argument("--repeats", type=int, default=3, help="pairs run one after the other (default 3)")
    add_quick_option(ap, "2 agents a fleet, one 3 s window")
    add_out_option(ap, "bench_client_rules")
    a = ap.parse_args(argv)
    if a.quick:
        a.agents, a.seconds, a.repeats = 2, 3.0, 1
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench-client-rules-") as d:
        for rep in range(a.repeats):
            print(f"two fleets of {a.agents} behind routers, with and without the client's rules (run {rep + 1}) ...")
            pair = run_pair(a.agents, a.seconds, Path(d))
            pair["cpu_ratio"] = rnd(ratio(pair["rules"]["cpu_pct_per_agent"], pair["none"]["cpu_pct_per_agent"]), 3)
            pair["p99_ratio"] = rnd(ratio(pair["rules"]["latency_ms"]["p99"], pair["none"]["latency_ms"]["p99"]), 3)
            on, off = pair["rules"], pair["none"]
            print(
                f"  CPU per agent {on['cpu_pct_per_agent']} % with rules, {off['cpu_pct_per_agent']} % without "
                f"(ratio {pair['cpu_ratio']}); latency p99 {on['latency_ms']['p99']} ms / "
                f"{off['latency_ms']['p99']} ms (ratio {pair['p99_ratio']})",
                flush=True,
            )
            runs.append(pair)
    summary = {
        "cpu_ratio_median": median([r["cpu_ratio"] for r in runs], 3),
        "p99_ratio_median": median([r["p99_ratio"] for r in runs], 3),
        "router_cpu_ratio_median": median(
            [ratio(r["rules"]["router_cpu_pct"], r["none"]["router_cpu_pct"]) for r in runs], 3
        ),
    }
    print(f"medians over {len(runs)} runs, rules / none: {summary}")
    res = {"quick": a.quick, "agents": a.agents, "seconds": a.seconds, "runs": runs, "summary": summary}
    write_json(a.out, {"meta": run_meta(), **res})
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
