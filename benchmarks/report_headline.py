"""The rows of README's results table: one sentence per benchmark from its JSON, or None when it was not run."""

from __future__ import annotations

from typing import Any

from report_format import dig, fixed, num, pct, rows_of


def _by_case(data: Any, case: str) -> dict[str, Any] | None:
    return next((r for r in rows_of(data) if r.get("case") == case), None)


def _values(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [r[key] for r in rows if isinstance(r.get(key), (int, float))]


def paper_rows(paper: Any) -> list[tuple[str, str | None]]:
    r = _by_case(paper, "paper-4.4")
    formation = None if r is None else (
        f"{num(r.get('runs'))} seeds: formation error <= {fixed(r.get('max_formation_error_m'))} m, target error "
        f"<= {fixed(r.get('max_target_error_m'))} m, min separation {fixed(r.get('min_separation_m'), 2)} m, "
        f"{num(r.get('runs_with_violations'))} runs with a pair closer than c"
    )
    g = next((x for x in rows_of(paper) if "guard off" in str(x.get("case"))), None)
    paper_only = None if g is None else (
        f"{num(g.get('runs_with_violations'))} of {num(g.get('runs'))} runs come closer than c, down to "
        f"{fixed(g.get('min_separation_m'), 2)} m"
    )
    one = [x for x in rows_of(paper) if x.get("case") in ("paper-4.1", "paper-4.2a", "paper-4.2b", "paper-4.3")]
    recovery, clearance = _values(one, "push_recovery_s_max"), _values(one, "min_obstacle_clearance_m")
    single = None if not one else (
        f"target error <= {fixed(max(_values(one, 'max_target_error_m'), default=None))} m at every phase end; "
        f"back within 0.1 m of the target <= {num(max(recovery, default=None))} s after a push; "
        f"obstacle clearance >= {fixed(min(clearance, default=None), 2)} m"
    )
    return [
        ("paper 4.4: 3 agents, 4 targets, in a triangle", formation),
        ("the same with the paper's cost alone", paper_only),
        ("paper 4.1-4.3: one agent, pushes, a barrier", single),
    ]


def planner_row(planner: Any) -> str | None:
    cells = rows_of(planner)
    ratios = _values(cells, "pyswarms_over_plan")
    if not ratios:
        return None
    mid = next((c for c in cells if c.get("family") == "transit" and c.get("q") == 10 and c.get("m") == 5), None)
    return (
        f"median {num(dig(mid, 'solvers', 'swarm.plan', 'median_us'))} us at q = 10 neighbours, m = 5 obstacles; "
        f"{num(min(ratios))}x-{num(max(ratios))}x faster than pyswarms 40 x 50 over {len(ratios)} kinds of scene"
    )


def sim_row(sim: Any) -> str | None:
    single = dig(sim, "median_steps_per_s", "numba_single")
    if not isinstance(single, (int, float)):
        return None
    return (
        f"{num(single / 1e6)} M steps/s per core (numba), "
        f"{num(dig(sim, 'ratio_to_numpy', 'numba_single'))}x the same model in NumPy"
    )


def lockstep_row(lock: Any) -> str | None:
    rows = rows_of(lock)
    if not rows:
        return None
    small = _by_case(lock, "paper-4.4")
    first = f"paper-4.4 at {num(small.get('real_time_factor'))}x real time; " if small else ""
    lattice = [r for r in rows if str(r.get("case", "")).startswith("lattice-")]
    if lattice:  # the lattices, largest last, with their safety
        parts = [f"{num(r.get('agents'))} agents at {num(r.get('real_time_factor'))}x" for r in lattice]
        viol = sum(r.get("safety_violations") or 0 for r in lattice)
        return first + "scale-lattice: " + ", ".join(parts) + f" real time, {num(viol)} violations"
    big = max(rows, key=lambda x: x.get("agents") or 0)
    return first + f"{num(big.get('agents'))} agents at {num(big.get('real_time_factor'))}x real time"


def fleet_row(fleet: Any) -> str | None:
    med = dig(fleet, "medians") or {}
    if med:  # --repeats: the median over the runs of each size
        return "; ".join(
            f"{n} agents: {num(dig(m, 'ratio_p99_vs_raw_pair', 'median'))}x a raw pair, "
            f"{num(dig(m, 'ratio_p99_vs_raw_fleet', 'median'))}x a raw fleet, "
            f"{num(dig(m, 'cpu_pct_mean', 'median'))} % of a core per agent (medians of {num(m.get('runs'))} runs)"
            for n, m in med.items()
        )
    fl = dig(fleet, "fleets") or []
    if not fl:
        return None
    parts = [
        f"{num(f.get('n'))} agents: {num(dig(f, 'latency', 'ratio_p99'))}x a raw pair, "
        f"{num(dig(f, 'latency', 'ratio_p99_vs_raw_fleet'))}x a raw fleet, "
        f"{num(f.get('cpu_pct_mean'))} % of a core per agent"
        for f in fl
    ]
    return "; ".join(parts)


def scale_row(scale: Any) -> str | None:
    """The largest fleet with < 1 % late periods (the target) and < 5 %, and the largest run if neither is it."""
    rows = [r for r in rows_of(scale) if not r.get("error") and isinstance(r.get("miss_ratio"), (int, float))]
    if not rows:
        return None

    def largest(below: float) -> dict[str, Any] | None:
        ok = [r for r in rows if r["miss_ratio"] < below]
        key = lambda r: (r.get("n") or 0, -r["miss_ratio"], -(r.get("agents_per_process") or 1))  # noqa: E731
        return max(ok, key=key) if ok else None

    def run(r: dict[str, Any]) -> str:
        return (f"{num(r.get('n'))} agents, {r.get('topology')}, {num(r.get('agents_per_process'))} per process: "
                f"{pct(r.get('miss_ratio'))} late, all members in {num(r.get('membership_s'))} s, "
                f"{num(r.get('cpu_pct_agent'))} % of a core per agent")

    parts, shown = [], []
    for below in (0.01, 0.05):
        r = largest(below)
        if r is not None and r not in shown:
            parts.append(f"< {below * 100:g} % late: {run(r)}")
            shown.append(r)
    top = max(rows, key=lambda r: (r.get("n") or 0, -r["miss_ratio"]))
    if top not in shown:
        parts.append(f"largest run: {run(top)}")
    return "; ".join(parts)


def record_row(record: Any) -> str | None:
    rows = rows_of(record)
    if not rows:
        return None
    return "; ".join(
        f"{num(r.get('agents'))} agents at {num(r.get('rate_hz'))} Hz: {pct(r.get('file_cpu_fraction_of_one_core'))} "
        f"of a core, {num(r.get('file_bytes_per_state'))} B per state; live to Foxglove's 3D panel "
        f"{num(r.get('live_3d_panel_ms_per_tick'))} ms per 0.1 s tick"
        for r in rows
    )


def fleet_secure_row(secure: Any) -> str | None:
    fleets = dig(secure, "security", "fleets") or {}
    if not fleets:
        return None
    parts = [
        f"{n} agents: CPU per agent {num(dig(f, 'median', 'cpu_ratio'))}x, latency p99 "
        f"{num(dig(f, 'median', 'p99_ratio'))}x"
        for n, f in fleets.items()
    ]
    extra = dig(secure, "security", "startup", "extra_s", "first_state")
    if extra is not None:
        parts.append(f"start-up {'+' if extra >= 0 else ''}{num(extra)} s to the first state")
    return "; ".join(parts)


def testkit_row(kit: Any) -> str | None:
    f3 = dig(kit, "fleet3")
    if not isinstance(f3, dict):
        return None
    out = (f"ready in {num(f3.get('ready_s_median'))} s (median of {num(len(f3.get('ready_s') or []))}), "
           f"torn down in {num(f3.get('teardown_s_median'))} s, {num(f3.get('processes_left'))} processes left")
    lo = dig(kit, "leftovers")
    if isinstance(lo, dict):
        out += (f"; {num(lo.get('processes_left'))} left after {num(lo.get('uses'))} fixture uses in "
                f"{num(lo.get('pytest_runs'))} pytest runs (pass, fail, time-out, SIGINT, SIGTERM)")
    return out


def goals_row(goals: Any) -> str | None:
    rows = [r for r in dig(goals, "summary") or [] if isinstance(r.get("runs"), int)]
    if not rows:
        return None
    runs = sum(r["runs"] for r in rows)
    ok = sum(round(r["runs"] * r["success_rate"]) for r in rows if isinstance(r.get("success_rate"), (int, float)))
    p50, p95 = _values(rows, "makespan_over_lone_p50"), _values(rows, "makespan_over_lone_p95")
    base = _values(rows, "baseline_pairs_within_c_mean")
    out = (f"{ok} of {runs} runs succeeded over {len(rows)} cases; makespan p50 {num(min(p50, default=None))}x-"
           f"{num(max(p50, default=None))}x the lone-agent time (p95 <= {num(max(p95, default=None))}x); "
           f"min separation {fixed(min(_values(rows, 'min_separation_m'), default=None), 2)} m")
    if base:
        out += f"; straight lines with no avoidance: {num(min(base))}-{num(max(base))} pairs within c per run (mean)"
    return out


def goals_launch_row(launch: Any) -> str | None:
    if not isinstance(launch, dict) or launch.get("agents") is None:
        return None
    return (f"{num(launch.get('arrived'))} of {num(launch.get('agents'))} arrived, makespan "
            f"{num(launch.get('makespan_over_lone'))}x the lone-agent time, min separation "
            f"{fixed(launch.get('min_separation_m'), 2)} m, {num(launch.get('safety_violations'))} violations")


def network_row(net: Any) -> str | None:
    cells = rows_of(net)
    if not cells:
        return None
    runs = sum(c.get("seeds") or 0 for c in cells)
    bad = sum(c.get("runs_with_violations") or 0 for c in cells)
    delays = _values(cells, "delay_s")
    losses = _values(cells, "loss")
    out = (f"delay {num(min(delays))}-{num(max(delays))} s, loss {pct(min(losses), 0)}-{pct(max(losses), 0)}: "
           f"{num(bad)} of {num(runs)} runs with a pair closer than c (min "
           f"{fixed(min(_values(cells, 'min_separation_m'), default=None), 2)} m)")
    upto = None  # the largest delay up to which, in every cell, every agent of every run arrived
    for d in sorted(set(delays)):
        if not all(c.get("all_arrived_runs") == c.get("seeds") for c in cells if c.get("delay_s") == d):
            break
        upto = d
    if upto is not None:
        ratio = max(_values([c for c in cells if (c.get("delay_s") or 0) <= upto], "makespan_ratio_max"), default=None)
        out += f"; every agent arrives up to {num(upto)} s delay, makespan <= {num(ratio)}x the undelayed one"
    return out


def config_text(cfg: Any) -> str:
    """AgentConfig fields as TOML would write them: `adaptive_pace = false`."""
    def val(v: Any) -> str:
        return ("true" if v else "false") if isinstance(v, bool) else repr(v)

    return ", ".join(f"{k} = {val(v)}" for k, v in (cfg or {}).items()) or "the defaults"


def overload_row(ov: Any) -> str | None:
    if not isinstance(ov, dict) or ov.get("polls_not_ok") is None:
        return None
    n = (ov.get("polls") or 0) * (ov.get("agents") or 0)
    row = (f"{num(ov.get('agents'))} agent processes, default settings, one router, 2 cores: "
           f"{num(ov.get('agents_paced_at_end'))} paced to 10 Hz, {num(ov.get('polls_not_ok'))} of {num(n)} "
           f"agent-polls not ok, fewest states in a poll {num(ov.get('states_per_poll_min'))}, "
           f"{num(ov.get('agent_cpu_pct_median'))} % of a core per agent")
    cmp = ov.get("compared")
    if isinstance(cmp, dict):
        if cmp.get("error"):
            row += f"; with {config_text(cmp.get('agent_config'))}: {cmp['error']}"
        else:
            row += (f"; with {config_text(cmp.get('agent_config'))}: all flying after {num(cmp.get('all_flying_s'))} s "
                    f"(paced: {num(ov.get('all_flying_s'))} s), states in a poll median "
                    f"{num(cmp.get('states_per_poll_median'))}, fewest {num(cmp.get('states_per_poll_min'))}, "
                    f"{num(cmp.get('polls_not_ok'))} of the states seen not ok")
    return row


def soak_row(soak: Any) -> str | None:
    if not isinstance(soak, dict) or soak.get("agents") is None:
        return None
    return (f"{num(soak.get('agents'))} agents for {num(soak.get('minutes'))} min: "
            f"{num(soak.get('restarts_resumed'))} of {num(soak.get('restarts'))} kill -9 restarts resumed, "
            f"{num(soak.get('commands_acknowledged_by_all'))} of {num(soak.get('commands'))} commands acknowledged "
            f"by all, {num(soak.get('samples_below_c'))} samples below c, RSS growth median "
            f"{num(soak.get('rss_growth_median_pct'))} %"
            + (f" after the first {num(soak['rss_warmup_s'])} s" if soak.get("rss_warmup_s") is not None else ""))
