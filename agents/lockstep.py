"""Every agent of a scenario in one process, on one simulated clock, deterministically.

Each agent is an `AgentCore` with its own vehicle and planner. They hear each other only through
state messages encoded and decoded exactly as on the wire, delivered by a small bus that models
the network: a publication rate, a range filter standing in for the cell subscriptions (an agent
hears the peers within range_m + 1 m; it plans only with those within range_m), and the scenario's
seeded network model (``[network]``, docs/network.md: delay and jitter, loss per state and receiver,
radio range, partitions). Commands and obstacles reach the agents as the same payloads an operator
would put. Same seed, same bytes.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from agents import tick as tk
from agents.batch import PARALLEL_MIN, CoreBatch
from agents.batch_states import BatchSnapshot
from agents.config import AgentConfig
from agents.core import AgentCore, publication_due
from agents.inbox import R_X, R_Y, publication_rows, take_listed, take_round, take_round_each
from sim.quadrotor import Quadrotor
from swarm.scenario import NetworkSpec, Scenario
from swarm.scenario.events import event_messages, obstacle_msg, obstacle_payload
from swarm.scoring.metrics import score_scenario
from swarm.scoring.runlog import RunLog
from swarm.wire import keys
from swarm.wire.messages import StateMsg, encode, parse_state

__all__ = [
    "HEAR_MARGIN_M",
    "LockstepResult",
    "NetworkBus",
    "agent_configs",
    "event_messages",
    "obstacle_msg",
    "obstacle_payload",
    "run_lockstep",
]

HEAR_MARGIN_M = 1.0  # more than any agent moves within stale_s


@dataclass
class LockstepResult:
    """A lockstep run: what was recorded, the agents as they ended, their metrics and the seed flown."""

    runlog: RunLog
    cores: list[AgentCore]
    metrics: dict
    seed: int


def agent_configs(scn: Scenario, seed: int, fleet: str | None = None) -> list[AgentConfig]:
    """One AgentConfig per agent of the scenario; PSO seeds derived from the run's seed.

    Raises ValueError naming the field if the scenario's [agent] table is not a valid AgentConfig.
    """
    try:
        return _agent_configs(scn, seed, fleet)
    except ValidationError as exc:
        msgs = [f"agent.{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors(include_url=False)]
        raise ValueError(f"scenario {scn.name}: " + "; ".join(msgs)) from None


def _agent_configs(scn: Scenario, seed: int, fleet: str | None) -> list[AgentConfig]:
    return [
        AgentConfig(
            **(scn.agent if a.battery is None else {**scn.agent, "battery_start": a.battery}),
            id=a.id,
            fleet=fleet or scn.fleet,
            x0_m=a.x0_m,
            y0_m=a.y0_m,
            params=scn.params,
            state_rate_hz=scn.state_rate_hz,
            cell_m=scn.cell_size_m,
            takeoff_z_m=scn.takeoff_z_m,
            seed=seed * 100_003 + i,
        )
        for i, a in enumerate(scn.agents_at(seed))
    ]


def run_lockstep(
    scn: Scenario,
    seed: int | None = None,
    progress: Callable[[float, float], None] | None = None,
    tap: Callable[[float, str, bytes | None], None] | None = None,
    until: Callable[[list[AgentCore]], bool] | None = None,
    *,
    through_wire: bool = False,
) -> LockstepResult:
    """Fly the whole scenario in simulated time and score it; `progress(t_s, duration_s)` each second.

    `tap(t_s, key, payload)` sees every sample put on the bus, as a recorder on the wire would: the
    liveliness of each agent at t = 0 (payload b""), each event (None: a delete) and each state.
    `until(cores)`, asked each simulated second, ends the flight early when it returns True (a benchmark
    stops once every agent has arrived); the metrics then see no states after that instant.
    `through_wire`: every state is encoded, decoded and taken by each receiver one by one, as
    `AgentCore.accept_state` takes a state from the wire (the reference the batched rounds are tested
    against: both give the same flight bit for bit).
    """
    run = _Lockstep(scn, scn.seed if seed is None else seed, tap, through_wire)
    dt = run.batch.control_dt_s
    n_ticks = round(scn.duration_s / dt)
    ticks_per_s = round(1.0 / dt)
    for k in range(n_ticks + 1):
        now = k * dt
        run.events(k, now)
        run.deliver(k, now)
        run.batch.tick(now)
        if publication_due(k - 1, k, run.cfgs[0]):
            run.publish(k, now)
        if k % ticks_per_s == 0:
            if progress is not None:
                progress(now, scn.duration_s)
            if until is not None and until(run.cores):
                break
    rec = run.finish()
    plan_times = run.batch.plan_times.values()
    return LockstepResult(rec, run.cores, score_scenario(rec, scn, run.seed, plan_times), run.seed)


class _Lockstep:
    """A lockstep run's parts: the agents in one `CoreBatch`, the network, the log and the events to come."""

    def __init__(self, scn: Scenario, seed: int, tap: Callable | None, through_wire: bool) -> None:
        self.scn, self.seed, self.tap, self.through_wire = scn, seed, tap, through_wire
        self.cfgs = cfgs = agent_configs(scn, seed)
        self.fleet = scn.fleet
        self.batch = b = CoreBatch(cfgs, [Quadrotor(dt_s=c.sim_dt_s) for c in cfgs])
        self.cores = [AgentCore(c, b.vehicles[i], batch=b, row=i) for i, c in enumerate(cfgs)]
        b.join_everyone()  # membership, as liveliness would report it
        self.kof = np.array([b.tables.peer_index(c.id) for c in cfgs], dtype=np.int64)
        self.max_transit = np.array([c.max_transit_s for c in cfgs])
        if tap is not None:
            for c in cfgs:
                tap(0.0, keys.alive_key(scn.fleet, c.id), b"")
        dt = b.control_dt_s
        self.rec = RunLog(agents=[c.id for c in cfgs])
        due = [(round(t / dt), k, p, ev) for t, k, p, ev in event_messages(scn, self.fleet, seed)]
        self.pending = deque(sorted(due, key=lambda e: e[0]))
        self.net = NetworkBus(scn.net, [c.id for c in cfgs], dt, seed)
        # Who hears a publication: everyone within range_m plus HEAR_MARGIN_M. An agent plans only with
        # peers within range_m (eq. 2), so this is the same view as the 3 x 3 cell subscription of a real
        # agent, without taking states it would drop.
        self.hear_m2 = min((scn.params.range_m + HEAR_MARGIN_M) ** 2, self.net.radio_m2)
        self.rounds: dict[int, _Round] = {}  # publications by tick, until delivered
        self.last: tuple[float, np.ndarray, BatchSnapshot] | None = None

    def events(self, k: int, now: float) -> None:
        """The scenario's commands, obstacles and fences due by tick k, as an operator's puts."""
        b = self.batch
        while self.pending and self.pending[0][0] <= k:
            _, key, payload, ev = self.pending.popleft()
            self.rec.add_scenario_event(now, ev, self.scn, self.seed)
            if self.tap is not None:
                self.tap(now, key, payload)
            if keys.is_obstacle_key(key):
                b.handle_obstacle(key, payload, now)
                continue
            if keys.is_fence_key(key):
                b.handle_fence(key, payload, now)
                continue
            _, agent, _ = keys.parse_cmd_key(key)  # an agent's own command reaches that agent only
            for i in range(len(self.cfgs)) if agent is None else [b.index[agent]]:
                b.handle_command(i, key, payload, now)

    def publish(self, k: int, now: float) -> None:
        """Every agent's state at tick k: to the network, the tap and the log."""
        b = self.batch
        rows, ok = publication_rows(b.fs, b.xs, b.ist, now)
        seqs = b.seq.copy()
        b.seq += 1
        rnd = _Round(rows, ok, seqs, {}, {})
        slow = np.flatnonzero(~ok) if self.tap is None and not self.through_wire else range(len(self.cfgs))
        for j in slow:  # a state to encode: one the wire refuses (to know why), or all, for the tap
            msg = b.state_msg(j, now, int(seqs[j]))
            key = keys.state_key(self.fleet, msg.id, keys.cell_of(msg.pos_m[0], msg.pos_m[1], self.cfgs[j].cell_m))
            payload = encode(msg)
            if self.tap is not None:
                self.tap(now, key, payload)
            try:
                rnd.decoded[j] = parse_state(key, payload, self.fleet)
            except ValueError as exc:
                rnd.refused[j] = (key, str(exc))
        self.rounds[k] = rnd
        self.net.send_round(k, len(self.cfgs))
        self.rec.add_round(now, self.rec.agents, b.xs[:, 0:3], b.fs[:, tk.F_REF : tk.F_REF + 3], b.fs[:, tk.F_BATTERY])
        self.last = (now, seqs, b.snapshot())

    def deliver(self, k: int, now: float) -> None:
        """The publications due by tick k, to the receivers that hear them."""
        for tick, senders, receivers in self.net.due(k):
            rnd = self.rounds[tick]
            if receivers is None:  # every other agent: a round at once
                self._take_round(rnd, senders, now)
            else:
                self._take_listed(rnd, int(senders[0]), receivers, now)
        for tick in [t for t in self.rounds if t < k - self.net.max_delay_ticks]:
            del self.rounds[tick]

    def _take_round(self, rnd: _Round, senders: np.ndarray, now: float) -> None:
        b = self.batch
        if self.through_wire:
            for j in senders:
                self._take_listed(rnd, int(j), np.arange(len(self.cfgs)), now)
            return
        for j in (int(j) for j in senders if int(j) in rnd.refused):
            self._refuse(rnd, j, np.arange(len(self.cfgs)), now)
        good = senders[rnd.ok[senders]]
        t = b.tables
        take = take_round if b.parallel and len(self.cfgs) >= PARALLEL_MIN else take_round_each  # as the tick
        while True:
            full = np.zeros(len(self.cfgs), dtype=np.int8)
            with b.lock:
                take(good, rnd.rows, rnd.seqs, self.kof, math.sqrt(self.hear_m2), self.hear_m2, now, b.fs, b.cf,
                           self.max_transit, t.count, t.peer, t.tf, t.seq, t.flags, t.gone, t.n_gone, full)  # fmt: skip
            if not full.any():
                return
            b._reserve(t.capacity * 2)  # and again: what was taken is refused the second time

    def _take_listed(self, rnd: _Round, j: int, receivers: np.ndarray, now: float) -> None:
        b = self.batch
        if j in rnd.refused:
            self._refuse(rnd, j, receivers, now)
            return
        if self.through_wire:
            msg = rnd.decoded[j]
            d2 = ((b.fs[receivers, tk.F_POS : tk.F_POS + 2] - rnd.rows[j, R_X : R_Y + 1]) ** 2).sum(axis=1)
            for i in receivers[d2 <= self.hear_m2]:
                if i != j:
                    b.accept_state(int(i), msg, now, transit_s=now - msg.t_s)  # one simulated clock
            return
        t = b.tables
        while True:
            with b.lock:
                got = take_listed(j, receivers, rnd.rows, rnd.seqs, self.kof, self.hear_m2, now, b.fs, b.cf,
                                  self.max_transit, t.count, t.peer, t.tf, t.seq, t.flags, t.gone,
                                  t.n_gone)  # fmt: skip
            if got >= 0:
                return
            b._reserve(t.capacity * 2)

    def _refuse(self, rnd: _Round, j: int, receivers: np.ndarray, now: float) -> None:
        key, why = rnd.refused[j]
        for i in receivers:
            if i != j:
                self.batch.reject(int(i), now, key, why)

    def finish(self) -> RunLog:
        """The log, with each agent's last published state."""
        if self.last is not None:
            now, seqs, snap = self.last
            for j, a in enumerate(self.rec.agents):
                self.rec.last[a] = self.batch.state_msg(j, now, int(seqs[j]), at=snap)
        return self.rec


@dataclass
class _Round:
    """One tick's publications: their rows, which the wire takes, their seqs, what was decoded or refused.

    Rows as `agents.inbox` lays them out; per sender, the decoded state (when it was encoded) or the
    key and the reason its receivers refuse it.
    """

    rows: np.ndarray
    ok: np.ndarray
    seqs: np.ndarray
    decoded: dict[int, StateMsg]
    refused: dict[int, tuple[str, str]]


class NetworkBus:
    """The lockstep bus's network model: per publication and receiver, a delay with jitter, a loss, a partition.

    Draws come from a stream of their own (``[seed, 0x4E7]``), in a fixed order, so the same seed gives
    the same deliveries; a model without loss, jitter or partitions draws nothing (one delivery per
    publication, as a fixed delay). The radio range is applied at delivery, with ``radio_m2``.
    """

    def __init__(self, net: NetworkSpec, ids: list[str], dt_s: float, seed: int) -> None:
        """Model `net` for the agents `ids` (in the order of the cores), at a control period of `dt_s`."""
        self.net, self.dt_s, self.n = net, dt_s, len(ids)
        self.delay_ticks = max(1, round((net.delay_s or 0.0) / dt_s))
        self.radio_m2 = net.radio_range_m**2 if net.radio_range_m > 0.0 else float("inf")
        self._rng = np.random.default_rng([seed, 0x4E7])
        self._heap: list[tuple[int, int, int, np.ndarray, np.ndarray | None]] = []
        self._count = 0
        self._everyone = np.arange(self.n)
        index = {a: i for i, a in enumerate(ids)}
        # per partition: (from tick, until tick, group of each agent; -1: in no group)
        self._cuts: list[tuple[int, int, np.ndarray]] = []
        for ev in net.events:
            group = np.full(self.n, -1)
            for g, members in enumerate(ev.groups):
                group[[index[a] for a in members]] = g
            self._cuts.append((round(ev.t_s / dt_s), round((ev.t_s + ev.duration_s) / dt_s), group))

    @property
    def plain(self) -> bool:
        """No loss, no jitter, no partition: every publication reaches every other agent after the one delay."""
        return self.net.loss == 0.0 and self.net.jitter_s == 0.0 and not self._cuts

    @property
    def max_delay_ticks(self) -> int:
        """The longest a publication can take, in ticks."""
        return max(1, round(((self.net.delay_s or 0.0) + self.net.jitter_s) / self.dt_s)) + 1

    def send_round(self, tick: int, n: int) -> None:
        """The publications of agents 0..n-1 at `tick`: one delivery of them all, or per sender as modelled."""
        if self.plain:
            self._count += 1
            heapq.heappush(self._heap, (tick + self.delay_ticks, self._count, tick, np.arange(n), None))
            return
        for j in range(n):
            self.send(tick, j)

    def send(self, tick: int, sender: int) -> None:
        """A publication of agent `sender` at `tick`: queue its deliveries (per group of equal delay)."""
        receivers = self._everyone
        keep = np.ones(self.n, dtype=bool)
        keep[sender] = False
        for t0, t1, group in self._cuts:
            if t0 <= tick < t1 and group[sender] >= 0:
                keep &= (group < 0) | (group == group[sender])
        if self.net.loss > 0.0:
            keep &= self._rng.random(self.n) >= self.net.loss
        if self.net.jitter_s > 0.0:
            jitter = self._rng.uniform(-self.net.jitter_s, self.net.jitter_s, self.n)
            ticks = np.maximum(1, np.round(((self.net.delay_s or 0.0) + jitter) / self.dt_s).astype(np.int64))
        else:
            ticks = np.full(self.n, self.delay_ticks)
        receivers = receivers[keep]
        ticks = ticks[keep]
        senders = np.array([sender])
        for d in np.unique(ticks):
            self._count += 1
            heapq.heappush(self._heap, (tick + int(d), self._count, tick, senders, receivers[ticks == d]))

    def due(self, tick: int) -> list[tuple[int, np.ndarray, np.ndarray | None]]:
        """The deliveries due by `tick`, in the order they were sent: (tick sent, senders, receivers).

        Receivers None: every agent but the sender (a plain network's round).
        """
        out = []
        while self._heap and self._heap[0][0] <= tick:
            _, _, sent, senders, receivers = heapq.heappop(self._heap)
            out.append((sent, senders, receivers))
        return out
