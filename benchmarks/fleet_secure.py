"""`bench_fleet.py --secure`: the same fleets and start-ups with and without security, side by side.

For every size and run, a plain fleet and a secure one (mutual TLS and access control, a throwaway
CA) of N agents each fly *at the same time* on the same machine and are measured over the same
window (`run_fleet_pair`), each watched by its own observer: on a shared, noisy machine two windows
one after the other differ more than security does (the raw Zenoh pair's own p99 moved 0.5 to 40 ms
between such windows). The ratios are taken pair by pair (secure over plain), then their medians over
the runs. Start-up:
warm no-climb start-ups (`fleet_startup.startup_once`), plain and secure interleaved, on numba's
own cache after one unmeasured run fills it; the extra time is the difference of their medians.

Figures: CPU per agent (`cpu_pct_mean`, the plain agents of the fleet, % of one core over the
window), state latency p99 at the fleet's observer (`latency.ours.p99_ms`, median over chunks), and
start-up from spawn to the liveliness token, the first state and the first flying state.
"""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path
from typing import Any

from fleet_report import table
from fleet_run import (
    SETTLE_S,
    connect_client,
    figures,
    fleet_keys,
    measure,
    run_raw_fleet,
    start_fleet,
    wait_observed,
    wait_stats,
)
from fleet_startup import startup_once
from harness import Procs, median_fields, ratio, wait_for

TARGETS = {"cpu_ratio_max": 1.1, "p99_ratio_max": 1.2, "startup_extra_s_max": 0.2}
STARTUP_KEYS = ("token", "first_state", "first_flying_state")


def run_fleet_pair(
    n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float, settle_s: float = SETTLE_S
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A plain and a secure fleet of `n` agents, flying together, measured over one window.

    Each has its own observer (the secure one's as the `observer` identity), raw pair and client (the
    secure one's with the operator's keys); both windows start together (one thread each), then one
    raw fleet window follows next to both.

    Returns:
        The plain fleet's figures and the secure one's (`fleet_run.figures`), each with `n`, `fleet`
        and `secure`.
    """
    kinds = ("plain", "secure")
    names = {k: f"bench-{uuid.uuid4().hex[:8]}" for k in kinds}
    keys = {"plain": None, "secure": fleet_keys(tmp, names["secure"], [f"uav{i}" for i in range(n)])}
    procs = Procs(tmp)
    clients: dict[str, Any] = {}
    wins: dict[str, Any] = {}
    try:
        lays = {k: start_fleet(procs, names[k], n, tmp, stagger_s, keys[k]) for k in kinds}
        t_spawned = time.time()
        t_members = {k: wait_observed(procs, lays[k], t_spawned) for k in kinds}
        for k in kinds:
            clients[k] = wait_for(
                lambda k=k: connect_client(names[k], lays[k].seeds, keys[k]), 30.0, f"a {k} client", procs=procs
            )
            wait_stats(procs, clients[k], n, 0.0)
        time.sleep(settle_s)
        pids = {k: {name: p.pid for name, p in {**lays[k].agents, **lays[k].raw}.items()} for k in kinds}

        def window(k: str) -> None:
            wins[k] = measure(pids[k], seconds, clients[k])

        threads = [threading.Thread(target=window, args=(k,)) for k in kinds]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if set(wins) != set(kinds):
            raise RuntimeError("a measurement window failed (see the traceback above)")
        print(f"raw fleet of {n} next to both ...", flush=True)
        raw_fleet = run_raw_fleet(n, seconds, chunks, tmp, 0.02, settle_s)
    finally:
        for c in clients.values():
            c.close()
        procs.close()
    out = {
        k: {"n": n, "fleet": names[k], "secure": k == "secure"}
        | figures(tmp, lays[k], wins[k], dict(raw_fleet), chunks, t_members[k])  # summarise pops from it
        for k in kinds
    }
    return out["plain"], out["secure"]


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
    startup_once(tmp, None, "no-climb")  # not measured: fills numba's own cache, so every run below is warm
    runs: dict[str, list[dict[str, Any]]] = {"plain": [], "secure": []}
    for _ in range(warm_runs):
        runs["plain"].append(startup_once(tmp, None, "no-climb"))
        runs["secure"].append(startup_once(tmp, None, "no-climb", secure=True))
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
    if su and "median" in su:
        med = su["median"]
        srows = [[k, med["plain"].get(k), med["secure"].get(k), su["extra_s"][k]] for k in STARTUP_KEYS]
        table("4b. security: warm start-up [s from spawn, medians]", ["to", "plain", "secure", "extra"], srows)
    vd = sec["verdict"]
    print(
        f"   targets: CPU ratio <= {TARGETS['cpu_ratio_max']} (worst {vd['worst_cpu_ratio']}), "
        f"p99 ratio <= {TARGETS['p99_ratio_max']} (worst {vd['worst_p99_ratio']}), "
        f"start-up extra <= {TARGETS['startup_extra_s_max']} s ({vd['startup_extra_s']})"
    )
