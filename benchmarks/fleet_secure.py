"""`bench_fleet.py --secure`: the same fleets and start-ups with and without security, side by side.

For every size and run, a plain fleet and then a secure one (mutual TLS and access control, a
throwaway CA, `fleet_run.run_fleet(secure=True)`) fly in turn on the same machine; the ratios are
taken pair by pair (secure over plain), then their medians over the runs. Start-up: warm no-climb
start-ups (`fleet_startup.startup_once`), plain and secure interleaved, after one plain run that
fills the numba cache; the extra time is the difference of their medians.

Figures: CPU per agent (`cpu_pct_mean`, the plain agents of the fleet, % of one core over the
window), state latency p99 at the probe agent (`latency.ours.p99_ms`, median over chunks), and
start-up from spawn to the liveliness token, the first state and the first flying state.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from fleet_report import table
from fleet_startup import startup_once
from harness import median_fields, ratio

TARGETS = {"cpu_ratio_max": 1.1, "p99_ratio_max": 1.2, "startup_extra_s_max": 0.2}
STARTUP_KEYS = ("token", "first_state", "first_flying_state")


def _p99(f: dict[str, Any]) -> float | None:
    return f["latency"]["ours"]["p99_ms"]


def compare_fleets(plain: list[dict[str, Any]], secure: list[dict[str, Any]]) -> dict[str, Any]:
    """Per size: each run's plain and secure CPU per agent and latency p99, their ratios, the medians."""
    out: dict[str, Any] = {}
    for n in sorted({f["n"] for f in plain}):
        pairs = [(p, s) for p in plain for s in secure if p["n"] == s["n"] == n and p.get("run") == s.get("run")]
        runs = [
            {
                "run": p.get("run"),
                "cpu_pct_plain": p["cpu_pct_mean"],
                "cpu_pct_secure": s["cpu_pct_mean"],
                "cpu_ratio": ratio(s["cpu_pct_mean"], p["cpu_pct_mean"]),
                "p99_ms_plain": _p99(p),
                "p99_ms_secure": _p99(s),
                "p99_ratio": ratio(_p99(s), _p99(p)),
                "membership_s_plain": p["membership_s"],
                "membership_s_secure": s["membership_s"],
            }
            for p, s in pairs
        ]
        out[str(n)] = {"runs": runs, "median": median_fields(runs)}
    return out


def run_startup_pairs(tmp: Path, warm_runs: int) -> dict[str, Any]:
    """`warm_runs` start-ups of each kind, plain and secure interleaved, and the secure extra time."""
    numba_dir = Path(tempfile.mkdtemp(prefix="numba-bench-", dir=tmp))
    startup_once(tmp, numba_dir, "no-climb")  # fills the cache: every measured run is warm
    runs: dict[str, list[dict[str, Any]]] = {"plain": [], "secure": []}
    for _ in range(warm_runs):
        runs["plain"].append(startup_once(tmp, numba_dir, "no-climb"))
        runs["secure"].append(startup_once(tmp, numba_dir, "no-climb", secure=True))
    med = {k: median_fields(v) for k, v in runs.items()}
    extra = {k: _minus(med["secure"].get(k), med["plain"].get(k)) for k in STARTUP_KEYS}
    return {"runs": runs, "median": med, "extra_s": extra}


def _minus(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else round(a - b, 4)


def verdict(sec: dict[str, Any]) -> dict[str, Any]:
    """Each target of the issue against the medians: the worst size's ratio, the start-up's extra time."""
    cpu = [v["median"].get("cpu_ratio") for v in sec["fleets"].values()]
    p99 = [v["median"].get("p99_ratio") for v in sec["fleets"].values()]
    worst_cpu = max((x for x in cpu if x is not None), default=None)
    worst_p99 = max((x for x in p99 if x is not None), default=None)
    extra = (sec.get("startup") or {}).get("extra_s", {}).get("first_flying_state")
    return {
        "targets": TARGETS,
        "worst_cpu_ratio": worst_cpu,
        "worst_p99_ratio": worst_p99,
        "startup_extra_s": extra,
        "cpu_ok": worst_cpu is not None and worst_cpu <= TARGETS["cpu_ratio_max"],
        "p99_ok": worst_p99 is not None and worst_p99 <= TARGETS["p99_ratio_max"],
        "startup_ok": None if extra is None else extra <= TARGETS["startup_extra_s_max"],
    }


def print_security(sec: dict[str, Any]) -> None:
    """The side-by-side tables of a `--secure` run."""
    rows = []
    for n, v in sec["fleets"].items():
        m = v["median"]
        rows.append(
            [
                n,
                m.get("cpu_pct_plain"),
                m.get("cpu_pct_secure"),
                m.get("cpu_ratio"),
                m.get("p99_ms_plain"),
                m.get("p99_ms_secure"),
                m.get("p99_ratio"),
            ]
        )
    head = ["N", "CPU/agent plain %", "secure %", "ratio", "p99 plain ms", "secure ms", "ratio"]
    table("4. security: plain vs mutual TLS + access control (medians over runs of per-run ratios)", head, rows)
    su = sec.get("startup")
    if su:
        med = su["median"]
        srows = [[k, med["plain"].get(k), med["secure"].get(k), su["extra_s"][k]] for k in STARTUP_KEYS]
        table("4b. security: warm start-up [s from spawn, medians]", ["to", "plain", "secure", "extra"], srows)
    vd = sec["verdict"]
    print(
        f"   targets: CPU ratio <= {TARGETS['cpu_ratio_max']} (worst {vd['worst_cpu_ratio']}), "
        f"p99 ratio <= {TARGETS['p99_ratio_max']} (worst {vd['worst_p99_ratio']}), "
        f"start-up extra <= {TARGETS['startup_extra_s_max']} s ({vd['startup_extra_s']})"
    )
