"""The stats reply an agent serves: what it costs to make, brief and full, as the fleet and the run grow.

    python benchmarks/bench_stats.py [--repeats N] [--quick] [--out FILE]

On the in-memory bus (no Zenoh: the agent's own code alone), 10 agents fly 30 control periods; one
of them is then given the members of a fleet of M agents and P plan times kept, with 1,000 state
latencies, for M in (10, 100, 1,000) and P in (300, 20,000) (20,000 is what an agent keeps, after
about half an hour of plans at 10 Hz). For each, the median over `--repeats` rounds (default 7) of
the mean microseconds of 50 calls of

- served: `AgentRuntime.stats_payload(brief)`, what the agent's stats key serves;
- model: `encode_stats(stats_msg(brief))`, the same bytes through the pydantic model (checked equal);

interleaved round by round, brief and full, after one untimed case. A host of K agents makes K such replies for one
fleet-wide query (`Fleet.stats()`), between two wake-ups: K times the served figure.

`--quick`: 2 rounds of 5 calls, M = 10 and P = 300 only (its JSON says "quick": true).
"""

from __future__ import annotations

import argparse
import random
import statistics
import threading
import time
from typing import Any

import numpy as np
from harness import add_out_option, add_quick_option, run_meta, write_json

from agents.config import AgentConfig
from agents.live.runtime import AgentRuntime, LinkOptions
from swarm.bus.memory_bus import MemoryNetwork
from swarm.wire.messages import encode_stats

FLEET = "bench-stats"


def _fleet(n: int = 10, periods: int = 30) -> tuple[MemoryNetwork, list[AgentRuntime]]:
    net = MemoryNetwork()
    agents = []
    for i in range(n):
        a = AgentRuntime(AgentConfig(id=f"a{i}", fleet=FLEET, x0_m=2.0 * i, seed=1), threading.Event(), LinkOptions())
        assert a.start(net.transport())
        agents.append(a)
    for _ in range(periods):
        for a in agents:
            a.step(1)
        for a in agents:
            a.flush()
    return net, agents


def _mean_us(fn: Any, calls: int) -> float:  # noqa: ANN401
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def measure(members: int, plans: int, repeats: int, calls: int) -> list[dict[str, Any]]:
    """The rows of one (members, plans) case: brief and full, served and through the model."""
    _net, agents = _fleet()
    try:
        a = agents[3]
        b, row = a.core.batch, a.core.row
        b.members[row] = {f"u{k:04d}" for k in range(members - 1)}
        rng = random.Random(1)
        for _ in range(plans):
            b.plan_times.add(np.array([row]), rng.uniform(5.0, 40.0))
        for _ in range(1000):
            a.rx.count(200, rng.uniform(0.1, 5.0))
        rows = []
        for brief in (True, False):
            assert a.stats_payload(brief) == encode_stats(a.stats_msg(brief))
            served, model = [], []
            for _ in range(repeats):
                served.append(_mean_us(lambda: a.stats_payload(brief), calls))  # noqa: B023
                model.append(_mean_us(lambda: encode_stats(a.stats_msg(brief)), calls))  # noqa: B023
            s, m = statistics.median(served), statistics.median(model)
            rows.append({"members": members, "plans_kept": plans, "brief": brief, "served_us": round(s, 1),
                         "model_us": round(m, 1), "model_over_served": round(m / s, 2),
                         "reply_bytes": len(a.stats_payload(brief))})  # fmt: skip
        return rows
    finally:
        for x in agents:
            x.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="rounds per figure (the median is taken)")
    add_quick_option(ap, "2 rounds of 5 calls, 10 members and 300 plan times only")
    add_out_option(ap, "bench_stats")
    a = ap.parse_args(argv)
    repeats, calls = (2, 5) if a.quick else (a.repeats, 50)
    cases = [(10, 300)] if a.quick else [(m, p) for p in (300, 20_000) for m in (10, 100, 1000)]
    measure(10, 300, 1, calls)  # warm: the first calls of a process take the imports' and caches' first costs
    rows = []
    head = ("members", 8), ("plans", 7), ("reply", 6), ("served us", 10), ("model us", 9), ("model/served", 13)
    print(" ".join(f"{h:>{w}}" for h, w in head), f"{'bytes':>7}")
    for members, plans in cases:
        for r in measure(members, plans, repeats, calls):
            rows.append(r)
            print(f"{r['members']:>8} {r['plans_kept']:>7} {'brief' if r['brief'] else 'full':>6} {r['served_us']:>10}"
                  f" {r['model_us']:>9} {r['model_over_served']:>13} {r['reply_bytes']:>7}")  # fmt: skip
    out = write_json(a.out, {"meta": {**run_meta(), "quick": a.quick, "repeats": repeats, "calls": calls},
                             "rows": rows})  # fmt: skip
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
