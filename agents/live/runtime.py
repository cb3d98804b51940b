"""One agent in real time on the fleet's bus: the I/O shell around `AgentCore`.

The shell speaks to the bus through the transport seam (`swarm.bus.Transport`): Zenoh in an agent
process (`swarm.bus.zenoh_bus`), the in-memory bus in unit tests (`swarm.bus.memory_bus`).

* One callback subscription per followed cell, for states: it validates a sample and stores it in
  the neighbour table (which has its own lock; nothing holds a lock across the loop's tick), so a
  neighbour's state reaches the planner's view as fast as the bus delivers it. Every other input
  (commands, obstacles, liveliness, queries) arrives in an inbox drained once per tick: a slow loop
  never blocks the bus's receive path, and a callback never runs long.
* The session is opened in a `with` block and every entity is undeclared before it closes, so
  SIGINT, SIGTERM or an unhandled error withdraws the liveliness token and ends the process.
* States are put with DROP (never stall the loop); commands are only received here.

Membership re-reads (`agents.live.membership`), the stats reply (`agents.live.stats`), a joiner's handover and
the answers to queries (`agents.handover`) and the wall-clock loop (`agents.live.loop`) live in their own
modules.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from agents.batch import CoreBatch
from agents.compiled import start_pending_build
from agents.config import AgentConfig
from agents.core import AgentCore, publication_due
from agents.handover import Reply, answer, fetch_before_join
from agents.impair import ImpairedInbox, parse_impairment
from agents.live.host_inputs import QUERYABLES, SUBSCRIPTIONS, HostInputs
from agents.live.host_members import HostMembers
from agents.live.host_states import HostStates, cells_around
from agents.live.link import LinkOptions, open_runtime_session
from agents.live.loop import loop_pace, run_loop, stop_on_signals, tune_interpreter
from agents.live.membership import Reconciler
from agents.live.receive import StateParser, StateReceiver, shared_state_parser
from agents.live.stats import RxCounters, RxView, SortedOnce, pack_stats, stats_fields
from agents.ratelog import RateLimitedLog, TokenBucket
from agents.vehicles import make_vehicle
from agents.warmup import warm_up
from swarm.bus import Entity, Inbox, PendingGet, Publisher, QoS, Query, Sample, Transport
from swarm.wire import keys
from swarm.wire.messages import STATE_ENCODING, VEHICLE_ENCODING, HealthMsg, StatsMsg, encode, parse_state

__all__ = ["AgentRuntime", "LinkOptions", "StateParser", "open_runtime_session", "run_agent", "shared_state_parser"]

log = logging.getLogger("swarm.agent")

_RING = 1024  # per input inbox; the newest are kept if the loop falls behind
HEALTH_LOG_S = 5.0  # an unhealthy agent warns at most this often
QUERY_LOG_S = 5.0  # queries refused by their rate bound are logged at most this often
VEHICLE_PERIOD_S = 0.2  # a MAVLink vehicle's telemetry is put at 5 Hz (docs/contract.md, "Vehicle telemetry")
# State publishers kept for the cells an agent left last: one that hovers on a cell's border goes back
# and forth between two keys, and declaring a publisher costs about 20 puts (70-140 us behind a router).
KEEP_PUBLISHERS = 3


@dataclass
class _Inputs:
    """What `start` declares besides the state key and the state subscriptions."""

    cmds_fleet: Inbox[Sample]
    cmds_own: Inbox[Sample]
    obstacles: Inbox[Sample]
    members: Inbox[Sample]
    stats_qbl: Inbox[Query]
    answer_qbl: Inbox[Query]
    token: Entity
    fence: Inbox[Sample]
    operators: Inbox[Sample]
    fleet_qbls: list[tuple[str, Inbox[Query]]]  # the fleet-wide queries' (none: the host answers them)

    def __post_init__(self) -> None:
        fleet = dict(self.fleet_qbls)  # answered in this order, an agent's own and the fleet-wide ones
        order = [("obstacle", None), ("stats", self.stats_qbl), ("mission", None), ("mission_answer", self.answer_qbl),
                 ("fleet_cmd", None), ("fence", None)]  # fmt: skip
        self.qbls = [(kind, qbl if qbl is not None else fleet[kind]) for kind, qbl in order
                     if qbl is not None or kind in fleet]

    def entities(self) -> list[Entity]:
        return [
            self.token,
            self.cmds_fleet,
            self.cmds_own,
            self.obstacles,
            self.members,
            self.stats_qbl,
            self.answer_qbl,
            self.fence,
            self.operators,
            *(qbl for _k, qbl in self.fleet_qbls),
        ]


class AgentRuntime:
    """Runs `AgentCore` at `control_rate_hz` against the wall clock, with the bus's I/O each tick."""

    def __init__(
        self,
        cfg: AgentConfig,
        stop: threading.Event,
        link: LinkOptions,
        parse: StateParser = parse_state,
        batch: CoreBatch | None = None,
        row: int = 0,
    ) -> None:
        """Build the agent; nothing is declared until `start`.

        Args:
            cfg: the agent's configuration.
            stop: set to end `run` (signals set it).
            link: how `run` opens its Zenoh session.
            parse: the state decoder (`shared_state_parser()` for the agents of one process).
            batch: the batch of the host's agents (`agents.live.host`), whose tick the host runs for
                all of them; None: a batch of its own.
            row: the agent's row in `batch`.
        """
        self.cfg = cfg
        self.stop = stop
        self.link = link
        self.parse = parse
        if batch is None:  # its own vehicle: a MAVLink one is connected here (RuntimeError without telemetry)
            self.core = AgentCore(cfg, make_vehicle(cfg))
        else:
            self.core = AgentCore(cfg, batch.vehicles[row], batch=batch, row=row)
        imp = parse_impairment(cfg.impair)
        self._impaired = ImpairedInbox(imp, cfg.id) if imp.active else None
        self.core.set_impaired(imp.active)
        self._health_log = RateLimitedLog(log, HEALTH_LOG_S)
        # Stats and mission replies cost the loop's time (a full stats reply is tens of kB), and a
        # query does not say who asks (zenoh's source_info is the querier's to set, or to forge), so
        # each kind has one bound for all askers (docs/contract.md, "Limits").
        missions = TokenBucket(cfg.mission_replies_per_s)  # one bound for both forms of the mission query
        self._query_buckets = {
            "stats": TokenBucket(cfg.stats_replies_per_s),
            "mission": missions,
            "mission_answer": missions,
        }
        self.queries_refused = 0
        self._query_log = RateLimitedLog(log, QUERY_LOG_S)
        self._vehicle_log = RateLimitedLog(log, HEALTH_LOG_S)
        self._state_qos = QoS(block=False, priority="data_high", express=cfg.state_express)
        self._bus: Transport | None = None
        self.shared_session = False  # the session carries other local agents' states too (`start`)
        self._io: _Inputs | None = None
        # The state callback shares with the loop only the neighbour table (its own lock), the
        # rejection count (the core's lock) and these receive counters (their own lock).
        self.rx: RxCounters | RxView = RxCounters()
        self._members_sorted = SortedOnce()  # its members as its full stats replies list them
        self._answers: list[tuple[Query, list[Reply]]] = []  # made by `step`, sent by `flush`
        self._stats_replies: dict[bool, list[Reply]] = {}
        self.stats_later = False  # a host's agent: stats queries are answered by `answer_later`, between wake-ups
        self._later: list[Query] = []  # the stats queries `answer_later` answers
        self._queries: list[tuple[str, Query]] = []  # taken by `prepare`, answered by `finish`
        self._last_payload: bytes | None = None  # the newest state put (answers `get` on our key)
        self._outbox: bytes | None = None  # made by `step`, put by `flush`
        self._t0 = time.monotonic()
        self._pub: Publisher | None = None
        self._left_pubs: dict[tuple[int, int], Publisher] = {}  # by cell, the oldest first (`_declare_state_key`)
        # A host's bound on the publishers its agents declare per wake-up (None: no bound): one over it
        # puts its states on the session, under the same key, until a later wake-up declares its publisher.
        self.may_declare: Callable[[], bool] | None = None
        # Its bound on the queryables moved to a new cell per wake-up (None: no bound): one over it stays
        # on the cell it left, answering only the gets its new key matches, until a later wake-up moves it.
        self.may_move_queryable: Callable[[], bool] | None = None
        self._vehicle_pub: Publisher | None = None  # a MAVLink vehicle's telemetry (`telemetry_msg`)
        self._vehicle_out: bytes | None = None
        self._vehicle_at = -float("inf")
        self._state_qbl: Inbox[Query] | None = None
        self._qbl_cell: tuple[int, int] | None = None  # the cell of `_state_qbl` (lags `_cell` over a bound)
        self._cell: tuple[int, int] | None = None
        self._key = ""
        self._state_subs: dict[tuple[int, int] | None, Inbox[Sample]] = {}  # by cell (None: the whole fleet)
        # A host's agents sharing a session hear states through the host's subscriptions (set before `start`).
        self.host_states: HostStates | None = None
        # ... and the fleet's members through the host's liveliness subscription and re-reads,
        self.host_members: HostMembers | None = None
        # ... and the fleet-wide commands, obstacles, fence and queries through the host's own.
        self.host_inputs: HostInputs | None = None
        self.host_missed: list[str] = []  # the members the host's last re-read found this agent lacked
        # Set by a host's wake-up: none of the host's subscriptions brought this agent anything this
        # time (no liveliness event, fleet-wide sample or command of its own), so `prepare` skips them.
        self.inputs_quiet = False
        # Test tools (AgentConfig.inject_*): an unhandled error must end the process and withdraw its
        # token; a step that costs more than its period makes a host that cannot keep up.
        self._fault_at = cfg.inject_fault_after_s
        self._busy = cfg.inject_busy  # (seconds of CPU per step, until when)
        self._receive = StateReceiver(self.core, cfg.fleet, parse, self.rx, self._impaired, self._now)
        self.membership = Reconciler(random.Random(cfg.id))
        self._alive_get: PendingGet | None = None  # the membership re-read in flight
        self.ticks = 0

    def use_rx(self, rx: RxView) -> None:
        """Count what this agent receives in `rx` (its row of its host's `RxTable`), before it starts."""
        if self.rx.states:
            raise RuntimeError("use_rx after samples were counted")
        self.rx = self._receive.rx = rx

    @property
    def impaired(self) -> bool:
        """Whether the agent emulates a bad network (`AgentConfig.impair`): its states are delayed one by one."""
        return self._impaired is not None

    @property
    def reconciled(self) -> int:
        """Members found by re-reads that the liveliness subscriber had missed."""
        return self.membership.found

    # -- entities ------------------------------------------------------------------------------
    def _follow_cells(self, t: Transport, cell: tuple[int, int]) -> None:
        """Subscribe to the states of the 3 x 3 cells around `cell` (new cells first, then drop the old).

        With cell_m >= range_m every neighbour within range is in one of them, so the inbound rate
        follows the local density, not the fleet's size (docs/contract.md, "Keys").
        """
        if self.host_states is not None:
            self.host_states.follow(self.core.row, cell)
            return
        wanted = cells_around(cell)
        for c in wanted - self._state_subs.keys():
            self._state_subs[c] = self._subscribe_states(t, self._state_selector(c))
        for c in [c for c in self._state_subs if c not in wanted]:
            self._state_subs.pop(c).undeclare()

    @property
    def _by_tick(self) -> bool:
        """States are drained once per tick: configured so, or while the loop is paced (`paced`)."""
        return self.cfg.state_delivery == "tick" or self.core.loop.pace > 1

    def _subscribe_states(self, t: Transport, selector: str) -> Inbox[Sample]:
        # Other sessions' publications only: our own would come back once a tick, to be decoded and dropped.
        # A session shared with the other agents of a host (`shared_session`) carries theirs too.
        on_state = None if self._by_tick else self._on_state
        return t.subscribe(selector, on_state, capacity=_RING, remote_only=not self.shared_session)

    def _state_selector(self, cell: tuple[int, int] | None) -> str:
        fleet = self.cfg.fleet
        return keys.state_selector(fleet) if cell is None else keys.state_cell_selector(fleet, cell)

    def paced(self, pace: int) -> None:
        """The loop now steps `pace` control periods per wake-up (agents.live.loop.Pace).

        While paced (above 1), neighbour states are drained once per tick instead of waking a callback
        thread per sample. Its own states stay express as configured (`state_express`): batching
        them saved no CPU that a paced loop needs, and cost their receivers up to a batch's wait.
        Back at 1, the configuration holds again. The subscriptions and the publisher are declared
        anew (new first, then the old go).
        """
        was_tick, was_express = self._by_tick, self._state_qos.express
        self.core.set_pace(pace)
        express = self.cfg.state_express
        t = self._bus
        if t is None:
            return
        if self._by_tick != was_tick:
            for c, old in list(self._state_subs.items()):
                self._state_subs[c] = self._subscribe_states(t, self._state_selector(c))
                if was_tick:  # what the old inbox still holds is not lost
                    for smp in old.drain():
                        self._on_state(smp)
                old.undeclare()
        if express != was_express:
            self._state_qos = QoS(block=False, priority="data_high", express=express)
            if self._pub is not None:  # the queryable on the same key stays: no query is dropped
                old_pub, self._pub = self._pub, t.publisher(self._key, STATE_ENCODING, self._state_qos)
                old_pub.undeclare()
            self._drop_left_pubs(0)  # of the old QoS

    def _declare_state_key(self, t: Transport, cell: tuple[int, int]) -> None:
        """Publisher and queryable on the state key of `cell` (new ones first, then the old go).

        The publishers of the last cells left (KEEP_PUBLISHERS) stay declared, unused, for a return.
        The queryable is the current cell's: a get on a cell finds the agents in it. Over a host's
        bounds (`may_declare`, `may_move_queryable`) either waits for a later wake-up (`finish`): the
        states go out under the new key meanwhile, by session puts (`flush`), and the queryable left on
        the old cell answers only the gets its new key matches (a get of every state, not one of the
        old cell).
        """
        key = keys.state_key(self.cfg.fleet, self.cfg.id, cell)
        pub = self._left_pubs.pop(cell, None)
        if pub is None and (self.may_declare is None or self.may_declare()):
            pub = t.publisher(key, STATE_ENCODING, self._state_qos)
        if self._qbl_cell != cell and (
            self._state_qbl is None or self.may_move_queryable is None or self.may_move_queryable()
        ):  # (back in the cell its queryable waited on: nothing to move)
            self._move_queryable(t, key, cell)
        if self._pub is not None and self._cell is not None:
            self._left_pubs[self._cell] = self._pub
        self._drop_left_pubs(KEEP_PUBLISHERS)
        self._pub, self._cell, self._key = pub, cell, key

    def _move_queryable(self, t: Transport, key: str, cell: tuple[int, int]) -> None:
        """The state queryable on `key` (of `cell`): the new one first, then the old goes."""
        qbl = t.queryable(key, 64)
        if self._state_qbl is not None:
            self._state_qbl.undeclare()
        self._state_qbl, self._qbl_cell = qbl, cell

    def _drop_left_pubs(self, keep: int) -> None:
        """Undeclare the publishers of cells left, the oldest first, until `keep` remain."""
        while len(self._left_pubs) > keep:
            self._left_pubs.pop(next(iter(self._left_pubs))).undeclare()

    def run(self) -> int:
        """Warm up, open a Zenoh session, join and fly until `stop`; the process exit code."""
        try:
            warm_up(self.cfg)  # before the agent announces itself: a member that answers is ready to fly
            start_pending_build()  # the compiled kernels for the next start, if the cache lacks them
            tune_interpreter()
            if self.stop.is_set():  # stopped while warming up: never join
                return 0
            weak = self.cfg.inject_weaken
            with open_runtime_session(self.link, self.cfg.weakened("max_message_size"), weakened=weak) as t:
                try:
                    if not self.start(t):
                        return 1
                    run_loop(self.stop, self.core.control_dt_s, [self], loop_pace(self.cfg))
                finally:
                    self.close()
        finally:
            self.core.vehicle.close()  # a vehicle behind an autopilot is left holding, its link closed
        self.log_summary()
        return 0

    def start(self, t: Transport, shared_session: bool = False, t0: float | None = None) -> bool:
        """Declare everything, fetch what a late joiner needs, then announce the agent; False if its id is taken.

        `shared_session`: the other agents of this process publish on `t` too (`agents.live.host`).
        `t0`: the monotonic instant its clock counts from (the agents of one batch share one).
        """
        cfg, core, fleet = self.cfg, self.core, self.cfg.fleet
        self._bus = t
        self.shared_session = shared_session
        if t.liveliness_get(keys.alive_key(fleet, cfg.id), timeout_s=0.5).wait():
            log.error("agent id %r is already alive in fleet %r: pick another --id", cfg.id, fleet)
            return False
        self._t0 = time.monotonic() if t0 is None else t0
        if cfg.state_filter == "all":  # one subscription on every state of the fleet (for comparison)
            if self.host_states is not None:
                self.host_states.follow(core.row, None)
            else:
                self._state_subs[None] = self._subscribe_states(t, self._state_selector(None))
        else:
            self._follow_cells(t, core.cell())
        hi = self.host_inputs  # the fleet-wide subscriptions: the host's, or the agent's own, of the same table
        cmds_fleet, obstacles, fence, operators = (
            hi.view(name) if hi is not None else t.subscribe(sel(fleet), capacity=ring)
            for name, sel, ring in SUBSCRIPTIONS
        )
        if hi is not None:  # the host's one subscription on every agent's commands
            cmds_own = hi.own_view(cfg.id)
        else:
            cmds_own = t.subscribe(keys.agent_cmd_selector(fleet, cfg.id), capacity=64)
        if self.host_members is not None:
            members = self.host_members.view()
        else:
            members = t.liveliness_subscribe(keys.alive_selector(fleet), capacity=_RING, history=True)
        self._late_join(t)  # before our own queryables exist: a get would wait for them to time out
        stats_qbl = t.queryable(keys.stats_key(fleet, cfg.id), 16)
        answer_qbl = t.queryable(keys.mission_answer_queryable(fleet, cfg.id), 64)
        fleet_qbls = [] if hi is not None else [(kind, t.queryable(sel(fleet), ring)) for kind, sel, ring in QUERYABLES]
        self._declare_state_key(t, core.cell())
        if hasattr(core.vehicle, "telemetry_msg"):
            qos = QoS(block=False, priority="data_high")
            self._vehicle_pub = t.publisher(keys.vehicle_key(fleet, cfg.id), VEHICLE_ENCODING, qos)
        token = t.liveliness_token(keys.alive_key(fleet, cfg.id))
        self._io = _Inputs(cmds_fleet, cmds_own, obstacles, members, stats_qbl, answer_qbl, token, fence, operators,
                           fleet_qbls)  # fmt: skip
        ln = self.link
        peer = f"listening on {', '.join(ln.listen) if ln.listen else 'the local seed range'}"
        where = f"client of {', '.join(ln.connect or [])}" if ln.mode == "client" else peer
        log.info("%s: fleet %r, %s, first plan pending", cfg.id, fleet, where)
        self.membership.joined(self._now())
        return True

    def step(self, periods: int) -> None:
        """One control period (or `periods` of them, to catch up): inputs, the core's tick, publication, answers."""
        now = self.prepare(periods)
        self.core.tick(now, periods)
        self.finish(periods, now)

    def prepare(self, periods: int) -> float:
        """What comes before the tick: the inputs taken and applied; returns the agent's time now."""
        t, io, core = self._bus, self._io, self.core
        assert t is not None and io is not None and self._state_qbl is not None, "step before start"
        if self._state_subs and self._by_tick:
            for sub in self._state_subs.values():
                for smp in sub.drain():
                    self._on_state(smp)
        inbox = [] if self.inputs_quiet else self._collect(io)
        got = self._state_qbl.drain()
        queries = [("state", q) for q in got] if got else []
        for kind, qbl in io.qbls:  # mostly empty: no list is made for an empty one
            got = qbl.drain()
            if got:
                queries += [(kind, q) for q in got]
        now = self._now()
        if self._fault_at is not None and now > self._fault_at:
            raise RuntimeError("injected fault (inject_fault_after_s)")
        if self._busy is not None and now < self._busy[1]:
            spin_until = time.perf_counter() + self._busy[0]
            while time.perf_counter() < spin_until:
                pass
        # No lock is held across the tick: a state callback meanwhile waits only for the neighbour
        # table's own lock (microseconds), not for the vehicle step and the plan.
        if inbox:
            self._apply(inbox, now)
        fixes = self._reconcile(t, now)
        if fixes:  # after the inbox: its joins and departures are known
            self._apply(fixes, now)
        if self._impaired is not None:
            for msg in self._impaired.due(now):
                core.accept_state(msg, now, time.time() - msg.t_s)
        self._queries = queries
        return now

    def finish(
        self,
        periods: int,
        now: float,
        wall_s: float | None = None,
        kin: list[float] | None = None,
        packed: tuple[bytes, bool] | None = None,
        *,
        due: bool | None = None,
        cell: tuple[int, int] | None = None,
    ) -> None:
        """What comes after the tick (at the agent's time `now`): health, the answers and the state to put.

        `wall_s`: the wall clock its state says it was sent at (a host gives one for all its agents);
        `kin`: its row of the batch's `wire_kinematics()` after this tick (a host rounds all at once);
        `packed`: its state already packed for this tick, and whether its health is ok (a host packs
        most of its agents' states at once, `CoreBatch.state_payloads`); `due`: whether a state is due
        (`publication_due` of this step) and `cell`: its key cell (`AgentCore.cell`), when a host has
        worked them out for all its agents at once.
        """
        t, cfg, core, queries = self._bus, self.cfg, self.core, self._queries
        assert t is not None
        b, row = core.batch, core.row
        health = b.health_wire(row) if packed is None else None  # the fields the state carries, without a model
        ok = HealthMsg.wire_ok(health) if health is not None else packed is not None and packed[1]
        if not ok and core.flight.mode == "flying" and self._health_log.due(now):
            summary = HealthMsg.model_construct(**(health if health is not None else b.health_wire(row))).summary()
            self._health_log.emit(now, "%s: health: %s", cfg.id, summary)
        self.ticks += periods
        # Answered on the key the queries came in on: before a cell change moves our state key.
        if queries:
            self._stats_replies = {}  # this step's stats replies, by `brief`
            if self.stats_later:
                self._later += [q for kind, q in queries if kind == "stats"]
                queries = [(kind, q) for kind, q in queries if kind != "stats"]
            self._answers = [(q, self._answer(kind, q) if self._may_answer(kind, now) else []) for kind, q in queries]
            self._queries = []
        if publication_due(self.ticks - periods, self.ticks, cfg) if due is None else due:
            cell = core.cell() if cell is None else cell
            if packed is not None:
                payload = packed[0]
            else:  # encode(state(...))
                fields = health if health is not None else b.health_wire(row)
                payload = b.state_payload(row, time.time() if wall_s is None else wall_s, fields, kin)
            if cell != self._cell:
                self._declare_state_key(t, cell)
                if cfg.state_filter == "cells":
                    self._follow_cells(t, cell)
            else:  # a publisher or a queryable that waited for its turn over a host's bound
                if self._pub is None and self.may_declare is not None and self.may_declare():
                    self._pub = t.publisher(self._key, STATE_ENCODING, self._state_qos)
                if self._qbl_cell != cell and self.may_move_queryable is not None and self.may_move_queryable():
                    self._move_queryable(t, self._key, cell)
            self._last_payload = self._outbox = payload
        if self._vehicle_pub is not None and now - self._vehicle_at >= VEHICLE_PERIOD_S:
            self._vehicle_at = now
            try:
                self._vehicle_out = encode(core.vehicle.telemetry_msg(cfg.id, time.time()))  # type: ignore[attr-defined]
            except ValueError as exc:  # pydantic's: a value the autopilot reported that the message cannot carry
                self._vehicle_log.warn(now, "%s: vehicle telemetry not put: %s", cfg.id, str(exc).splitlines()[0])

    @property
    def outbox(self) -> tuple[bytes, tuple[int, int]] | None:
        """The state `finish` made for `flush` to put, with the cell it goes under; None if none."""
        return None if self._outbox is None or self._cell is None else (self._outbox, self._cell)

    def flush(self) -> None:
        """Put the state `step` made, then answer the queries it took.

        The loop calls this for every agent of the process after stepping them all: the puts go out
        in one burst, so the bus's threads (ours and the router's) wake once for all of them instead
        of once per agent, and batch what shares a link.
        """
        if self._outbox is not None:
            if self._pub is not None:
                self._pub.put(self._outbox)
                self._outbox = None
            elif self._bus is not None and self._state_qbl is not None:  # its key's publisher waits its turn
                self._bus.put(self._key, self._outbox, STATE_ENCODING, self._state_qos)
                self._outbox = None
        if self._vehicle_out is not None and self._vehicle_pub is not None:
            self._vehicle_pub.put(self._vehicle_out)
            self._vehicle_out = None
        answers = self._answers
        if not answers:
            return
        self._answers = []
        self._send(answers)

    def answer_later(self, now: float) -> None:
        """Make and send the replies to the stats queries `finish` left for later (`stats_later`).

        A host calls it once its wake-up's states are out: a `Fleet.stats()` has every agent of the
        host make a reply (a brief one 25-50 us, a full one 0.1-0.7 ms, benchmarks/bench_stats.py),
        which made inside the wake-up held back the states of all of them. The replies say what the
        agent knew after that wake-up's tick, as `finish`'s would.
        """
        if not self._later:
            return
        queries, self._later = self._later, []
        self._stats_replies = {}
        self._send([(q, self._answer("stats", q) if self._may_answer("stats", now) else []) for q in queries])

    def _send(self, answers: list[tuple[Query, list[Reply]]]) -> None:
        for q, replies in answers:
            try:
                for key, data, enc in replies:
                    q.reply(key, data, enc)
            except ValueError as exc:  # one refused reply must not end the agent (or its process's others)
                self.core.reject(self._now(), q.key, str(exc))
            finally:
                q.finish()

    def _reconcile(self, t: Transport, now: float) -> list[tuple[str, str, bytes | None]]:
        """Membership re-read from liveliness (`agents.live.membership`): the joins the subscriber missed."""
        fixes: list[tuple[str, str, bytes | None]] = []
        m = self.membership
        if self.host_members is not None:  # the host re-reads for all its agents
            missed = self.host_missed
            if not missed:
                return fixes
            self.host_missed = []
            m.found += len(missed)
            return [("joined", keys.alive_key(self.cfg.fleet, a), None) for a in missed]
        if self._alive_get is not None:
            replies, done = self._alive_get.poll()
            m.heard(keys.last_chunk(r.key) for r in replies)
            if done:
                self._alive_get = None
                missed = m.finish(now, self.core.picture.members, self.cfg.id)
                fixes += [("joined", keys.alive_key(self.cfg.fleet, a), None) for a in missed]
                if missed:
                    log.info(
                        "%s: reconciliation found %d member(s) the subscriber had missed", self.cfg.id, len(missed)
                    )
        if m.due(now):
            m.started()
            try:  # the replies queue up in the bus; the next ticks take them (no thread, no callback)
                self._alive_get = t.liveliness_get(keys.alive_selector(self.cfg.fleet), timeout_s=1.0)
            except Exception as exc:  # a failed get must not end the agent; the subscriber still runs
                log.warning("%s: liveliness reconciliation failed: %s", self.cfg.id, exc)
                m.failed(now)
        return fixes

    def close(self) -> None:
        """Undeclare every entity (before the session closes, so that nothing is left dangling)."""
        io = self._io.entities() if self._io is not None else []
        for e in [*self._state_subs.values(), *io, self._pub, *self._left_pubs.values(), self._state_qbl,
                  self._vehicle_pub]:  # fmt: skip
            if e is not None:
                try:
                    e.undeclare()
                except Exception:  # already gone with the session; nothing to withdraw
                    pass
        self._state_subs.clear()
        self._left_pubs.clear()
        if self.host_states is not None:
            self.host_states.leave(self.core.row)
        self._io = None
        self._pub = self._state_qbl = self._vehicle_pub = None

    def log_summary(self) -> None:
        """Log the run's tick, deadline-miss and rejection counts."""
        log.info(
            "%s: stopping after %d ticks (%d deadline misses, %d rejected)",
            self.cfg.id,
            self.ticks,
            self.core.counters.deadline_misses,
            self.core.counters.rejected,
        )

    # -- per tick --------------------------------------------------------------------------------
    def _late_join(self, t: Transport) -> None:
        """Fetch the obstacle map, the members and their states before joining (`agents.handover`)."""
        # With the cell filter, only the 3 x 3 cells around ours: the view the subscriptions will give,
        # and replies from the neighbours only (a get of every state costs the fleet N replies per
        # joining agent, N^2 for a fleet's start).
        if self.cfg.state_filter == "cells":
            sels = [keys.state_cell_selector(self.cfg.fleet, c) for c in sorted(cells_around(self.core.cell()))]
        else:
            sels = [keys.state_selector(self.cfg.fleet)]
        known = None if self.host_members is None else self.host_members.members_now()
        fetch_before_join(t, self.core, self.cfg, sels, self._on_state, self._now, known)

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _on_state(self, sample: Sample) -> None:
        """A state sample (on the bus's callback thread, or on the loop's with tick delivery); never raises."""
        self._receive(sample)

    def _collect(self, io: _Inputs) -> list[tuple[str, str, bytes | None]]:
        """Everything queued since the last tick, as (kind, key, data); no lock held."""
        inbox: list[tuple[str, str, bytes | None]] = []
        got = io.members.drain()  # each mostly empty: no generator is made for an empty one
        if got:
            inbox += [("left" if payload is None else "joined", key, None) for key, payload in got]
        for sub in (io.cmds_fleet, io.cmds_own):
            got = sub.drain()
            if got:
                inbox += [("cmd", key, payload or b"") for key, payload in got]
        for kind, sub in (("obstacle", io.obstacles), ("fence", io.fence), ("operator", io.operators)):
            got = sub.drain()
            if got:
                inbox += [(kind, key, payload) for key, payload in got]
        return inbox

    def _apply(self, inbox: list[tuple[str, str, bytes | None]], now: float) -> None:
        core = self.core
        for kind, key, data in inbox:
            if kind == "joined":
                core.peer_joined(keys.last_chunk(key))
            elif kind == "left":
                core.peer_left(keys.last_chunk(key), now)
                self.membership.left(keys.last_chunk(key))
            elif kind == "cmd":
                core.handle_command(key, data or b"", now)
            elif kind == "fence":
                core.handle_fence(key, data, now)
            elif kind == "operator":
                core.heard_operator(now, gone=data is None)
            else:
                core.handle_obstacle(key, data, now)

    def _may_answer(self, kind: str, now: float) -> bool:
        """Whether a query of `kind` is answered now; a refused one is counted, and finished with no reply."""
        bucket = self._query_buckets.get(kind)
        if bucket is None or bucket.take(now):
            return True
        self.queries_refused += 1
        self._query_log.warn(
            now, "%s: %s queries beyond %g a second: refused (%d in all)", self.cfg.id, kind, bucket.rate_hz,
            self.queries_refused,
        )  # fmt: skip
        return False

    def _answer(self, kind: str, q: Query) -> list[Reply]:
        """Replies to a query on our state key, the obstacles we know, a mission or our stats (`agents.handover`).

        The stats queries of one step share one reply (of each form, full or brief): it is the
        costliest to make (tens of kB), and a burst of askers gets the same agent at the same step.
        """
        if kind == "stats":
            brief = "brief" in q.parameters
            made = self._stats_replies.get(brief)
            if made is None:
                made = self._stats_replies[brief] = answer(
                    kind, q, self.core, self.cfg, (self._key, self._last_payload), self.stats_payload
                )
            return made
        return answer(kind, q, self.core, self.cfg, (self._key, self._last_payload), self.stats_payload)

    def fleet_answer(self, kind: str, q: Query, now: float) -> list[Reply]:
        """This agent's replies to a fleet-wide query its host took for all its agents (`agents.live.host_inputs`)."""
        return self._answer(kind, q) if self._may_answer(kind, now) else []

    def _stats_fields(self, brief: bool) -> dict[str, object]:
        subs = len(self._state_subs) if self.host_states is None else self.host_states.followed(self.core.row)
        return stats_fields(self.core, self.rx, ticks=self.ticks, state_subscriptions=subs,
                            reconciled=self.reconciled, queries_refused=self.queries_refused, brief=brief,
                            members=self._members_sorted)  # fmt: skip

    def stats_msg(self, brief: bool = False) -> StatsMsg:
        """Planner and loop statistics (`agents.live.stats.stats_fields`)."""
        return StatsMsg.model_validate(self._stats_fields(brief))

    def stats_payload(self, brief: bool = False) -> bytes:
        """`stats_msg` packed as the stats key serves it (`agents.live.stats.pack_stats`: the same bytes)."""
        return pack_stats(self._stats_fields(brief))

    def stats(self, brief: bool = False) -> dict[str, object]:
        """`stats_msg` as the plain map the wire carries."""
        return self.stats_msg(brief).wire()


def run_agent(cfg: AgentConfig, link: LinkOptions | None = None) -> int:
    """Run one agent until SIGINT or SIGTERM; returns the process exit code."""
    stop = threading.Event()
    stop_on_signals(stop)
    return AgentRuntime(cfg, stop, link or LinkOptions()).run()
