"""The section renderers of docs/results.md for the flights that score a mission: own goals (lockstep and
over Zenoh), the bad-network sweep and the soak. Each takes a benchmark's JSON and gives its Markdown lines,
every figure from that JSON."""

from __future__ import annotations

import statistics
from collections import Counter
from typing import Any

from report_format import dig, num, pct, rows_of, table
from report_headline import config_text


def _commands(data: Any) -> list[str]:
    """The commands a JSON says made it: its "commands" (a list) or its "command"."""
    cmds = dig(data, "commands")
    if isinstance(cmds, list):
        return [str(c) for c in cmds]
    cmd = dig(data, "command")
    return [str(cmd)] if cmd else []


def _these_figures(data: Any) -> list[str]:
    cmds = _commands(data)
    if not cmds:
        return []
    return ["These figures: " + "; ".join(f"`{c}`" for c in cmds) + ".", ""]


def render_goals(data: Any) -> list[str]:
    out = _these_figures(data)
    if dig(data, "complete") is False:
        out += ["The sweep did not finish: the cases below are the ones it completed.", ""]
    rows = [
        [str(r.get("case")), num(r.get("runs")), pct(r.get("success_rate"), 0),
         f"{num(r.get('makespan_over_lone_p50'))}x / {num(r.get('makespan_over_lone_p95'))}x",
         f"{num(r.get('makespan_s_p50'))} / {num(r.get('lone_s_p50'))}", num(r.get("min_separation_m")),
         num(r.get("runs_with_violations")),
         f"{num(r.get('path_over_straight_p50'))} / {num(r.get('path_over_straight_max'))}",
         f"{num(r.get('plan_time_us_p50'))} / {num(r.get('plan_time_us_p99_max'))}",
         num(r.get("baseline_pairs_within_c_mean")), num(r.get("baseline_min_separation_m"))]
        for r in dig(data, "summary") or []
    ]
    out += table(["case", "runs", "success", "makespan / lone-agent time p50 / p95", "makespan p50 / lone p50 s",
                  "min separation m", "runs with violations", "path / straight line p50 / max",
                  "plan us p50 / worst run's p99", "straight lines: pairs within c (mean)",
                  "straight lines: min separation m"], rows)
    limit = dig(data, "time_limit_lone_times")
    if limit is not None:
        out += ["", f"A run fails when it takes longer than {num(limit)}x its lone-agent time."]
    if dig(data, "note"):
        out += ["", f"Conditions: {dig(data, 'note')}."]
    return out


def render_goals_launch(data: Any) -> list[str]:
    out = _these_figures(data)
    row = [str(dig(data, "case")), num(dig(data, "agents")), num(dig(data, "arrived")),
           {True: "yes", False: "no"}.get(dig(data, "success"), "-"),
           f"{num(dig(data, 'makespan_s'))} / {num(dig(data, 'lone_s'))}", f"{num(dig(data, 'makespan_over_lone'))}x",
           num(dig(data, "min_separation_m")), num(dig(data, "safety_violations")),
           num(dig(data, "deadline_misses")), num(dig(data, "rejected")),
           f"{num(dig(data, 'plan_time_us', 'p50'))} / {num(dig(data, 'plan_time_us', 'p99'))}",
           num(dig(data, "wall_s"))]
    out += table(["case", "agents", "arrived", "success", "makespan / lone s", "makespan / lone", "min separation m",
                  "violations", "deadline misses", "rejected", "plan us p50 / p99", "wall s"], [row])
    statuses = Counter(str(a.get("status")) for a in dig(data, "per_agent") or [])
    if statuses:
        out += ["", "Agents by final status: " + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items())) + "."]
    return out


def render_network(data: Any) -> list[str]:
    rows = [
        [str(c.get("scenario")), num(c.get("delay_s")), pct(c.get("loss"), 0), num(c.get("seeds")),
         num(c.get("runs_with_violations")), num(c.get("min_separation_m")),
         f"{num(c.get('all_arrived_runs'))} of {num(c.get('seeds'))}", pct(c.get("arrived_fraction"), 1),
         num(c.get("makespan_s_median")),
         f"{num(c.get('makespan_ratio_median'))} / {num(c.get('makespan_ratio_max'))}"]
        for c in rows_of(data)
    ]
    out = table(["scenario", "delay s", "loss", "seeds", "runs with violations", "min separation m",
                 "runs where all arrived", "agents arrived", "makespan s (median)",
                 "makespan / undelayed lossless: median / max"], rows)
    if dig(data, "jitter_s") is not None:
        out += ["", f"Jitter {num(dig(data, 'jitter_s'))} s whenever the delay is not 0; a makespan is '-' where "
                "some run had an agent that did not arrive."]
    return out


JUST_RESTARTED_S = 5.0


def _just_restarted(close: dict[str, Any]) -> bool:
    """One of the pair was restarted and flies again for less than JUST_RESTARTED_S (or is not yet seen ready)."""
    flying = close.get("since_restart_flying_s") or [None, None]
    started = close.get("since_start_s") or [None, None]
    t = close.get("t_s")
    for f, st in zip(flying, started, strict=False):
        if f is not None and f < JUST_RESTARTED_S:
            return True
        if f is None and st is not None and t is not None and st < t - 0.05:  # killed, not yet flying again
            return True
    return False


def _survivors_rss(data: Any, warmup: Any) -> tuple[float, float] | None:
    """Median RSS MiB of the agents that lived the whole run: at the first sample after `warmup` s, and the last."""
    series = dig(data, "rss_mib") or {}
    t0 = warmup if isinstance(warmup, int | float) else 0.0
    first, last = [], []
    for name, samples in series.items():
        if name in ("router", "operator"):
            continue
        kept = [v for t, v in samples if t >= t0]
        if kept:
            first.append(kept[0])
            last.append(kept[-1])
    return (statistics.median(first), statistics.median(last)) if first else None


def render_soak(data: Any) -> list[str]:
    router = dig(data, "router_rss_mib") or []
    warmup = dig(data, "rss_warmup_s")
    after = f" after the first {num(warmup)} s" if warmup is not None else ""
    rows = [
        ["agents, minutes", f"{num(dig(data, 'agents'))}, {num(dig(data, 'minutes'))}"],
        ["operator commands acknowledged by every live agent",
         f"{num(dig(data, 'commands_acknowledged_by_all'))} of {num(dig(data, 'commands'))}"],
        ["kill -9 + restarts that resumed the mission",
         f"{num(dig(data, 'restarts_resumed'))} of {num(dig(data, 'restarts'))}"],
        ["state samples, pairs below c", f"{num(dig(data, 'state_samples'))}, {num(dig(data, 'samples_below_c'))}"],
        ["min separation m", num(dig(data, "min_separation_m"))],
        ["agents that lived the whole run", num(dig(data, "survivors"))],
        [f"their RSS growth{after}, median / max", f"{num(dig(data, 'rss_growth_median_pct'))} % / "
         f"{num(dig(data, 'rss_growth_max_pct'))} %"],
    ]
    kept = _survivors_rss(data, warmup)
    if kept:  # the same growth in MiB: a percentage depends on what the process held to begin with
        rows.append([f"their RSS MiB{after} / at the end, median", f"{num(kept[0])} / {num(kept[1])}"])
    if dig(data, "rss_growth_from_start_median_pct") is not None:
        rows.append(["their RSS growth from the first sample, median",
                     f"{num(dig(data, 'rss_growth_from_start_median_pct'))} %"])
    rows.append(["router RSS MiB, first / last", " / ".join(num(x) for x in router) if router else "-"])
    if dig(data, "router_rss_growth_pct") is not None:
        rows.append([f"router / operator RSS growth{after}", f"{num(dig(data, 'router_rss_growth_pct'))} % / "
                     f"{num(dig(data, 'operator_rss_growth_pct'))} %"])
    out = table(["", ""], rows)
    close = dig(data, "close_approaches") or []
    if close:
        restarted = sum(_just_restarted(c) for c in close)
        loads = [c["load_1m"] for c in close if isinstance(c.get("load_1m"), int | float)]
        load = f"; the host's load average then: {num(min(loads))}-{num(max(loads))}" if loads else ""
        both = sum(c.get("planned_with") == [True, True] for c in close)
        out += ["", f"Pairs below c (positions of one instant, interpolated): {len(close)} pair-instants, of which "
                f"{restarted} with one of the two restarted and flying again for less than "
                f"{num(JUST_RESTARTED_S)} s, and {both} in which each agent planned with the other{load} "
                "(soak.json lists each, with the pair, its distance and both agents' health)."]
    missed = dig(data, "unacknowledged") or []
    if missed:
        out += ["", f"Commands not acknowledged by every live agent: {len(missed)}."]
    return out


def _overload_rows(data: Any) -> list[list[str]]:
    if dig(data, "error"):
        return [["outcome", str(dig(data, "error"))]]
    rows = [
        ["agents, seconds watched, polls", f"{num(dig(data, 'agents'))}, {num(dig(data, 'seconds'))}, "
         f"{num(dig(data, 'polls'))}"],
        ["pair-instants within range (counted within m)", f"{num(dig(data, 'in_range'))} "
         f"({num(dig(data, 'range_counted_m'))})"],
        ["planned with", num(dig(data, "planned"))],
        ["planned without: health said so / said nothing", f"{num(dig(data, 'flagged'))} / {num(dig(data, 'silent'))}"],
        ["said nothing, of a neighbour heard of (target 0)", num(dig(data, "silent_heard"))],
        ["agents that planned without a heard neighbour and said nothing",
         str(len(dig(data, "agents_silent_heard") or [])) if dig(data, "agents_silent_heard") is not None else "-"],
        ["publication rate Hz, median / min",
         f"{num(dig(data, 'publish_hz_median'))} / {num(dig(data, 'publish_hz_min'))}"],
        ["loop lateness ms, worst", num(dig(data, "lateness_ms_max"))],
    ]
    if dig(data, "polls_not_ok") is not None:  # figures of the paced loop
        why = dig(data, "polls_not_ok_because") or {}
        rows[1:1] = [
            ["seconds until all flew", num(dig(data, "all_flying_s"))],
            ["states in a poll's reply, median / fewest",
             f"{num(dig(data, 'states_per_poll_median'))} / {num(dig(data, 'states_per_poll_min'))}"],
        ]
        rows += [
            ["states seen whose health was not ok", num(dig(data, "polls_not_ok"))],
            ["... because: late neighbour / lost / slowed / loop late",
             " / ".join(num(why.get(k)) for k in ("late", "lost", "slowed", "loop_late"))],
            ["agents paced (loop once per tau) at the end", num(dig(data, "agents_paced_at_end"))],
            ["CPU % of one core per agent, median", num(dig(data, "agent_cpu_pct_median"))],
            ["CPU % of one core: all agents / router",
             f"{num(dig(data, 'agent_cpu_pct_total'))} / {num(dig(data, 'router_cpu_pct'))}"],
        ]
    return rows


def render_overload(data: Any) -> list[str]:
    rows = _overload_rows(data)
    cmp = dig(data, "compared")
    if not isinstance(cmp, dict):
        return table(["", ""], rows)
    other = dict((r[0], r[1]) for r in _overload_rows(cmp))
    head = ["", "default (paced)", config_text(cmp.get("agent_config"))]
    return table(head, [[r[0], r[1], other.get(r[0], "-")] for r in rows])


def render_busy_host(data: Any) -> list[str]:
    """busy_host.json: each pacing rule, quiet and beside a busy loop per core."""
    rows = []
    for r in dig(data, "runs") or []:
        load = f"{r.get('load_per_core_start')}-{r.get('load_per_core_end')}"
        paced = f"{r.get('paced_by_log')} of {len(r.get('per_agent', {}))}"
        rows.append([str(r.get("variant")), str(r.get("condition")), load, f"{r.get('share_min', 0):.2f}",
                     f"{r.get('p50_ms')}", f"{r.get('p99_ms')}", paced, f"{r.get('wait_share_max')}"])  # fmt: skip
    head = ["rule", "host", "load per core", "share of 20 Hz (min)", "p50 ms", "p99 ms", "paced", "wait share (max)"]
    return table(head, rows)


def render_world(data: Any) -> list[str]:
    """Walls in lockstep: per case its success, makespan over the lone route time, separation, clearance."""
    rows = [
        [str(r.get("case")), num(r.get("runs")), pct(r.get("success_rate"), 0),
         f"{num(r.get('makespan_s_p50'))} / {num(r.get('makespan_s_p95'))}",
         f"{num(r.get('lone_s'))} ({num(r.get('lone_route_m'))} m)", f"{num(r.get('makespan_p95_over_lone'))}x",
         num(r.get("min_separation_m")), num(r.get("runs_with_violations")), num(r.get("min_obstacle_clearance_m")),
         str(r.get("without_routes_arrived"))]
        for r in dig(data, "cases") or []
    ]  # fmt: skip
    out = table(["case", "seeds", "success", "makespan p50 / p95 s", "lone agent's longest route s (m)",
                 "makespan p95 / lone", "min separation m", "runs with violations", "min wall clearance m",
                 "without routes: arrived"], rows)  # fmt: skip
    fence = dig(data, "fence")
    if fence:
        out += ["", f"{fence.get('case')}, {num(fence.get('runs'))} seeds: refused per run "
                f"{fence.get('refused_per_run')}, arrived per run {fence.get('arrived_per_run')} (of 16), "
                f"{num(fence.get('runs_with_violations'))} runs with a pair closer than c (min separation "
                f"{num(fence.get('min_separation_m'))} m), largest excursion beyond the fence "
                f"{num(fence.get('fence_excursion_m_max'))} m."]  # fmt: skip
    cost = dig(data, "route_cost")
    if cost:
        out += ["", f"A route (`plan_route`) over {num(cost.get('obstacles'))} obstacles in a 100 m x 100 m area, "
                f"{num(cost.get('maps'))} random maps: {num(cost.get('ms_p50'))} ms at the median, "
                f"{num(cost.get('ms_p95'))} ms p95, {num(cost.get('ms_max'))} ms at most; "
                f"{num(cost.get('found'))} found."]  # fmt: skip
    return out


def world_row(data: Any) -> str | None:
    """README's row: cases all arrived over seeds, and what the walls trap without routes."""
    cases = dig(data, "cases") or []
    if not cases:
        return None
    parts = [f"{r['case']}: {pct(r.get('success_rate'), 0)} of {num(r.get('runs'))} seeds, makespan p95 "
             f"{num(r.get('makespan_p95_over_lone'))}x lone (without routes {r.get('without_routes_arrived')})"
             for r in cases]  # fmt: skip
    return "; ".join(parts)
