"""K independent agents in one OS process (`swarm launch --agents-per-process K`).

Each agent keeps everything an agent process has: its own liveliness token, subscriptions, planner
and vehicle. They share the interpreter, one wall-clock loop (a process wakes once per period
instead of K times) and one `CoreBatch`: each agent takes its inputs, then one compiled call ticks
them all (vehicles, modes, plans), then each publishes (`BatchStep`); the fleet-wide queries are
answered once the states are out. Behind routers without keys they also share one Zenoh session
(`shared_link`): the router then holds one session per host, not per agent, and a sample for the
host crosses the link once; the fleet-wide subscriptions and queryables (`host_inputs`) and the
liveliness reads (`host_members`) are then the host's too. With keys they share one session too
when the roster has a host identity that speaks for exactly them (`swarm launch --secure` makes one
per host process); otherwise each agent keeps a session of its own, since a session speaks with one
identity. Nothing of one agent's state is visible to another; they hear each other over Zenoh like
agents in different processes do.

    python -m agents.live.host SPEC.json

SPEC.json is what `swarm launch` writes: {"agents": [{"config": {AgentConfig fields}, "link":
{LinkOptions fields}}, ...]}.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
import time
from collections.abc import Collection
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.core import publication_due
from agents.live.footprint import lean_zenoh_runtime
from agents.live.host_inputs import HostInputs
from agents.live.host_members import HostMembers
from agents.live.host_states import HostStates
from agents.live.link import LinkOptions, open_runtime_session
from agents.live.loop import loop_pace, run_loop, stop_on_signals, tune_interpreter
from agents.live.receive import shared_state_parser
from agents.live.runtime import AgentRuntime
from agents.live.stats import RxTable
from agents.warmup import warm_up
from swarm.bus import Transport
from swarm.bus.zenoh_bus import ZenohTransport
from swarm.wire.messages import parse_state

log = logging.getLogger("swarm.agent")
OPEN_PATIENCE_S = 60.0  # how long a host keeps trying to reach a busy router before it gives up
# State publishers a host declares per wake-up at most. A formation can move most of a host's agents
# to another cell in the same period, and each move declared a publisher at once: 30 us of the loop's
# CPU on a quiet host, but in a host of 250 agents behind a router the cell changes of one wake-up took
# up to 120 ms of its CPU. The others put on the session meanwhile, under the same key (a few us more
# per put than a publisher's).
DECLARES_PER_TICK = 10
# State queryables a host moves to a new cell per wake-up at most. With 1,000 agents in 4 hosts of 250
# behind a router, a formation moved 60-210 of a host's agents to new cells in one wake-up, every few
# seconds while they flew in step: the queryables' moves (a declaration, then an undeclaration, about
# 0.2 ms of CPU together on that loaded host) took 10-45 ms of the wake-up, in every host at once: the
# wake-ups that came late in the flight were those. One over the bound stays on the cell it left until its turn,
# answering only the gets its new key matches (a get of every state); a get of its new cell misses it
# meanwhile, as a get of a cell misses an agent that has not joined yet. Its subscriptions (what it
# hears) never wait.
QUERYABLE_MOVES_PER_TICK = 20


class DeclareBudget:
    """At most `per_tick` declarations of one kind per wake-up (`AgentRuntime.may_declare`, `may_move_queryable`)."""

    def __init__(self, per_tick: int) -> None:
        """`per_tick` declarations for each wake-up."""
        self.per_tick = self.left = per_tick

    def renew(self) -> None:
        """A new wake-up: `per_tick` declarations again."""
        self.left = self.per_tick

    def take(self) -> bool:
        """Whether one more declaration fits in this wake-up (and count it)."""
        if self.left <= 0:
            return False
        self.left -= 1
        return True


def open_patiently(
    link: LinkOptions, stop: threading.Event, patience_s: float = OPEN_PATIENCE_S, weakened: Collection[str] = ()
) -> ZenohTransport:
    """A session for one agent of this host, tried again while a router is late or busy.

    A router taking hundreds of clients at once can let a handshake time out; a client then tries
    again (1, 2, 4, 5, 5 ... s apart) until `patience_s` has passed, instead of ending the whole
    host. A peer session, or a stop, fails at once. `weakened`: the agent's switched-off defences
    (`open_runtime_session`).
    """
    deadline, gap = time.monotonic() + patience_s, 1.0
    while True:
        try:
            return open_runtime_session(link, weakened=weakened)
        except RuntimeError as exc:
            if link.mode != "client" or stop.is_set() or time.monotonic() + gap > deadline:
                raise
            log.warning("%s; trying again in %.0f s", exc, gap)
            if stop.wait(gap):
                raise
            gap = min(2 * gap, 5.0)


def shared_link(links: list[LinkOptions]) -> bool:
    """Whether the agents of a host can share one session: several clients of the same routers.

    A peer listens on an endpoint of its own that others connect to, and a session speaks with one
    identity; clients that only connect, with one configuration, can share: without keys, or with
    keys as one host identity (the roster lets it speak for exactly these agents; an agent's own
    identity speaks for it alone).
    """
    if len(links) < 2 or any(ln.mode != "client" or ln.listen for ln in links):
        return False
    return len({(tuple(ln.connect or ()), ln.multicast, ln.zenoh_config, ln.lease_ms, ln.keys, ln.identity)
                for ln in links}) == 1  # fmt: skip


def run_agents(cfgs: list[AgentConfig], links: list[LinkOptions], stop: threading.Event) -> int:
    """Run the agents until `stop`; 1 if one of them could not start (its id was taken)."""
    if not cfgs or len(cfgs) != len(links):
        raise ValueError("run_agents needs one link per agent, and at least one agent")
    if len({c.control_rate_hz for c in cfgs}) != 1:
        raise ValueError("agents sharing a process share its loop: give them one control_rate_hz")
    warm_up(cfgs[0], host=len(cfgs) > 1)  # one cache load for the whole process
    tune_interpreter()
    parse = shared_state_parser() if len(cfgs) > 1 else parse_state
    batch = CoreBatch(cfgs, parallel=False) if len(cfgs) > 1 else None
    agents = [AgentRuntime(c, stop, ln, parse, batch, i) for i, (c, ln) in enumerate(zip(cfgs, links, strict=True))]
    with contextlib.ExitStack() as stack:
        try:
            shared = shared_link(links)
            if shared:
                one = stack.enter_context(open_patiently(links[0], stop, weakened=cfgs[0].inject_weaken))
                sessions = [one] * len(agents)
            else:
                sessions = [
                    stack.enter_context(open_patiently(a.link, stop, weakened=a.cfg.inject_weaken)) for a in agents
                ]
            # Each start waits on a few gets (late join); the agents of a host start side by side.
            t0 = time.monotonic()  # one clock for the agents of the batch
            host_states = host_states_for(agents, sessions[0], batch, t0) if shared and batch is not None else None
            if host_states is not None:
                stack.callback(host_states.close)  # after the agents close, before the session does
            host_members = host_inputs = None
            if shared and batch is not None:
                host_members = HostMembers(sessions[0], cfgs[0].fleet, cfgs[0].id, lambda: time.monotonic() - t0)
                stack.callback(host_members.close)
                host_inputs = HostInputs(sessions[0], cfgs[0].fleet, len(agents))
                stack.callback(host_inputs.close)
                for a in agents:
                    a.host_members, a.host_inputs = host_members, host_inputs
            with ThreadPoolExecutor(max_workers=min(16, len(agents))) as pool:
                ok = list(pool.map(lambda pair: pair[0].start(pair[1], shared, t0), zip(agents, sessions, strict=True)))
            if not all(ok):
                return 1
            how = "one Zenoh session" if shared else "a Zenoh session each"
            log.info("%d agents in this process, %s: %s", len(agents), how, ", ".join(c.id for c in cfgs))
            if host_members is not None:
                host_members.joined(time.monotonic() - t0)
            if host_inputs is not None:
                host_inputs.open_queryables()  # the fleet-wide queries: answered from the first tick on
            step_all = None if batch is None else BatchStep(batch, agents, host_states, host_members, host_inputs)
            spare = None if step_all is None else step_all.spare
            run_loop(stop, agents[0].core.control_dt_s, agents, loop_pace(cfgs[0]), step_all, spare)
        finally:
            for a in agents:  # started or not: close() undeclares what exists
                a.close()  # before the sessions close (the ExitStack closes them in reverse order)
    for a in agents:
        a.log_summary()
    return 0


def host_states_for(agents: list[AgentRuntime], t: Transport, batch: CoreBatch, t0: float) -> HostStates | None:
    """The host's state subscriptions for its agents that share session `t`, but those that emulate a bad network.

    Samples wait for the tick when every such agent takes its states by tick (else a callback decodes
    each as it comes). None when no agent takes part.
    """
    mine = [a for a in agents if not a.impaired]
    if not mine:
        return None
    by_tick = all(a.cfg.state_delivery == "tick" for a in mine)
    rx = RxTable(len(batch.ids))  # their receive counters, counted for all at each tick
    for a in mine:
        a.use_rx(rx.view(a.core.row))
    hs = HostStates(t, mine[0].cfg.fleet, batch, rx, lambda: time.monotonic() - t0, by_tick)
    for a in mine:
        a.host_states = hs
    return hs


class BatchStep:
    """One wake-up of a host's agents: each takes its inputs, one tick of their batch, each publishes."""

    def __init__(
        self,
        batch: CoreBatch,
        agents: list[AgentRuntime],
        host_states: HostStates | None = None,
        host_members: HostMembers | None = None,
        host_inputs: HostInputs | None = None,
    ) -> None:
        """The agents, rows 0..K-1 of `batch` in that order; their states are taken at the tick from now on.

        `host_states`: the state subscriptions the host holds for (most of) them, taken before each
        tick; `host_members`: the liveliness subscription and re-reads it holds for all of them;
        `host_inputs`: its fleet-wide subscriptions and queryables, taken before each tick and
        answered after its states are out (`spare`).
        """
        self.batch, self.agents, self.host_states, self.host_members = batch, agents, host_states, host_members
        self.host_inputs = host_inputs
        batch.deferring = True
        batch.heard.spare_time = True  # folded by `spare`, between the loop's periods
        self.declares = DeclareBudget(DECLARES_PER_TICK)
        self.moves = DeclareBudget(QUERYABLE_MOVES_PER_TICK)
        self._cell_m = np.array([[a.cfg.cell_m] for a in agents])  # (K, 1): each agent's cell side [m]
        self._now = 0.0  # the agents' time at the last wake-up
        for a in agents:
            a.may_declare = self.declares.take
            a.may_move_queryable = self.moves.take
            a.stats_later = True  # answered by `spare`

    def spare(self) -> None:
        """Between two wake-ups: the queries of this one, then the memories' fold when due (`agents.heard`).

        A query to every agent (`Fleet.stats()` on each agent's stats key, a joiner's read of the
        obstacles on the fleet-wide keys) has each of the host's agents make a reply, 20-50 ms for
        250 brief stats replies: answered once the wake-up's states are out, that time no longer
        delays them (the replies still say what the agents knew after its tick).
        """
        for a in self.agents:
            a.answer_later(self._now)
        hi = self.host_inputs
        if hi is not None:
            hi.answer(self.agents, self._now)
        if self.batch.heard.fold_due():
            self.batch.heard.fold()

    def _cells(self) -> list[tuple[int, int] | None]:
        """Each agent's key cell after the tick (`AgentCore.cell`), all at once; None where a position is not finite."""
        xy = self.batch.fs[: len(self.agents), tk.F_POS : tk.F_POS + 2]
        c = np.floor(xy / self._cell_m)  # math.floor(x / cell_m) of each, as AgentCore.cell
        ok = np.isfinite(c).all(axis=1).tolist()
        return [(x, y) if k else None for (x, y), k in zip(c.astype(np.int64, copy=False).tolist(), ok, strict=True)]

    def _members(self) -> list[tuple[str, set[str]]]:
        return [(a.cfg.id, self.batch.member_set(a.core.row)) for a in self.agents]

    def __call__(self, periods: int) -> None:
        """`periods` control periods for every agent (`AgentRuntime.step`, with the tick done once)."""
        now = 0.0
        self.declares.renew()
        self.moves.renew()
        hm = self.host_members
        if hm is not None:  # this tick's liveliness events, and what a re-read found, before the agents' inputs
            missed = hm.pump(hm.now(), self._members)
            for a in self.agents:
                if a.cfg.id in missed:
                    a.host_missed = missed[a.cfg.id]
        hi = self.host_inputs
        if hi is not None:  # this tick's fleet-wide samples and queries, for every agent
            hi.pump()
        # Most wake-ups bring the host no liveliness event, fleet-wide sample nor command: its agents
        # then skip their six views of them (a few microseconds each, a twentieth of a quiet tick).
        quiet = hm is not None and hi is not None and not hm.events and not any(hi.samples.values())
        own = hi.own if hi is not None else {}
        for a in self.agents:
            a.inputs_quiet = quiet and a.cfg.id not in own
            now = a.prepare(periods)
        hs = self.host_states
        if hs is not None:
            hs.set_by_tick(hs.configured_tick or self.agents[0].core.loop.pace > 1)  # a paced loop takes by tick
            hs.take()  # every state the host heard for them, in one compiled call
        self.batch.take_deferred()  # the neighbours' states its other agents heard, in one compiled call
        self.batch.tick(now, periods)  # one compiled call for the vehicles, the modes and the plans
        wall = time.time()  # one send time for the states of this wake-up
        kin = self.batch.wire_kinematics_array()  # every state's kinematics on the wire's grids, in one go
        due = [publication_due(a.ticks, a.ticks + periods, a.cfg) for a in self.agents]  # by row
        packed = self.batch.state_payloads([i for i, d in enumerate(due) if d], wall, kin)  # in one compiled call
        cells = self._cells()
        for a, d, cell in zip(self.agents, due, cells, strict=True):
            row = a.core.row
            got = packed.get(row)  # one packed on its own (rare) takes its row of `kin`
            a.finish(periods, now, wall, kin[row].tolist() if got is None and d else None, got, due=d, cell=cell)
        self._now = now  # the fleet-wide queries are answered at this time, by `spare`
        if hs is not None:  # the host's own states reach its agents from its arrays, not back through Zenoh
            hs.published([(a.core.row, *out) for a in self.agents if (out := a.outbox) is not None], wall)


def load_spec(path: str | Path) -> tuple[list[AgentConfig], list[LinkOptions]]:
    """Read a host spec (what `swarm launch` writes): one AgentConfig and one LinkOptions per agent."""
    data = json.loads(Path(path).read_text())
    entries = data["agents"]
    return [AgentConfig.model_validate(e["config"]) for e in entries], [LinkOptions(**e["link"]) for e in entries]


def main(argv: list[str] | None = None) -> int:
    """`python -m agents.live.host SPEC.json`: run the spec's agents in this process until SIGINT / SIGTERM."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m agents.live.host SPEC.json", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    sys.modules.setdefault("scipy", None)  # type: ignore[arg-type]  # as `swarm agent` (RSS)
    lean_zenoh_runtime()
    try:
        cfgs, links = load_spec(args[0])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"agents.live.host: bad spec {args[0]}: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        return run_agents(cfgs, links, stop)
    except ValueError as exc:  # what the keys hold (or the spec asks) will not change by trying again
        print(f"agents.live.host: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
