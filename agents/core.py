"""The agent as a pure state machine: bytes from the network in, one `tick` at a time, state out.

`AgentCore` does no I/O and reads no clock: every input carries `now_s`. The lockstep simulator
and the real-time Zenoh runtime feed it the *same* bytes (state messages encoded exactly as on the
wire), so what is tested in one process is what flies over the network.

Per tick (docs/paper.md, Algorithm 1): step the vehicle one control period towards the reference; if
any known neighbour is closer than c, or tau has passed since the last plan, find the neighbours
within range l, sense the obstacles within d_obs, minimise L_i(h) with the PSO and set the new
reference Y_d(t + tau) = Y(t) + h* (eq. 8, from the *measured* position).

Its state is a few records that other modules read: `flight` (what the vehicle is asked to do),
`mission` (the target and the commands taken), `picture` (what the agent knows of the others and of
the world), `counters` and `loop` (how its own loop keeps time). They change only through the
methods below; `memory` (`agents.handover.MissionMemory`) is what it keeps for its peers' restarts.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from agents.config import AgentConfig
from agents.goals import GoalProgress, neighbour_terms, sharing
from agents.handover import MissionMemory
from agents.ratelog import RateLimitedLog
from agents.uncertainty import (
    AIRBORNE_Z_M,
    HEALTHY,
    Health,
    guard_uncertain,
    keep_apart,
    lateness_factor,
    peer_lag_s,
    takeoff_clearance_m,
)
from agents.vehicle import Vehicle
from swarm.pso.params import default_radius_m
from swarm.pso.planner import PsoPlanner, should_plan
from swarm.wire import keys
from swarm.wire.messages import (
    BadMessage,
    HealthMsg,
    LandCmd,
    PushCmd,
    StateMsg,
    TakeoffCmd,
    TargetCmd,
    decode_command,
    decode_obstacle,
    parse_state,
)
from swarm.world.neighbourhood import NeighbourTable
from swarm.world.obstacles import ObstacleMap

log = logging.getLogger("swarm.agent")

LAND_Z_M = 0.03  # below this in `landing` the motors stop
TAKEOFF_TOL_M = 0.1  # `takeoff` becomes `flying` within this of the takeoff altitude
SEEN_CMDS = 256  # how many recent cmd_ids are remembered for idempotence
PLAN_TIMES_KEPT = 20_000  # plan durations kept for statistics (a bounded memory)


def publication_due(tick_before: int, tick_after: int, cfg: AgentConfig) -> bool:
    """True when a state publication falls in ticks (tick_before, tick_after]: state_rate_hz on average.

    tick_before < 0 (before the first tick) publishes; with a 50 Hz loop and 20 Hz states the gaps
    alternate 2 and 3 ticks.
    """
    if tick_before < 0:
        return True
    ratio = cfg.state_rate_hz / cfg.control_rate_hz
    return math.floor(tick_after * ratio + 1e-9) > math.floor(tick_before * ratio + 1e-9)


@dataclass
class Flight:
    """What the vehicle is asked to do: its mode, the reference its controller tracks, its altitude."""

    mode: str  # messages.Mode: "landed", "takeoff", "flying", "landing"
    ref_m: np.ndarray  # (3,) what the controller tracks
    alt_m: float  # the altitude in force
    z_ref_m: float = 0.0  # ramped towards alt_m (takeoff) or 0 (landing)
    hover_xy: tuple[float, float] = (0.0, 0.0)  # held when there is no target
    last_plan_s: float = -math.inf


@dataclass
class Mission:
    """The agent's own target and the commands it took."""

    radius_m: float  # dd_ip around the target
    target_m: tuple[float, float, float] | None = None
    cmd_id: str | None = None  # the last command taken (published in every state)
    seen: deque[str] = field(default_factory=lambda: deque(maxlen=SEEN_CMDS))  # recent cmd_ids (idempotence)
    goal_status: str = "none"  # messages.GoalStatus, published in every state
    progress: GoalProgress = field(default_factory=GoalProgress)  # towards the own target (agents/goals.py)
    hold_xy: tuple[float, float] | None = None  # where an unreachable target is waited for


@dataclass
class Picture:
    """What the agent knows of the others and of the world, at its last plan."""

    table: NeighbourTable = field(default_factory=NeighbourTable)
    obstacles: ObstacleMap = field(default_factory=ObstacleMap)
    members: set[str] = field(default_factory=set)  # peers known alive (liveliness), excluding self
    lost: dict[str, float] = field(default_factory=dict)  # peer gone from liveliness while it flew near -> when
    neighbours: tuple[str, ...] = ()  # the peers planned with at the last plan
    health: Health = HEALTHY  # agents.uncertainty.Health at the last plan
    closest_m: float = math.inf  # the closest fresh neighbour seen at any plan (its last state)


@dataclass
class Counters:
    """What the agent counts (published in its state and its stats)."""

    seq: int = 0
    cost: float = 0.0  # L_i(h*) of the last plan
    rejected: int = 0
    deadline_misses: int = 0
    plans: int = 0
    kept_apart: int = 0  # plans whose step keep_apart changed
    evictions: int = 0  # ... of which it stepped away from a peer on the ground
    plan_times_us: deque[float] = field(default_factory=lambda: deque(maxlen=PLAN_TIMES_KEPT))


@dataclass
class LoopHealth:
    """How the agent's own loop keeps time (the loop reports it, `agents.live.loop`)."""

    lateness_s: float = 0.0  # the loop's lateness at its last late period; it fades
    pace: int = 1  # control periods per wake-up of the loop (agents.live.loop.Pace)
    impaired: bool = False  # the receive path emulates a bad network (`swarm agent --impair`)


class AgentCore:
    """One agent's autonomy: its vehicle, its planner, its view of the fleet and of the world."""

    def __init__(self, cfg: AgentConfig, vehicle: Vehicle, planner: PsoPlanner | None = None) -> None:
        """Put `vehicle` landed at the configured start; `planner` defaults to a PSO seeded from `cfg.seed`."""
        self.cfg = cfg
        self.vehicle = vehicle
        self.params = cfg.params
        self.planner = planner or PsoPlanner(cfg.params, seed=cfg.seed)
        self.control_dt_s = 1.0 / cfg.control_rate_hz
        vehicle.reset((cfg.x0_m, cfg.y0_m, 0.0))
        self.flight = Flight(
            "landed", np.array([cfg.x0_m, cfg.y0_m, 0.0]), cfg.takeoff_z_m, hover_xy=(cfg.x0_m, cfg.y0_m)
        )
        self.mission = Mission(radius_m=cfg.params.dd_ip_m)
        self.picture = Picture()
        self.counters = Counters()
        self.loop = LoopHealth()
        self.memory = MissionMemory()
        self._reject_lock = threading.Lock()  # the loop (commands) and a state callback both reject
        self._reject_log = RateLimitedLog(log)
        self._climb_log = RateLimitedLog(log, period_s=5.0)
        self._pos = self.vehicle.pos_w
        if cfg.auto_takeoff:
            self._start_takeoff(cfg.takeoff_z_m)

    # -- inputs -------------------------------------------------------------------------------
    def reject(self, now_s: float, key: str, reason: str) -> None:
        """Count and (rate-limited) log a bad message; nothing else changes (docs/contract.md, "Bad input")."""
        with self._reject_lock:
            self.counters.rejected += 1
            self._reject_log.warn(now_s, "%s: rejected message on %s: %s", self.cfg.id, key, reason)

    def handle_state(self, key: str, payload: bytes, now_s: float, sender_clock: bool = False) -> None:
        """A peer's state from the wire: validated, checked against its key, stored in the table.

        `sender_clock`: the senders' t_s are on this agent's clock (lockstep, a what-if replay), so the
        state's transit time is now_s - t_s.
        """
        try:
            msg = parse_state(key, payload, self.cfg.fleet)
        except ValueError as exc:
            self.reject(now_s, key, str(exc))
            return
        self.accept_state(msg, now_s, now_s - msg.t_s if sender_clock else 0.0)

    def accept_state(self, msg: StateMsg, now_s: float, transit_s: float = 0.0) -> None:
        """A state already validated by `parse_state` (the lockstep bus decodes each publication once).

        `transit_s`: how long it was on its way (the receiver's wall clock minus the sender's t_s),
        bounded to [0, max_transit_s]; it adds to the state's age (docs/network.md), and so does the
        lateness the peer reports of its own loop (``agents.uncertainty.peer_lag_s``).
        """
        if msg.id == self.cfg.id:  # our own publication comes back through Zenoh's local delivery
            return
        transit_s = min(max(transit_s, 0.0), self.cfg.max_transit_s)
        pic = self.picture
        if pic.table.update(msg, now_s, transit_s, peer_lag_s(msg.health, self.cfg.keep_s)):
            self.memory.heard(msg, now_s - transit_s)
            lost_at = pic.lost.get(msg.id) if pic.lost else None
            if lost_at is not None and now_s - lost_at > self.cfg.stale_s:  # heard again: it is back
                pic.lost.pop(msg.id, None)

    def adopt_mission(self, msg: StateMsg, now_s: float) -> bool:
        """Take over the mission of our own last state, as a neighbour remembered it (restart, late join).

        Only before any command reached this agent: its target, radius and altitude, a land order
        (landing or landed: stay down), or a flight (take off again to its altitude). The command id
        is marked seen, so a retry of the same command is not applied twice. True if adopted.
        """
        m, f = self.mission, self.flight
        if m.cmd_id is not None or msg.id != self.cfg.id or msg.cmd_id is None:
            return False
        m.cmd_id = msg.cmd_id
        m.seen.append(msg.cmd_id)
        if msg.target_m is not None:
            m.target_m, m.radius_m = tuple(msg.target_m), msg.radius_m  # type: ignore[assignment]
            f.alt_m = msg.target_m[2]
            f.last_plan_s = -math.inf
            m.progress.reset()
        if msg.mode in ("flying", "takeoff") and f.mode in ("landed", "landing"):
            self._start_takeoff(msg.target_m[2] if msg.target_m is not None else max(msg.pos_m[2], LAND_Z_M * 10))
        elif msg.mode in ("landing", "landed") and f.mode != "landed":
            f.mode = "landing"
        log.info("%s: adopted the mission of its last state (cmd %s, %s)", self.cfg.id, msg.cmd_id, msg.mode)
        return True

    def adopt_fleet_command(self, key: str, payload: bytes, now_s: float) -> bool:
        """Take the fleet command in force that the others answered a late joiner with; True if taken."""
        self.handle_command(key, payload, now_s)
        self.memory.taken_at_join()  # issued earlier: the states we hear show what followed
        return self.mission.cmd_id is not None

    def peer_joined(self, agent_id: str) -> None:
        """Liveliness said `agent_id` is alive (our own id is ignored): a member, its states taken at once."""
        if agent_id != self.cfg.id:
            pic = self.picture
            pic.members.add(agent_id)
            pic.table.readmit(agent_id)
            pic.lost.pop(agent_id, None)

    def peer_left(self, agent_id: str, now_s: float) -> None:
        """Liveliness said `agent_id` is gone: it leaves the neighbourhood at once.

        A state of it that was still on its way when the DELETE came does not bring it back (for
        `stale_s`). A process that ends (cleanly, or killed: its sessions close) leaves while its
        state is fresh. But a peer whose state had stopped coming before it left, while it flew within
        range, went because its lease ran out: a broken link or a frozen host, with its vehicle still in
        the air. It is *lost*, not absent: kept clear of, with the uncertainty of its age, until it is
        heard again or `lost_s` has passed, and no longer one of `neighbours` (docs/network.md).
        """
        pic, cfg = self.picture, self.cfg
        pic.members.discard(agent_id)
        x, y = self.position_xy
        if pic.table.silent_near(agent_id, x, y, self.params.range_m, now_s, cfg.stale_s, cfg.lost_s):
            pic.lost[agent_id] = now_s
        else:
            pic.table.remove(agent_id, now_s, hold_s=cfg.stale_s)
        self.memory.departed(agent_id, now_s, pic.members)

    def handle_command(self, key: str, payload: bytes, now_s: float) -> None:
        """A fleet or own command; a repeated cmd_id is ignored so that senders may retry."""
        try:
            fleet, agent, verb = keys.parse_cmd_key(key)
            if fleet != self.cfg.fleet or agent not in (None, self.cfg.id):
                raise BadMessage("command key is not for this agent")
            cmd = decode_command(verb, payload)
        except ValueError as exc:
            self.reject(now_s, key, str(exc))
            return
        m, f = self.mission, self.flight
        if cmd.cmd_id in m.seen:
            return
        m.seen.append(cmd.cmd_id)
        m.cmd_id = cmd.cmd_id
        if agent is None and not isinstance(cmd, PushCmd):  # served to late joiners (docs/network.md)
            self.memory.fleet_command(key, payload, cmd.cmd_id, now_s)
        if isinstance(cmd, TargetCmd):
            if cmd.z_m is not None:
                f.alt_m = cmd.z_m  # the z ramp in tick() moves the reference there
            n_agents = 1 + len(self.picture.members | set(self.picture.table.ids))
            m.radius_m = cmd.radius_m if cmd.radius_m is not None else default_radius_m(n_agents)
            m.target_m = (cmd.x_m, cmd.y_m, f.alt_m)
            m.progress.reset()  # progress towards the new target is measured afresh
            f.last_plan_s = -math.inf  # plan at the next tick
        elif isinstance(cmd, PushCmd):
            self.vehicle.push(cmd.dpos_m or (0.0, 0.0, 0.0), cmd.dvel_mps or (0.0, 0.0, 0.0))
            f.last_plan_s = -math.inf
        elif isinstance(cmd, TakeoffCmd):
            f.alt_m = cmd.z_m
            if f.mode in ("landed", "landing"):
                self._start_takeoff(cmd.z_m)
        elif isinstance(cmd, LandCmd):
            if f.mode != "landed":
                f.mode = "landing"
                pos = self.vehicle.pos_w
                f.hover_xy = (float(pos[0]), float(pos[1]))
                f.ref_m[:2] = f.hover_xy

    def handle_obstacle(self, key: str, payload: bytes | None, now_s: float) -> None:
        """An obstacle put (payload) or delete (None) on ``swarm/<fleet>/obstacle/<oid>``."""
        try:
            oid = keys.parse_obstacle_key(key, self.cfg.fleet)
            if payload is None:
                self.picture.obstacles.delete(oid)
                return
            self.picture.obstacles.put(oid, decode_obstacle(payload))
        except ValueError as exc:
            self.reject(now_s, key, str(exc))
            return
        self.flight.last_plan_s = -math.inf

    # -- what the loop reports ----------------------------------------------------------------------
    def late_period(self, lateness_s: float) -> None:
        """The loop woke `lateness_s` late: a deadline miss, and the lateness the health shows."""
        self.counters.deadline_misses += 1
        self.loop.lateness_s = max(lateness_s, self.loop.lateness_s)

    def punctual_period(self, fade: float) -> None:
        """The loop woke on time: the lateness shown fades by `fade` (it fades within about a second)."""
        self.loop.lateness_s *= fade

    def set_pace(self, pace: int) -> None:
        """The loop steps `pace` control periods per wake-up from now on (published in the health)."""
        self.loop.pace = pace

    def set_impaired(self, impaired: bool) -> None:
        """Whether the receive path emulates a bad network (published in the health)."""
        self.loop.impaired = impaired

    def resume(self, st: StateMsg) -> None:
        """Put the agent in the flight of state `st` at once (a what-if re-flight of an agent in the air)."""
        f, m = self.flight, self.mission
        self.vehicle.reset(st.pos_m, st.vel_mps)
        f.mode = st.mode if st.mode in ("flying", "landed") else "flying"
        f.alt_m = f.z_ref_m = st.pos_m[2] if st.mode != "landed" else 0.0
        f.ref_m = np.array(st.ref_m, dtype=float)
        m.target_m, m.radius_m = st.target_m, st.radius_m
        f.hover_xy = (st.pos_m[0], st.pos_m[1])
        self._pos = self.vehicle.pos_w

    # -- time ---------------------------------------------------------------------------------
    def tick(self, now_s: float, periods: int = 1) -> None:
        """Advance by `periods` control periods: fly towards the reference, then Algorithm 1."""
        f = self.flight
        dt = self.control_dt_s * periods
        if f.mode != "takeoff" or f.z_ref_m > 0.0 or self._clear_to_climb(now_s):
            self._ramp_z(dt)
        f.ref_m[2] = f.z_ref_m
        self.vehicle.step(f.ref_m, dt, motors_on=f.mode != "landed")
        self._pos = pos = self.vehicle.pos_w
        if f.mode == "takeoff" and abs(pos[2] - f.alt_m) < TAKEOFF_TOL_M:
            f.mode = "flying"
            f.last_plan_s = -math.inf
        elif f.mode == "landing" and pos[2] < LAND_Z_M and f.z_ref_m <= 0.0:
            f.mode = "landed"
        if f.mode == "flying" and self._should_plan(now_s, pos):
            self._plan(now_s, pos)

    def _clear_to_climb(self, now_s: float) -> bool:
        """Whether no neighbour flies within ``takeoff_clearance_m`` above a takeoff from the ground.

        The planner runs once the agent flies; until then it does not move sideways, so an agent whose
        vehicle is on the ground where a peer now hovers (a restart) waits there. The peer's own guard
        keeps it clear of a neighbour on the ground, so it moves off, and the agent then climbs.
        """
        x, y = self.position_xy
        clearance = takeoff_clearance_m(self.params)
        above = self.picture.table.airborne_within(x, y, clearance, now_s, self.cfg.stale_s, AIRBORNE_Z_M)
        if above is not None:
            self._climb_log.warn(now_s, "%s: waits to take off: %s flies above", self.cfg.id, above)
        return above is None

    def _ramp_z(self, dt: float) -> None:
        f = self.flight
        goal = 0.0 if f.mode in ("landing", "landed") else f.alt_m
        step = self.cfg.climb_rate_mps * dt
        f.z_ref_m = min(goal, f.z_ref_m + step) if goal > f.z_ref_m else max(goal, f.z_ref_m - step)

    def _start_takeoff(self, z_m: float) -> None:
        f = self.flight
        f.mode = "takeoff"
        f.alt_m = z_m
        pos = self.vehicle.pos_w
        f.hover_xy = (float(pos[0]), float(pos[1]))
        f.ref_m[:2] = f.hover_xy

    def _should_plan(self, now_s: float, pos: np.ndarray) -> bool:
        """Algorithm 1's trigger, ``swarm.pso.planner.should_plan``: every tau, and at once when a d_ij < c."""
        last = None if self.flight.last_plan_s == -math.inf else self.flight.last_plan_s
        # a stale entry (a silent peer) does not trigger re-planning every tick
        table = self.picture.table
        too_close = table.any_within(float(pos[0]), float(pos[1]), self.params.c_m, now_s, self.cfg.stale_s)
        return should_plan(now_s, last, 0.0 if too_close else math.inf, self.params)

    def _goal(self, x: float, y: float, ids: list[str], goals: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """The point planned towards, its dd_ip, and which neighbours share it (the formation term's)."""
        m = self.mission
        if m.target_m is not None and m.goal_status != "unreachable":
            goal = np.array(m.target_m[:2])
            m.hold_xy = None
            # the formation term only towards the neighbours that share this goal (target and radius)
            return goal, m.radius_m, sharing(goals, goal, m.radius_m)  # NaN rows: False
        # no target: hover; an unreachable one: hold where that was found, not push at it
        if m.target_m is not None and m.hold_xy is None:
            m.hold_xy = (x, y)
        goal = np.array(self.flight.hover_xy if m.target_m is None else m.hold_xy)
        return goal, 0.0, np.zeros(len(ids), dtype=bool)

    def _plan(self, now_s: float, pos: np.ndarray) -> None:
        x, y = float(pos[0]), float(pos[1])
        cfg, pic, m, c = self.cfg, self.picture, self.mission, self.counters
        # late neighbours are kept (until keep_s), with the uncertainty of their age, unless they left
        # hearing (docs/network.md)
        for gone, t in list(pic.lost.items()):  # list(): a state callback may change it meanwhile
            if now_s - t > cfg.lost_s:
                pic.lost.pop(gone, None)
                pic.table.remove(gone, now_s, hold_s=cfg.stale_s)
        view = pic.table.around(
            x, y, self.params.range_m, now_s, cfg.keep_s, cfg.peer_speed_mps,
            stale_s=cfg.stale_s, hear_m=cfg.hear_m, lost_s=cfg.lost_s,
        )  # fmt: skip
        ids, nbr = view.ids, view.pos_m
        obs = pic.obstacles.sensed_points(x, y, self.params.d_obs_m)
        m.goal_status = m.progress.status(now_s, (x, y), m.target_m, m.radius_m, pic.obstacles, view, self.params.c_m)
        goal, dd_ip, same = self._goal(x, y, ids, view.goal_m)
        if len(ids):
            pic.closest_m = min(pic.closest_m, float(np.hypot(nbr[:, 0] - x, nbr[:, 1] - y).min()))
        nbr, desired, sep = neighbour_terms(view, same, math.hypot(goal[0] - x, goal[1] - y) - dd_ip, self.params)
        lost = pic.table.lost_near(x, y, self.params.range_m, now_s, cfg.keep_s)
        nbr, pic.health = guard_uncertain(pos[:2], nbr, view.age_s, lost, cfg)
        late_loop = lateness_factor(self.loop.lateness_s, self.params.tau_s)
        if late_loop < pic.health.speed:  # a loop that runs late reacts late: it steps less
            pic.health = pic.health._replace(speed=late_loop)
        gain = m.progress.pass_gain(now_s, m.goal_status, self.params.pass_gain)
        t0 = time.perf_counter()
        h, c.cost = self.planner.solve(pos[:2].copy(), goal, nbr, desired, obs, dd_ip_m=dd_ip, sep=sep, pass_gain=gain)
        c.plan_times_us.append((time.perf_counter() - t0) * 1e6)
        c.plans += 1
        h = h * pic.health.speed  # slow, or hold, while the picture is too uncertain
        kept = keep_apart(pos[:2], h, view, obs, pic.health.speed, cfg)  # never into a neighbour's guard
        if kept:
            c.kept_apart += 1
            c.evictions += kept == 2
        self.flight.ref_m[0], self.flight.ref_m[1] = x + h[0], y + h[1]  # eq. 8
        # the neighbours planned with; lost ones (too old, or gone from liveliness) are only kept clear of
        lost_ids, keep_s = pic.lost, cfg.keep_s
        pic.neighbours = tuple(a for a, age in zip(ids, view.age_s, strict=True) if age <= keep_s and a not in lost_ids)
        self.flight.last_plan_s = now_s

    # -- output -------------------------------------------------------------------------------
    @property
    def position_xy(self) -> tuple[float, float]:
        """The vehicle's horizontal position at the last tick."""
        return float(self._pos[0]), float(self._pos[1])

    def cell(self) -> tuple[int, int]:
        """The (cx, cy) key cell, of side `cell_m` (m), the vehicle is in: its states are published under it."""
        return keys.cell_of(float(self._pos[0]), float(self._pos[1]), self.cfg.cell_m)

    def state(self, t_s: float) -> StateMsg:
        """The state to publish now (`t_s`: the sender's clock); increments `seq`."""
        v, f, m, c = self.vehicle, self.flight, self.mission, self.counters
        # Our own output is not validated: a vehicle pushed out of the wire's ranges (say, two 100 m/s
        # pushes at once) must not crash its agent. Receivers reject such a state and count it.
        msg = StateMsg.model_construct(
            v=1,
            id=self.cfg.id,
            seq=c.seq,
            t_s=t_s,
            pos_m=tuple(v.pos_w.tolist()),
            vel_mps=tuple(v.vel_w.tolist()),
            quat_wxyz=tuple(v.quat_wxyz.tolist()),
            ref_m=tuple(f.ref_m.tolist()),
            target_m=m.target_m,
            radius_m=m.radius_m,
            mode=f.mode,
            neighbours=self.picture.neighbours,
            cost=float(c.cost),
            cmd_id=m.cmd_id,
            rejected=c.rejected,
            deadline_misses=c.deadline_misses,
            goal_status=m.goal_status,
            health=self.health_msg(),
        )
        c.seq += 1
        return msg

    def health_msg(self) -> HealthMsg:
        """The health published in the state (``swarm.wire.messages.HealthMsg``)."""
        h, lp = self.picture.health, self.loop
        return HealthMsg.model_construct(
            late=h.late,
            lost=h.lost,
            uncertainty_m=round(h.uncertainty_m, 3),
            speed=round(h.speed, 3),
            lateness_ms=round(lp.lateness_s * 1e3, 1),
            impaired=lp.impaired,
            pace=lp.pace,
        )
