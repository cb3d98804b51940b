"""Busy host: does a small fleet keep its state rate and latency beside busy processes that are not its own?

    python benchmarks/busy_host.py [--quick] [--seconds S] [--out FILE]
                                   [--agents 3] [--busy-loops N] [--settle S] [--lead S] [--load-timeout S] [--logs DIR]

An agent paces (wakes up less often, and publishes its states at most as often: 10 Hz instead of
20 Hz with the default settings) when the host cannot keep up with it (agents.live.loop.Pace). Two
rules for "the host cannot keep up" are run side by side, each as an AgentConfig:

  own wait    the default settings: the share of the wall time this agent's own threads waited for
              a core (`pace_wait`, 0.25). Busy loops that never sleep make an agent wait little,
              since the scheduler runs a sleeper that wakes up before them, so they should not pace it.
  host load   `pace_load = 1.0`: the agent also paces when the host's 1-minute load average per
              core reaches 1.0, whoever makes that load (`pace_wait` keeps its default).

Each rule runs in two conditions: `quiet` (the host as it is) and `busy` (one busy loop,
`python -c "while True: pass"`, per core this process may run on, started before the fleet). The
four runs go in the order quiet/own wait, quiet/host load, busy/own wait, busy/host load, so that
the busy loops of one run do not raise the load average of a quiet run. In each run `--agents` (3)
plain `python -m agents` processes (default settings apart from the rule, `-v` so that each logs
its pace changes) fly a peer mesh on loopback (every endpoint tcp/127.0.0.1:PORT, multicast
scouting off), watched by the fleet's observer (`fleet_observer.py`, a raw Zenoh session of its
own process). Once every agent flies, the run settles for `--settle` s and then measures a window
of `--seconds` s.

The old rule reads the 1-minute load average, which lags: a busy loop per core raises it by about
63 % of the way to its final value in a minute. So in the busy condition the window starts no
earlier than `--lead` s after the busy loops did, and not before the load per core has reached the
old rule's threshold (1.0), waiting at most `--load-timeout` s for it (then the window starts
anyway, and the JSON and the table say that the threshold was not reached). `--quick` does not
wait for the load: its busy rows show the load average as it was, mostly not yet risen.

Figures of each run (the window, from the observer's receipt times):
  share       per agent, the states received per second over `state_rate_hz` (20 Hz); the table
              gives the smallest over the agents (`share_min`). 1.0: the full rate; 0.5: paced.
  p50, p99    the latency of every state received (its receipt time minus the time stamp the agent
              put in it; one host, one clock), over all agents, in ms.
  paced       agents whose received rate was below 15 Hz, between the full 20 Hz and a paced 10 Hz
              (`paced_by_rate`): the observer keeps no `health.pace`, so the rate is the outside
              evidence. `max pace` (`max_pace_logged`) is the largest pace an agent's own log
              reported in force during the window (its lines "loop at N Hz"; 1: no change), and
              `by log` (`paced_by_log`) counts the agents for which it is above 1. An agent that
              paces in the middle of the window has a rate between 10 and 20 Hz: it counts by log,
              and by rate only below 15 Hz.
  wait        per agent, the share of the window its threads waited for a core, read from outside
              (/proc/<pid>/task/*/schedstat): what the own-wait rule compares with 0.25 (the table
              gives the largest, `wait_share_max`).
  load        the host's 1-minute load average per core at the window's start and end
              (`load_per_core_start`, `_end`; `load_1m_start`, `_end` undivided).
  busy loops  each busy loop's CPU over the window in % of one core (`busy_cpu_pct`; 100: it had
              its core to itself), and how long before the window they started (`busy_lead_s`).

Every child (busy loops, agents, observer) runs in its own process group and is stopped by pid
(SIGINT, then SIGKILL after a grace period) when its run ends, whatever happened. Nothing listens
or connects off loopback. Writes benchmarks/results/busy_host.json (`--out`).

`--quick`: two of the four runs (quiet/host load and busy/own wait: each rule, each condition), 2
agents, 2 s windows after 0.5 s of settling, one busy loop (`--busy-loops`, by default one per core),
no wait for the load average; the same figures, in seconds (its JSON says `"quick": true` in its
`meta`).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fleet_roles import agent_cmd, observer_cmd
from harness import (
    HOST,
    Procs,
    add_out_option,
    add_quick_option,
    ms,
    pct,
    rnd,
    run_meta,
    wait_file,
    wait_for,
    write_json,
)
from procstat import proc_cpu_s

from agents.config import AgentConfig

VARIANTS: dict[str, dict[str, Any]] = {  # name -> the AgentConfig fields every agent of the run gets
    "own wait": {},
    "host load": {"pace_load": 1.0},
}
CONDITIONS = ("quiet", "busy")
OLD_THRESHOLD = 1.0  # the 1-minute load per core at which the host-load rule paces (VARIANTS)
PACED_BELOW_HZ = 15.0  # a received rate below this counts as paced (full 20 Hz, paced 10 Hz)
SPACING_M = 1.7  # start grid pitch, as the fleet benchmark's
BUSY_LOOP = "while True: pass"
PACE_LINE = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) .*?: loop at ([\d.]+) Hz, states at most as often")


def cores() -> int:
    """The cores this process may run on (what `host_load` divides by, and how many busy loops run)."""
    return max(1, len(os.sched_getaffinity(0)))


def load_per_core() -> float:
    """The host's 1-minute load average per core this process may run on."""
    return os.getloadavg()[0] / cores()


def waited_ns(pid: int) -> int:
    """Nanoseconds all threads of `pid` have waited for a core (schedstat's second field; 0 if gone)."""
    total = 0
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0
    for t in tasks:
        try:
            with open(f"/proc/{pid}/task/{t}/schedstat", "rb") as f:
                total += int(f.read().split()[1])
        except (OSError, ValueError, IndexError):  # a thread that ended meanwhile
            continue
    return total


def pace_changes(log: Path, control_hz: float) -> list[tuple[float, int]]:
    """(wall time, new pace) of each "loop at N Hz" line of an agent's log (`-v`), in order."""
    out = []
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return out
    for line in lines:
        if m := PACE_LINE.match(line):
            t = time.mktime(time.strptime(m[1], "%Y-%m-%d %H:%M:%S")) + int(m[2]) / 1e3
            out.append((t, max(1, round(control_hz / float(m[3])))))
    return out


def max_pace_in(changes: list[tuple[float, int]], w0: float, w1: float) -> int:
    """The largest pace in force during [w0, w1): the one at w0 and every change before w1."""
    at_start = ([p for t, p in changes if t < w0] or [1])[-1]
    return max([at_start, *(p for t, p in changes if w0 <= t < w1)])


def status(path: Path) -> dict[str, Any] | None:
    """The observer's latest status file, None before its first."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_one(args: argparse.Namespace, variant: str, condition: str, logs: Path) -> dict[str, Any]:
    """One fleet with `variant`'s settings in `condition`, measured over one window (module docstring)."""
    from swarm.bus.zenoh_config import free_port
    from swarm.testing.agent import config_toml

    tag = f"{variant.replace(' ', '-')}-{condition}"
    tmp = logs / tag
    tmp.mkdir(parents=True, exist_ok=True)
    settings = VARIANTS[variant]
    cfg = AgentConfig.model_validate({"id": "uav0", **settings})  # what every agent of the run runs with
    extra = ["-v"]
    if settings:
        (tmp / "agent.toml").write_text(config_toml(settings))
        extra += ["--config", str(tmp / "agent.toml")]
    fleet = f"busy-{os.getpid()}-{tag}"
    ids = [f"uav{i}" for i in range(args.agents)]
    observed = tmp / "observer.json"
    out: dict[str, Any] = {
        "variant": variant,
        "condition": condition,
        "agent_config": settings,
        "load_per_core_before": rnd(load_per_core(), 2),
    }
    procs = Procs(tmp)
    try:
        busy: list[int] = []
        t_busy = time.monotonic()
        if condition == "busy":
            busy = [procs.spawn([sys.executable, "-c", BUSY_LOOP], "busy").pid for _ in range(args.busy_loops)]
        seeds: list[str] = []
        endpoints: list[str] = []
        agent_pids: dict[str, int] = {}
        agent_logs: dict[str, Path] = {}
        cols = max(1, round(len(ids) ** 0.5))
        for i, aid in enumerate(ids):
            ep = f"tcp/{HOST}:{free_port()}"
            x, y = (i % cols) * SPACING_M, (i // cols) * SPACING_M
            agent_logs[aid] = procs.log(len(procs.procs), aid)
            agent_pids[aid] = procs.spawn(agent_cmd(fleet, aid, x, y, ep, seeds, *extra), aid).pid
            endpoints.append(ep)
            if len(seeds) < 2:
                seeds.append(ep)
            time.sleep(0.2)
        procs.spawn(observer_cmd(fleet, endpoints, observed), "observer")
        st_path = observed.with_name(observed.name + ".status")
        t_spawned = time.monotonic()

        def flying() -> bool:
            st = status(st_path)
            return bool(st) and set(st["members"]) >= set(ids) and all(st["modes"].get(a) == "flying" for a in ids)

        wait_for(flying, args.timeout, f"{len(ids)} agents flying", procs=procs)
        out["all_flying_s"] = round(time.monotonic() - t_spawned, 1)
        time.sleep(args.settle)
        if condition == "busy":
            lead_until = t_busy + args.lead
            while time.monotonic() < lead_until:
                procs.check()
                time.sleep(0.2)
            t_limit = time.monotonic() + args.load_timeout
            while load_per_core() < OLD_THRESHOLD and time.monotonic() < t_limit:
                procs.check()
                time.sleep(0.5)
            if load_per_core() >= OLD_THRESHOLD and args.load_timeout > 0:
                time.sleep(min(args.settle, 3.0))  # the old rule reads the load once per 2 s window
            out["busy_loops"] = len(busy)
            out["busy_lead_s"] = round(time.monotonic() - t_busy, 1)  # busy loops' start to the window's
        procs.check()
        load0 = load_per_core()
        wait0 = {a: waited_ns(p) for a, p in agent_pids.items()}
        cpu0 = {p: proc_cpu_s(p) for p in [*busy, *agent_pids.values()]}
        w0, m0 = time.time(), time.monotonic()
        while time.monotonic() - m0 < args.seconds:
            procs.check()
            time.sleep(min(0.2, max(0.0, args.seconds - (time.monotonic() - m0))))
        w1, dt = time.time(), time.monotonic() - m0
        load1 = load_per_core()
        wait1 = {a: waited_ns(p) for a, p in agent_pids.items()}
        cpu1 = {p: proc_cpu_s(p) for p in cpu0}
        procs.check()
    finally:
        procs.close()

    def cpu_pct(pid: int) -> float | None:
        a, b = cpu0.get(pid), cpu1.get(pid)
        return None if a is None or b is None else round(100.0 * (b - a) / dt, 1)

    rows = [r for r in wait_file(observed, 15.0)["rx"] if w0 <= r[0] < w1]
    per_agent: dict[str, Any] = {}
    for aid in ids:
        mine = [r for r in rows if r[2] == aid]
        seqs = [r[3] for r in mine]
        hz = len(mine) / (w1 - w0)
        lat = [r[1] for r in mine]
        per_agent[aid] = {
            "states": len(mine),
            "rx_hz": round(hz, 2),
            "share": round(hz / cfg.state_rate_hz, 3),
            "lost": (max(seqs) - min(seqs) + 1 - len(set(seqs))) if seqs else None,  # gaps in seq
            "p50_ms": ms(pct(lat, 0.5)),
            "p99_ms": ms(pct(lat, 0.99)),
            "paced_by_rate": hz < PACED_BELOW_HZ,
            "max_pace_logged": max_pace_in(pace_changes(agent_logs[aid], cfg.control_rate_hz), w0, w1),
            "wait_share": round((wait1[aid] - wait0[aid]) * 1e-9 / dt, 3),
            "cpu_pct": cpu_pct(agent_pids[aid]),
        }
    lat_all = [r[1] for r in rows]
    shares = [a["share"] for a in per_agent.values()]
    out |= {
        "window_s": round(w1 - w0, 2),
        "window": [w0, w1],
        "load_per_core_start": round(load0, 2),
        "load_per_core_end": round(load1, 2),
        "load_1m_start": round(load0 * cores(), 2),
        "load_1m_end": round(load1 * cores(), 2),
        "load_reached_old_threshold": load0 >= OLD_THRESHOLD,
        "share_min": min(shares),
        "share_median": sorted(shares)[len(shares) // 2],
        "p50_ms": ms(pct(lat_all, 0.5)),
        "p99_ms": ms(pct(lat_all, 0.99)),
        "states": len(rows),
        "paced_by_rate": sum(a["paced_by_rate"] for a in per_agent.values()),
        "paced_by_log": sum(a["max_pace_logged"] > 1 for a in per_agent.values()),
        "max_pace_logged": max(a["max_pace_logged"] for a in per_agent.values()),
        "wait_share_max": max(a["wait_share"] for a in per_agent.values()),
        "busy_cpu_pct": [cpu_pct(p) for p in busy],
        "per_agent": per_agent,
    }
    return out


def f2(x: float | None, width: int = 0) -> str:
    """`x` to two decimals, right-aligned in `width`; "-" for None."""
    return f"{'-' if x is None else f'{x:.2f}':>{width}}"


def print_table(runs: list[dict[str, Any]], quick: bool) -> None:
    """variant x condition -> load per core, share of 20 Hz (min over agents), latency, paced agents."""
    head = (
        f"{'variant':<10} {'condition':<9} {'load/core':>11} {'share min':>9} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'paced':>5} {'by log':>6} {'max pace':>8} {'wait max':>8}  busy loops (% cpu, lead)"
    )
    print("\n" + head)
    print("-" * len(head))
    for r in runs:
        load = f"{r['load_per_core_start']:.2f}-{r['load_per_core_end']:.2f}"
        busy = "-"
        if r["condition"] == "busy":
            busy = f"{','.join(f'{c:.0f}' for c in r['busy_cpu_pct'] if c is not None)} ({r['busy_lead_s']:.0f} s)"
        n = len(r["per_agent"])
        print(
            f"{r['variant']:<10} {r['condition']:<9} {load:>11} {r['share_min']:>9.2f} {f2(r['p50_ms'], 7)} "
            f"{f2(r['p99_ms'], 7)} {r['paced_by_rate']:>2}/{n:<2} {r['paced_by_log']:>3}/{n:<2} "
            f"{r['max_pace_logged']:>8} {r['wait_share_max']:>8.3f}  {busy}"
        )
    print(
        "\nload/core: the 1-minute load average per core at the window's start-end; share: states received "
        "per second over 20 Hz, the smallest over the agents; paced: agents below 15 Hz; by log: agents whose "
        "log reported a pace above 1 in force during the window; max pace: the largest of those paces; wait "
        "max: the largest share of the window an agent's threads waited for a core (the own-wait rule paces "
        "at 0.25)."
    )
    for r in runs:
        if r["condition"] == "busy" and not r["load_reached_old_threshold"]:
            why = "--quick does not wait for it" if quick else "not reached within --load-timeout"
            print(
                f"note: {r['variant']}/busy: the load per core at the window's start ({r['load_per_core_start']:.2f})"
                f" was below the host-load rule's threshold ({OLD_THRESHOLD:g}): {why}; the 1-minute load average "
                f"lags the busy loops (started {r['busy_lead_s']:.0f} s before the window)."
            )
        if r["condition"] == "quiet" and r["load_per_core_start"] >= OLD_THRESHOLD:
            print(
                f"note: {r['variant']}/quiet: the host was already loaded ({r['load_per_core_start']:.2f} per core "
                "at the window's start) by processes other than this benchmark's."
            )


def plan(quick: bool) -> list[tuple[str, str]]:
    """The runs' (condition, variant) in order: every pair, or under --quick each rule in one condition.

    --quick: quiet/host load and busy/own wait (the default rule beside the busy loops): both rules and
    both conditions, by the same code, in half the runs.
    """
    pairs = [(c, v) for c in CONDITIONS for v in VARIANTS]
    return [pairs[1], pairs[2]] if quick else pairs


def main(argv: list[str] | None = None) -> int:
    """Run the four runs (module docstring), print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=None, help="agents in each run (3; --quick 2)")
    ap.add_argument("--seconds", type=float, default=None, help="the measured window of each run (20; --quick 2)")
    ap.add_argument(
        "--settle", type=float, default=None, help="seconds after all fly before the window (5; --quick 0.5)"
    )
    ap.add_argument(
        "--lead",
        type=float,
        default=None,
        help="busy: the busy loops start at least this long before the window (20; --quick 0)",
    )
    ap.add_argument(
        "--load-timeout",
        type=float,
        default=None,
        help="busy: wait up to this long more for the load per core to reach 1.0 (120; --quick 0)",
    )
    ap.add_argument("--busy-loops", type=int, default=None, help="busy: busy loops (one per core; --quick 1)")
    ap.add_argument("--timeout", type=float, default=90.0, help="seconds for every agent to be flying")
    ap.add_argument("--logs", type=Path, default=None, help="keep the children's logs in DIR (default: removed)")
    add_quick_option(ap, "2 of the 4 runs, 2 agents, 2 s windows after 0.5 s of settling, one busy loop")
    add_out_option(ap, "busy_host")
    a = ap.parse_args(argv)
    for name, full, quick in (
        ("agents", 3, 2),
        ("busy_loops", cores(), 1),
        ("seconds", 20.0, 2.0),
        ("settle", 5.0, 0.5),
        ("lead", 20.0, 0.0),
        ("load_timeout", 120.0, 0.0),
    ):
        if getattr(a, name) is None:
            setattr(a, name, quick if a.quick else full)
    from swarm.testing.agent import warm_numba_cache

    meta = run_meta() | {
        "quick": a.quick,
        "agents": a.agents,
        "cores": cores(),
        "busy_loops": a.busy_loops,
        "seconds": a.seconds,
        "settle_s": a.settle,
        "lead_s": a.lead,
        "load_timeout_s": a.load_timeout,
        "variants": VARIANTS,
        "old_threshold_load_per_core": OLD_THRESHOLD,
        "paced_below_hz": PACED_BELOW_HZ,
        "pace_source": "rate (the observer keeps no health.pace) and the agents' own logs (-v)",
        "load_note": (
            "the 1-minute load average lags: in the busy condition the window starts at least lead_s "
            "after the busy loops and, waiting at most load_timeout_s, once the load per core reached "
            "the host-load rule's threshold" + ("; --quick does not wait for it" if a.quick else "")
        ),
    }
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="busy-host-") as tmpdir:
        logs = a.logs or Path(tmpdir)
        logs.mkdir(parents=True, exist_ok=True)
        warm_numba_cache(logs / "warm-up.log")
        for condition, variant in plan(a.quick):
            print(f"{variant} / {condition}: {a.agents} agents ...", flush=True)
            runs.append(run_one(a, variant, condition, logs))
            r = runs[-1]
            print(
                f"  share min {r['share_min']:.2f}, p50 {f2(r['p50_ms'])} ms, p99 {f2(r['p99_ms'])} ms, "
                f"paced {r['paced_by_rate']}, load/core {r['load_per_core_start']:.2f}",
                flush=True,
            )
    print_table(runs, a.quick)
    print(f"wrote {write_json(a.out, {'meta': meta, 'runs': runs})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
