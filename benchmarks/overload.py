"""Overload: agent processes with default settings behind one `swarm router`, as a user starts them by hand.

The question (docs/network.md, "Health"): on an overloaded host, does an agent ever plan without a
neighbour that is within range and that it has heard of, while its health says nothing? An agent
that drops a neighbour whose state has aged past `keep_s` must count it as `lost`; one that plans
with a neighbour whose state is older than `stale_s` counts it as `late`.

`--agents` (60) agents with the default AgentConfig start at once on the default start grid (2 m
apart: 4 neighbours at 2 m, within range_m = 3 m) as clients of one router on loopback, and hover
(or fly to `--target X,Y`). After they are all flying, the fleet's states and stats are polled every
`--every` s for `--seconds` s. At each poll, for each agent i and each other agent j whose position
in its own latest state is within range_m - `--margin` of i's (the margin covers the skew between
the replies of one poll):

  in_range      pair-instants (i, j) of that kind
  planned       j is among the neighbours i planned with at its last plan
  missed        j is not: i planned without it
  flagged       ... and i's health (its state at the same poll) has late or lost > 0
  silent        ... and it has not: i planned without a neighbour in range and said nothing
  silent_heard  silent, with j in i's neighbour table (heard of): the criterion, must be 0
  unheard       missed, and j was never heard by i (discovery, not staleness)

and per agent: its publication rate (state `seq` over the sender's clock between the first and
the last poll), its worst loop lateness, how often its health was not ok and its pace (control periods
per wake-up: 5 when its loop slowed because the host could not keep up), and the CPU of the agents
and of the router over the watch window (% of one core). Do not run this with
60 agents on a machine that is doing something else: the measurement is of overload by the fleet
itself. `--compare adaptive_pace=false` runs the same fleet again with those fields after the first
run (one fleet at a time), for a side-by-side in one JSON. Writes benchmarks/results/overload.json.

    python benchmarks/overload.py [--agents 60] [--seconds 60] [--every 2] [--target X,Y] [--set FIELD=VALUE]
                                  [--compare FIELD=VALUE] [--quick] [--out FILE]

`--quick`: 2 agents watched for 3 s, a poll a second (seconds: no overload, the code path only; its
JSON says `"quick": true`).
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

from harness import add_out_option, add_quick_option, run_meta, write_json
from procstat import proc_cpu_s

from swarm.pso.params import PlannerParams
from swarm.testing import WaitTimeout
from swarm.testing.harness import SwarmFleet

KEYS = ("in_range", "planned", "missed", "flagged", "silent", "silent_heard", "unheard")


def classify(states: dict[str, Any], stats: dict[str, dict[str, Any]], range_m: float) -> dict[str, dict[str, int]]:
    """Count, per agent, the pair kinds of the module docstring in one poll (states and stats by id)."""
    out: dict[str, dict[str, int]] = {}
    for i, si in states.items():
        row = dict.fromkeys(KEYS, 0)
        heard = set((stats.get(i) or {}).get("heard") or ())
        h = si.health
        flagged = h is not None and (h.late > 0 or h.lost > 0)
        for j, sj in states.items():
            if j == i or math.dist(si.pos_m[:2], sj.pos_m[:2]) >= range_m:
                continue
            row["in_range"] += 1
            if j in si.neighbours:
                row["planned"] += 1
                continue
            row["missed"] += 1
            if j not in heard:
                row["unheard"] += 1
            if flagged:
                row["flagged"] += 1
            else:
                row["silent"] += 1
                row["silent_heard"] += j in heard
        out[i] = row
    return out


def parse_settings(items: list[str]) -> dict[str, Any]:
    """`FIELD=VALUE` items (VALUE in TOML) as a dict of AgentConfig fields."""
    out = {}
    for kv in items:
        field, sep, value = kv.partition("=")
        if not sep:
            raise SystemExit(f"overload.py: {kv!r} is not FIELD=VALUE")
        out[field.strip()] = tomllib.loads(f"v = {value}")["v"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=60)
    ap.add_argument("--seconds", type=float, default=60.0, help="how long the fleet is watched once all fly")
    ap.add_argument("--every", type=float, default=2.0, help="seconds between polls")
    ap.add_argument("--margin", type=float, default=0.3, help="pairs within range_m minus this are counted [m]")
    ap.add_argument("--target", default=None, help="X,Y: a fleet target sent once all fly (default: hover)")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds for all agents to be flying")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="an AgentConfig field for every agent, as TOML (e.g. adaptive_pace=false); repeatable")
    ap.add_argument("--compare", action="append", default=[], metavar="FIELD=VALUE",
                    help="then the same run with these fields too (e.g. adaptive_pace=false), side by side; "
                         "repeatable")
    add_quick_option(ap, "2 agents watched for 3 s")
    add_out_option(ap, "overload")
    args = ap.parse_args()
    if args.quick:
        args.agents, args.seconds, args.every = 2, 3.0, 1.0
    config = parse_settings(args.set)
    out: dict[str, Any] = {"meta": run_meta(), "quick": args.quick, **measure(args, config)}
    if args.compare:
        out["compared"] = measure(args, config | parse_settings(args.compare))
    for k, v in out.items():
        if k not in ("meta", "per_agent", "polls_not_ok_by_agent", "compared"):
            print(f"{k:30} {v}")
    for k, v in out.get("compared", {}).items():
        if k not in ("per_agent", "polls_not_ok_by_agent"):
            print(f"compared {k:21} {v}")
    print(f"wrote {write_json(args.out, out)}")


def measure(args: argparse.Namespace, config: dict[str, Any]) -> dict[str, Any]:
    """One run: the fleet of `args.agents` with the AgentConfig fields `config`, watched for `args.seconds`."""
    range_m = PlannerParams().range_m - args.margin
    out: dict[str, Any] = {"agents": args.agents, "seconds": args.seconds, "range_counted_m": range_m,
                           "target": args.target, "agent_config": config}
    print(f"{args.agents} agents, agent config {config or 'default'}: starting", flush=True)
    with (
        tempfile.TemporaryDirectory(prefix="overload-") as tmp,
        SwarmFleet(Path(tmp), router=True, config=config or None) as fleet,
    ):
        t_start = time.monotonic()
        try:
            ids = fleet.start_fleet(args.agents, timeout_s=args.timeout)
        except WaitTimeout as exc:  # recorded as the run's outcome: a fleet the operator cannot see start
            seen = fleet.client.members(timeout_s=2.0)
            out["error"] = f"not all {args.agents} flying within {args.timeout:g} s ({len(seen)} members seen)"
            print(f"{out['error']}\n{str(exc)[:2000]}", flush=True)
            return out
        out["all_flying_s"] = round(time.monotonic() - t_start, 1)
        print(f"all {len(ids)} flying after {out['all_flying_s']} s; watching for {args.seconds:g} s", flush=True)
        if args.target:
            x, y = (float(v) for v in args.target.split(","))
            out["target_acknowledged"] = fleet.client.set_target(x, y, wait_s=10.0).ok
        totals = {a: dict.fromkeys(KEYS, 0) for a in ids}
        first: dict[str, tuple[float, int]] = {}
        last: dict[str, tuple[float, int]] = {}
        lateness = {a: 0.0 for a in ids}
        paces: dict[str, list[int]] = {a: [] for a in ids}
        reasons = dict.fromkeys(("late", "lost", "slowed", "loop_late"), 0)  # agent-polls not ok, by cause
        agent_pids = {a: fleet.agent(a).pid for a in ids}
        router_pids = [pid for pid in fleet.running() if pid not in agent_pids.values()]
        cpu0 = {pid: proc_cpu_s(pid) for pid in [*agent_pids.values(), *router_pids]}
        t_cpu0 = time.monotonic()
        not_ok = {a: 0 for a in ids}
        polls = 0
        replies: list[int] = []
        t_end = time.monotonic() + args.seconds
        while time.monotonic() < t_end:
            t_poll = time.monotonic()
            states = fleet.client.states(timeout_s=2.0)
            stats = fleet.client.stats(timeout_s=2.0)
            polls += 1
            replies.append(len(states))
            for a, row in classify(states, stats, range_m).items():
                for k, v in row.items():
                    totals[a][k] += v
            for a, s in states.items():
                first.setdefault(a, (s.t_s, s.seq))
                last[a] = (s.t_s, s.seq)
                if s.health is not None:
                    lateness[a] = max(lateness[a], s.health.lateness_ms)
                    not_ok[a] += not s.health.ok
                    h = s.health
                    for why, bad in (("late", h.late > 0), ("lost", h.lost > 0), ("slowed", h.speed < 1.0),
                                     ("loop_late", h.lateness_ms > 20.0)):
                        reasons[why] += bad
                    paces[a].append(s.health.pace)
            time.sleep(max(0.0, args.every - (time.monotonic() - t_poll)))
        dt_cpu = time.monotonic() - t_cpu0

        def cpu_pct(pid: int) -> float | None:
            t0, t1 = cpu0.get(pid), proc_cpu_s(pid)
            return None if t0 is None or t1 is None else 100.0 * (t1 - t0) / dt_cpu

        cpu_by_agent = {a: cpu_pct(p) for a, p in agent_pids.items()}
        agent_cpu = [c for c in cpu_by_agent.values() if c is not None]
        paced_cpu = [c for a, c in cpu_by_agent.items() if c is not None and paces[a] and paces[a][-1] > 1]
        full_cpu = [c for a, c in cpu_by_agent.items() if c is not None and paces[a] and paces[a][-1] == 1]
        router_cpu = [c for c in (cpu_pct(p) for p in router_pids) if c is not None]
    rate = {a: (last[a][1] - first[a][1]) / (last[a][0] - first[a][0])
            for a in first if last[a][0] > first[a][0]}
    sums = {k: sum(t[k] for t in totals.values()) for k in KEYS}
    out |= {
        "polls": polls,
        "states_per_poll_min": min(replies, default=0),
        "states_per_poll_median": statistics.median(replies) if replies else None,
        **sums,
        "agents_silent_heard": sorted(a for a, t in totals.items() if t["silent_heard"]),
        "agents_flagged": sorted(a for a, t in totals.items() if t["flagged"]),
        "publish_hz_median": round(statistics.median(rate.values()), 2) if rate else None,
        "publish_hz_min": round(min(rate.values()), 2) if rate else None,
        "lateness_ms_max": round(max(lateness.values(), default=0.0), 1),
        "polls_not_ok": sum(not_ok.values()),
        "polls_not_ok_by_agent": {a: n for a, n in not_ok.items() if n},
        "polls_not_ok_because": reasons,
        "agents_paced_at_end": sum(1 for v in paces.values() if v and v[-1] > 1),
        "pace_changes_seen": sum(sum(1 for x, y in itertools.pairwise(v) if x != y) for v in paces.values()),
        "agent_cpu_pct_median": round(statistics.median(agent_cpu), 2) if agent_cpu else None,
        "agent_cpu_pct_total": round(sum(agent_cpu), 1),
        "agent_cpu_pct_median_paced": round(statistics.median(paced_cpu), 2) if paced_cpu else None,
        "agent_cpu_pct_median_full_rate": round(statistics.median(full_cpu), 2) if full_cpu else None,
        "router_cpu_pct": round(sum(router_cpu), 1),
        "per_agent": totals,
    }
    return out


if __name__ == "__main__":
    main()
