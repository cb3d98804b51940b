"""The section renderers of docs/results.md for the speed and cost benchmarks: each takes a benchmark's JSON
and gives its Markdown lines (tables and the sentences around them), every figure from that JSON."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from report_format import NOT_RUN, dig, num, pct, rows_of, table


def render_paper(data: Any) -> list[str]:
    head = ["case", "runs", "formation error max m", "target error max m", "settle median / max s",
            "unsettled phases", "min separation m", "runs with violations", "min obstacle clearance m",
            "push: peak excursion max m", "push: recovery max s", "plan p50 us"]
    rows = [
        [str(r.get("case")), num(r.get("runs")), num(r.get("max_formation_error_m")),
         num(r.get("max_target_error_m")), f"{num(r.get('settle_s_median'))} / {num(r.get('settle_s_max'))}",
         num(r.get("unsettled_phases")), num(r.get("min_separation_m")), num(r.get("runs_with_violations")),
         num(r.get("min_obstacle_clearance_m")), num(r.get("push_peak_excursion_m_max")),
         num(r.get("push_recovery_s_max")), num(r.get("plan_time_us_p50"))]
        for r in rows_of(data)
    ]
    return table(head, rows)


def render_planner(data: Any) -> list[str]:
    cells = rows_of(data)
    solvers = list(dig(cells, 0, "solvers") or {})
    head = ["scene", "q (kept)", "m"] + [f"{s}: median us / gap median / gap p95" for s in solvers]
    head += ["pyswarms / swarm.plan"]
    rows = []
    for c in cells:
        row = [str(c.get("family")), f"{c.get('q')} ({num(c.get('q_eff'), 2)})", str(c.get("m"))]
        for s in solvers:
            r = dig(c, "solvers", s) or {}
            row.append(f"{num(r.get('median_us'))} / {num(r.get('gap_median'), 2)} / {num(r.get('gap_p95'), 2)}")
        row.append(f"{num(c.get('pyswarms_over_plan'))}x")
        rows.append(row)
    ratios = [c["pyswarms_over_plan"] for c in cells if isinstance(c.get("pyswarms_over_plan"), (int, float))]
    out = table(head, rows)
    if ratios:
        out += ["", f"Across the {len(ratios)} cells, pyswarms 40 x 50 takes {num(min(ratios))}x to "
                f"{num(max(ratios))}x as long as `swarm.plan` per solve, in the same run."]
    scenes = dig(data, "meta", "scenes_per_cell")
    if scenes is not None:
        out += ["", f"{num(scenes)} scenes per cell, seed {dig(data, 'meta', 'seed')}."]
    return out


def render_sim(data: Any) -> list[str]:
    med = dig(data, "median_steps_per_s") or {}
    runs = dig(data, "all_steps_per_s") or {}
    ratio = dig(data, "ratio_to_numpy") or {}
    rows = []
    for case, v in med.items():
        xs = runs.get(case) or [v]
        rows.append([case, num(v), num(min(xs)), num(max(xs)), f"{num(ratio.get(case))}x"])
    out = table(["case", "steps/s (median)", "min", "max", "over numpy_single"], rows)
    out += ["", f"{num(dig(data, 'repeats'))} repeats, dt = {num(dig(data, 'dt_s'))} s. "
            f"RotorPy: {dig(data, 'rotorpy') or NOT_RUN}. Largest position difference between the numba "
            f"and the NumPy model after 1 s: {num(dig(data, 'numba_vs_numpy_max_pos_diff_m'))} m."]
    return out


def render_lockstep(data: Any) -> list[str]:
    rows = [
        [str(r.get("case")), num(r.get("agents")), num(r.get("sim_s")), num(r.get("wall_s")),
         f"{num(r.get('real_time_factor'))}x", num(r.get("min_separation_m")), num(r.get("safety_violations")),
         f"{num(dig(r, 'plan_time_us', 'p50'))} / {num(dig(r, 'plan_time_us', 'p99'))}"]
        for r in rows_of(data)
    ]
    return table(["case", "agents", "simulated s", "wall s", "real time", "min separation m", "violations",
                  "plan p50 / p99 us"], rows)


def render_fleet(data: Any) -> list[str]:
    fleets = dig(data, "fleets") or []
    lat_rows, proc_rows = [], []
    for f in fleets:
        lat = f.get("latency") or {}
        lat_rows.append([
            num(f.get("n")), num(f.get("run")),
            f"{num(dig(lat, 'ours', 'p50_ms'))} / {num(dig(lat, 'ours', 'p99_ms'))}",
            num(dig(lat, "ours_at_callback", "p99_ms")),
            f"{num(dig(lat, 'raw_callback', 'p50_ms'))} / {num(dig(lat, 'raw_callback', 'p99_ms'))}",
            f"{num(lat.get('ratio_p99'))}x",
            f"{num(dig(lat, 'ours_next_to_raw_fleet', 'p99_ms'))} / {num(dig(lat, 'raw_fleet', 'p99_ms'))}",
            f"{num(lat.get('ratio_p99_vs_raw_fleet'))}x",
        ])
        proc_rows.append([
            num(f.get("n")), num(f.get("run")), num(f.get("cpu_pct_mean")), num(f.get("cpu_pct_total_agents")),
            pct(f.get("miss_ratio")), num(dig(f, "inbound_at_probe", "per_s")),
            num(dig(f, "inbound_at_probe", "expected_per_s")), num(f.get("rss_mib_mean")),
            num(f.get("uss_mib_mean")), num(f.get("membership_s")),
        ])
    out = ["State latency in ms (medians over the window's chunks):", ""]
    out += table(["agents", "run", "ours p50 / p99", "ours at callback p99", "raw pair p50 / p99",
                  "ours / raw pair p99", "ours / raw fleet p99 (window 2)", "ratio"], lat_rows)
    out += ["", "Per agent process, over the first window:", ""]
    out += table(["agents", "run", "CPU % of a core", "CPU % all agents", "deadline misses",
                  "states in /s", "all-to-all /s", "RSS MiB", "USS MiB", "full membership s"], proc_rows)
    med = dig(data, "medians") or {}
    if med and max((m.get("runs") or 0) for m in med.values()) > 1:
        out += ["", "Medians over the runs:", ""]
        out += table(
            ["agents", "runs", "ours / raw pair p99", "ours / raw fleet p99"],
            [[n, num(m.get("runs")), f"{num(dig(m, 'ratio_p99_vs_raw_pair', 'median'))}x",
              f"{num(dig(m, 'ratio_p99_vs_raw_fleet', 'median'))}x"] for n, m in med.items()],
        )
    su = dig(data, "startup")
    if su:
        out += ["", "Start-up, seconds from spawn (warm: numba's cache, the compiled kernels and Python's bytecode "
                "from the runs before, as an installed package has its `.pyc` files; 'no bytecode cache': "
                "every module compiled from source at each start):", ""]
        rows = [["cold numba cache", num(dig(su, "cold", "token")), num(dig(su, "cold", "first_state")),
                 num(dig(su, "cold", "first_flying_state"))]]
        for v in ("default", "no-climb"):
            w = dig(su, "warm_median", v) or {}
            rows.append([f"warm, {v} (median)", num(w.get("token")), num(w.get("first_state")),
                         num(w.get("first_flying_state"))])
        nb = dig(su, "nobytecode_median")
        if nb:
            rows.append(["warm, no-climb, no bytecode cache (median)", num(nb.get("token")),
                         num(nb.get("first_state")), num(nb.get("first_flying_state"))])
        out += table(["start", "liveliness token", "first state", "first flying state"], rows)
    return out


def _field(key: str, fmt: Callable[[Any], str] = num) -> Callable[[dict[str, Any]], str | None]:
    return lambda r: None if r.get(key) is None else fmt(r[key])


def _pair(a: str, b: str) -> Callable[[dict[str, Any]], str | None]:
    return lambda r: None if r.get(a) is None and r.get(b) is None else f"{num(r.get(a))} / {num(r.get(b))}"


SCALE_COLS: list[tuple[str, Callable[[dict[str, Any]], str | None]]] = [
    ("N", _field("n")),
    ("topology", _field("topology", str)),
    ("states", _field("filter", str)),
    ("K", _field("agents_per_process")),
    ("member s", _field("membership_s")),
    ("misses", _field("miss_ratio", pct)),
    ("states in /s per agent", _field("rx_msgs_s")),
    ("in /s, last part", _field("rx_msgs_s_steady")),
    ("others in cells: start / end", _pair("cell_peers_start", "cell_peers_lattice")),
    ("latency p50 / p99 ms", _pair("latency_ms_p50", "latency_ms_p99")),
    ("CPU % per agent", _field("cpu_pct_agent")),
    ("router CPU %", _field("router_cpu_pct")),
    ("RSS MiB per process", _field("rss_MiB")),
    ("min sep m", _field("min_sep_m")),
    ("closest m", _field("agent_view_closest_m")),
    ("violations", _field("violations")),
]


def render_scale(data: Any) -> list[str]:
    rows = rows_of(data)
    cols = [(h, get) for h, get in SCALE_COLS if any(get(r) is not None for r in rows)]
    out = table([h for h, _g in cols], [[get(r) or "-" for _h, get in cols] for r in rows])
    failed = [r for r in rows if r.get("error")]
    if failed:
        out += ["", "Runs that did not complete:", ""]
        out += [f"* N = {r.get('n')}, {r.get('topology')}, {r.get('filter')}, K = {r.get('agents_per_process')}: "
                f"{r['error']}" for r in failed]
    scenario = dig(data, "scenario")
    if scenario:
        out += ["", f"Scenario: `{scenario}`; overrides: {json.dumps(dig(data, 'overrides') or {})}."]
    return out


def render_record(data: Any) -> list[str]:
    rows = rows_of(data)
    file_rows = [
        [num(r.get("agents")), num(r.get("rate_hz")), num(r.get("states")), num(r.get("payload_bytes_per_state")),
         num(r.get("file_cpu_us_per_state")), pct(r.get("file_cpu_fraction_of_one_core")),
         num(r.get("file_bytes_per_state")), num(r.get("file_raw_only_cpu_us_per_state")),
         pct(r.get("file_raw_only_cpu_fraction_of_one_core")), num(r.get("file_raw_only_bytes_per_state")),
         num(r.get("float64_payload_bytes_per_state")), num(r.get("float64_file_bytes_per_state")),
         num(r.get("float64_one_message_per_state_10hz_tf_bytes_per_state"))]
        for r in rows
    ]
    out = ["To an MCAP file (medians over the repeats):", ""]
    out += table(["agents", "Hz", "states", "payload B", "CPU us per state", "share of one core", "bytes per state",
                  "raw only: CPU us per state", "raw only: share of one core", "raw only: bytes per state",
                  "float64 kinematics: payload B", "float64 kinematics: bytes per state",
                  "float64 kinematics, one message per state, /tf 10 Hz: bytes per state"],
                 file_rows)
    live_rows = []
    for r in rows:
        for tag, label in (("live_no_subscriber", "no subscriber"), ("live_3d_panel", "3D and Log panels"),
                           ("live_subscribed", "every channel")):
            live_rows.append([
                num(r.get("agents")), label, num(r.get(f"{tag}_ms_per_tick")), num(r.get(f"{tag}_ms_per_tick_p90")),
                num(r.get(f"{tag}_ms_per_tick_mean")), num(r.get(f"{tag}_cpu_ms_per_tick")),
                num(r.get(f"{tag}_frames_received")),
            ])
    out += ["", "Live to Foxglove, per 0.1 s tick (N states, the derived messages then due) in the serving "
            "process:", ""]
    out += table(["agents", "subscriber", "ms per tick (median)", "p90", "mean", "CPU ms per tick",
                  "frames received"], live_rows)
    labels = {
        "defaults": "defaults (states in batches of 1 s, 1 MiB chunks, zstd level 9, /tf 5 Hz, /scene 2 Hz, "
                    "flushed every second)",
        "one_message_per_state": "one message per state", "never_flushed": "never flushed (as `swarm sim` writes)",
        "tf_10hz": "/tf 10 Hz", "chunks_4mib": "4 MiB chunks", "zstd_level_3": "zstd level 3",
    }
    setting_rows = [
        [num(r.get("agents")), label, num(r.get(f"file_setting_{key}_bytes_per_state")),
         num(r.get(f"file_setting_{key}_cpu_us_per_state"))]
        for r in rows for key, label in labels.items() if r.get(f"file_setting_{key}_bytes_per_state") is not None
    ]
    if setting_rows:
        out += ["", "Other settings of the file, one run each after the other:", ""]
        out += table(["agents", "setting", "bytes per state", "CPU us per state"], setting_rows)
    if dig(data, "duration_s") is not None:
        out += ["", f"Streams of {num(dig(data, 'duration_s'))} s, {num(dig(data, 'repeats'))} repeats."]
    return out


def render_fleet_secure(data: Any) -> list[str]:
    fleets = dig(data, "security", "fleets") or {}
    rows = []
    for n, f in fleets.items():
        for r in [*(f.get("runs") or []), None]:
            m = (f.get("median") or {}) if r is None else r
            rows.append([
                str(n), "median" if r is None else num(r.get("run")), num(m.get("cpu_pct_plain")),
                num(m.get("cpu_pct_secure")), f"{num(m.get('cpu_ratio'))}x", num(m.get("p99_ms_plain")),
                num(m.get("p99_ms_secure")), f"{num(m.get('p99_ratio'))}x", num(m.get("membership_s_plain")),
                num(m.get("membership_s_secure")),
            ])
    out = ["Secure next to plain, pair by pair (medians of each column over the runs):", ""]
    out += table(["agents", "run", "CPU % per agent, plain", "secure", "secure / plain", "latency p99 ms, plain",
                  "secure", "secure / plain", "full membership s, plain", "secure"], rows)
    su = dig(data, "security", "startup") or {}
    if su:
        med = su.get("median") or {}
        extra = su.get("extra_s") or {}
        keys = list(extra) or list(med.get("plain") or {})
        out += ["", f"Warm start-up, seconds from spawn (medians of {num(len(dig(su, 'runs', 'plain') or []))} "
                "start-ups of each kind, interleaved):", ""]
        out += table(["to", "plain", "secure", "secure - plain"],
                     [[k, num(dig(med, "plain", k)), num(dig(med, "secure", k)), num(extra.get(k))] for k in keys])
    return out


def render_client_rules(data: Any) -> list[str]:
    rows = []
    for i, r in enumerate(dig(data, "runs") or []):
        on, off = r.get("rules") or {}, r.get("none") or {}
        rows.append([
            num(i + 1), num(on.get("cpu_pct_per_agent")), num(off.get("cpu_pct_per_agent")),
            f"{num(r.get('cpu_ratio'))}x",
            num(dig(on, "latency_ms", "p99")), num(dig(off, "latency_ms", "p99")), f"{num(r.get('p99_ratio'))}x",
            num(on.get("router_cpu_pct")), num(off.get("router_cpu_pct")),
        ])
    sm = dig(data, "summary") or {}
    rows.append(["median", "", "", f"{num(sm.get('cpu_ratio_median'))}x", "", "", f"{num(sm.get('p99_ratio_median'))}x",
                 "", f"router {num(sm.get('router_cpu_ratio_median'))}x"])
    n, window = num(dig(data, "agents")), num(dig(data, "seconds"))
    out = [f"{n} client-mode agents a fleet, one {window} s window a run:", ""]
    out += table(["run", "CPU % per agent, rules", "none", "rules / none", "latency p99 ms, rules", "none",
                  "rules / none", "router CPU %, rules", "none"], rows)
    return out


def render_testkit(data: Any) -> list[str]:
    f3 = dig(data, "fleet3") or {}
    out = ["`SwarmFleet.start_fleet(3)` and `close()`, warm numba cache:", ""]
    def spread(label: str, key: str, median: Any, top: Any = None) -> list[str]:
        xs = [x for x in f3.get(key) or [] if isinstance(x, (int, float))]
        return [label, num(median), num(min(xs, default=None)), num(max(xs, default=None) if top is None else top),
                num(len(xs))]

    out += table(["", "median", "min", "max", "rounds"], [
        spread("ready s (spawn to every agent a member and flying)", "ready_s", f3.get("ready_s_median")),
        spread("last agent listening s", "last_agent_listening_s", f3.get("last_agent_listening_s_median")),
        spread("teardown s", "teardown_s", f3.get("teardown_s_median"), f3.get("teardown_s_max")),
    ])
    out += ["", f"Numba cache warm-up, once: {num(f3.get('warm_up_s'))} s. Processes left after the rounds: "
            f"{num(f3.get('processes_left'))}."]
    lo = dig(data, "leftovers") or {}
    runs = lo.get("runs") or []
    if lo:
        out += ["", f"The `swarm_fleet` fixture in pytest runs of a small user project: {num(lo.get('uses'))} uses "
                f"in {num(lo.get('pytest_runs'))} pytest runs, {num(lo.get('processes_left'))} processes left; "
                f"signal to exit {num(lo.get('interrupt_to_exit_s_median'))} s (median).", ""]
        out += table(["tests", "signal", "exit code", "pytest says", "fleet uses", "fleets ready", "signal to exit s",
                      "processes left"],
                     [[", ".join(map(str, r.get("tests") or [])), str(r.get("signal") or "-"), num(r.get("returncode")),
                       str(r.get("summary")), num(r.get("fleet_uses")), num(r.get("fleets_ready")),
                       num(r.get("signal_to_exit_s")), num(r.get("processes_left"))] for r in runs])
    return out
