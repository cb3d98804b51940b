"""Fleet benchmarks: real agent processes over Zenoh on loopback (127.0.0.1 only, multicast off).

Sections (all in one invocation, same machine):
  1. state latency, ours vs raw zenoh-python. "Ours" is measured *inside a real agent loop*: one of
     the N agents is a probe, i.e. `agents.live.runtime.AgentRuntime` unchanged except that its
     `NeighbourTable.update` is wrapped to record time.time() - t_s when a neighbour's state enters
     the planner view (so the state callback, the lock, late ticks and the pydantic decode are all
     in it); "at cb" is the same up to the state callback's first line, before any code of ours
     runs on the sample. Two raw baselines:
     - a raw pair, in the same window on the same loaded machine: one plain zenoh-python process
       puts a msgpack dict of the same size at 20 Hz (DROP, DATA_HIGH, express) and another receives
       it (a) with a plain callback and (b) through a RingChannel drained every 10 ms;
     - a raw fleet, in a second window while our fleet still flies: N plain zenoh-python peers
       all-to-all at 20 Hz with the same payload and QoS, i.e. the fleet's traffic (each put fanned
       out to N - 1 peers) with nothing of ours in it, taken at the last peer started, against ours
       in the same window. CPU, memory and misses come from the first window only.
     The window is cut in chunks; medians over chunks are reported.
  2. CPU (cpu_times delta over the window, all threads) and RSS per plain `python -m agents`
     process for each fleet size, deadline misses (delta of the `deadline_misses` counter over the
     delta of ticks, 50 Hz) and inbound states per second (counted at the probe agent).
  3. start-up: spawn -> liveliness token, spawn -> first state, spawn -> first plan, numba cache
     cold (fresh NUMBA_CACHE_DIR) and warm (the same dir again), plus a phase breakdown measured
     inside a probe agent.
  4. with --secure: each plain fleet flies next to a secure one of the same size (mutual TLS and
     access control), both measured over one window, and warm start-ups run plain and secure
     interleaved; CPU per agent, latency p99 and start-up side by side (fleet_secure.py). The
     fleets of sections 1 and 2 are then those plain fleets, which shared the machine with another.

Run: python benchmarks/bench_fleet.py [--quick] [--sizes 3,10,20] [--seconds 20] [--repeats 3] [--secure]
Writes benchmarks/results/bench_fleet.json (bench_fleet_secure.json with --secure). Every process
started here is in its own process group and is stopped by pid (SIGINT, then SIGKILL after a grace
period), whatever happens.

The parts: fleet_roles.py (the probe agent and the raw Zenoh peers, run as child processes),
fleet_run.py (sections 1 and 2: one fleet and its windows), fleet_summary.py (their figures),
fleet_startup.py (section 3), fleet_report.py (the tables), on the shared harness.py.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fleet_report import median_over_runs, print_report
from fleet_run import run_fleet
from fleet_secure import compare_fleets, print_security, run_fleet_pair, run_startup_pairs, verdict
from fleet_startup import run_startup
from harness import add_out_option, dist_version, result_path, run_meta, write_json

LATENCY_DEFINITION = (
    "ours: time.time() when a neighbour's state enters the probe agent's "
    "NeighbourTable (planner view) minus its t_s; raw-cb: time.time() in a plain zenoh callback "
    "minus t_s; ring10: a RingChannel drained every 10.02 ms in a plain loop "
    "(its phase to the publisher sweeps); raw fleet: N plain zenoh-python peers all-to-all at 20 Hz "
    "with callbacks, in a second window next to ours, taken at the last peer started"
)


def main(argv: list[str] | None = None) -> int:
    """Run the sections, print the tables and write the JSON (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes 3,10, 6 s windows, 2 warm start-ups")
    ap.add_argument("--sizes", default=None, help="fleet sizes, e.g. 3,10,20")
    ap.add_argument("--seconds", type=float, default=None, help="measurement window per size [s]")
    ap.add_argument("--chunks", type=int, default=None, help="latency chunks per window (repeats)")
    ap.add_argument("--warm-runs", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=1, help="runs of every size; medians over them are printed")
    ap.add_argument("--stagger", type=float, default=0.1, help="delay between agent starts [s]")
    ap.add_argument("--no-startup", action="store_true")
    ap.add_argument(
        "--secure",
        action="store_true",
        help="also fly each fleet over mutual TLS with access control, and compare (fleet_secure.py); "
        "writes bench_fleet_secure.json unless --out is given",
    )
    add_out_option(ap, "bench_fleet")
    ap.add_argument("--keep-tmp", action="store_true", help="keep the logs and per-sample data")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        ap.error("--repeats must be at least 1")
    if a.secure and a.out == result_path("bench_fleet"):
        a.out = result_path("bench_fleet_secure")
    sizes = [int(s) for s in (a.sizes or ("3,10" if a.quick else "3,10,20")).split(",")]
    seconds = a.seconds if a.seconds is not None else (6.0 if a.quick else 30.0)
    chunks = a.chunks or (2 if a.quick else 4)
    warm_runs = a.warm_runs or (2 if a.quick else 5)
    import numba
    import psutil
    import zenoh  # noqa: F401  (fail early if missing)

    res: dict[str, Any] = {
        "meta": {
            **run_meta(),
            "zenoh": dist_version("eclipse-zenoh"),
            "numba": numba.__version__,
            "psutil": psutil.__version__,
            "sizes": sizes,
            "seconds": seconds,
            "chunks": chunks,
            "latency_definition": LATENCY_DEFINITION,
        },
        "fleets": [],
    }
    t_all = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    ok = False
    try:
        for rep in range(a.repeats):  # sizes interleaved: a slow spell of the machine hits every size
            for n in sizes:
                if a.secure:  # a plain and a secure fleet side by side, measured over one window
                    print(f"fleets of {n}, plain and secure together (run {rep + 1} of {a.repeats}) ...", flush=True)
                    plain, secure = run_fleet_pair(n, seconds, chunks, tmp, a.stagger)
                    res["fleets"].append({**plain, "run": rep + 1})
                    res.setdefault("fleets_secure", []).append({**secure, "run": rep + 1})
                    continue
                print(f"fleet of {n} (run {rep + 1} of {a.repeats}) ...", flush=True)
                res["fleets"].append({**run_fleet(n, seconds, chunks, tmp, a.stagger), "run": rep + 1})
        res["medians"] = median_over_runs(res["fleets"])
        if a.secure:
            res["security"] = {"fleets": compare_fleets(res["fleets"], res["fleets_secure"])}
            if not a.no_startup:
                print("start-up, plain and secure ...", flush=True)
                try:  # a start-up that times out on a loaded machine must not lose the fleets' figures
                    res["security"]["startup"] = run_startup_pairs(tmp, warm_runs)
                except (TimeoutError, RuntimeError) as exc:
                    res["security"]["startup"] = {"error": str(exc)}
            res["security"]["verdict"] = verdict(res["security"])
        if not a.no_startup:
            print("start-up ...", flush=True)
            res["startup"] = run_startup(tmp, warm_runs)
        ok = True
    finally:
        if not ok:
            print(f"logs kept in {tmp}", file=sys.stderr)
    res["meta"]["total_s"] = round(time.monotonic() - t_all, 1)
    print_report(res)
    if a.secure:
        print_security(res["security"])
    out = write_json(a.out, res)
    print(f"\nwrote {out} ({res['meta']['total_s']} s)")
    if a.keep_tmp:
        print(f"raw data kept in {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
