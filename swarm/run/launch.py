"""`swarm launch`: one OS process per agent of a scenario, driven over Zenoh like an operator would.

The launcher is only an operator: it starts `python -m agents` processes (each in its own process
group, with its own log file), waits until liveliness shows them all, sends the takeoff and then the
scenario's events as the very payloads `swarm sim` delivers, records every state it hears, and
scores the run with the same metrics. Whatever happens (success, failure, Ctrl-C) every process it
started is stopped: SIGINT to its group, then SIGKILL after a grace period. The processes, their
command lines and their stop are `swarm.run.launched`; this module is the flight.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.config import AgentConfig
from agents.lockstep import agent_configs
from agents.warmup import warm_up
from swarm.bus.zenoh_config import SEED_HOST, free_ports
from swarm.client.fleet import Fleet, FleetError
from swarm.run.launched import ROUTER_IDENTITY, STOP_GRACE_S, Launch, LaunchedAgent, LaunchError, dump_toml
from swarm.run.standins import StandIns
from swarm.scenario import Scenario
from swarm.scenario.events import event_messages
from swarm.scoring.metrics import score_scenario
from swarm.scoring.runlog import RunLog
from swarm.wire.messages import StateMsg

__all__ = [
    "MESH_MAX_PROCESSES",
    "ROUTER_IDENTITY",
    "STOP_GRACE_S",
    "LaunchedAgent",
    "Launch",
    "LaunchError",
    "LaunchProbe",
    "check_roster",
    "dump_toml",
    "launch",
    "network_impairment",
    "throwaway_keys",
]

log = logging.getLogger("swarm.launch")
MESH_MAX_PROCESSES = 50  # beyond this a peer mesh on one 2-core host is not real time (docs/results.md)
TAKEOFF_WAIT_S = 5.0  # how long the takeoff may take to show in every state: this ...
TAKEOFF_WAIT_PER_AGENT_S = 0.05  # ... and this per agent (a fleet that has just started answers its joiners)


class LaunchProbe:
    """Hooks into a launch's stages; the default does nothing (benchmarks/scale.py measures here)."""

    def started(self, run: Launch) -> None:
        """Every process has been spawned."""

    def joined(self, fl: Fleet, run: Launch) -> None:
        """The operator's client sees every agent's token."""

    def flying(self, fl: Fleet, run: Launch) -> None:
        """Every agent accepted the takeoff; the scenario's events start now."""

    def finished(self, fl: Fleet, run: Launch) -> None:
        """The scenario's duration is over; the agents still run."""


def launch(
    scn: Scenario,
    out: Path,
    *,
    fleet: str,
    seed: int | None = None,
    progress: Callable[[str, float, float], None] | None = None,
    startup_timeout_s: float = 60.0,
    router: bool = False,
    agents_per_process: int = 1,
    start_gap_s: float | None = None,
    agent_overrides: dict[str, Any] | None = None,
    probe: LaunchProbe | None = None,
    record: bool = True,
    max_starting: int = 4,
    tap: Callable[[float, str, bytes | None], None] | None = None,
    keys_dir: Path | str | None = None,
    secure: bool = False,
    operator: str = "operator",
    vehicle: str = "sim",
) -> tuple[dict[str, Any], RunLog]:
    """Fly `scn` with one process per agent (or per `agents_per_process`); returns (metrics, recording).

    `start_gap_s` spaces the process starts (default: 20 ms per process in a mesh of more than 20,
    none behind a router). `agent_overrides` are AgentConfig fields for every agent (e.g.
    state_filter). `probe` is called at each stage (benchmarks measure there). With `record=False`
    the launcher does not subscribe to the states (at a thousand agents it would be the busiest
    process); the metrics then have no trajectories. At most `max_starting` processes are starting
    (spawned, not yet in liveliness) at any time. `tap(t_s, key, payload)` hears every sample of the
    fleet from the takeoff on (swarm.recording.tap), on the launcher's time base. `keys_dir`: fly over
    mutual TLS with access control as the identities of that keys directory (the launcher as
    `operator`, the router, with `router`, as ROUTER_IDENTITY); `secure`: the same with a throwaway CA
    made in `out`/keys for this run (a folder it made before, never another). `vehicle`: "sim", or
    "mavlink": each agent flies a `swarm sitl` stand-in of its own over MAVLink (`swarm.run.standins`).
    Raises LaunchError.
    """
    if agents_per_process < 1:
        raise ValueError("agents_per_process must be at least 1")
    if vehicle not in ("sim", "mavlink") or (vehicle == "mavlink" and agents_per_process != 1):
        raise ValueError("vehicle is sim or mavlink, and a MAVLink vehicle needs one agent per process")
    seed = scn.seed if seed is None else seed
    cfgs = _agent_configs(scn, seed, fleet, agent_overrides)
    logs = out / "agents"
    logs.mkdir(parents=True, exist_ok=True)
    standins, cfgs = StandIns.plan(cfgs, logs) if vehicle == "mavlink" else (StandIns([], []), cfgs)
    ids = [c.id for c in cfgs]
    if secure:  # behind a router, each host process gets an identity that speaks for its agents only
        groups = host_groups(ids, agents_per_process) if router and agents_per_process > 1 else {}
        keys_dir = throwaway_keys(out / "keys", fleet, ids, router=ROUTER_IDENTITY if router else None, groups=groups)
    if keys_dir is not None:
        check_roster(Path(keys_dir), fleet, [c.id for c in cfgs], operator, ROUTER_IDENTITY if router else None)
    n_procs = -(-len(cfgs) // agents_per_process)
    run = _plan_processes(cfgs, logs, keys_dir, operator, agents_per_process, n_procs, start_gap_s, router)
    note = progress or (lambda _what, _done, _total: None)
    # SIGTERM or SIGHUP (a cancelled job, a closed terminal) must stop the agents too, not only
    # Ctrl-C: turn them into SystemExit so that the `finally` below runs.
    previous = {sig: signal.signal(sig, _exit_on_signal) for sig in (signal.SIGTERM, signal.SIGHUP)}
    note("compiling", 0, len(cfgs))
    warm_up(cfgs[0])  # fills the numba cache once, instead of every agent compiling it at the same time
    try:
        standins.start()  # before the agents: each waits for its autopilot's telemetry
        run.start_router()
        # The seeds (or one process behind the router) first, then the others in waves of at most
        # `max_starting` processes not yet in liveliness: a hundred interpreters importing numba at
        # once would take the machine for a minute and starve the agents already flying.
        run.spawn(1 if router else -(-3 // agents_per_process))
        deadline = time.monotonic() + startup_timeout_s
        with _connect_when_up(run, fleet, deadline) as fl:
            _start_all(fl, run, max_starting, deadline, startup_timeout_s, probe, note)
            rec, lock, stats = _fly(fl, run, scn, seed, fleet, probe=probe, record=record, tap=tap, note=note)
        metrics = _score(rec, lock, stats, scn, seed)
        metrics["processes"] = n_procs
        metrics["agents_per_process"] = agents_per_process
        metrics["topology"] = "router" if router else "mesh"
        metrics["secure"] = keys_dir is not None
        return metrics, rec
    finally:
        run.stop()
        standins.stop()  # after the agents, whose last request (Hold) they still take
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _agent_configs(scn: Scenario, seed: int, fleet: str, agent_overrides: dict[str, Any] | None) -> list[AgentConfig]:
    """Every agent's config for a launch: the scenario's, its network impairment, the overrides, no auto-takeoff."""
    update = {"impair": network_impairment(scn), **(agent_overrides or {}), "auto_takeoff": False}
    return [AgentConfig.model_validate({**c.model_dump(), **update}) for c in agent_configs(scn, seed, fleet=fleet)]


def _plan_processes(
    cfgs: list[AgentConfig],
    logs: Path,
    keys_dir: Path | str | None,
    operator: str,
    agents_per_process: int,
    n_procs: int,
    start_gap_s: float | None,
    router: bool,
) -> Launch:
    """The launch's processes, none started yet: a free port each (and one for the router), logs in `logs`.

    Plain TCP, or TLS with `keys_dir`; the start gap defaults to 20 ms per process in a mesh of more
    than 20, none behind a router. Warns when a mesh has more than MESH_MAX_PROCESSES processes.
    """
    cfgs = spread_ticks(cfgs, agents_per_process)
    ports = free_ports(len(cfgs) + 1)  # distinct; the last one for the router
    eps = [f"{'tls' if keys_dir else 'tcp'}/{SEED_HOST}:{p}" for p in ports]
    run = Launch([LaunchedAgent(c, ep, logs / f"{c.id}.log") for c, ep in zip(cfgs, eps[:-1], strict=True)])
    run.keys_dir, run.operator = (Path(keys_dir), operator) if keys_dir else (None, operator)
    run.agents_per_process = agents_per_process
    run.start_gap_s = start_gap_s if start_gap_s is not None else (0.02 if not router and n_procs > 20 else 0.0)
    if router:
        run.router, run.router_log = eps[-1], logs / "router.log"
    elif n_procs > MESH_MAX_PROCESSES:
        log.warning(
            "%d processes in a peer mesh: on a 2-core machine 100 peers saturated it and collided"
            " (benchmarks/scale.py); use --router beyond ~%d",
            n_procs,
            MESH_MAX_PROCESSES,
        )
    return run


def _start_all(
    fl: Fleet,
    run: Launch,
    max_starting: int,
    deadline: float,
    timeout_s: float,
    probe: LaunchProbe | None,
    note: Callable[[str, float, float], None],
) -> None:
    """Spawn the remaining processes in waves, then wait until every agent is a member, telling `probe` each stage."""
    _start_in_waves(fl, run, max_starting, deadline, note)
    if probe:
        probe.started(run)
    _wait_members(fl, run, len(run.agents), deadline, timeout_s, note)
    if probe:
        probe.joined(fl, run)


def _fly(
    fl: Fleet,
    run: Launch,
    scn: Scenario,
    seed: int,
    fleet: str,
    *,
    probe: LaunchProbe | None,
    record: bool,
    tap: Callable[[float, str, bytes | None], None] | None,
    note: Callable[[str, float, float], None],
) -> tuple[RunLog, threading.Lock, dict[str, dict[str, Any]]]:
    """Take off every agent that joined, fly the scenario's events, then read the stats and close `fl`.

    Returns the recording (its states only with `record`), the lock that guards it and every agent's
    stats. The takeoff's time is the time base of the recording and of `tap`. Raises LaunchError when an
    agent does not accept the takeoff.
    """
    rec = RunLog(agents=[a.cfg.id for a in run.agents])
    lock = threading.Lock()
    t0 = [time.monotonic()]

    def on_state(msg: StateMsg) -> None:
        with lock:
            rec.add_state(time.monotonic() - t0[0], msg)

    if record:
        fl.subscribe(on_state)
    t0[0] = time.monotonic()
    if tap is not None:
        from swarm.recording.tap import tap_fleet

        tap_fleet(fl.session, fleet, lambda key, payload: tap(time.monotonic() - t0[0], key, payload))
    # A fleet that has just started is still answering its joiners' reads: a thousand agents take
    # tens of seconds to show the takeoff in their states, ten take well under one.
    res = fl.takeoff(z_m=scn.takeoff_z_m, wait_s=TAKEOFF_WAIT_S + TAKEOFF_WAIT_PER_AGENT_S * len(run.agents))
    if res.missing:
        more = f" and {len(res.missing) - 10} more" if len(res.missing) > 10 else ""
        raise LaunchError(f"takeoff not accepted by {', '.join(res.missing[:10])}{more}")
    if probe:
        probe.flying(fl, run)
    _drive(fl, scn, seed, fleet, rec, lock, t0[0], run, note)
    if probe:
        probe.finished(fl, run)
    stats = fl.stats(timeout_s=2.0)
    fl.close()
    return rec, lock, stats


def _score(
    rec: RunLog, lock: threading.Lock, stats: dict[str, dict[str, Any]], scn: Scenario, seed: int
) -> dict[str, Any]:
    """The scenario's metrics of the recording, with every agent's planning times from its stats."""
    with lock:
        plan_times = [t for s in stats.values() for t in s.get("plan_times_us", [])]
        return score_scenario(rec, scn, seed, plan_times)


def spread_ticks(cfgs: list[AgentConfig], per_process: int) -> list[AgentConfig]:
    """With `align_ticks`, host j of P (of several agents each) ticks j / P of a period after the clock's multiples.

    Hosts that all woke at once would queue for the CPU together every period. Spread over it, each
    finds the CPU as free as the average load allows: on two cores, 1,000 agents in 10 hosts of 100
    heard their neighbours' states with a p99 latency of 285-292 ms instead of 690-925 ms (runs
    side by side). Agents of their own process stay aligned: there a state burst wakes a
    receiver's Zenoh threads once, and spread they took 20-40 % more CPU per agent at 10 and 20
    agents. A scenario's own `tick_phase` is kept.
    """
    n_procs = -(-len(cfgs) // per_process)
    out = []
    for i, c in enumerate(cfgs):
        if c.align_ticks and c.tick_phase == 0.0 and n_procs > 1 and per_process > 1:
            c = c.model_copy(update={"tick_phase": (i // per_process) / n_procs})
        out.append(c)
    return out


def host_groups(agent_ids: list[str], per_process: int) -> dict[str, list[str]]:
    """The host identities of a launch: `host-J` for the J-th process, speaking for its agents."""
    return {f"host-{j}": agent_ids[i : i + per_process] for j, i in enumerate(range(0, len(agent_ids), per_process))}


def throwaway_keys(
    keys_dir: Path,
    fleet: str,
    agent_ids: list[str],
    router: str | None = None,
    groups: dict[str, list[str]] | None = None,
) -> Path:
    """A fresh CA and identities for one run (`--secure`), replacing only a previous run's folder.

    `groups`: host identities, each with the agents it speaks for (`host_groups`).

    swarm.security.throwaway_keys: a folder without its marker is refused (LaunchError), never deleted.
    """
    from swarm.security import KeysError
    from swarm.security import throwaway_keys as make

    try:
        return make(keys_dir, fleet, agent_ids, router=router, host_groups=groups)
    except KeysError as exc:
        raise LaunchError(str(exc)) from None


def check_roster(keys_dir: Path, fleet: str, agent_ids: list[str], operator: str, router: str | None = None) -> None:
    """LaunchError unless `keys_dir` is `fleet`'s and holds the operator, every agent as agents and the router.

    `router`: the identity the launch's router runs as (None: no router), which must be one of the roster.
    """
    from swarm.security import KeysError, load_identity, load_roster

    try:
        load_identity(keys_dir, operator, fleet)
        roster = load_roster(keys_dir)
    except KeysError as exc:
        raise LaunchError(str(exc)) from None
    missing = [a for a in agent_ids if roster.role_of(a) != "agent"]
    if missing:
        raise LaunchError(
            f"the roster of {keys_dir} has no agent {', '.join(missing[:10])}: add them (`swarm keys add "
            f"{keys_dir} {missing[0]} --role agent`) or use --secure for a throwaway CA"
        )
    if router is not None and roster.role_of(router) != "router":
        raise LaunchError(
            f"--router needs a router identity {router!r} in the roster of {keys_dir}, which has none: add it "
            f"(`swarm keys add {keys_dir} {router} --role router`, or `swarm keys init --router {router}`)"
        )


def network_impairment(scn: Scenario) -> str:
    """The scenario's ``[network]`` delay, jitter and loss as an agent's ``impair`` (agents/impair.py).

    Real processes emulate them on their receive path; the radio range and partitions are lockstep only
    (a warning says so).
    """
    net = scn.net
    if net.radio_range_m > 0.0 or net.events:
        log.warning("%s: network.radio_range_m and partition events are modelled in lockstep only", scn.name)
    parts = [("delay_s", net.delay_s or 0.0), ("jitter_s", net.jitter_s), ("loss", net.loss)]
    return ",".join(f"{k}={v:g}" for k, v in parts if v)


def _exit_on_signal(signum: int, _frame: object) -> None:
    """A signal handler: exit with 128 + the signal's number (so that `finally` blocks run)."""
    raise SystemExit(128 + signum)


def _connect_when_up(run: Launch, fleet: str, deadline: float) -> Fleet:
    """A client session to the first agents, retried while they start (a client open fails at once)."""
    seeds = run.entry_points
    while True:
        run.check_alive("during start-up")
        try:
            return Fleet.connect(fleet=fleet, connect=seeds, keys_dir=run.keys_dir, identity=run.operator)
        except FleetError:
            if time.monotonic() > deadline:
                raise LaunchError(f"no agent listening at {', '.join(seeds)} after the start-up timeout") from None
            time.sleep(0.1)


def _start_in_waves(
    fl: Fleet, run: Launch, max_starting: int, deadline: float, note: Callable[[str, float, float], None]
) -> None:
    """Spawn processes while fewer than `max_starting` are starting, until every agent's process is spawned."""
    n, k = len(run.agents), run.agents_per_process
    started = run.started
    while started < n:
        run.check_alive("during start-up")
        up = len(fl.members(timeout_s=0.5))
        note("starting", up, n)
        starting = -(-(started - up) // k)  # processes spawned whose agents are not all up yet
        if starting < max_starting:
            started = run.spawn(max_starting - starting)
            continue
        if time.monotonic() > deadline:
            raise LaunchError(f"only {up} of {n} agents up within the start-up timeout")
        time.sleep(0.1)


def _wait_members(
    fl: Fleet, run: Launch, n: int, deadline: float, timeout_s: float, note: Callable[[str, float, float], None]
) -> None:
    """Wait until `n` agents are members; LaunchError naming the missing ones at the deadline."""
    while True:
        run.check_alive("during start-up")
        members = fl.members(timeout_s=0.5)
        note("joining", len(members), n)
        if len(members) >= n:
            return
        if time.monotonic() > deadline:
            missing = sorted(set(a.cfg.id for a in run.agents) - set(members))
            more = f" and {len(missing) - 10} more" if len(missing) > 10 else ""
            raise LaunchError(
                f"only {len(members)} of {n} agents joined within {timeout_s:.0f} s;"
                f" missing: {', '.join(missing[:10])}{more}"
            )
        time.sleep(0.1)


def _drive(
    fl: Fleet,
    scn: Scenario,
    seed: int,
    fleet: str,
    rec: RunLog,
    lock: threading.Lock,
    t0: float,
    run: Launch,
    note: Callable[[str, float, float], None],
) -> None:
    """Send each event at its time (relative to the takeoff command) until the scenario's end."""
    pending = list(event_messages(scn, fleet, seed))  # a formation's sites follow the seed's starts
    while True:
        now = time.monotonic() - t0
        while pending and pending[0][0] <= now:
            _t, key, payload, ev = pending.pop(0)
            fl.put_raw(key, payload)
            with lock:
                rec.add_scenario_event(now, ev, scn, seed)
        run.check_alive(f"at t = {now:.1f} s")
        note("flying", min(now, scn.duration_s), scn.duration_s)
        if now >= scn.duration_s:
            return
        time.sleep(0.02)
