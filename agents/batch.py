"""The agents of one process in arrays: `CoreBatch` holds N agents' state and ticks them in one compiled call.

A lockstep run (every agent of a scenario) and a host process (`swarm launch --agents-per-process`)
keep their agents in one batch; a lone agent is a batch of one. The per-agent state lives in a few
arrays (`agents.tick`'s columns), the neighbour tables in a `swarm.world.neighbourhood.Tables` of N
receivers, the vehicles in rows of `xs`. The tick (vehicle, modes and Algorithm 1 for every agent)
is one numba call (`agents.tick.tick_all`); only what is rare stays in Python, per agent: commands,
obstacles, membership, a restart's handover, and the states the runtime publishes.

`AgentCore` is one agent's face on a batch (agents/core.py). The rules themselves are documented in
`AgentCore`, `agents.goals` and `agents.uncertainty`; this module only holds them in arrays.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Sequence

import numpy as np

from agents import tick as tk
from agents.batch_fence import BatchFence
from agents.batch_states import BatchStates
from agents.config import AgentConfig
from agents.handover import MissionMemory
from agents.heard import HeardLog
from agents.inbox import PackedState, state_row, take_pairs
from agents.plan_times import PlanTimes
from agents.ratelog import RateLimitedLog
from agents.rules import AIRBORNE_Z_M
from agents.uncertainty import peer_lag_s
from agents.vehicle import Vehicle, VehicleRefused
from sim.quadrotor import Quadrotor
from sim.ready import VehicleHealth
from sim.state import N_STATE, make_state
from swarm.pso.params import default_radius_m
from swarm.wire import keys
from swarm.wire.messages import (
    BadMessage,
    EstopCmd,
    LandCmd,
    PushCmd,
    Refusal,
    StateMsg,
    TakeoffCmd,
    TargetCmd,
    decode_command,
    decode_obstacle,
)
from swarm.world.fence import Fence
from swarm.world.neighbourhood import (
    AHEAD,
    CHECK_AHEAD,
    CHECK_ALL,
    CHECK_RESTART,
    FULL,
    HEARD_FLAGS,
    REFUSED,
    RESTART,
    T_LOST,
    T_RX,
    TAKEN,
    Tables,
    find_slot,
    hold_out,
    readmit_peer,
    remove_slot,
    renew_peer,
    update_slot,
)
from swarm.world.obstacles import ObstacleMap

log = logging.getLogger("swarm.agent")

SEEN_CMDS = 256  # how many recent cmd_ids are remembered for idempotence
LIMIT_LOG_S = 5.0  # a bound that refuses input says so at most this often per agent
PARALLEL_MIN = 16  # from this many agents a tick runs on every core
_MODE = {name: k for k, name in enumerate(tk.MODE_NAMES)}


def _config_row(cfg: AgentConfig) -> list[float]:
    """The configuration's scalars, in `agents.tick`'s C_* order."""
    p = cfg.params
    row = [0.0] * tk.NC
    row[tk.C_STALE], row[tk.C_KEEP], row[tk.C_LOST] = cfg.stale_s, cfg.keep_s, cfg.lost_s
    row[tk.C_PEER_SPEED], row[tk.C_PEER_ACCEL] = cfg.peer_speed_mps, cfg.peer_accel_mps2
    row[tk.C_SLOW_UNC], row[tk.C_HOLD_UNC] = cfg.slow_uncertainty_m, cfg.hold_uncertainty_m
    row[tk.C_HEAR], row[tk.C_CLIMB] = cfg.hear_m, cfg.climb_rate_mps
    row[tk.C_C], row[tk.C_RANGE], row[tk.C_TAU], row[tk.C_DOBS] = p.c_m, p.range_m, p.tau_s, p.d_obs_m
    row[tk.C_DDIJ], row[tk.C_CLEAR], row[tk.C_MARGIN] = p.dd_ij_m, p.clear_m, p.guard_margin_m
    row[tk.C_OBS_GUARD], row[tk.C_HMAX], row[tk.C_GAIN] = p.obstacle_guard_m, p.h_max_m, p.pass_gain
    row[tk.C_GUARD], row[tk.C_KEEP_APART], row[tk.C_WARM] = float(p.guard), float(p.keep_apart), float(p.warm_start)
    row[tk.C_NP], row[tk.C_NI], row[tk.C_NPOL] = p.n_particles, p.n_iters, p.n_polish
    row[tk.C_ROUTE] = cfg.route_clear_m
    row[tk.C_ESTOP] = cfg.estop_descent_mps
    row[tk.C_LOSS], row[tk.C_LOSS_LAND] = cfg.link_loss_s, cfg.link_loss_land_s
    row[tk.C_LOSS_ACT] = ("hold", "land", "return").index(cfg.link_loss_action)
    row[tk.C_BATT_WARN], row[tk.C_BATT_CRIT] = cfg.battery_warning, cfg.battery_critical
    row[tk.C_CHECKS] = freshness_checks(cfg)
    return row


def freshness_checks(cfg: AgentConfig) -> int:
    """The checks `update_slot` makes of a peer's state for this agent: all, but those a test tool switched off."""
    checks = CHECK_ALL
    if cfg.weakened("freshness"):
        checks &= ~CHECK_AHEAD
    if cfg.weakened("seq_restart"):
        checks &= ~CHECK_RESTART
    return checks


def _refusal_reason(got: int, msg: StateMsg) -> str | None:
    """Why `update_slot` refused a state, for the counted rejections (None: a duplicate or late one, not counted)."""
    if got == AHEAD:
        return f"seq {msg.seq} or t_s {msg.t_s:.3f} runs further ahead of its last state than the time since explains"
    if got == RESTART:
        return f"seq {msg.seq} goes back (a restart) with no new liveliness token, within the peer's lease"
    return None


class CoreBatch(BatchStates, BatchFence):
    """N agents' cores: their state in arrays, their tick in one compiled call."""

    def __init__(
        self,
        cfgs: Sequence[AgentConfig],
        vehicles: Sequence[Vehicle] | None = None,
        capacity: int = 32,
        parallel: bool = True,
    ) -> None:
        """Agents of `cfgs`, each landed at its start with its vehicle (a simulated `Quadrotor` by default).

        The agents share one control period and one vehicle step; a `Quadrotor` keeps its state in the
        batch's row (`Quadrotor.attach`), any other vehicle is read and commanded around the tick.
        `parallel`: from PARALLEL_MIN agents a tick runs on every core (a host process among others,
        which each have their own cores to share, ticks on one thread).
        """
        if not cfgs:
            raise ValueError("a batch needs at least one agent")
        if len({c.control_rate_hz for c in cfgs}) != 1 or len({c.sim_dt_s for c in cfgs}) != 1:
            raise ValueError("the agents of a batch share one control_rate_hz and one sim_dt_s")
        n = len(cfgs)
        self.cfgs = list(cfgs)
        self.ids = [c.id for c in cfgs]
        self.index = {a: i for i, a in enumerate(self.ids)}
        self.control_dt_s = 1.0 / cfgs[0].control_rate_hz
        self.parallel = parallel
        self.sim_dt_s = cfgs[0].sim_dt_s
        self.tables = Tables(n, capacity)
        self.lock = threading.Lock()  # the tables: a state callback writes while the loop ticks
        self.xs = np.zeros((n, N_STATE))  # (N, 13) vehicles
        self.yaw = np.zeros((n, 1))  # (N, 1) held headings
        self.u = np.zeros((n, 4))  # (N, 4) last inputs
        self.fs = np.zeros((n, tk.NF))
        self.ist = np.zeros((n, tk.NI), dtype=np.int64)
        self.rng = np.array([tk.pcg_state(c.seed) for c in cfgs], dtype=np.uint64)  # (N, 4)
        self.pp = np.array([c.params.as_array() for c in cfgs])  # (N, N_PARAMS) planner vectors
        self.cf = np.array([_config_row(c) for c in cfgs])
        self.nbrs = np.full((n, capacity), -1, dtype=np.int64)  # the peers each planned with
        self.err = np.zeros(n, dtype=np.int64)
        self.max_transit = np.array([c.max_transit_s for c in cfgs])
        self._deferred: list[tuple[int, StateMsg, float, float]] = []  # `defer_state`, taken by `take_deferred`
        self._deferred_lock = threading.Lock()
        self.deferring = False  # states go through `defer_state` (a host's batch, agents.live.host)
        self.obstacles = ObstacleMap(limit=min(c.max_obstacles for c in cfgs))
        self.max_peers = [c.max_peers for c in cfgs]
        self._max_peers = np.array(self.max_peers, dtype=np.int64)
        self.vehicles = list(vehicles) if vehicles is not None else [Quadrotor(dt_s=self.sim_dt_s) for _ in cfgs]
        sim = [v for v in self.vehicles if isinstance(v, Quadrotor)]
        self.qp = (sim[0]._p if sim else Quadrotor()._p).copy()
        self.gains = (sim[0]._g if sim else Quadrotor()._g).copy()
        # per agent, in Python: what is rare
        self.cmd_id: list[str | None] = [None] * n
        self.refusal: list[Refusal | None] = [None] * n  # the last command each refused, and why
        self.fence = Fence()  # the geofence in force for every agent of the batch (agents.batch_fence)
        self.seen: list[deque[str]] = [deque(maxlen=SEEN_CMDS) for _ in cfgs]
        self.members: list[set[str] | None] = [set() for _ in cfgs]  # None: everyone of `everyone` but itself
        self.everyone: frozenset[str] = frozenset()
        self.heard = HeardLog()  # the states the batch's takes accepted, folded into the memories when read
        self.memory = [MissionMemory(c.max_peers, self.heard) for c in cfgs]
        self.heard.memories = self.memory
        self.rejected = [0] * n
        self.deadline_misses = [0] * n
        self.seq = np.zeros(n, dtype=np.int64)  # the next state's seq of each agent
        self.pace = [1] * n
        self.impaired = [False] * n
        self.vehicle_health: list[VehicleHealth | None] = [None] * n  # set at each tick for a vehicle of its own
        self.plan_times = PlanTimes(n)  # each agent's recent plan durations [us]
        self.collect_plan_times = True
        self._reject_lock = threading.Lock()
        self._reject_log = [RateLimitedLog(log) for _ in cfgs]
        # what a bound refused (docs/contract.md, "Limits"): counted in `rejected` too, logged apart
        self.refused_obstacles = [0] * n
        self.refused_peers = [0] * n
        self._limit_log = [RateLimitedLog(log, period_s=LIMIT_LOG_S) for _ in cfgs]
        self._climb_log = [RateLimitedLog(log, period_s=5.0) for _ in cfgs]
        self._all = np.arange(n, dtype=np.int64)
        for i, (cfg, v) in enumerate(zip(cfgs, self.vehicles, strict=True)):
            self._start(i, cfg, v)

    def _start(self, i: int, cfg: AgentConfig, v: Vehicle) -> None:
        fs = self.fs[i]
        if isinstance(v, Quadrotor):
            if v._p.shape != self.qp.shape or not (np.array_equal(v._p, self.qp) and np.array_equal(v._g, self.gains)):
                raise ValueError("the simulated vehicles of a batch share one model and one controller")
            v.attach(self.xs[i], self.yaw[i], self.u[i])
            self.ist[i, tk.I_SIM] = 1
        v.reset((cfg.x0_m, cfg.y0_m, 0.0))
        if not isinstance(v, Quadrotor):
            self.xs[i] = make_state(v.pos_w, v.vel_w)
        fs[tk.F_REF : tk.F_REF + 3] = (cfg.x0_m, cfg.y0_m, 0.0)
        fs[tk.F_ALT] = cfg.takeoff_z_m
        fs[tk.F_HOVER : tk.F_HOVER + 2] = (cfg.x0_m, cfg.y0_m)
        fs[tk.F_LAST_PLAN] = -math.inf
        fs[tk.F_TGT : tk.F_TGT + 3] = math.nan
        fs[tk.F_RADIUS] = cfg.params.dd_ip_m
        fs[tk.F_HOLD : tk.F_HOLD + 2] = math.nan
        fs[tk.F_BEST_M] = math.inf
        fs[tk.F_CLOSEST] = math.inf
        fs[tk.F_SPEED] = 1.0
        fs[tk.F_POS : tk.F_POS + 3] = self.xs[i, :3]
        fs[tk.F_HEARD] = -math.inf  # alone until it hears a peer or the operator (no link to lose yet)
        fs[tk.F_HOME : tk.F_HOME + 2] = (cfg.x0_m, cfg.y0_m)
        fs[tk.F_BATTERY] = cfg.battery_start  # drained by the tick for a simulated vehicle only
        self.ist[i, tk.I_WAIT] = -1
        if not isinstance(v, Quadrotor):
            self._start_outside(i, v)
        if cfg.auto_takeoff:
            self.start_takeoff(i, cfg.takeoff_z_m)

    def _start_outside(self, i: int, v: Vehicle) -> None:
        """A vehicle of its own starts where it is, and keeps its altitude as the z reference if it is in the air.

        An agent restarted over a flying vehicle so takes it over without pulling it down first.
        """
        fs, pos = self.fs[i], v.pos_w
        fs[tk.F_REF : tk.F_REF + 2] = fs[tk.F_HOVER : tk.F_HOVER + 2] = pos[:2]
        if pos[2] > AIRBORNE_Z_M:
            fs[tk.F_ZREF] = fs[tk.F_REF + 2] = pos[2]
        self.vehicle_health[i] = v.health()

    # -- inputs ---------------------------------------------------------------------------------------
    def reject(self, i: int, now_s: float, key: str, reason: str) -> None:
        """Count and (rate-limited) log a bad message for agent i; nothing else changes."""
        with self._reject_lock:
            self.rejected[i] += 1
            self._reject_log[i].warn(now_s, "%s: rejected message on %s: %s", self.ids[i], key, reason)

    def refuse_over_limit(self, i: int, now_s: float, what: str, detail: str) -> None:
        """Agent i refused an input because a bound is reached (`what`: "obstacles" or "peers").

        Counted in `rejected` and in the bound's own counter; logged at most once per LIMIT_LOG_S
        with the count suppressed, so a flood costs one line per interval, not one per message.
        """
        with self._reject_lock:
            self.rejected[i] += 1
            if what == "obstacles":
                self.refused_obstacles[i] += 1
            else:
                self.refused_peers[i] += 1
            self._limit_log[i].warn(now_s, "%s: %s limit reached: %s", self.ids[i], what, detail)

    def _admit(self, i: int, agent_id: str, now_s: float, admitted: int = 0) -> bool:
        """Whether agent i's table may take a state of `agent_id` (the caller holds `lock`).

        A peer already in the table always may. A new one may while the table holds fewer than
        `max_peers` (`admitted`: new peers already let in for the same call, not yet stored); when
        it is full, the longest silent peer that is not a member (no liveliness token: a stranger)
        and has been silent for longer than `keep_s` gives way, so that ids heard once cannot keep
        out the genuine neighbours that come later. Else the state is refused and counted, and the
        id is not interned: a flood of new ids costs no memory.
        """
        t = self.tables
        if int(t.count[i]) + admitted < self.max_peers[i]:  # room: the common case, one comparison
            return True
        k = t.known(agent_id)
        if (k >= 0 and find_slot(t.count, t.peer, i, k) >= 0) or self._evict_silent_stranger(i, now_s):
            return True
        self.refuse_over_limit(i, now_s, "peers", f"{self.max_peers[i]} peers in the neighbour table; "
                               f"the state of {agent_id} is refused")  # fmt: skip
        return False

    def _evict_silent_stranger(self, i: int, now_s: float) -> bool:
        """Forget the longest silent non-member of agent i's table if silent for `keep_s` (the caller holds `lock`)."""
        t, cfg = self.tables, self.cfgs[i]
        n = int(t.count[i])
        rx = t.tf[i, :n, T_RX]
        silent = np.flatnonzero(now_s - rx > cfg.keep_s)
        members = self.member_set(i)
        for s in silent[np.argsort(rx[silent])]:
            k = int(t.peer[i, s])
            if t.names[k] not in members and t.tf[i, s, T_LOST] != t.tf[i, s, T_LOST]:  # not a lost neighbour
                remove_slot(t.count, t.peer, t.tf, t.seq, t.flags, i, k)
                self.memory[i].forget(t.names[k])
                planned = np.arange(self.nbrs.shape[1])[None, :] < self.ist[:, tk.I_NNB][:, None]
                t.release(k, self.nbrs[planned])
                return True
        return False

    def accept_state(self, i: int, msg: StateMsg, now_s: float, transit_s: float = 0.0) -> None:
        """A validated peer state for agent i (`AgentCore.accept_state`)."""
        cfg = self.cfgs[i]
        if msg.id == cfg.id:
            return
        transit_s = min(max(transit_s, 0.0), cfg.max_transit_s)
        lag_s = peer_lag_s(msg.health, cfg.keep_s)
        p, v, tgt = msg.pos_m, msg.vel_mps, msg.target_m
        gx, gy, gr = (math.nan, math.nan, math.nan) if tgt is None else (tgt[0], tgt[1], msg.radius_m)
        t = self.tables
        with self.lock:
            if not self._admit(i, msg.id, now_s):
                return
            k = t.peer_index(msg.id)
            while True:
                got = update_slot(t.count, t.peer, t.tf, t.seq, t.flags, t.gone, t.n_gone, i, k, now_s,
                                  p[0], p[1], p[2], v[0], v[1], v[2], msg.t_s, msg.seq, gx, gy, gr,
                                  msg.mode == "landed", transit_s, lag_s, cfg.max_transit_s, cfg.keep_s,
                                  int(self.cf[i, tk.C_CHECKS]))  # fmt: skip
                if got != FULL:
                    break
                self._reserve(t.capacity + 1)
            if got != TAKEN:
                why = _refusal_reason(got, msg)
                if why is not None:
                    self.reject(i, now_s, f"state of {msg.id}", why)
                return
            j = find_slot(t.count, t.peer, i, k)
            lost_at = t.tf[i, j, T_LOST]
            if lost_at == lost_at and now_s - lost_at > cfg.stale_s:  # heard again: it is back
                t.tf[i, j, T_LOST] = math.nan
        self.memory[i].heard(msg, now_s - transit_s)

    def defer_state(self, i: int, msg: StateMsg, now_s: float, transit_s: float = 0.0) -> None:
        """`accept_state` later, at the next `take_deferred` (before a batch's tick): from any thread.

        The table is read only by the tick, so a state taken at the tick with the time it arrived is
        what the planner would have seen; the states of all the batch's agents go in one compiled call.
        """
        if msg.id == self.ids[i]:
            return
        with self._deferred_lock:
            self._deferred.append((i, msg, now_s, transit_s))

    def take_deferred(self) -> None:
        """Every deferred state into the tables, in the order they came (`accept_state`'s rules)."""
        with self._deferred_lock:
            pend, self._deferred = self._deferred, []
        if not pend:
            return
        index: dict[int, int] = {}  # a state heard by several agents of the batch is one message
        msgs: list[StateMsg] = []
        which = np.empty(len(pend), dtype=np.int64)
        for p, (_i, msg, _now, _tr) in enumerate(pend):
            j = index.get(id(msg))
            if j is None:
                j = index[id(msg)] = len(msgs)
                msgs.append(msg)
            which[p] = j
        recv = np.array([e[0] for e in pend], dtype=np.int64)
        self.take_states(msgs, recv, which, np.array([e[2] for e in pend]), np.array([e[3] for e in pend]))

    def take_states(
        self,
        msgs: Sequence[StateMsg | PackedState],
        recv: np.ndarray,
        which: np.ndarray,
        now_s: np.ndarray,
        transit_s: np.ndarray,
        rows: np.ndarray | None = None,
    ) -> None:
        """Pair p: agent recv[p] takes msgs[which[p]], received at now_s[p] after transit_s[p], in pair order.

        `accept_state`'s rules for every pair, in one compiled call: the same tables, counts and
        rejections as `accept_state` pair by pair. A message is decoded into its row once, however
        many agents take it (`rows`: the messages' rows, `state_row` of each, when the caller has
        them; a `PackedState` needs its row there). A pair whose receiver is the message's sender is
        left out.
        """
        if len(recv) == 0:
            return
        t = self.tables
        kof_m = np.array([t.peer_index(m.id) for m in msgs], dtype=np.int64)
        own = np.array([self.index.get(m.id, -1) for m in msgs], dtype=np.int64)
        keep = own[which] != recv
        if not keep.all():
            recv, which, now_s, transit_s = recv[keep], which[keep], now_s[keep], transit_s[keep]
            if len(recv) == 0:
                return
        near = t.count[: len(self.ids)] + np.bincount(recv, minlength=len(self.ids)) >= self._max_peers
        if near.any():  # a receiver near its bound: its new peers are admitted one by one
            with self.lock:
                keep = self._admit_pairs(msgs, recv, which, now_s, near)
            recv, which, now_s, transit_s = recv[keep], which[keep], now_s[keep], transit_s[keep]
            if len(recv) == 0:
                return
        rows_a = np.array([state_row(m) for m in msgs]) if rows is None else rows  # type: ignore[arg-type]
        seqs_a = np.array([m.seq for m in msgs], dtype=np.int64)
        kof = kof_m[which]
        got = np.zeros(len(recv), dtype=np.int64)
        with self.lock:
            p = 0
            while True:
                p = take_pairs(recv, which, kof, rows_a, seqs_a, now_s, transit_s, self.cf, self.max_transit, t.count,
                               t.peer, t.tf, t.seq, t.flags, t.gone, t.n_gone, got, p)  # fmt: skip
                if p == len(recv):
                    break
                self._reserve(t.capacity * 2)
        taken = got == TAKEN
        for p in np.flatnonzero(~taken & (got != REFUSED)):  # rare: a state refused for a reason
            i, msg = int(recv[p]), msgs[which[p]]
            why = _refusal_reason(int(got[p]), msg)
            if why is not None:
                self.reject(i, float(now_s[p]), f"state of {msg.id}", why)
        if not taken.any():
            return
        tr = recv[taken]
        sent = now_s[taken] - np.minimum(np.maximum(transit_s[taken], 0.0), self.max_transit[tr])
        self.heard.add(msgs, tr, which[taken], sent)  # into the memories when one is next read (agents.heard)

    def _admit_pairs(
        self, msgs: Sequence[StateMsg], recv: np.ndarray, which: np.ndarray, now_s: np.ndarray, near: np.ndarray
    ) -> np.ndarray:
        """Which pairs `_admit` lets in, for the receivers `near` their bound (the caller holds `lock`)."""
        keep = np.ones(len(recv), dtype=bool)
        new: dict[int, set[str]] = {}  # receiver -> the new peers let in by this call
        t = self.tables
        for p in np.flatnonzero(near[recv]):
            i, msg = int(recv[p]), msgs[which[p]]
            fresh = new.setdefault(i, set())
            if msg.id in fresh or self._admit(i, msg.id, float(now_s[p]), len(fresh)):
                k = t.known(msg.id)
                if k < 0 or find_slot(t.count, t.peer, i, k) < 0:
                    fresh.add(msg.id)
            else:
                keep[p] = False
        return keep

    def _reserve(self, needed: int) -> None:
        """Room for `needed` peers per agent (the tables and what each planned with)."""
        self.tables.reserve(needed)
        cap = self.tables.capacity
        if self.nbrs.shape[1] < cap:
            grow = np.full((self.nbrs.shape[0], cap - self.nbrs.shape[1]), -1, dtype=np.int64)
            self.nbrs = np.concatenate([self.nbrs, grow], axis=1)

    def peer_joined(self, i: int, agent_id: str) -> None:
        """Liveliness said `agent_id` is alive (agent i's own id is ignored).

        A peer that was not a member (it left, or was never heard of) declared a new token, as a
        restarted process does: its next state may restart its seq (`update_slot`). A token a member
        already holds renews nothing.
        """
        if agent_id == self.ids[i]:
            return
        members = self.member_set(i)
        renewed = agent_id not in members
        members.add(agent_id)
        self.ist[i, tk.I_MEMBERS] = len(self.members[i] or ())
        t = self.tables
        with self.lock:
            k = t.known(agent_id)
            if k >= 0:
                readmit_peer(t.gone, t.n_gone, i, k)
                if renewed:
                    renew_peer(t.count, t.peer, t.flags, i, k)
                j = find_slot(t.count, t.peer, i, k)
                if j >= 0:
                    t.tf[i, j, T_LOST] = math.nan

    def join_everyone(self) -> None:
        """Every agent of the batch is alive to every other (a lockstep run's start: `peer_joined` for each pair).

        The members are kept as one shared set until an agent's own changes (no N x N sets).
        """
        self.everyone = frozenset(self.ids)
        self.members = [None] * len(self.ids)
        self.ist[:, tk.I_MEMBERS] = len(self.ids) - 1

    def member_set(self, i: int) -> set[str]:
        """The peers liveliness says are alive, as agent i heard (its own set from now on)."""
        got = self.members[i]
        if got is None:
            got = self.members[i] = set(self.everyone - {self.ids[i]})
        return got

    def fleet_size(self, i: int) -> int:
        """How many agents agent i knows of: itself, the members and any other peer in its table."""
        got = self.members[i]
        members = got if got is not None else self.everyone
        extra = sum(1 for p in self.peer_ids(i) if p not in members and p != self.ids[i])
        return 1 + len(members) - (got is None) + extra

    def peer_left(self, i: int, agent_id: str, now_s: float) -> None:
        """Liveliness said `agent_id` is gone (`AgentCore.peer_left`)."""
        cfg, t = self.cfgs[i], self.tables
        self.member_set(i).discard(agent_id)
        self.ist[i, tk.I_MEMBERS] = len(self.members[i] or ())
        x, y = self.fs[i, tk.F_POS], self.fs[i, tk.F_POS + 1]
        with self.lock:
            k = t.peer_index(agent_id)
            j = find_slot(t.count, t.peer, i, k)
            silent_near = False
            if j >= 0:
                f = t.tf[i, j]
                d2 = (f[0] - x) ** 2 + (f[1] - y) ** 2
                silent = now_s - f[6]
                range_m = self.cfgs[i].params.range_m
                silent_near = bool(
                    d2 <= range_m * range_m and cfg.stale_s < silent <= cfg.lost_s and not t.flags[i, j] & HEARD_FLAGS
                )
            if silent_near:
                t.tf[i, j, T_LOST] = now_s
            else:
                remove_slot(t.count, t.peer, t.tf, t.seq, t.flags, i, k)
                t.reserve_gone()
                hold_out(t.gone, t.n_gone, i, k, now_s, cfg.stale_s)
        self.memory[i].departed(agent_id, now_s, self.member_set(i))

    def handle_command(self, i: int, key: str, payload: bytes, now_s: float) -> None:
        """A fleet or own command for agent i; a repeated cmd_id is ignored so that senders may retry."""
        cfg = self.cfgs[i]
        try:
            fleet, agent, verb = keys.parse_cmd_key(key)
            if fleet != cfg.fleet or agent not in (None, cfg.id):
                raise BadMessage("command key is not for this agent")
            cmd = decode_command(verb, payload)
        except ValueError as exc:
            self.reject(i, now_s, key, str(exc))
            return
        seen = cmd.cmd_id in self.seen[i]
        if seen and not isinstance(cmd, EstopCmd):  # an emergency stop is obeyed whenever it comes
            return
        if not seen:
            self.seen[i].append(cmd.cmd_id)
            if agent is None:  # its id is handed over to restarted agents (agents.handover)
                self.memory[i].fleet_seen(cmd.cmd_id)
        if agent is None and not isinstance(cmd, PushCmd):  # served to late joiners (docs/network.md)
            self.memory[i].fleet_command(key, payload, cmd.cmd_id, now_s)
        why = self.refuses(i, cmd)
        if why is not None:  # not taken: its cmd_id never shows as accepted, the refusal says why
            self.refuse(i, cmd.cmd_id, why)
            return
        taken, self.cmd_id[i] = self.cmd_id[i], cmd.cmd_id
        try:
            self.apply_command(i, cmd)
        except VehicleRefused as exc:  # e.g. a push to a vehicle behind an autopilot: counted, and said why
            self.cmd_id[i] = taken
            self.reject(i, now_s, key, str(exc))
            self.refuse(i, cmd.cmd_id, str(exc))

    def mark_seen(self, i: int, cmd_ids: Sequence[str]) -> None:
        """Command ids agent i ignores from now on, as if it had taken them (handed over at its restart)."""
        seen = self.seen[i]
        for c in dict.fromkeys(cmd_ids):
            if c not in seen:
                seen.append(c)

    def apply_command(self, i: int, cmd: TargetCmd | PushCmd | TakeoffCmd | LandCmd | EstopCmd) -> None:
        """What a validated command does to agent i."""
        fs = self.fs[i]
        mode = self.ist[i, tk.I_MODE]
        if isinstance(cmd, EstopCmd):
            self.estop(i)
        elif isinstance(cmd, TargetCmd):
            if cmd.z_m is not None:
                fs[tk.F_ALT] = cmd.z_m  # the z ramp of the tick moves the reference there
            n_agents = self.fleet_size(i)
            fs[tk.F_RADIUS] = cmd.radius_m if cmd.radius_m is not None else default_radius_m(n_agents)
            fs[tk.F_TGT : tk.F_TGT + 3] = (cmd.x_m, cmd.y_m, fs[tk.F_ALT])
            fs[tk.F_BEST_M] = math.inf  # progress towards the new target is measured afresh
            fs[tk.F_LAST_PLAN] = -math.inf  # plan at the next tick
        elif isinstance(cmd, PushCmd):
            cmd = self.push_inside(i, cmd)  # a push that would carry it out of the fence ends at its margin
            self.vehicles[i].push(cmd.dpos_m or (0.0, 0.0, 0.0), cmd.dvel_mps or (0.0, 0.0, 0.0))
            fs[tk.F_LAST_PLAN] = -math.inf
        elif isinstance(cmd, TakeoffCmd):
            fs[tk.F_ALT] = cmd.z_m
            self.ist[i, tk.I_ESTOP] = 0  # the one way out of an emergency stop
            if mode in (tk.M_LANDED, tk.M_LANDING):
                self.start_takeoff(i, cmd.z_m)
        elif isinstance(cmd, LandCmd) and mode != tk.M_LANDED:
            self.land_here(i)

    def heard_operator(self, i: int, now_s: float, gone: bool = False) -> None:
        """The operator's heartbeat reached agent i (`gone`: its tool closed and said goodbye).

        A heartbeat counts as hearing someone for the link-loss failsafe. A goodbye with no peer in the
        table makes the agent alone again (not cut off): an operator who closes their tool is no link loss.
        """
        fs = self.fs[i]
        if not gone:
            fs[tk.F_HEARD] = max(fs[tk.F_HEARD], now_s)
        elif self.tables.count[i] == 0:
            fs[tk.F_HEARD] = -math.inf

    def land_here(self, i: int) -> None:
        """Agent i descends where its vehicle is (its horizontal reference held there)."""
        fs = self.fs[i]
        self.ist[i, tk.I_MODE] = tk.M_LANDING
        pos = self.vehicles[i].pos_w
        fs[tk.F_HOVER], fs[tk.F_HOVER + 1] = float(pos[0]), float(pos[1])
        fs[tk.F_REF : tk.F_REF + 2] = fs[tk.F_HOVER : tk.F_HOVER + 2]

    def estop(self, i: int) -> None:
        """Emergency stop of agent i: no more plans, descend at once at `estop_descent_mps`, motors off on the ground.

        It stays down, whatever target comes, until a takeoff command; its health says "estop". A vehicle
        behind an autopilot is also stopped by the autopilot's own means at once (`Vehicle.emergency_stop`).
        """
        self.ist[i, tk.I_ESTOP] = 1
        self.vehicles[i].emergency_stop()
        if self.ist[i, tk.I_MODE] != tk.M_LANDED:
            self.land_here(i)

    def start_takeoff(self, i: int, z_m: float) -> None:
        """Agent i takes off to `z_m` from where its vehicle is (not under an emergency stop)."""
        if self.ist[i, tk.I_ESTOP] == 1:
            return
        fs = self.fs[i]
        self.ist[i, tk.I_MODE] = tk.M_TAKEOFF
        fs[tk.F_ALT] = z_m
        pos = self.vehicles[i].pos_w
        fs[tk.F_HOME], fs[tk.F_HOME + 1] = float(pos[0]), float(pos[1])
        fs[tk.F_HOVER], fs[tk.F_HOVER + 1] = float(pos[0]), float(pos[1])
        fs[tk.F_REF : tk.F_REF + 2] = fs[tk.F_HOVER : tk.F_HOVER + 2]

    def handle_obstacle(self, key: str, payload: bytes | None, now_s: float, agents: Sequence[int] = ()) -> None:
        """An obstacle put (payload) or delete (None), for the whole batch; a bad one is refused by `agents`."""
        try:
            oid = keys.parse_obstacle_key(key, self.cfgs[0].fleet)
            if payload is None:
                self.obstacles.delete(oid)
            else:
                obs = decode_obstacle(payload)
                if not self.obstacles.put(oid, obs):
                    for i in agents or range(len(self.ids)):
                        self.refuse_over_limit(i, now_s, "obstacles", f"{self.obstacles.limit} obstacles known; "
                                               f"obstacle {oid} is refused")  # fmt: skip
                    return
        except ValueError as exc:
            for i in agents or range(len(self.ids)):
                self.reject(i, now_s, key, str(exc))
            return
        if payload is not None:
            self.fs[:, tk.F_LAST_PLAN] = -math.inf

    # -- time -----------------------------------------------------------------------------------------
    def tick(self, now_s: float, periods: int = 1, agents: np.ndarray | None = None) -> None:
        """Advance `agents` (default: all) by `periods` control periods: fly towards the reference, then plan."""
        rows = self._all if agents is None else agents
        dt = self.control_dt_s * periods
        n_steps = round(dt / self.sim_dt_s)
        for i in rows[self.ist[rows, tk.I_SIM] == 0]:  # a vehicle of its own: read what it reports
            v = self.vehicles[i]
            self.xs[i, :3], self.xs[i, 3:6], self.xs[i, 6:10] = v.pos_w, v.vel_w, v.quat_wxyz
            self.vehicle_health[i] = v.health()
        t = self.tables
        if int(t.n_gone.max(initial=0)) + 1 >= t.gone.shape[1]:
            t.reserve_gone()
        parallel = self.parallel and len(rows) >= PARALLEL_MIN
        kernel = tk.tick_all if parallel else tk.tick_each
        obs, n_obs = self.obstacles.arrays()
        with self.lock:
            # the vehicles and modes of all, then the plans due, so that the plans are timed on their own
            kernel(rows, now_s, dt, n_steps, self.xs, self.yaw, self.u, self.fs, self.ist, self.rng, self.pp,
                   self.cf, self.nbrs, t.count, t.peer, t.tf, t.seq, t.flags, t.gone, t.n_gone, obs, n_obs,
                   self.fence.rows, self.qp, self.gains, self.sim_dt_s, self.err, False)  # fmt: skip
            t0 = time.perf_counter()
            if (self.ist[rows, tk.I_PLANNED] == tk.P_DUE).any():
                plan = tk.plan_due if parallel else tk.plan_due_each
                plan(rows, now_s, self.fs, self.ist, self.rng, self.pp, self.cf, self.nbrs, t.count, t.peer, t.tf,
                     t.seq, t.flags, t.gone, t.n_gone, obs, n_obs, self.fence.rows)  # fmt: skip
            elapsed_us = (time.perf_counter() - t0) * 1e6
        self._after_tick(rows, now_s, dt, elapsed_us)

    def plan_now(self, i: int, now_s: float, pos: np.ndarray) -> None:
        """Agent i plans at once from its vehicle at `pos` (3,), whatever Algorithm 1's trigger says."""
        self.fs[i, tk.F_POS : tk.F_POS + 3] = pos
        t = self.tables
        obs, n_obs = self.obstacles.arrays()
        with self.lock:
            tk.plan_agent(i, now_s, self.fs, self.ist, self.rng, self.pp, self.cf, self.nbrs, t.count, t.peer, t.tf,
                          t.seq, t.flags, t.gone, t.n_gone, obs, n_obs, self.fence.rows)  # fmt: skip

    def _after_tick(self, rows: np.ndarray, now_s: float, dt: float, elapsed_us: float) -> None:
        ist = self.ist
        bad = rows[self.err[rows] != 0]
        if len(bad):
            i = int(bad[0])
            raise ValueError(f"{self.ids[i]}: ref_pos_w must be 3 finite numbers, got {self.fs[i, :3]!r}")
        if self.collect_plan_times:
            planned = rows[ist[rows, tk.I_PLANNED] == 1]
            if len(planned):
                self.plan_times.add(planned, elapsed_us / len(planned))
        waiting = rows[ist[rows, tk.I_WAIT] >= 0]
        for i in waiting:
            above = self.tables.names[self.tables.peer[i, ist[i, tk.I_WAIT]]]
            self._climb_log[i].warn(now_s, "%s: waits to take off: %s flies above", self.ids[i], above)
        for i in rows[ist[rows, tk.I_SIM] == 0]:  # a vehicle of its own: command it
            self.vehicles[i].step(self.fs[i, tk.F_REF : tk.F_REF + 3].copy(), dt, ist[i, tk.I_MODE] != tk.M_LANDED)
