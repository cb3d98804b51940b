"""Fleet benchmarks: real agent processes over Zenoh on loopback (127.0.0.1 only, multicast off).

Every agent is a plain `python -m agents` process: nothing inside it is wrapped or replaced, and
every figure is taken from outside (a raw Zenoh observer, /proc, the agents' own stats replies).

Sections (all in one invocation, same machine):
  1. state latency, ours vs raw zenoh-python. "Ours" is taken by the fleet's observer
     (`fleet_observer.py`): a plain zenoh-python session in a process of its own, connected to every
     agent, subscribed to every state with a plain callback; latency = time.time() at the callback's
     first line minus the state's `t_s` (the sender's clock, same host). It covers the agents'
     publication path (from the time stamp through their loop's put, Zenoh and the kernel) under
     the load of the whole fleet. Beside it, "agents": what the agents' stats replies say of their own
     receive path (t_s to their planner view, each agent's last 1,000 states; by default the view
     takes them at the tick, `state_delivery`, so this includes the wait for it). Two raw baselines:
     - a raw pair, in the same window on the same loaded machine: one plain zenoh-python process
       puts a msgpack dict of the same size at 20 Hz (DROP, DATA_HIGH, express) and another receives
       it (a) with a plain callback and (b) through a RingChannel drained every 10 ms;
     - a raw fleet, in a second window while our fleet still flies: N plain zenoh-python peers
       all-to-all at 20 Hz with the same payload and QoS, i.e. the fleet's traffic (each put fanned
       out to N - 1 peers) with nothing of ours in it, taken at the last peer started, against ours
       in the same window. CPU, memory and misses come from the first window only.
     The window is cut in chunks; medians over chunks are reported.
  2. CPU (cpu_times delta over the window, all threads) and RSS per agent process for each fleet
     size, deadline misses (delta of the `deadline_misses` counter over the delta of ticks, 50 Hz,
     from the stats replies; and from the states as the observer heard them) and the states per
     second the observer took.
  3. start-up: spawn -> liveliness token, spawn -> first state, spawn -> first plan, numba cache
     cold (fresh NUMBA_CACHE_DIR) and warm (the same dir again), seen by a raw session.
  4. with --secure: each plain fleet flies next to a secure one of the same size (mutual TLS and
     access control), both measured over one window, and warm start-ups run plain and secure
     interleaved; CPU per agent, latency p99 and start-up side by side (fleet_secure.py). The
     fleets of sections 1 and 2 are then those plain fleets, which shared the machine with another.

Run: python benchmarks/bench_fleet.py [--quick] [--sizes 3,10,20] [--seconds 20] [--repeats 3] [--secure]
                                      [--out FILE]
Writes benchmarks/results/bench_fleet.json (bench_fleet_secure.json with --secure). `--quick`: one
fleet of 3, 2 s windows, one warm no-climb start-up and no cold one (seconds; the JSON's meta
says "quick": true). Every process started here is in its own process group and is stopped by pid
(SIGINT, then SIGKILL after a grace period), whatever happens.

The parts: fleet_roles.py (the commands, and the raw Zenoh peers as child processes),
fleet_observer.py (the observer), fleet_run.py (sections 1 and 2: one fleet and its windows),
fleet_summary.py (their figures), fleet_startup.py (section 3), fleet_report.py (the tables),
fleet_secure.py (section 4), on the shared harness.py.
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
from fleet_run import SETTLE_S, run_fleet
from fleet_secure import compare_fleets, print_security, run_fleet_pair, run_startup_pairs, verdict
from fleet_startup import run_startup
from harness import add_out_option, add_quick_option, dist_version, result_path, run_meta, write_json

LATENCY_DEFINITION = (
    "ours: time.time() at the first line of the callback of the fleet's observer (a plain zenoh-python "
    "session of its own process, connected to every agent, subscribed to every state) minus the state's "
    "t_s; ours_at_agents: the agents' own stats replies (t_s to their planner view, their last 1,000 "
    "states); raw-cb: time.time() in a plain zenoh callback minus t_s; ring10: a RingChannel drained "
    "every 10.02 ms in a plain loop (its phase to the publisher sweeps); raw fleet: N plain zenoh-python "
    "peers all-to-all at 20 Hz with callbacks, in a second window next to ours, taken at the last peer started"
)


def main(argv: list[str] | None = None) -> int:
    """Run the sections, print the tables and write the JSON (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_quick_option(ap, "one fleet of 3, 2 s windows, one warm no-climb start-up")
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
    sizes = [int(s) for s in (a.sizes or ("3" if a.quick else "3,10,20")).split(",")]
    seconds = a.seconds if a.seconds is not None else (2.0 if a.quick else 30.0)
    chunks = a.chunks or (2 if a.quick else 4)
    warm_runs = a.warm_runs or (1 if a.quick else 5)
    settle_s = 0.5 if a.quick else SETTLE_S
    import numba
    import psutil
    import zenoh  # noqa: F401  (fail early if missing)

    res: dict[str, Any] = {
        "meta": {
            **run_meta(),
            "zenoh": dist_version("eclipse-zenoh"),
            "numba": numba.__version__,
            "psutil": psutil.__version__,
            "quick": a.quick,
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
                    plain, secure = run_fleet_pair(n, seconds, chunks, tmp, a.stagger, settle_s)
                    res["fleets"].append({**plain, "run": rep + 1})
                    res.setdefault("fleets_secure", []).append({**secure, "run": rep + 1})
                    continue
                print(f"fleet of {n} (run {rep + 1} of {a.repeats}) ...", flush=True)
                res["fleets"].append({**run_fleet(n, seconds, chunks, tmp, a.stagger, settle_s), "run": rep + 1})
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
            variants = ("no-climb",) if a.quick else ("default", "no-climb")
            res["startup"] = run_startup(tmp, warm_runs, cold=not a.quick, variants=variants)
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
