"""Sections 1 and 2 of the fleet benchmark: one fleet of N agent processes, measured over a window.

`run_fleet` starts N plain agents on a grid (`start_fleet`), the fleet's observer (a raw Zenoh
session of its own process, `fleet_observer.py`, connected to every agent) and a raw Zenoh pair
next to them; waits until the observer sees every agent a member and flying (`wait_observed`) and
every agent answers stats, lets the take-off settle, then reads CPU and memory from /proc (psutil)
and the agents' stats counters at both ends of a window of `seconds` (`measure`). While the fleet
still flies, `run_raw_fleet` runs N raw Zenoh peers all-to-all for a second window, so that both
see the same loaded machine. `fleet_summary.summarise` turns the two windows and the children's
files into the figures. Nothing inside an agent is changed or wrapped: the latency is the
observer's, CPU and memory the kernel's, the counters the agents' own stats replies. Every child is
stopped by pid, whatever happens.

`start_fleet`, `wait_observed` and `measure` take a `tree` (a checkout of the repository) and no
client: `compare.py` measures another version's agents with them.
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

from fleet_roles import agent_cmd, observer_cmd, role_cmd, tree_env
from fleet_summary import Window, summarise
from harness import HOST, Procs, wait_file, wait_for, window_stats
from procstat import sched_ns

SPACING_M = 1.7  # grid spacing of the start positions (about dd_ij)
SETTLE_S = 2.0  # after everyone flies: take-off transients pass, the raw pair connects


@dataclass
class Layout:
    """What `start_fleet` started: the agents' ids and endpoints, the seeds, and every process by name."""

    fleet: str
    ids: list[str]
    seeds: list[str]  # the first two agents' endpoints: every later agent connects to them
    endpoints: list[str] = field(default_factory=list)  # every agent's, in id order
    observed: Path | None = None  # the observer's output file (its status beside it)
    agents: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)  # by id
    raw: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)  # "observer", "rawpub", "rawsub"


def observer_link(keys: Path, tmp: Path) -> Path:
    """The observer identity's `transport/link` settings of a secure fleet, as `fleet_observer --link-json`."""
    from swarm.security import node_security

    link = node_security(keys, "observer", enforce=False)["transport"]["link"]
    path = tmp / f"observer-link-{keys.name}.json"
    path.write_text(json.dumps({"transport/link/protocols": link["protocols"], "transport/link/tls": link["tls"]}))
    return path


def start_fleet(
    procs: Procs,
    fleet: str,
    n: int,
    tmp: Path,
    stagger_s: float,
    keys: Path | None = None,
    tree: Path | None = None,
    raw_pair: bool = True,
) -> Layout:
    """N agents on a grid, the first two the seeds of the others, their observer, then the raw pair.

    With `keys` (a keys directory holding `uav0` ... `uav<n-1>`) the agents fly over mutual TLS with
    access control and the observer joins as the `observer` identity; the raw pair stays plain (it is
    the baseline). `tree`: the agents run that checkout's code (`fleet_roles.tree_env`).
    """
    from swarm.bus.zenoh_config import free_port

    sec = ["--keys", str(keys)] if keys else []
    proto = "tls" if keys else "tcp"
    cols = math.ceil(math.sqrt(n))
    lay = Layout(fleet=fleet, ids=[f"uav{i}" for i in range(n)], seeds=[])
    for i, aid in enumerate(lay.ids):
        ep = f"{proto}/{HOST}:{free_port()}"
        x, y = (i % cols) * SPACING_M, (i // cols) * SPACING_M
        lay.agents[aid] = procs.spawn(agent_cmd(fleet, aid, x, y, ep, lay.seeds, *sec), aid, env=tree_env(tree))
        lay.endpoints.append(ep)
        if len(lay.seeds) < 2:
            lay.seeds.append(ep)
        time.sleep(stagger_s)
    lay.observed = tmp / f"observer-{fleet}.json"
    link = observer_link(keys, tmp) if keys else None
    lay.raw["observer"] = procs.spawn(observer_cmd(fleet, lay.endpoints, lay.observed, link), "observer")
    if raw_pair:
        raw_ep = f"tcp/{HOST}:{free_port()}"
        key = f"rawbench/{fleet}/state"
        pub_args = ["--listen", raw_ep, "--key", key, "--out", str(tmp / f"rawpub-{fleet}.json")]
        lay.raw["rawpub"] = procs.spawn(role_cmd("rawpub", *pub_args), "rawpub")
        sub_args = ["--connect", raw_ep, "--key", key, "--out", str(tmp / f"rawsub-{fleet}.json")]
        lay.raw["rawsub"] = procs.spawn(role_cmd("rawsub", *sub_args), "rawsub")
    return lay


def observed_status(lay: Layout) -> dict[str, Any] | None:
    """The observer's latest status (members, modes, states heard), None before its first."""
    assert lay.observed is not None
    try:
        return json.loads(lay.observed.with_name(lay.observed.name + ".status").read_text())
    except (OSError, ValueError):
        return None


def wait_observed(procs: Procs, lay: Layout, t_spawned_wall: float, timeout_s: float = 60.0) -> float:
    """Until the observer sees every agent a member, then every agent flying.

    Returns:
        The membership time: from `t_spawned_wall` (time.time() after the last spawn) until the observer
        had seen the last agent's token come.
    """
    want = set(lay.ids)

    def members() -> float | None:
        st = observed_status(lay)
        return max(st["joined"][a] for a in want) if st and set(st["members"]) >= want else None

    t_members = wait_for(members, timeout_s, f"{len(want)} members", procs=procs)

    def flying() -> bool:
        st = observed_status(lay)
        return bool(st) and all(st["modes"].get(a) == "flying" for a in want)

    wait_for(flying, 30.0, "all flying", procs=procs)
    return max(0.0, t_members - t_spawned_wall)


def connect_client(fleet: str, seeds: list[str], keys: Path | None = None) -> Any:
    """A `swarm.Fleet` client of the fleet, for the agents' stats replies; None while the seed is not up."""
    from swarm.client.fleet import Fleet

    try:
        return Fleet.connect(fleet=fleet, connect=seeds[:1], keys_dir=keys)
    except Exception:  # the seed is not listening yet: try again
        return None


def wait_stats(procs: Procs, client: Any, n: int, settle_s: float = SETTLE_S) -> None:
    """Every agent answers a stats query, then `settle_s` more (take-off transients pass)."""
    # Full stats are ~30 kB an agent; 20 agents at 50 Hz fill both cores, so give the replies time.
    wait_for(lambda: len(client.stats(timeout_s=3.0)) == n, 30.0, "stats from all", procs=procs)
    time.sleep(settle_s)


def measure(pids: dict[str, int], seconds: float, client: Any = None) -> Window:
    """Counters at both ends of a window of `seconds`; RSS sampled every ~2 s.

    With a `client`, the stats query comes before the CPU reading at the start and after it at the
    end, so that serving it is not counted in the window; without one the stats are empty.
    """
    import psutil

    ps = {k: psutil.Process(pid) for k, pid in pids.items()}
    stats0 = client.stats(timeout_s=2.0) if client else {}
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
    stats1 = client.stats(timeout_s=2.0) if client else {}
    for k, p in ps.items():
        rss[k].append(p.memory_info().rss)
    busy = sum(getattr(sys1, f) - getattr(sys0, f) for f in ("user", "system", "nice", "irq", "softirq"))
    return Window(
        w0=w0, w1=w1, elapsed_s=m1 - m0, stats0=stats0, stats1=stats1, cpu0=cpu0, cpu1=cpu1,
        sched0=sch0, sched1=sch1, rss=rss, threads={k: p.num_threads() for k, p in ps.items()},
        full={k: p.memory_full_info() for k, p in ps.items()},  # uss/pss: smaps, once
        machine_busy_s=busy,
    )  # fmt: skip


def fleet_keys(tmp: Path, fleet: str, ids: list[str]) -> Path:
    """A throwaway CA and identities for `ids` of `fleet` (as `swarm launch --secure` makes)."""
    from swarm.security import init_keys

    keys = tmp / f"keys-{fleet}"
    init_keys(keys, fleet, ids)
    return keys


def run_fleet(
    n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float, settle_s: float = SETTLE_S
) -> dict[str, Any]:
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
        lay = start_fleet(procs, fleet, n, tmp, stagger_s)
        t_spawned = time.time()
        t_members = wait_observed(procs, lay, t_spawned)
        client = wait_for(lambda: connect_client(fleet, lay.seeds), 30.0, "a client session", procs=procs)
        wait_stats(procs, client, n, settle_s)
        win = measure({k: p.pid for k, p in {**lay.agents, **lay.raw}.items()}, seconds, client)
        # Second window: the raw fleet next to ours (the CPU and misses above are of ours alone).
        print(f"raw fleet of {n} next to it ...", flush=True)
        raw_fleet = run_raw_fleet(n, seconds, chunks, tmp, 0.02, settle_s)
    finally:
        if client is not None:
            client.close()
        procs.close()
    return {"n": n, "fleet": fleet, **figures(tmp, lay, win, raw_fleet, chunks, t_members)}


def figures(
    tmp: Path, lay: Layout, win: Window, raw_fleet: dict[str, Any], chunks: int, t_members: float
) -> dict[str, Any]:
    """`summarise` of one measured fleet, with what its observer and raw pair wrote once stopped."""
    assert lay.observed is not None
    children = {
        "observer": wait_file(lay.observed, 10.0),
        "rawsub": wait_file(tmp / f"rawsub-{lay.fleet}.json", 10.0),
        "rawpub": wait_file(tmp / f"rawpub-{lay.fleet}.json", 10.0),
    }
    return summarise(lay.ids, None, win, children, raw_fleet, chunks, t_members)


def run_raw_fleet(
    n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float, settle_s: float = SETTLE_S
) -> dict[str, Any]:
    """N plain zenoh-python peers, all-to-all at 20 Hz (`fleet_roles.role_rawpeer`), for a window of `seconds`.

    The same traffic as a fleet of N agents (N publishers, each fanned out to N - 1 subscribers, the
    same payload and QoS), with nothing of ours in it: no vehicle, no planner, no validation, no loop.
    The latency is taken at the last peer started.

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
        time.sleep(settle_s)  # settle, as for ours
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
