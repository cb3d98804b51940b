"""The figures of one fleet run, from its measurement windows and what its children wrote.

Pure functions of data (no processes, no clocks): `summarise` gives the per-fleet record of
bench_fleet.json: latency (ours at the fleet's observer, the raw pair in the same window, ours again
next to the raw fleet; and what the agents' own stats replies say of their receive path), the
states the observer took (`inbound_at_probe`, by its old name), and per agent CPU (psutil and
schedstat), memory, deadline misses and plans from the stats counters' deltas.

The observer's record is `children["observer"]`: rows `(t_rx, latency_s, sender, seq)`. A record of
the older probe agent (`children["probe"]`, rows with a fifth field, the latency at its state
callback) still reads, and a `probe_id` agent is then left out of the aggregates (it recorded every
sample, which cost it CPU); the miss ratio and tick counts include every agent.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from harness import pct, ratio, rnd, window_stats

LOOP_HZ = 50  # the agents' default control rate: ticks expected per second
STATE_HZ = 20  # the agents' default state rate


@dataclass
class Window:
    """Counters read at both ends of the measurement window (`0` start, `1` end), by process name."""

    w0: float  # wall clock (the latency samples' clock)
    w1: float
    elapsed_s: float  # monotonic
    stats0: dict[str, Any]
    stats1: dict[str, Any]
    cpu0: dict[str, Any]  # psutil cpu_times
    cpu1: dict[str, Any]
    sched0: dict[str, int]  # ns, schedstat
    sched1: dict[str, int]
    rss: dict[str, list[int]]  # bytes, sampled every ~2 s
    threads: dict[str, int]
    full: dict[str, Any]  # psutil memory_full_info (uss, pss), at the end
    machine_busy_s: float  # /proc/stat busy time of the whole machine over the window


def _cpu_pct(c0: Any, c1: Any, elapsed_s: float) -> float:
    return round(100 * ((c1.user + c1.system) - (c0.user + c0.system)) / elapsed_s, 2)


def per_agent(ids: list[str], probe_id: str | None, win: Window) -> dict[str, dict[str, Any]]:
    """Each agent's CPU, memory, threads, ticks, misses and plans over the window."""
    out: dict[str, dict[str, Any]] = {}
    dt = win.elapsed_s
    for aid in ids:
        c0, c1 = win.cpu0[aid], win.cpu1[aid]
        s0, s1 = win.stats0.get(aid), win.stats1.get(aid)
        d_ticks = (s1["ticks"] - s0["ticks"]) if s0 and s1 else None
        d_miss = (s1["deadline_misses"] - s0["deadline_misses"]) if s0 and s1 else None
        plans = (s1["plans"] - s0["plans"]) if s0 and s1 else None
        out[aid] = {
            "probe": aid == probe_id,
            "cpu_pct": _cpu_pct(c0, c1, dt),
            "cpu_pct_schedstat": round(100 * (win.sched1[aid] - win.sched0[aid]) / 1e9 / dt, 2),
            "cpu_user_pct": round(100 * (c1.user - c0.user) / dt, 2),
            "cpu_sys_pct": round(100 * (c1.system - c0.system) / dt, 2),
            "rss_mib_max": round(max(win.rss[aid]) / 2**20, 1),
            "uss_mib": round(win.full[aid].uss / 2**20, 1),
            "pss_mib": round(win.full[aid].pss / 2**20, 1),
            "threads": win.threads[aid],
            "ticks": d_ticks,
            "ticks_expected": round(dt * LOOP_HZ),
            "deadline_misses": d_miss,
            "miss_ratio": (d_miss / d_ticks) if d_ticks else None,
            "plans_per_s": round(plans / dt, 1) if plans is not None else None,
            "plan_p50_us": s1["plan_time_us"]["p50"] if s1 else None,
            "plan_p99_us": s1["plan_time_us"]["p99"] if s1 else None,
        }
    return out


def agents_latency(win: Window) -> dict[str, Any] | None:
    """Latency p50 / p99 [ms] pooled over the agents' own stats replies at the window's end (each agent's
    most recent 1,000 states of others, publication to its planner view), None without them."""
    lat = [x for s in win.stats1.values() for x in (s.get("latency_ms") or ())]
    if not lat:
        return None
    return {"p50_ms": rnd(pct(lat, 0.5), 3), "p99_ms": rnd(pct(lat, 0.99), 3), "n": len(lat)}


def states_misses(observed: dict[str, Any], w0: float, w1: float) -> int | None:
    """Deadline misses over [w0, w1) by the agents' states as the observer heard them (None: no record)."""
    if "misses" not in observed:
        return None

    def at(changes: list[list[float]], t: float) -> float | None:
        before = [dm for t_rx, dm in changes if t_rx <= t]
        return before[-1] if before else None

    total = 0
    for changes in observed["misses"].values():
        a, b = at(changes, w0), at(changes, w1)
        total += int(b - a) if a is not None and b is not None else 0
    return total


def latency(
    n: int, win: Window, children: dict[str, Any], raw_fleet: dict[str, Any], chunks: int
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The `latency` record and the `inbound_at_probe` record (states per second, loss by seq gaps).

    `n` is how many agents the observer (or the probe) hears: `STATE_HZ` states a second from each.
    """
    probe, raw = children.get("observer") or children["probe"], children["rawsub"]
    ours = window_stats(probe["rx"], win.w0, win.w1, chunks)
    ours_next_to_raw_fleet = window_stats(probe["rx"], *raw_fleet.pop("window"), chunks)
    legacy = bool(probe["rx"]) and len(probe["rx"][0]) > 4  # the old probe's rows: the latency at its callback
    ours_at_callback = window_stats([(r[0], r[4]) for r in probe["rx"]], win.w0, win.w1, chunks) if legacy else None
    raw_cb = window_stats(raw["callback"], win.w0, win.w1, chunks)
    raw_ring = window_stats(raw["ring10ms"], win.w0, win.w1, chunks)
    # inbound at the probe: per sender, count and seq span (loss = span - count)
    inside = [r for r in probe["rx"] if win.w0 <= r[0] < win.w1]
    by_sender: dict[str, list[int]] = {}
    for r in inside:
        by_sender.setdefault(r[2], []).append(r[3])
    expected_span = sum(max(v) - min(v) + 1 for v in by_sender.values())
    sender_med = sorted(statistics.median([r[1] for r in inside if r[2] == snd]) * 1e3 for snd in by_sender)
    ours["per_sender_median_ms"] = {
        "min": rnd(sender_med[0], 3) if sender_med else None,
        "max": rnd(sender_med[-1], 3) if sender_med else None,
    }
    lat = {
        "ours": ours,
        "ours_at_callback": ours_at_callback,
        "ours_at_agents": agents_latency(win),
        "raw_callback": raw_cb,
        "raw_ring10ms": raw_ring,
        "ratio_p50": ratio(ours["p50_ms"], raw_cb["p50_ms"]),
        "ratio_p99": ratio(ours["p99_ms"], raw_cb["p99_ms"]),
        "ratio_p99_vs_ring10ms": ratio(ours["p99_ms"], raw_ring["p99_ms"]),
        "ours_next_to_raw_fleet": ours_next_to_raw_fleet,
        "raw_fleet": raw_fleet,
        "ratio_p50_vs_raw_fleet": ratio(ours_next_to_raw_fleet["p50_ms"], raw_fleet["p50_ms"]),
        "ratio_p99_vs_raw_fleet": ratio(ours_next_to_raw_fleet["p99_ms"], raw_fleet["p99_ms"]),
        "raw_payload_b": children["rawpub"].get("payload_b"),
    }
    inbound = {
        "per_s": round(len(inside) / win.elapsed_s, 1),
        "expected_per_s": n * STATE_HZ,
        "senders": len(by_sender),
        "lost": expected_span - len(inside),
    }
    return lat, inbound


def summarise(
    ids: list[str],
    probe_id: str | None,
    win: Window,
    children: dict[str, Any],
    raw_fleet: dict[str, Any],
    chunks: int,
    membership_s: float,
) -> dict[str, Any]:
    """The figures of one fleet run (the keys of a `fleets` record of bench_fleet.json but `n` and `fleet`).

    Args:
        ids: the agents' ids.
        probe_id: the old probe agent's id, left out of the aggregates; None (the observer's runs): none is.
        win: the counters at both ends of the window.
        children: what the observer (or the old probe), the raw subscriber and publisher wrote, by role.
        raw_fleet: `fleet_run.run_raw_fleet`'s result (its `window` is taken out).
        chunks: latency chunks per window.
        membership_s: from the last spawn until every agent was a member.
    """
    agents = per_agent(ids, probe_id, win)
    lat, inbound = latency(len(ids) - (probe_id in ids), win, children, raw_fleet, chunks)
    plain = [v for v in agents.values() if not v["probe"]]

    def agg(key: str, f: Callable[[list[float]], float]) -> float | None:
        v = [a[key] for a in plain if a[key] is not None]
        return f(v) if v else None

    misses = sum(a["deadline_misses"] or 0 for a in agents.values())
    ticks = sum(a["ticks"] or 0 for a in agents.values())
    raw_names = [k for k in win.cpu0 if k not in agents]
    return {
        "window_s": round(win.elapsed_s, 2),
        "membership_s": round(membership_s, 2),
        "machine_cpu_pct": round(100 * win.machine_busy_s / win.elapsed_s, 1),
        "latency": lat,
        "inbound_at_probe": inbound,
        "cpu_pct_mean": rnd(agg("cpu_pct", statistics.mean)),
        "cpu_pct_max": rnd(agg("cpu_pct", max)),
        "cpu_pct_schedstat_mean": rnd(agg("cpu_pct_schedstat", statistics.mean)),
        "cpu_pct_total_agents": round(sum(a["cpu_pct"] for a in agents.values()), 1),
        "rss_mib_mean": rnd(agg("rss_mib_max", statistics.mean)),
        "rss_mib_max": rnd(agg("rss_mib_max", max)),
        "uss_mib_mean": rnd(agg("uss_mib", statistics.mean)),
        "pss_mib_mean": rnd(agg("pss_mib", statistics.mean)),
        "threads": rnd(agg("threads", statistics.median)),
        "deadline_misses": misses,
        "ticks": ticks,
        "miss_ratio": misses / ticks if ticks else None,
        "miss_ratio_worst_agent": max((a["miss_ratio"] or 0.0) for a in agents.values()),
        "plans_per_s_mean": rnd(agg("plans_per_s", statistics.mean)),
        "plan_p50_us_median": rnd(agg("plan_p50_us", statistics.median)),
        "plan_p99_us_max": rnd(agg("plan_p99_us", max)),
        "raw_cpu_pct": {k: _cpu_pct(win.cpu0[k], win.cpu1[k], win.elapsed_s) for k in raw_names},
        "deadline_misses_in_states": states_misses(children.get("observer") or {}, win.w0, win.w1),
        "probe_ticks_total": (children.get("probe") or {}).get("ticks"),
        "agents": agents,
    }
