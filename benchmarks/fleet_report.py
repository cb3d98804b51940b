"""The fleet benchmark's tables (printed) and its medians over repeated runs (written to the JSON).

Each printed section reads the result dict that bench_fleet.json holds, so a table can be printed
again from a saved file: `print_report(json.loads(path.read_text()))`.
"""

from __future__ import annotations

import textwrap
from typing import Any

from harness import median

MEDIAN_KEYS = {  # what the summary over runs reports: a path into a fleet's result
    "ours_p99_ms": ("latency", "ours", "p99_ms"),
    "at_agents_p99_ms": ("latency", "ours_at_agents", "p99_ms"),
    "raw_pair_p99_ms": ("latency", "raw_callback", "p99_ms"),
    "ratio_p99_vs_raw_pair": ("latency", "ratio_p99"),
    "ours_p99_next_to_raw_fleet_ms": ("latency", "ours_next_to_raw_fleet", "p99_ms"),
    "raw_fleet_p99_ms": ("latency", "raw_fleet", "p99_ms"),
    "ratio_p99_vs_raw_fleet": ("latency", "ratio_p99_vs_raw_fleet"),
    "cpu_pct_mean": ("cpu_pct_mean",),
    "miss_ratio": ("miss_ratio",),
}


def _dig(d: Any, path: tuple[str, ...]) -> Any:
    for k in path:
        d = d.get(k) if isinstance(d, dict) else None
    return d


def median_over_runs(fleets: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per fleet size: the median of each MEDIAN_KEYS figure over the runs, and the runs' values."""
    out: dict[str, dict[str, Any]] = {}
    for n in sorted({f["n"] for f in fleets}):
        runs = [f for f in fleets if f["n"] == n]
        row: dict[str, Any] = {"runs": len(runs)}
        for name, path in MEDIAN_KEYS.items():
            vals = [v for f in runs if (v := _dig(f, path)) is not None]
            row[name] = {"median": median(vals, 6), "runs": vals}
        out[str(n)] = row
    return out


def _fmt(v: Any, w: int) -> str:
    if v is None:
        s = "-"
    elif isinstance(v, float):
        s = f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.2f}"
    else:
        s = str(v)
    return s.rjust(w)


def table(title: str, head: list[str], rows: list[list[Any]]) -> None:
    """Print `rows` under `head`, right-aligned, each column as wide as its widest cell."""
    w = [max(len(h), *(len(_fmt(r[i], 0).strip()) for r in rows)) + 1 for i, h in enumerate(head)]
    print(f"\n## {title}")
    print(" ".join(h.rjust(w[i]) for i, h in enumerate(head)))
    for r in rows:
        print(" ".join(_fmt(v, w[i]) for i, v in enumerate(r)))


# Section 1: a column is (its heading, the path of its figure in a fleet's record).
LATENCY_COLS = [
    ("N", ("n",)),
    ("run", ("run",)),
    ("ours p50", ("latency", "ours", "p50_ms")),
    ("ours p99", ("latency", "ours", "p99_ms")),
    ("agents p50", ("latency", "ours_at_agents", "p50_ms")),
    ("agents p99", ("latency", "ours_at_agents", "p99_ms")),
    ("raw-cb p50", ("latency", "raw_callback", "p50_ms")),
    ("raw-cb p99", ("latency", "raw_callback", "p99_ms")),
    ("ring10 p50", ("latency", "raw_ring10ms", "p50_ms")),
    ("ring10 p99", ("latency", "raw_ring10ms", "p99_ms")),
    ("ours p99 (2)", ("latency", "ours_next_to_raw_fleet", "p99_ms")),
    ("rawfleet p50", ("latency", "raw_fleet", "p50_ms")),
    ("rawfleet p99", ("latency", "raw_fleet", "p99_ms")),
    ("p50 ratio", ("latency", "ratio_p50")),
    ("p99 ratio", ("latency", "ratio_p99")),
    ("p99/ring10", ("latency", "ratio_p99_vs_ring10ms")),
    ("p99/rawfleet", ("latency", "ratio_p99_vs_raw_fleet")),
    ("samples", ("latency", "ours", "pooled", "n")),
    ("snd med min", ("latency", "ours", "per_sender_median_ms", "min")),
    ("snd med max", ("latency", "ours", "per_sender_median_ms", "max")),
]

# Section 2, likewise; the miss ratios are printed in %.
PROCESS_COLS = [
    ("N", ("n",)),
    ("run", ("run",)),
    ("cpu mean", ("cpu_pct_mean",)),
    ("cpu max", ("cpu_pct_max",)),
    ("cpu sched", ("cpu_pct_schedstat_mean",)),
    ("cpu all", ("cpu_pct_total_agents",)),
    ("machine*", ("machine_cpu_pct",)),
    ("rss MiB", ("rss_mib_mean",)),
    ("rss max", ("rss_mib_max",)),
    ("uss MiB", ("uss_mib_mean",)),
    ("pss MiB", ("pss_mib_mean",)),
    ("thr", ("threads",)),
    ("misses", ("deadline_misses",)),
    ("st miss", ("deadline_misses_in_states",)),
    ("ticks", ("ticks",)),
    ("miss %", ("miss_ratio",)),
    ("worst %", ("miss_ratio_worst_agent",)),
    ("in/s", ("inbound_at_probe", "per_s")),
    ("raw in/s", ("latency", "raw_fleet", "inbound_per_s")),
    ("exp/s", ("inbound_at_probe", "expected_per_s")),
    ("lost", ("inbound_at_probe", "lost")),
    ("plans/s", ("plans_per_s_mean",)),
    ("join s", ("membership_s",)),
]
PERCENT = {"miss %", "worst %"}


def _cells(f: dict[str, Any], cols: list[tuple[str, tuple[str, ...]]]) -> list[Any]:
    row = []
    for head, path in cols:
        v = _dig(f, path)
        row.append(round(100 * v, 3) if head in PERCENT and v is not None else v)
    return row


LATENCY_NOTES = """\
ours: every agent's states at the fleet's observer (a raw zenoh-python session of its own process):
its callback's time.time() minus the state's t_s; agents: the agents' own stats replies at the
window's end (their last 1,000 states of others, t_s to their planner view, which by default
takes them at the tick: up to a control period later; no chunks)
raw-cb, ring10: one raw publisher and subscriber in our window; rawfleet: N raw peers all-to-all
(the fleet's traffic) in a second window, next to ours, where ours is 'ours p99 (2)'; p99/rawfleet
is ours (2) over rawfleet, the other ratios are ours over raw in the first window"""

PROCESS_NOTES = """\
* machine: /proc/stat busy time over the window (tick-sampled; % of one core, 2 cores = 200)
cpu sched: from /proc/<pid>/task/*/schedstat (ns); in/s, lost: states the observer took (all agents')
raw in/s: states the raw fleet's last peer took (all-to-all, N - 1 senders); misses: the agents'
stats counters (st miss: the same from their states, as the observer heard them)"""


def fleet_table(title: str, cols: list[tuple[str, tuple[str, ...]]], fleets: list[dict[str, Any]], notes: str) -> None:
    """A table of one row per fleet run, `cols` its columns, then `notes` indented under it."""
    table(title, [h for h, _p in cols], [_cells(f, cols) for f in fleets])
    print(textwrap.indent(notes, "   "))


def print_latency(res: dict[str, Any]) -> None:
    """Section 1 (and 1b, the medians over runs, when a size ran more than once)."""
    title = "1. state latency [ms], medians over chunks: ours (at the fleet's observer) vs raw zenoh-python"
    fleet_table(title, LATENCY_COLS, res["fleets"], LATENCY_NOTES)
    med = res.get("medians", {})
    if med and max(m["runs"] for m in med.values()) > 1:
        keys = ["ours_p99_ms", "raw_pair_p99_ms", "ratio_p99_vs_raw_pair"]
        keys += ["ours_p99_next_to_raw_fleet_ms", "raw_fleet_p99_ms", "ratio_p99_vs_raw_fleet"]
        table(
            "1b. medians over runs (ours vs raw pair from window 1, ours (2) vs raw fleet from window 2)",
            ["N", "runs", "ours p99", "raw pair p99", "p99 ratio", "ours p99 (2)", "rawfleet p99", "p99/rawfleet"],
            [[int(n), m["runs"], *(m[k]["median"] for k in keys)] for n, m in med.items()],
        )


def print_processes(res: dict[str, Any]) -> None:
    """Section 2: CPU, memory, misses and inbound states per agent process."""
    title = "2. per agent process (plain `python -m agents`; CPU in % of one core, over the window)"
    fleet_table(title, PROCESS_COLS, res["fleets"], PROCESS_NOTES)


def print_startup(su: dict[str, Any]) -> None:
    """Section 3: start-up times from spawn (and, in a result of the older probe, its phases)."""
    wm = su["warm_median"]
    keys = ("token", "first_state", "first_flying_state")
    rows = [["cold (no-climb)", *(su["cold"].get(k) for k in keys)]] if su.get("cold") else []
    rows += [[f"warm {v} (median)", *(wm[v].get(k) for k in keys)] for v in wm]
    nm = su.get("numba_warm_median") or {}
    rows += [[f"warm {v}, numba's kernels (median)", *(nm[v].get(k) for k in keys)] for v in nm]
    if su.get("nobytecode_median"):
        rows.append(["warm no-climb, no bytecode cache (median)", *(su["nobytecode_median"].get(k) for k in keys)])
    table("3. start-up [s from spawn]", ["run", "token", "first state", "first plan*"], rows)
    print("   * first state with mode 'flying'; 'default' includes the simulated 1 m climb")
    if su.get("cold_build_s") is not None:
        print(f"   the compiled kernels the cold agent started: in the cache {su['cold_build_s']} s after its spawn")
    ph_c = (su.get("cold") or {}).get("phases") or {}
    ph_w = (wm.get("no-climb-probe") or {}).get("phases") or {}
    if ph_c or ph_w:
        names = sorted(set(ph_c) | set(ph_w), key=lambda k: ph_w.get(k, ph_c.get(k, 0)))
        table(
            "3b. start-up phases inside a probe agent [s from spawn]",
            ["phase", "cold", "warm (median)"],
            [[k, ph_c.get(k), ph_w.get(k)] for k in names],
        )


def print_report(res: dict[str, Any]) -> None:
    """Every section of a bench_fleet result."""
    print_latency(res)
    print_processes(res)
    if res.get("startup"):
        print_startup(res["startup"])
