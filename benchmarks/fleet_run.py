"""Sections 1 and 2 of the fleet benchmark: one fleet of N agent processes, measured over a window.

`run_fleet` starts N agents on a grid (the last one a probe, `fleet_roles.role_probe`) and a raw
Zenoh pair next to them, waits until every agent is a member, flies and answers stats, lets the
take-off settle, then reads CPU, memory and the agents' stats counters at both ends of a window of
`seconds` (`Window`). While the fleet still flies, `run_raw_fleet` runs N raw Zenoh peers all-to-all
for a second window, so that both see the same loaded machine. `fleet_summary.summarise` turns the
two windows and the children's files into the figures. Every child is stopped by pid, whatever happens.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleet_roles import agent_cmd, probe_cmd, role_cmd
from fleet_summary import Window, summarise
from harness import HOST, Procs, wait_file, wait_for, window_stats
from procstat import sched_ns

SPACING_M = 1.7  # grid spacing of the start positions (about dd_ij)
SETTLE_S = 2.0  # after everyone flies: take-off transients pass, the raw pair connects


@dataclass
class Layout:
    """What `_start` started: the agents' ids, the probe's, the seeds, and every process by name."""

    ids: list[str]
    probe_id: str
    seeds: list[str]  # the first two agents' endpoints: every later agent connects to them
    agents: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)  # by id
    raw: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)  # "rawpub", "rawsub"


def _start(procs: Procs, fleet: str, n: int, tmp: Path, stagger_s: float, keys: Path | None = None) -> Layout:
    """N agents on a grid (the last a probe), the first two the seeds of the others, then the raw pair.

    With `keys` (a keys directory holding `uav0` ... `uav<n-1>`) the agents fly over mutual TLS with
    access control; the raw pair stays plain (it is the baseline).
    """
    from swarm.bus.zenoh_config import free_port

    sec = ["--keys", str(keys)] if keys else []
    proto = "tls" if keys else "tcp"

    cols = math.ceil(math.sqrt(n))
    ids = [f"uav{i}" for i in range(n)]
    lay = Layout(ids=ids, probe_id=ids[-1], seeds=[])
    for i, aid in enumerate(ids):
        ep = f"{proto}/{HOST}:{free_port()}"
        x, y = (i % cols) * SPACING_M, (i // cols) * SPACING_M
        if aid == lay.probe_id:
            cmd = probe_cmd(fleet, aid, x, y, ep, lay.seeds, tmp / f"probe-{fleet}.json", *sec)
        else:
            cmd = agent_cmd(fleet, aid, x, y, ep, lay.seeds, *sec)
        lay.agents[aid] = procs.spawn(cmd, aid)
        if len(lay.seeds) < 2:
            lay.seeds.append(ep)
        time.sleep(stagger_s)
    raw_ep = f"tcp/{HOST}:{free_port()}"
    key = f"rawbench/{fleet}/state"
    pub_args = ["--listen", raw_ep, "--key", key, "--out", str(tmp / f"rawpub-{fleet}.json")]
    lay.raw["rawpub"] = procs.spawn(role_cmd("rawpub", *pub_args), "rawpub")
    sub_args = ["--connect", raw_ep, "--key", key, "--out", str(tmp / f"rawsub-{fleet}.json")]
    lay.raw["rawsub"] = procs.spawn(role_cmd("rawsub", *sub_args), "rawsub")
    return lay


def _connect(fleet: str, seeds: list[str], keys: Path | None = None) -> Any:
    from swarm.client.fleet import Fleet

    try:
        return Fleet.connect(fleet=fleet, connect=seeds[:1], keys_dir=keys)
    except Exception:  # the seed is not listening yet: try again
        return None


def _wait_ready(procs: Procs, client: Any, n: int, want: set[str], t_spawned: float) -> float:
    """Every agent a member, flying and answering stats, then `SETTLE_S` more.

    Returns:
        The membership time: seconds from `t_spawned` (monotonic) until the members were `want`.
    """
    wait_for(lambda: set(client.members(timeout_s=0.5)) == want, 60.0, f"{n} members", procs=procs)
    t_members = time.monotonic() - t_spawned

    def flying() -> dict[str, Any] | None:
        st = client.states(timeout_s=0.5)
        return st if want <= set(st) and all(s.mode == "flying" for s in st.values()) else None

    wait_for(flying, 30.0, "all flying", procs=procs)
    # Full stats are ~30 kB an agent; 20 agents at 50 Hz fill both cores, so give the replies time.
    wait_for(lambda: len(client.stats(timeout_s=3.0)) == n, 30.0, "stats from all", procs=procs)
    time.sleep(SETTLE_S)
    return t_members


def _measure(client: Any, pids: dict[str, int], seconds: float) -> Window:
    """Counters at both ends of a window of `seconds`: the stats query before the CPU at the start and
    after it at the end, so that serving it is not counted in the window; RSS sampled every ~2 s."""
    import psutil

    ps = {k: psutil.Process(pid) for k, pid in pids.items()}
    stats0 = client.stats(timeout_s=2.0)
    cpu0 = {k: p.cpu_times() for k, p in ps.items()}
    sch0 = {k: sched_ns(p.pid) for k, p in ps.items()}
    w0, m0 = time.time(), time.monotonic()
    rss: dict[str, list[int]] = {k: [] for k in ps}
    sys0 = psutil.cpu_times()
    while time.monotonic() - m0 < seconds:
        for k, p in ps.items():
            rss[k].append(p.memory_info().rss)
        time.sleep(min(2.0, max(0.0, seconds - (time.monotonic() - m0))))
    cpu1 = {k: p.cpu_times() for k, p in ps.items()}
    sch1 = {k: sched_ns(p.pid) for k, p in ps.items()}
    w1, m1 = time.time(), time.monotonic()
    sys1 = psutil.cpu_times()
    stats1 = client.stats(timeout_s=2.0)
    for k, p in ps.items():
        rss[k].append(p.memory_info().rss)
    busy = sum(getattr(sys1, f) - getattr(sys0, f) for f in ("user", "system", "nice", "irq", "softirq"))
    return Window(
        w0=w0,
        w1=w1,
        elapsed_s=m1 - m0,
        stats0=stats0,
        stats1=stats1,
        cpu0=cpu0,
        cpu1=cpu1,
        sched0=sch0,
        sched1=sch1,
        rss=rss,
        threads={k: p.num_threads() for k, p in ps.items()},
        full={k: p.memory_full_info() for k, p in ps.items()},  # uss/pss: smaps, once
        machine_busy_s=busy,
    )


def fleet_keys(tmp: Path, fleet: str, ids: list[str]) -> Path:
    """A throwaway CA and identities for `ids` of `fleet` (as `swarm launch --secure` makes)."""
    from swarm.security import init_keys

    keys = tmp / f"keys-{fleet}"
    init_keys(keys, fleet, ids)
    return keys


def run_fleet(n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float) -> dict[str, Any]:
    """One fleet of `n` agents measured over a window of `seconds`, then the raw fleet next to it.

    Returns:
        The fleet's figures (`fleet_summary.summarise`); its keys are what bench_fleet.json holds per fleet.

    Raises:
        TimeoutError: the fleet did not come up in time.
        RuntimeError: a child exited before it was stopped.
    """
    fleet = f"bench-{uuid.uuid4().hex[:8]}"
    procs = Procs(tmp)
    client: Any = None
    try:
        lay = _start(procs, fleet, n, tmp, stagger_s)
        t_spawned = time.monotonic()
        client = wait_for(lambda: _connect(fleet, lay.seeds), 30.0, "a client session", procs=procs)
        t_members = _wait_ready(procs, client, n, set(lay.ids), t_spawned)
        pids = {k: p.pid for k, p in {**lay.agents, **lay.raw}.items()}
        win = _measure(client, pids, seconds)
        # Second window: the raw fleet next to ours (the CPU and misses above are of ours alone).
        print(f"raw fleet of {n} next to it ...", flush=True)
        raw_fleet = run_raw_fleet(n, seconds, chunks, tmp, 0.02)
    finally:
        if client is not None:
            client.close()
        procs.close()
    out = {"n": n, "fleet": fleet}
    return {**out, **figures(tmp, fleet, lay, win, raw_fleet, chunks, t_members)}


def figures(
    tmp: Path, fleet: str, lay: Layout, win: Window, raw_fleet: dict[str, Any], chunks: int, t_members: float
) -> dict[str, Any]:
    """`summarise` of one measured fleet, with what its probe and raw pair wrote once stopped."""
    children = {
        "probe": wait_file(tmp / f"probe-{fleet}.json", 10.0),
        "rawsub": wait_file(tmp / f"rawsub-{fleet}.json", 10.0),
        "rawpub": wait_file(tmp / f"rawpub-{fleet}.json", 10.0),
    }
    return summarise(lay.ids, lay.probe_id, win, children, raw_fleet, chunks, t_members)


def run_raw_fleet(n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float) -> dict[str, Any]:
    """N plain zenoh-python peers, all-to-all at 20 Hz (`fleet_roles.role_rawpeer`), for a window of `seconds`.

    The same traffic as a fleet of N agents (N publishers, each fanned out to N - 1 subscribers, the
    same payload and QoS), with nothing of ours in it: no vehicle, no planner, no validation, no loop.
    The latency is taken at the last peer started, as ours is at the last agent.

    Returns:
        `window_stats` of the last peer's samples, `inbound_per_s` and the `window` (wall clock).
    """
    from swarm.bus.zenoh_config import free_port

    tag = uuid.uuid4().hex[:8]
    procs = Procs(tmp)
    key = f"rawfleet/{tag}/state"
    outs: list[Path] = []
    eps: list[str] = []
    try:
        for i in range(n):
            ep = f"tcp/{HOST}:{free_port()}"
            out = tmp / f"rawpeer-{tag}-{i}.json"
            args = ["--id", f"raw{i}", "--listen", ep, "--key", key, "--out", str(out)]
            for c in eps:
                args += ["--connect", c]
            procs.spawn(role_cmd("rawpeer", *args), f"rawpeer{i}")
            eps.append(ep)
            outs.append(out)
            time.sleep(stagger_s)

        def whole() -> bool:  # every peer hears all the others: the whole mesh is up, not only the last peer's links
            try:
                return all(json.loads(o.with_name(o.name + ".heard").read_text()) >= n - 1 for o in outs)
            except (OSError, ValueError):
                return False

        wait_for(whole, 60.0, f"the raw mesh of {n}", procs=procs)
        time.sleep(SETTLE_S)  # settle, as for ours
        w0 = time.time()
        time.sleep(seconds)
        w1 = time.time()
    finally:
        procs.close()
    rows = wait_file(outs[-1], 10.0)["rx"]
    got = window_stats(rows, w0, w1, chunks)
    got["inbound_per_s"] = round(len([r for r in rows if w0 <= r[0] < w1]) / (w1 - w0), 1)
    got["window"] = [w0, w1]
    return got
