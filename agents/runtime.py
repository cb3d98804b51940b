"""One agent in real time over Zenoh: the I/O shell around `AgentCore`.

Designed around ZENOH-NOTES' pitfalls:
* one callback subscriber, for states: it validates a sample and stores it in the neighbour table
  (which has its own lock; nothing holds a lock across the loop's tick), so a neighbour's state
  reaches the planner's view as fast as Zenoh delivers it. Every other input (commands, obstacles,
  liveliness, queries) arrives in a `RingChannel` drained once per tick: a slow loop never blocks
  Zenoh's receive path (a full FIFO would), and a callback never runs long (pitfall 6);
* the session is opened in a `with` block and every entity is undeclared before close, so SIGINT,
  SIGTERM or an unhandled error withdraws the liveliness token and ends the process;
* state is put with DROP (never stalls the loop), commands are only received here.
"""

from __future__ import annotations

import functools
import gc
import logging
import math
import os
import random
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
import zenoh
from zenoh import handlers

from agents.config import AgentConfig
from agents.core import AgentCore, parse_state, publication_due, warm_up
from agents.footprint import release_compiler_pages
from sim.quadrotor import Quadrotor
from swarm import keys
from swarm.messages import OBSTACLE_ENCODING, STATE_ENCODING, encode
from swarm.transport import open_agent_session, replies

log = logging.getLogger("swarm.agent")

STATS_ENCODING = "application/msgpack;swarm.stats.v1"
_RING = 1024  # per input channel; the newest are kept if the loop falls behind
# State subscriptions take other sessions' publications only: our own would come back through
# Zenoh's local delivery once a tick, to be decoded and dropped.
_OTHERS = zenoh.Locality.REMOTE
LATENCY_KEPT = 1000  # state latencies kept for statistics (the most recent)
RECONCILE_S = 5.0  # the first membership re-read from a liveliness get comes about this long after joining
RECONCILE_MAX_S = 60.0  # each re-read that finds nothing doubles the gap, up to this (or N / 10 s)


# The agents of one process (agents per process > 1) hear many of the same states; `share_decoding`
# makes them decode each once for all. A decoded state is a frozen message: wire data, not any
# agent's own state. A lone agent never hears a payload twice, so it keeps the plain parser.
_parse: Callable[[str, bytes, str], Any] = parse_state


def share_decoding(maxsize: int = 4096) -> None:
    """Decode each state payload once per process (agents/host.py calls it)."""
    global _parse
    _parse = functools.lru_cache(maxsize=maxsize)(parse_state)


def stats_key(fleet: str, agent_id: str) -> str:
    """Extension of the contract: an agent's planner and loop statistics (queryable)."""
    return f"{keys.fleet_prefix(fleet)}/agent/{keys.check_name(agent_id, 'agent id')}/stats"


@dataclass(frozen=True)
class LinkOptions:
    """How the agent reaches the fleet: None for `listen` and `connect` means the local seed range."""

    listen: list[str] | None = None
    connect: list[str] | None = None
    multicast: bool = False
    zenoh_config: str | None = None
    lease_ms: int = 3000
    mode: str = "peer"  # or "client": behind one or more routers (`swarm router`)
    keys: str | None = None  # a fleet's keys directory (swarm/security): mutual TLS and access control
    identity: str | None = None  # the agent's name in `keys` (its id)


class AgentRuntime:
    """Runs `AgentCore` at `control_rate_hz` against the wall clock, with Zenoh I/O each tick."""

    def __init__(self, cfg: AgentConfig, stop: threading.Event, link: LinkOptions) -> None:
        self.cfg = cfg
        self.stop = stop
        self.link = link
        self.core = AgentCore(cfg, Quadrotor(dt_s=cfg.sim_dt_s))
        # The state callback shares with the loop only the neighbour table (its own lock), the
        # rejection count (the core's lock) and these receive counters.
        self._rx_lock = threading.Lock()
        self._answers: list[tuple[Any, list[tuple[str, bytes, str]]]] = []  # made by `step`, sent by `flush`
        self._last_payload: bytes | None = None  # the newest state put (answers `get` on our key)
        self._outbox: bytes | None = None  # made by `step`, put by `flush`
        self._t0 = time.monotonic()
        self._pub: Any = None
        self._state_qbl: Any = None
        self._cell: tuple[int, int] | None = None
        self._state_subs: dict[tuple[int, int] | None, Any] = {}  # by cell (None: the whole fleet)
        self._entities: list[Any] = []
        self._session: Any = None
        self._fault_at: float | None = None
        self._rng = random.Random(cfg.id)
        self._next_reconcile = math.inf
        self._reconcile_gap_s = RECONCILE_S
        self._alive_get: Any = None  # the reconciliation get in flight, and the names it gave so far
        self._alive_names: set[str] = set()
        self._departed: set[str] = set()  # members that left since that get went out
        self.reconciled = 0  # members found by reconciliation that the liveliness subscriber had missed
        self.rx_states = 0  # state samples received (valid or not) and their bytes
        self.rx_bytes = 0
        self.latency_ms: deque[float] = deque(maxlen=LATENCY_KEPT)  # publication to planner view
        self.ticks = 0

    # -- entities ------------------------------------------------------------------------------
    def _follow_cells(self, s: zenoh.Session, cell: tuple[int, int]) -> None:
        """Subscribe to the states of the 3 x 3 cells around `cell` (new cells first, then drop the old).

        With cell_m >= range_m every neighbour within range is in one of them, so the inbound rate
        follows the local density, not the fleet's size (CONTRACT section 2).
        """
        wanted = _cells_around(cell)
        for c in wanted - self._state_subs.keys():
            self._state_subs[c] = s.declare_subscriber(
                keys.state_cell_selector(self.cfg.fleet, c), self._state_handler(), allowed_origin=_OTHERS
            )
        for c in [c for c in self._state_subs if c not in wanted]:
            self._state_subs.pop(c).undeclare()

    def _state_handler(self) -> Any:
        return handlers.RingChannel(_RING) if self.cfg.state_delivery == "tick" else self._on_state

    def _declare_state_key(self, s: zenoh.Session, cell: tuple[int, int]) -> None:
        """Publisher and queryable on the state key of `cell` (new ones first, then the old go)."""
        key = keys.state_key(self.cfg.fleet, self.cfg.id, cell)
        pub = s.declare_publisher(
            key,
            encoding=zenoh.Encoding(STATE_ENCODING),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_HIGH,
            express=self.cfg.state_express,
        )
        qbl = s.declare_queryable(key, handlers.RingChannel(64))
        for old in (self._pub, self._state_qbl):
            if old is not None:
                old.undeclare()
        self._pub, self._state_qbl, self._cell, self._key = pub, qbl, cell, key

    def run(self) -> int:
        warm_up(self.cfg)  # before the agent announces itself: a member that answers is ready to fly
        tune_interpreter()
        if self.stop.is_set():  # stopped while warming up: never join
            return 0
        with open_runtime_session(self.link) as s:
            try:
                if not self.start(s):
                    return 1
                run_loop(self.stop, self.core.control_dt_s, [self])
            finally:
                self.close()
        self.log_summary()
        return 0

    def start(self, s: zenoh.Session) -> bool:
        """Declare everything, fetch what a late joiner needs, then announce the agent; False if its id is taken."""
        cfg, core, fleet = self.cfg, self.core, self.cfg.fleet
        self._session = s
        taken = s.liveliness().get(keys.alive_key(fleet, cfg.id), replies(), timeout=0.5)
        others = [str(r.ok.key_expr) for r in taken if r.ok]
        if others:
            log.error("agent id %r is already alive in fleet %r: pick another --id", cfg.id, fleet)
            return False
        self._t0 = time.monotonic()
        # By default states arrive in a callback that stores them in the neighbour table at once, so a
        # neighbour's state reaches the planner's view as soon as Zenoh delivers it, not a tick later.
        if cfg.state_filter == "all":  # one subscription on every state of the fleet (for comparison)
            self._state_subs[None] = s.declare_subscriber(
                keys.state_selector(fleet), self._state_handler(), allowed_origin=_OTHERS
            )
        else:
            self._follow_cells(s, core.cell())
        self._cmds_fleet = s.declare_subscriber(keys.fleet_cmd_selector(fleet), handlers.RingChannel(64))
        self._cmds_own = s.declare_subscriber(keys.agent_cmd_selector(fleet, cfg.id), handlers.RingChannel(64))
        self._obstacles = s.declare_subscriber(keys.obstacle_selector(fleet), handlers.RingChannel(256))
        self._members = s.liveliness().declare_subscriber(
            keys.alive_selector(fleet), handlers.RingChannel(_RING), history=True
        )
        self._entities += [self._cmds_fleet, self._cmds_own, self._obstacles, self._members]
        self._late_join(s)  # before our own queryables exist: a get would wait for them to time out
        self._obs_qbl = s.declare_queryable(keys.obstacle_selector(fleet), handlers.RingChannel(64))
        self._stats_qbl = s.declare_queryable(stats_key(fleet, cfg.id), handlers.RingChannel(16))
        self._entities += [self._obs_qbl, self._stats_qbl]
        self._declare_state_key(s, core.cell())
        self._entities.append(s.liveliness().declare_token(keys.alive_key(fleet, cfg.id)))
        ln = self.link
        peer = f"listening on {', '.join(ln.listen) if ln.listen else 'the local seed range'}"
        where = f"client of {', '.join(ln.connect or [])}" if ln.mode == "client" else peer
        log.info("%s: fleet %r, %s, first plan pending", cfg.id, fleet, where)
        # Fault injection for the tests: an unhandled error must end the process and withdraw its token.
        if "SWARM_AGENT_FAULT_AFTER_S" in os.environ:
            self._fault_at = float(os.environ["SWARM_AGENT_FAULT_AFTER_S"])
        self._next_reconcile = self._now() + RECONCILE_S * (0.5 + self._rng.random())
        return True

    def step(self, periods: int) -> None:
        """One control period (or `periods` of them, to catch up): inputs, the core's tick, publication, answers."""
        s, cfg, core = self._session, self.cfg, self.core
        if cfg.state_delivery == "tick":
            for sub in self._state_subs.values():
                for smp in _drain(sub):
                    self._on_state(smp)
        inbox = self._collect()
        queries = [
            (kind, q)
            for kind, qbl in (("state", self._state_qbl), ("obstacle", self._obs_qbl), ("stats", self._stats_qbl))
            for q in _drain(qbl)
        ]
        now = self._now()
        if self._fault_at is not None and now > self._fault_at:
            raise RuntimeError("injected fault (SWARM_AGENT_FAULT_AFTER_S)")
        # No lock is held across the tick: a state callback meanwhile waits only for the neighbour
        # table's own lock (microseconds), not for the vehicle step and the plan.
        self._apply(inbox, now)
        self._apply(self._reconcile(s), now)  # after the inbox: its joins and departures are known
        core.tick(now, periods)
        self.ticks += periods
        # Answered on the key the queries came in on: before a cell change moves our state key.
        self._answers = [(q, self._answer(kind, q)) for kind, q in queries]
        if publication_due(self.ticks - periods, self.ticks, cfg):
            cell = core.cell()
            payload = encode(core.state(time.time()))
            if cell != self._cell:
                self._declare_state_key(s, cell)
                if cfg.state_filter == "cells":
                    self._follow_cells(s, cell)
            self._last_payload = self._outbox = payload

    def flush(self) -> None:
        """Put the state `step` made, then answer the queries it took.

        The loop calls this for every agent of the process after stepping them all: the puts go out
        in one burst, so Zenoh's threads (ours and the router's) wake once for all of them instead of
        once per agent, and batch what shares a link.
        """
        if self._outbox is not None:
            self._pub.put(self._outbox)
            self._outbox = None
        answers, self._answers = self._answers, []
        for q, answer in answers:
            try:
                with q:
                    for key, data, enc in answer:
                        q.reply(key, data, encoding=zenoh.Encoding(enc))
            except zenoh.ZError as exc:  # one refused reply must not end the agent (or its process's others)
                self.core.reject(self._now(), str(q.key_expr), f"reply refused: {exc}")

    def _reconcile(self, s: zenoh.Session) -> list[tuple[str, str, Any]]:
        """Membership re-read from liveliness (ZENOH-NOTES 2.2: after a mass start a subscriber can miss
        tokens). The get runs in the background; its answer is used at a later tick, as joins the
        subscriber missed (a missing member is only dropped on its DELETE), except those whose DELETE
        came after the get went out. Called after the tick's inbox is applied. The gap between re-reads
        backs off while they find nothing (`reconcile_gap_s`): every get is answered by every member,
        so at a fixed gap a fleet's re-reads would cost N^2 replies per gap."""
        fixes: list[tuple[str, str, Any]] = []
        if self._alive_get is not None and _drain_names(self._alive_get, self._alive_names):
            alive, self._alive_get, self._alive_names = self._alive_names, None, set()
            missed = sorted(alive - self.core.members - self._departed - {self.cfg.id})
            n_members = len(self.core.members)
            fixes += [("joined", keys.alive_key(self.cfg.fleet, a), None) for a in missed]
            self.reconciled += len(missed)
            self._reconcile_gap_s = reconcile_gap_s(self._reconcile_gap_s, len(missed), n_members)
            self._schedule_reconcile()  # the next re-read counts from this one's answer, with the new gap
            if missed:
                log.info("%s: reconciliation found %d member(s) the subscriber had missed", self.cfg.id, len(missed))
        if self._now() >= self._next_reconcile and self._alive_get is None:
            self._next_reconcile = math.inf  # until this get is answered
            self._departed.clear()
            try:  # the replies queue up in Zenoh; the next ticks take them (no thread, no callback)
                self._alive_get = s.liveliness().get(keys.alive_selector(self.cfg.fleet), replies(), timeout=1.0)
            except Exception as exc:  # a failed get must not end the agent; the subscriber still runs
                log.warning("%s: liveliness reconciliation failed: %s", self.cfg.id, exc)
                self._schedule_reconcile()
        return fixes

    def _schedule_reconcile(self) -> None:
        self._next_reconcile = self._now() + self._reconcile_gap_s * (0.75 + 0.5 * self._rng.random())

    def close(self) -> None:
        """Undeclare every entity (before the session closes: ZENOH-NOTES pitfalls 1 and 4)."""
        for e in [*self._state_subs.values(), *self._entities, self._pub, self._state_qbl]:
            if e is not None:
                try:
                    e.undeclare()
                except Exception:  # already gone with the session; nothing to withdraw
                    pass
        self._state_subs.clear()
        self._entities.clear()
        self._pub = self._state_qbl = None

    def log_summary(self) -> None:
        log.info(
            "%s: stopping after %d ticks (%d deadline misses, %d rejected)",
            self.cfg.id,
            self.ticks,
            self.core.deadline_misses,
            self.core.rejected,
        )

    # -- per tick --------------------------------------------------------------------------------
    def _late_join(self, s: zenoh.Session) -> None:
        """Fetch the obstacle map, the members and their states before joining (late joiner)."""
        core, fleet = self.core, self.cfg.fleet
        for r in s.get(keys.obstacle_selector(fleet), replies(), timeout=1.0):
            if r.ok:
                core.handle_obstacle(str(r.ok.key_expr), r.ok.payload.to_bytes(), self._now())
        for r in s.liveliness().get(keys.alive_selector(fleet), replies(), timeout=1.0):
            if r.ok:
                core.peer_joined(keys.last_chunk(str(r.ok.key_expr)))
        # With the cell filter, only the 3 x 3 cells around ours: the view the subscriptions will give,
        # and replies from the neighbours only (a get of every state costs the fleet N replies per
        # joining agent, N^2 for a fleet's start). The gets go out together and are drained after.
        if self.cfg.state_filter == "cells":
            sels = [keys.state_cell_selector(fleet, c) for c in sorted(_cells_around(core.cell()))]
        else:
            sels = [keys.state_selector(fleet)]
        for pending in [s.get(sel, replies(), timeout=1.0) for sel in sels]:
            for r in pending:
                if r.ok:
                    self._on_state(r.ok)

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _on_state(self, sample: zenoh.Sample) -> None:
        """A state sample (on Zenoh's callback thread, or on the loop's with tick delivery); never raises."""
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        try:
            msg = _parse(key, data, self.cfg.fleet)
        except ValueError as exc:
            with self._rx_lock:
                self.rx_states += 1
                self.rx_bytes += len(data)
            self.core.reject(self._now(), key, str(exc))
            return
        except Exception:  # a bug here must not die silently in Zenoh's thread
            log.exception("%s: unexpected error on a state sample", self.cfg.id)
            return
        now = self._now()
        if msg.id != self.cfg.id:  # our own id from another session (a stranger) is not counted as heard
            with self._rx_lock:
                self.rx_states += 1
                self.rx_bytes += len(data)
                self.latency_ms.append((time.time() - msg.t_s) * 1e3)  # one clock when on one host
        self.core.accept_state(msg, now)  # the neighbour table's own lock

    def _collect(self) -> list[tuple[str, str, Any]]:
        """Everything queued since the last tick, as (kind, key, data); no lock held."""
        inbox: list[tuple[str, str, Any]] = []
        for smp in _drain(self._members):
            inbox.append(("left" if smp.kind == zenoh.SampleKind.DELETE else "joined", str(smp.key_expr), None))
        for sub in (self._cmds_fleet, self._cmds_own):
            inbox.extend(("cmd", str(smp.key_expr), smp.payload.to_bytes()) for smp in _drain(sub))
        for smp in _drain(self._obstacles):
            payload = None if smp.kind == zenoh.SampleKind.DELETE else smp.payload.to_bytes()
            inbox.append(("obstacle", str(smp.key_expr), payload))
        return inbox

    def _apply(self, inbox: list[tuple[str, str, Any]], now: float) -> None:
        core = self.core
        for kind, key, data in inbox:
            if kind == "joined":
                core.peer_joined(keys.last_chunk(key))
            elif kind == "left":
                core.peer_left(keys.last_chunk(key), now)
                self._departed.add(keys.last_chunk(key))
            elif kind == "cmd":
                core.handle_command(key, data, now)
            else:
                core.handle_obstacle(key, data, now)

    def _answer(self, kind: str, q: zenoh.Query) -> list[tuple[str, bytes, str]]:
        """Replies to a query on our state key, on the obstacles we know, or on our stats."""
        if kind == "state":  # before the first publication there is no state yet: an empty answer
            return [(self._key, self._last_payload, STATE_ENCODING)] if self._last_payload else []
        if kind == "obstacle":
            out = []
            for oid, obs in self.core.obstacles.items.items():
                k = keys.obstacle_key(self.cfg.fleet, oid)
                if q.key_expr.intersects(zenoh.KeyExpr(k)):
                    out.append((k, encode(obs), OBSTACLE_ENCODING))
            return out
        brief = "brief" in str(q.parameters)  # `...stats?brief`: counters only, no sample lists
        return [(stats_key(self.cfg.fleet, self.cfg.id), msgpack.packb(self.stats(brief)), STATS_ENCODING)]

    def stats(self, brief: bool = False) -> dict[str, Any]:
        """Planner and loop statistics, served on the stats key (an extension of the contract).

        `brief` leaves out the lists (recent plan times and latencies, members, heard) but keeps their
        sizes: a thousand agents polled during start-up answer in a few kB each.
        """
        core = self.core
        with self._rx_lock:  # the state callback appends to these meanwhile
            rx_states, rx_bytes, latencies = self.rx_states, self.rx_bytes, list(self.latency_ms)
        recent = list(core.plan_times_us)  # the last PLAN_TIMES_KEPT plans
        ordered = sorted(recent)

        def pct(q: float) -> float | None:
            return round(ordered[min(len(ordered) - 1, math.floor(q * len(ordered)))], 1) if ordered else None

        out = {
            "v": 1,
            "id": self.cfg.id,
            "ticks": self.ticks,
            "plans": core.plans,
            "plan_time_us": {"p50": pct(0.5), "p99": pct(0.99)},
            "plan_times_us": recent[-2000:],
            "deadline_misses": core.deadline_misses,
            "rejected": core.rejected,
            "obstacles": sorted(core.obstacles.items),
            "members": sorted(core.members),
            "heard": sorted(core.table.ids),
            "state_subscriptions": len(self._state_subs),
            "reconciled": self.reconciled,
            "rx_states": rx_states,
            "rx_bytes": rx_bytes,
            "latency_ms": [round(x, 3) for x in latencies],
            "closest_m": None if math.isinf(core.closest_m) else round(core.closest_m, 4),
            "n_members": len(core.members),
            "n_heard": len(core.table),
        }
        if brief:
            for k in ("plan_times_us", "latency_ms", "members", "heard", "obstacles"):
                del out[k]
        return out


def reconcile_gap_s(gap_s: float, found: int, n_members: int) -> float:
    """The gap to the next membership re-read: back to RECONCILE_S when one found a missed member,
    else twice the last, up to RECONCILE_MAX_S or n_members / 10 s, whichever is longer."""
    if found:
        return RECONCILE_S
    return min(2.0 * gap_s, max(RECONCILE_MAX_S, n_members / 10.0))


def _cells_around(cell: tuple[int, int]) -> set[tuple[int, int]]:
    """The 3 x 3 cells centred on `cell`: where every neighbour within range_m <= cell_m is."""
    cx, cy = cell
    return {(cx + dx, cy + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)}


def _drain_names(pending: Any, into: set[str]) -> bool:
    """Add the agent ids of the liveliness replies that have arrived to `into`; True once the get is over."""
    try:
        while (r := pending.try_recv()) is not None:
            if r.ok:
                into.add(keys.last_chunk(str(r.ok.key_expr)))
    except zenoh.ZError:  # "channel is empty and closed": every reply is in
        return True
    return False


def _drain(channel: Any) -> list[Any]:
    """Everything a RingChannel holds now (never blocks)."""
    out = []
    while (item := channel.try_recv()) is not None:
        out.append(item)
    return out


def tune_interpreter() -> None:
    """After warm-up: drop the compiler's pages and bound the GIL hand-off.

    The kernels are loaded, so libllvmlite's clean pages (~65 MiB of RSS) need not stay resident
    (agents/footprint.py). The state callback thread needs the GIL as soon as a sample lands; by
    default a running thread keeps it for up to 5 ms, 0.5 ms bounds that wait.
    """
    released = release_compiler_pages()
    log.debug("released %.0f MiB of compiler pages", released / 2**20)
    sys.setswitchinterval(0.0005)


def open_runtime_session(link: LinkOptions) -> zenoh.Session:
    """The agent's session. With keys, a peer holds the fleet's access rules (every peer of a mesh
    must); a client leaves them to its router, the only node it talks to."""
    security = None
    if link.keys is not None:
        from swarm.security import KeysError, node_security

        try:
            security = node_security(link.keys, link.identity or "", enforce=link.mode != "client")
        except KeysError as exc:
            raise RuntimeError(str(exc)) from None
    session, _listen = open_agent_session(
        listen=link.listen,
        connect=link.connect,
        multicast=link.multicast,
        zenoh_config=link.zenoh_config,
        lease_ms=link.lease_ms,
        mode=link.mode,
        security=security,
    )
    return session


def run_loop(stop: threading.Event, period_s: float, agents: list[AgentRuntime]) -> None:
    """Step `agents` every `period_s` against the wall clock until `stop`.

    A late period counts one deadline miss per agent and the next step catches the vehicles up by the
    periods missed, so simulated time stays real time.
    """
    # Everything made so far (numba's, pydantic's and Zenoh's objects: most of the heap) lives as long
    # as the process; frozen, the cyclic GC stops walking it in every full collection (it was about a
    # tenth of an agent's CPU at 20 neighbours).
    gc.freeze()
    next_t = time.monotonic()
    if agents[0].cfg.align_ticks:  # tick on the wall clock's multiples of the period, like every agent here
        next_t += (-time.time()) % period_s
        time.sleep(max(0.0, next_t - time.monotonic()))
    periods = 1
    while not stop.is_set():
        for a in agents:
            a.step(periods)
        for a in agents:
            a.flush()
        next_t += periods * period_s
        lateness = time.monotonic() - next_t
        if lateness > 0:
            missed = 1 + int(lateness // period_s)
            for a in agents:
                a.core.deadline_misses += 1
            next_t += (missed - 1) * period_s
            periods = missed
        else:
            periods = 1
            # Not stop.wait: a Condition wait costs ~0.3 % of a core more at 50 Hz on a 2-core VM; a
            # signal handler setting `stop` still ends the loop within one period.
            time.sleep(-lateness)


def run_agent(cfg: AgentConfig, link: LinkOptions | None = None) -> int:
    """Run one agent until SIGINT or SIGTERM; returns the process exit code."""
    stop = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    return AgentRuntime(cfg, stop, link or LinkOptions()).run()
