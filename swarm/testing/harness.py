"""A real fleet for one test: agent processes on loopback, a client, and cleanup that always happens.

`SwarmFleet` is what the `swarm_fleet` fixture hands out (see `swarm.testing.plugin`); it can also
be used directly, as a context manager, outside pytest. Every agent is a `python -m agents` process
of its own, in its own process group, logging to its own file in the test's directory, listening on
a loopback port the OS says is free (or a client of a `swarm router` on such a port), in a fleet
named `t-<random>`, with multicast scouting off (the agents' default). The test never hears
another test's fleet, and a user's fleet never hears the test.

Stopping is by pid and process group only, never by name: `close()` sends SIGTERM to every group at
once (SIGCONT too, so that a frozen agent can handle it), waits one shared grace period and
SIGKILLs what is left (`swarm.testing.process_set` keeps every process and its log). The library
does not import `agents`: agents are separate processes. What concerns one agent process alone
(start positions, config file, numba warm-up, its record) is in `swarm.testing.agent`; what a test does
to one agent (kill, freeze, thaw, stop, restart) is `swarm.testing.control`, a base class of `SwarmFleet`.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from swarm.bus.zenoh_config import SEED_HOST, free_port
from swarm.client.fleet import Fleet, FleetError
from swarm.run.process_groups import signal_group, wait_or_kill  # noqa: F401 (importable from here, as before)
from swarm.testing.agent import LOG_TAIL_LINES, AgentProcess, config_toml, log_tail, safe_spread, warm_numba_cache
from swarm.testing.control import READY_TIMEOUT_S, AgentControl
from swarm.testing.process_set import ProcessSet
from swarm.testing.wait import WaitTimeout, arrival_error_m, state_line, wait_until
from swarm.wire.messages import StateMsg

T = TypeVar("T")

log = logging.getLogger(__name__)

# A client that sees no member for this long while it waits for agents opens a new session: at a mass
# start behind a router a client session may miss every token for good (Zenoh "Unknown interest").
REATTACH_S = 20.0


class SwarmFleet(AgentControl):
    """Agent processes of one test fleet, a connected client, and the waits a test needs.

    Attributes:
        fleet_name: the unique fleet name (`t-<hex>`).
        tmp_dir: where the logs and the agent config file are written.
        router_endpoint: the router's endpoint when the agents are its clients, else None.
    """

    def __init__(
        self,
        tmp_dir: Path,
        *,
        router: bool = False,
        config: Mapping[str, Any] | str | Path | None = None,
        agent_args: Sequence[str] = (),
        fleet_name: str | None = None,
    ) -> None:
        """A fleet with nothing started yet; `start_fleet` and `start` start its agents.

        Args:
            tmp_dir: where logs and the agent config file go (created if needed).
            router: run the agents as clients of a `swarm router` started with the first of them.
            config: an agent TOML file, or a dict of AgentConfig fields, for every agent.
            agent_args: more `swarm agent` options for every agent.
            fleet_name: default `t-<10 random hex digits>`.
        """
        self.tmp_dir = Path(tmp_dir)
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        self.fleet_name = fleet_name or f"t-{uuid.uuid4().hex[:10]}"
        self.agent_args = tuple(agent_args)
        self.router_endpoint: str | None = f"tcp/{SEED_HOST}:{free_port()}" if router else None
        self._router: subprocess.Popen[bytes] | None = None  # started with the first agent
        self._agents: dict[str, AgentProcess] = {}  # the latest process of each id, in start order
        self._procs = ProcessSet(self.tmp_dir, self.fleet_name)  # every process, for cleanup
        self._seeds: list[str] = []
        self._client: Fleet | None = None
        self._client_endpoint: str | None = None  # the one endpoint the client is attached to
        self.reattached = 0  # client sessions re-opened because they saw no member (REATTACH_S)
        self._frozen: set[str] = set()
        self._config_path: Path | None = None
        if isinstance(config, Mapping):
            self._config_path = self.tmp_dir / "agent.toml"
            self._config_path.write_text(config_toml(config))
        elif config is not None:
            self._config_path = Path(config)

    # -- the fleet as a whole ------------------------------------------------------------------
    def __enter__(self) -> SwarmFleet:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def ids(self) -> list[str]:
        """Every agent id started in this fleet, in start order (stopped and killed ones included)."""
        return list(self._agents)

    @property
    def endpoints(self) -> list[str]:
        """Where a client attaches: the router, or the first agents (the seeds the others connect to)."""
        return [self.router_endpoint] if self.router_endpoint else list(self._seeds)

    @property
    def client(self) -> Fleet:
        """A connected `swarm.Fleet` client of this fleet, opened on first use, closed at teardown.

        It is attached to one endpoint: the router, or the first agent. Before `kill`, `freeze` or
        `stop` takes that agent away, the client is re-opened on another running agent, so read
        `fleet.client` again after those calls rather than keeping the old object.
        """
        if self._client is None:
            if not self.endpoints:
                raise RuntimeError("no agent or router started yet: nothing for a client to attach to")
            self._attach(self.endpoints[0])
        assert self._client is not None
        return self._client

    def _attach(self, endpoint: str) -> None:
        def connect() -> Fleet | None:
            try:
                return Fleet.connect(fleet=self.fleet_name, connect=[endpoint], heartbeat=False)  # a witness
            except FleetError:  # not listening yet: a client open fails at once
                return None

        client = wait_until(connect, READY_TIMEOUT_S, f"a client session to {endpoint}")
        old, self._client, self._client_endpoint = self._client, client, endpoint
        if old is not None:
            old.close()

    def _reattach(self) -> None:
        """A new client session on the same endpoint: the old one has seen no member for REATTACH_S."""
        endpoint = self._client_endpoint
        if endpoint is None:
            return
        log.warning("the client on %s has seen no member for %.0f s: opening a new session", endpoint, REATTACH_S)
        self.reattached += 1
        self._attach(endpoint)

    def _losing(self, agent_id: str) -> None:
        """`agent_id` is about to stop answering: move the client off it, if it is attached there."""
        a = self.agent(agent_id)
        if self._client is None or a.endpoint is None or a.endpoint != self._client_endpoint:
            return
        for b in self._agents.values():
            if b.endpoint and b.id != agent_id and b.id not in self._frozen and b.returncode is None:
                self._attach(b.endpoint)
                return

    def start_fleet(
        self, n: int, positions: Sequence[tuple[float, float]] | None = None, *, timeout_s: float = READY_TIMEOUT_S
    ) -> list[str]:
        """Start agents `uav0` ... `uav<n-1>` and wait until every one is a member and flying.

        Args:
            n: how many agents (0: none; with a router, the router alone is started).
            positions: their (x, y) start positions [m]; default `safe_spread(n)`.
            timeout_s: the deadline for all of them to be ready.

        Returns:
            Their ids.

        Raises:
            WaitTimeout: not all ready within `timeout_s`, or one of them exited first (with its log).
        """
        pos = list(positions) if positions is not None else safe_spread(n)
        if len(pos) != n:
            raise ValueError(f"{len(pos)} positions for {n} agents")
        ids = [f"uav{i}" for i in range(n)]
        for aid, (x, y) in zip(ids, pos, strict=True):
            self.start(aid, x, y, wait=False)
        if ids:
            self.wait_ready(ids, timeout_s)
        else:
            self._ensure_router()
        return ids

    def start(
        self,
        agent_id: str,
        x0_m: float = 0.0,
        y0_m: float = 0.0,
        args: Sequence[str] = (),
        *,
        env: Mapping[str, str] | None = None,
        wait: bool = True,
        timeout_s: float = READY_TIMEOUT_S,
    ) -> AgentProcess:
        """Start one more agent process (`args`: more `swarm agent` options); it becomes `agent(id)`.

        A peer agent listens on a free loopback port and connects to the fleet's first two agents
        (the first two become those seeds); with a router it is a client of the router. With `wait`,
        blocks until it is a member and flying (WaitTimeout, naming it, if not within `timeout_s`).
        """
        if self._procs.closed:
            raise RuntimeError(f"fleet {self.fleet_name} is closed")
        warm_numba_cache(self.tmp_dir / "warm-up.log")
        cmd = [sys.executable, "-m", "agents", "--id", agent_id, "--fleet", self.fleet_name]
        cmd += ["--x0", repr(float(x0_m)), "--y0", repr(float(y0_m)), "-v"]
        if self._config_path is not None:
            cmd += ["--config", str(self._config_path)]
        endpoint: str | None = None
        if self.router_endpoint:
            self._ensure_router()
            cmd += ["--mode", "client", "--connect", self.router_endpoint]
        else:
            endpoint = f"tcp/{SEED_HOST}:{free_port()}"
            cmd += ["--listen", endpoint]
            for s in self._seeds:
                cmd += ["--connect", s]
            old = self._agents.get(agent_id)
            if old is not None and old.returncode is not None and old.endpoint in self._seeds:
                self._seeds[self._seeds.index(old.endpoint)] = endpoint  # a seed restarted: where it listens now
            elif len(self._seeds) < 2:
                self._seeds.append(endpoint)
        cmd += [*self.agent_args, *args]
        log = self._procs.log_path(agent_id)
        proc = self._procs.spawn(agent_id, cmd, dict(env or {}), log)
        a = AgentProcess(agent_id, endpoint, proc, log, float(x0_m), float(y0_m), tuple(args), dict(env or {}))
        self._agents[agent_id] = a
        self._frozen.discard(agent_id)
        if wait:
            self.wait_ready([agent_id], timeout_s)
        return a

    def spawn(self, name: str, argv: Sequence[str], *, env: Mapping[str, str] | None = None) -> subprocess.Popen[bytes]:
        """Start any other process (a router, a tool) under this fleet's cleanup, logging to `<name>.log`.

        It gets its own process group and is stopped with the agents at teardown. A second process
        of the same name logs to `<name>-1.log`, and so on.
        """
        return self._procs.spawn(name, list(argv), dict(env or {}))

    def _ensure_router(self) -> None:
        if self._router is None and self.router_endpoint is not None:
            self._router = self._procs.start_router(self.router_endpoint, READY_TIMEOUT_S)

    def close(self) -> None:
        """Close the client, then stop every process (SIGTERM, one shared grace, SIGKILL). Idempotent."""
        self._procs.closed = True
        if self._client is not None:
            self._client.close()
            self._client = None
        self._procs.close()

    def running(self) -> list[int]:
        """Pids of this fleet's processes that have not exited (empty after `close`)."""
        return self._procs.running()

    # -- reading the fleet ---------------------------------------------------------------------
    def agent(self, agent_id: str) -> AgentProcess:
        """The latest process of `agent_id` (KeyError if it was never started)."""
        try:
            return self._agents[agent_id]
        except KeyError:
            raise KeyError(f"no agent {agent_id!r} in fleet {self.fleet_name} (agents: {self.ids})") from None

    def members(self, timeout_s: float = 0.5) -> list[str]:
        """Ids alive now (liveliness tokens), sorted."""
        return self.client.members(timeout_s=timeout_s)

    def states(self, timeout_s: float = 0.5) -> dict[str, StateMsg]:
        """The current state of every agent that answers, by id."""
        return self.client.states(timeout_s=timeout_s)

    def logs(self, agent_id: str | None = None) -> str:
        """The log of the latest process of `agent_id`; with None, every log of the fleet under headers."""
        if agent_id is not None:
            return self.agent(agent_id).log()
        return self._procs.logs()

    def log_tails(self, lines: int = LOG_TAIL_LINES) -> list[tuple[str, str]]:
        """(log file name, its last `lines` lines) for every process started, in start order."""
        return self._procs.log_tails(lines)

    def describe(self) -> str:
        """Members, the last states and any process that exited: what a timeout message shows."""
        lines = []
        if self._client is None and not self.endpoints:
            lines.append("no client: no agent or router started with start()")
        else:
            try:
                members, states = self.members(), self.states()
                lines.append(f"members: {members}")
                lines.append(f"last states ({len(states)}):" if states else "last states: none answered")
                lines += ["    " + state_line(s) for s in states.values()]
            except Exception as exc:  # a broken session: say so, the timeout is the real error
                lines.append(f"could not query the fleet: {exc!r}")
        if self.reattached:
            lines.append(f"client sessions re-opened after seeing no member for {REATTACH_S:.0f} s: {self.reattached}")
        return "\n".join(lines + self._procs.exited())

    # -- waiting -------------------------------------------------------------------------------
    def wait_until(
        self,
        predicate: Callable[[], T],
        timeout_s: float = 10.0,
        what: str = "the condition",
        *,
        period_s: float = 0.05,
    ) -> T:
        """Poll `predicate()` every `period_s` until truthy and return its answer.

        On timeout, WaitTimeout names `what` and shows the fleet's members, last states and exited
        processes (see `swarm.testing.wait_until`).
        """
        return wait_until(predicate, timeout_s, what, period_s=period_s, describe=self.describe)

    def wait_state(
        self, agent_id: str, predicate: Callable[[StateMsg], object], timeout_s: float = 10.0, what: str = ""
    ) -> StateMsg:
        """Poll `agent_id`'s state until `predicate(state)` is truthy and return that state.

        A poll the agent does not answer within `states()`'s timeout (a loaded host) is asked again, as
        a state that does not hold yet is; on timeout, WaitTimeout names `what` (default: the agent's
        state to hold) with the fleet's description, as `wait_until` does.
        """

        def holds() -> StateMsg | None:
            st = self.states().get(agent_id)
            return st if st is not None and predicate(st) else None

        return self.wait_until(holds, timeout_s, what or f"{agent_id}'s state to hold")

    def wait_members(self, ids: Iterable[str] | None = None, timeout_s: float = READY_TIMEOUT_S) -> list[str]:
        """Wait until every agent of `ids` (default: all) is a member (its token is up); returns the members."""
        want = set(self.ids if ids is None else ids)

        def joined() -> list[str] | None:
            m = self.members()
            return m if want <= set(m) else None

        return self.wait_until(joined, timeout_s, f"{sorted(want)} to be members")

    def wait_ready(self, ids: Iterable[str] | None = None, timeout_s: float = READY_TIMEOUT_S) -> dict[str, StateMsg]:
        """Wait until every agent of `ids` (default: all) is a member and flying; returns the states.

        Fails at once (WaitTimeout with its log) if one of their processes exits meanwhile.
        """
        want = set(self.ids if ids is None else ids)
        blind_since = time.monotonic()

        def ready() -> dict[str, StateMsg] | None:
            nonlocal blind_since
            for aid in sorted(want):
                a = self.agent(aid)
                if a.returncode is not None:
                    raise WaitTimeout(
                        f"{aid} (pid {a.pid}) exited with code {a.returncode} before it was ready;"
                        f" {a.log_path.name} ends:\n{log_tail(a.log_path)}"
                    )
            members = self.members()
            if members:
                blind_since = time.monotonic()
            elif time.monotonic() - blind_since > REATTACH_S:
                self._reattach()
                blind_since = time.monotonic()
            if not want <= set(members):
                return None
            st = self.states()
            return st if want <= set(st) and all(st[i].mode == "flying" for i in want) else None

        return self.wait_until(ready, timeout_s, f"{sorted(want)} to be members and flying")

    def wait_arrived(
        self, ids: Iterable[str] | None = None, tol_m: float = 0.15, timeout_s: float = 60.0
    ) -> dict[str, StateMsg]:
        """Wait until every agent of `ids` (default: all running ones) has arrived; returns the states.

        Arrived: it has a target, its horizontal distance to the target is within `tol_m` of its
        radius (the dd_ip circle it settles on), and it moves slower than `tol_m` per second.
        """
        want = set(self.ids if ids is None else ids)
        if ids is None:
            want = {a for a in want if self.agent(a).returncode is None}

        def arrived() -> dict[str, StateMsg] | None:
            st = self.states()
            if not want <= set(st):
                return None
            return st if all(arrival_error_m(st[a]) <= tol_m for a in want) else None

        return self.wait_until(arrived, timeout_s, f"{sorted(want)} to arrive within {tol_m:g} m")
