"""Soak: real agent processes for minutes, with random kill -9 + restart and operator commands throughout.

20 agents (`--agents`) behind one `swarm router` on loopback, for `--minutes` (10). Every `--kill-every`
seconds a random agent is killed with SIGKILL and restarted (it must resume the fleet's mission,
docs/network.md); every `--cmd-every` seconds the operator sends a fleet target (a new point, the
default formation radius) and waits up to `--wait` s for every live agent to show its command id.
The states are sampled at ~5 Hz for the smallest separation of flying agents.

Reports: RSS of the agents that lived the whole run (first sample after warm-up vs last) and of the
router, commands acknowledged by every live agent, restarted agents that resumed the target in force,
pair samples below c. Writes benchmarks/results/soak.json.

    python benchmarks/soak.py [--minutes 10] [--agents 20] [--kill-every 5] [--cmd-every 4]
"""

from __future__ import annotations

import argparse
import itertools
import math
import random
import tempfile
import time
from pathlib import Path

from harness import add_out_option, run_meta, write_json
from procstat import proc_mem_mib

from swarm.params import PlannerParams
from swarm.testing.harness import SwarmFleet, WaitTimeout


def min_separation_m(states: dict) -> float:
    """Smallest horizontal distance between two flying agents in one set of states."""
    xy = [s.pos_m[:2] for s in states.values() if s.mode == "flying"]
    return min((math.dist(a, b) for a, b in itertools.combinations(xy, 2)), default=math.inf)


def rss_mib(pid: int) -> float | None:
    return proc_mem_mib(pid)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--kill-every", type=float, default=5.0, help="seconds between kill -9 + restart")
    ap.add_argument("--cmd-every", type=float, default=4.0, help="seconds between operator commands")
    ap.add_argument("--wait", type=float, default=5.0, help="seconds a command may take to be acknowledged")
    ap.add_argument("--seed", type=int, default=0)
    add_out_option(ap, "soak")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    c_m = PlannerParams().c_m
    out: dict = {"meta": run_meta(), "agents": args.agents, "minutes": args.minutes}
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp, SwarmFleet(Path(tmp), router=True) as fleet:
        ids = fleet.start_fleet(args.agents, timeout_s=120.0)
        time.sleep(5.0)  # let the heaps settle after warm-up before the first RSS sample
        pids0 = {a: fleet.agent(a).pid for a in ids}
        rss0 = {a: rss_mib(p) for a, p in pids0.items()}
        router_pid = fleet._router.pid if fleet._router is not None else None
        router0 = rss_mib(router_pid) if router_pid else None
        t_end = time.monotonic() + 60.0 * args.minutes
        next_kill = time.monotonic() + args.kill_every
        next_cmd = time.monotonic()
        commands: list[dict] = []
        restarts: list[dict] = []
        below_c, samples, closest = 0, 0, math.inf
        target = None
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_cmd:
                x, y = rng.uniform(-4, 4), rng.uniform(-4, 4)
                res = fleet.client.set_target(x, y, wait_s=args.wait)
                target = (res.cmd_id, x, y)
                commands.append(
                    {"t_s": round(now - t_end + 60 * args.minutes, 1), "ok": res.ok, "missing": res.missing}
                )
                next_cmd = time.monotonic() + args.cmd_every
            if now >= next_kill:
                victim = rng.choice(ids)
                fleet.kill(victim)
                try:
                    fleet.restart(victim, timeout_s=60.0)
                    st = fleet.wait_until(
                        lambda v=victim: (s := fleet.client.states().get(v)) is not None and s.cmd_id and s,
                        5.0,
                        f"{victim} to adopt a mission",
                    )
                    resumed = target is not None and st.cmd_id == target[0]
                except WaitTimeout:
                    resumed = False
                restarts.append({"agent": victim, "resumed": resumed})
                next_kill = time.monotonic() + args.kill_every
            states = fleet.client.states(timeout_s=0.5)
            d = min_separation_m(states)
            samples += 1
            closest = min(closest, d)
            below_c += d < c_m
            time.sleep(0.2)
        survivors = [a for a in ids if fleet.agent(a).pid == pids0[a]]
        growth = [
            (rss_mib(pids0[a]) or 0.0) / rss0[a] - 1.0 for a in survivors if rss0[a] and rss_mib(pids0[a]) is not None
        ]
        router1 = rss_mib(router_pid) if router_pid else None
    out |= {
        "commands": len(commands),
        "commands_acknowledged_by_all": sum(c["ok"] for c in commands),
        "restarts": len(restarts),
        "restarts_resumed": sum(r["resumed"] for r in restarts),
        "state_samples": samples,
        "samples_below_c": below_c,
        "min_separation_m": None if math.isinf(closest) else round(closest, 3),
        "survivors": len(survivors),
        "rss_growth_median_pct": round(100 * sorted(growth)[len(growth) // 2], 2) if growth else None,
        "rss_growth_max_pct": round(100 * max(growth), 2) if growth else None,
        "router_rss_mib": [router0, router1],
        "unacknowledged": [c for c in commands if not c["ok"]],
    }
    for k, v in out.items():
        if k not in ("meta", "unacknowledged"):
            print(f"{k:30} {v}")
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
