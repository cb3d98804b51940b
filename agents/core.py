"""The agent as a pure state machine: bytes from the network in, one `tick` at a time, state out.

`AgentCore` does no I/O and reads no clock: every input carries `now_s`. The lockstep simulator
and the real-time Zenoh runtime feed it the *same* bytes (state messages encoded exactly as on the
wire), so what is tested in one process is what flies over the network.

Per tick (docs/paper.md, Algorithm 1): step the vehicle one control period towards the reference; if
any known neighbour is closer than c, or tau has passed since the last plan, find the neighbours
within range l, sense the obstacles within d_obs, minimise L_i(h) with the PSO and set the new
reference Y_d(t + tau) = Y(t) + h* (eq. 8, from the *measured* position).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque

import numpy as np

from agents.config import AgentConfig
from agents.goals import GoalProgress, neighbour_terms, sharing
from agents.ratelog import RateLimitedLog
from agents.uncertainty import (
    AIRBORNE_Z_M,
    HEALTHY,
    guard_uncertain,
    keep_apart,
    lateness_factor,
    peer_lag_s,
    takeoff_clearance_m,
)
from agents.vehicle import Vehicle
from sim.quadrotor import Quadrotor
from swarm.pso.kernels import apart_points, apart_step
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
_SEEN_CMDS = 256  # how many recent cmd_ids are remembered for idempotence
PLAN_TIMES_KEPT = 20_000  # plan durations kept for statistics (a bounded memory)
MISSION_KEEP_S = 300.0  # a departed peer's last state is remembered this long, for its restart (docs/network.md)
# A state sent this long after a fleet command reached us shows it if its sender took it: the sender
# takes it at its next tick (0.1 s apart when paced), and may run late.
CMD_SHOWN_S = 0.5


def warm_up(cfg: AgentConfig) -> None:
    """Compile (cold numba cache, ~7 s) or load (warm, ~0.3 s) the vehicle and planner kernels."""
    Quadrotor(dt_s=cfg.sim_dt_s).step(np.array([0.0, 0.0, 1.0]), 1.0 / cfg.control_rate_hz)
    PsoPlanner(cfg.params, seed=0).solve(
        np.zeros(2), np.ones(2), np.full((1, 2), 2.0), np.ones(1), np.full((1, 2), 1.5), dd_ip_m=cfg.params.dd_ip_m
    )
    apart = np.empty((1, 2))
    apart_points(np.zeros(2), np.ones((1, 2)), np.zeros((1, 2)), np.ones(1), 1, 0.1, 0.5, 1.0, 1.0, 0.05, apart)
    apart_step(np.zeros(2), np.full(2, 0.4), apart, 1, 1.05, np.full((1, 2), 1.5), 1, 0.45, 0.4)


def publication_due(tick_before: int, tick_after: int, cfg: AgentConfig) -> bool:
    """True when a state publication falls in ticks (tick_before, tick_after]: state_rate_hz on average.

    tick_before < 0 (before the first tick) publishes; with a 50 Hz loop and 20 Hz states the gaps
    alternate 2 and 3 ticks.
    """
    if tick_before < 0:
        return True
    ratio = cfg.state_rate_hz / cfg.control_rate_hz
    return math.floor(tick_after * ratio + 1e-9) > math.floor(tick_before * ratio + 1e-9)


class AgentCore:
    """One agent's autonomy: its vehicle, its planner, its view of the fleet and of the world."""

    def __init__(self, cfg: AgentConfig, vehicle: Vehicle, planner: PsoPlanner | None = None) -> None:
        """Put `vehicle` landed at the configured start; `planner` defaults to a PSO seeded from `cfg.seed`."""
        self.cfg = cfg
        self.vehicle = vehicle
        self.params = cfg.params
        self.planner = planner or PsoPlanner(cfg.params, seed=cfg.seed)
        self.table = NeighbourTable()
        self.obstacles = ObstacleMap()
        self.members: set[str] = set()  # peers known alive (liveliness), excluding self
        self.control_dt_s = 1.0 / cfg.control_rate_hz
        vehicle.reset((cfg.x0_m, cfg.y0_m, 0.0))
        self.mode = "landed"
        self.ref_m = np.array([cfg.x0_m, cfg.y0_m, 0.0])  # (3,) what the controller tracks
        self.alt_m = cfg.takeoff_z_m  # the altitude in force
        self.z_ref_m = 0.0  # ramped towards alt_m (takeoff) or 0 (landing)
        self.target_m: tuple[float, float, float] | None = None
        self.radius_m = cfg.params.dd_ip_m
        self.hover_xy = (cfg.x0_m, cfg.y0_m)  # held when there is no target
        self.neighbours: tuple[str, ...] = ()
        self.cost = 0.0
        self.closest_m = math.inf  # the closest fresh neighbour seen at any plan (its last state)
        self.cmd_id: str | None = None
        self._seen_cmds: deque[str] = deque(maxlen=_SEEN_CMDS)
        self.rejected = 0
        self._reject_lock = threading.Lock()  # the loop (commands) and a state callback both reject
        self.deadline_misses = 0
        self.seq = 0
        self._last_plan_s = -math.inf
        self.goal_status = "none"  # messages.GoalStatus, published in every state
        self.progress = GoalProgress()  # towards the own target (agents/goals.py)
        self._hold_xy: tuple[float, float] | None = None  # where an unreachable target is waited for
        self.plan_times_us: deque[float] = deque(maxlen=PLAN_TIMES_KEPT)  # wall-clock, most recent
        self.plans = 0
        self.kept_apart = 0  # plans whose step keep_apart changed
        self.evictions = 0  # ... of which it stepped away from a peer on the ground
        self.health = HEALTHY  # agents.uncertainty.Health at the last plan
        self.lateness_s = 0.0  # the loop's lateness at its last late period (the runtime sets it)
        self.pace = 1  # control periods per wake-up of the loop (agents.live.loop.Pace; the loop sets it)
        self.impaired = False  # the receive path is emulating a bad network (`swarm agent --impair`)
        self._reject_log = RateLimitedLog(log)
        self._climb_log = RateLimitedLog(log, period_s=5.0)
        self.last_fleet_cmd: tuple[str, bytes] | None = None  # (key, payload) of the fleet command in force
        self.last_fleet_cmd_s = -math.inf  # when it reached us (our clock)
        self._last_fleet_cmd_id: str | None = None
        self.last_heard: dict[str, StateMsg] = {}  # each peer's newest state, kept after it departs
        self.last_heard_sent_s: dict[str, float] = {}  # when it was sent, on our clock (received - transit)
        self._showed_fleet_cmd: set[str] = set()  # peers a state of which showed the fleet command in force
        self._departed: dict[str, float] = {}  # departed peer -> when (its last state is forgotten later)
        self._lost: dict[str, float] = {}  # peer gone from liveliness while it flew near -> when (docs/network.md)
        self._pos = self.vehicle.pos_w
        if cfg.auto_takeoff:
            self._start_takeoff(cfg.takeoff_z_m)

    # -- inputs -------------------------------------------------------------------------------
    def reject(self, now_s: float, key: str, reason: str) -> None:
        """Count and (rate-limited) log a bad message; nothing else changes (docs/contract.md section 6)."""
        with self._reject_lock:
            self.rejected += 1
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
        if msg.id != self.cfg.id:  # our own publication comes back through Zenoh's local delivery
            transit_s = min(max(transit_s, 0.0), self.cfg.max_transit_s)
            if self.table.update(msg, now_s, transit_s, peer_lag_s(msg.health, self.cfg.keep_s)):
                self.last_heard[msg.id] = msg
                self.last_heard_sent_s[msg.id] = now_s - transit_s
                if msg.cmd_id is not None and msg.cmd_id == self._last_fleet_cmd_id:
                    self._showed_fleet_cmd.add(msg.id)
                lost_at = self._lost.get(msg.id) if self._lost else None
                if lost_at is not None and now_s - lost_at > self.cfg.stale_s:  # heard again: it is back
                    self._lost.pop(msg.id, None)

    def mission_of(self, agent_id: str) -> StateMsg | None:
        """The state a restarted `agent_id` takes its mission from: its newest, unless it may predate the command.

        We remember each peer's newest state also after it departs (for MISSION_KEEP_S). None when
        that state may predate the fleet command in force: the restarted agent
        then takes that command, which every agent answers with. An agent killed just after a fleet
        command has acknowledged it, but the states showing it may not have gone out; handing back
        the older state would send it to the previous target. So a state that shows another command
        is handed back only if it was sent at least `CMD_SHOWN_S` after the fleet command reached
        us (its send time on our clock: receipt minus the measured transit), or if an earlier state
        of that agent already showed the fleet command: then a command to it alone came after.
        """
        msg = self.last_heard.get(agent_id)
        if msg is None or self._last_fleet_cmd_id is None or msg.cmd_id == self._last_fleet_cmd_id:
            return msg
        if agent_id in self._showed_fleet_cmd:
            return msg
        sent_s = self.last_heard_sent_s.get(agent_id, -math.inf)
        return msg if sent_s >= self.last_fleet_cmd_s + CMD_SHOWN_S else None

    def adopt_mission(self, msg: StateMsg, now_s: float) -> bool:
        """Take over the mission of our own last state, as a neighbour remembered it (restart, late join).

        Only before any command reached this agent: its target, radius and altitude, a land order
        (landing or landed: stay down), or a flight (take off again to its altitude). The command id
        is marked seen, so a retry of the same command is not applied twice. True if adopted.
        """
        if self.cmd_id is not None or msg.id != self.cfg.id or msg.cmd_id is None:
            return False
        self.cmd_id = msg.cmd_id
        self._seen_cmds.append(msg.cmd_id)
        if msg.target_m is not None:
            self.target_m, self.radius_m = tuple(msg.target_m), msg.radius_m  # type: ignore[assignment]
            self.alt_m = msg.target_m[2]
            self._last_plan_s = -math.inf
            self.progress.reset()
        if msg.mode in ("flying", "takeoff") and self.mode in ("landed", "landing"):
            self._start_takeoff(msg.target_m[2] if msg.target_m is not None else max(msg.pos_m[2], LAND_Z_M * 10))
        elif msg.mode in ("landing", "landed") and self.mode != "landed":
            self.mode = "landing"
        log.info("%s: adopted the mission of its last state (cmd %s, %s)", self.cfg.id, msg.cmd_id, msg.mode)
        return True

    def peer_joined(self, agent_id: str) -> None:
        """Liveliness said `agent_id` is alive (our own id is ignored): a member, its states taken at once."""
        if agent_id != self.cfg.id:
            self.members.add(agent_id)
            self.table.readmit(agent_id)
            self._lost.pop(agent_id, None)

    def peer_left(self, agent_id: str, now_s: float) -> None:
        """Liveliness said `agent_id` is gone: it leaves the neighbourhood at once.

        A state of it that was still on its way when the DELETE came does not bring it back (for
        `stale_s`). A process that ends (cleanly, or killed: its sessions close) leaves while its
        state is fresh. But a peer whose state had stopped coming before it left, while it flew within
        range, went because its lease ran out: a broken link or a frozen host, with its vehicle still in
        the air. It is *lost*, not absent: kept clear of, with the uncertainty of its age, until it is
        heard again or `lost_s` has passed, and no longer one of `neighbours` (docs/network.md).
        """
        self.members.discard(agent_id)
        cfg = self.cfg
        x, y = self.position_xy
        if self.table.silent_near(agent_id, x, y, self.params.range_m, now_s, cfg.stale_s, cfg.lost_s):
            self._lost[agent_id] = now_s
        else:
            self.table.remove(agent_id, now_s, hold_s=cfg.stale_s)
        self._departed[agent_id] = now_s
        for gone in [a for a, t in self._departed.items() if now_s - t > MISSION_KEEP_S]:
            del self._departed[gone]
            if gone not in self.members:
                self.last_heard.pop(gone, None)
                self.last_heard_sent_s.pop(gone, None)
                self._showed_fleet_cmd.discard(gone)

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
        if cmd.cmd_id in self._seen_cmds:
            return
        self._seen_cmds.append(cmd.cmd_id)
        self.cmd_id = cmd.cmd_id
        if agent is None and not isinstance(cmd, PushCmd):  # served to late joiners (docs/network.md)
            self.last_fleet_cmd = (key, payload)
            self.last_fleet_cmd_s, self._last_fleet_cmd_id = now_s, cmd.cmd_id
            self._showed_fleet_cmd.clear()
        if isinstance(cmd, TargetCmd):
            if cmd.z_m is not None:
                self.alt_m = cmd.z_m  # the z ramp in tick() moves the reference there
            n_agents = 1 + len(self.members | set(self.table.ids))
            self.radius_m = cmd.radius_m if cmd.radius_m is not None else default_radius_m(n_agents)
            self.target_m = (cmd.x_m, cmd.y_m, self.alt_m)
            self.progress.reset()  # progress towards the new target is measured afresh
            self._last_plan_s = -math.inf  # plan at the next tick
        elif isinstance(cmd, PushCmd):
            self.vehicle.push(cmd.dpos_m or (0.0, 0.0, 0.0), cmd.dvel_mps or (0.0, 0.0, 0.0))
            self._last_plan_s = -math.inf
        elif isinstance(cmd, TakeoffCmd):
            self.alt_m = cmd.z_m
            if self.mode in ("landed", "landing"):
                self._start_takeoff(cmd.z_m)
        elif isinstance(cmd, LandCmd):
            if self.mode != "landed":
                self.mode = "landing"
                pos = self.vehicle.pos_w
                self.hover_xy = (float(pos[0]), float(pos[1]))
                self.ref_m[:2] = self.hover_xy

    def handle_obstacle(self, key: str, payload: bytes | None, now_s: float) -> None:
        """An obstacle put (payload) or delete (None) on ``swarm/<fleet>/obstacle/<oid>``."""
        try:
            oid = keys.parse_obstacle_key(key, self.cfg.fleet)
            if payload is None:
                self.obstacles.delete(oid)
                return
            self.obstacles.put(oid, decode_obstacle(payload))
        except ValueError as exc:
            self.reject(now_s, key, str(exc))
            return
        self._last_plan_s = -math.inf

    # -- time ---------------------------------------------------------------------------------
    def tick(self, now_s: float, periods: int = 1) -> None:
        """Advance by `periods` control periods: fly towards the reference, then Algorithm 1."""
        dt = self.control_dt_s * periods
        if self.mode != "takeoff" or self.z_ref_m > 0.0 or self._clear_to_climb(now_s):
            self._ramp_z(dt)
        self.ref_m[2] = self.z_ref_m
        self.vehicle.step(self.ref_m, dt, motors_on=self.mode != "landed")
        self._pos = pos = self.vehicle.pos_w
        if self.mode == "takeoff" and abs(pos[2] - self.alt_m) < TAKEOFF_TOL_M:
            self.mode = "flying"
            self._last_plan_s = -math.inf
        elif self.mode == "landing" and pos[2] < LAND_Z_M and self.z_ref_m <= 0.0:
            self.mode = "landed"
        if self.mode == "flying" and self._should_plan(now_s, pos):
            self._plan(now_s, pos)

    def _clear_to_climb(self, now_s: float) -> bool:
        """Whether no neighbour flies within ``takeoff_clearance_m`` above a takeoff from the ground.

        The planner runs once the agent flies; until then it does not move sideways, so an agent whose
        vehicle is on the ground where a peer now hovers (a restart) waits there. The peer's own guard
        keeps it clear of a neighbour on the ground, so it moves off, and the agent then climbs.
        """
        x, y = self.position_xy
        p = self.params
        above = self.table.airborne_within(x, y, takeoff_clearance_m(p), now_s, self.cfg.stale_s, AIRBORNE_Z_M)
        if above is not None:
            self._climb_log.warn(now_s, "%s: waits to take off: %s flies above", self.cfg.id, above)
        return above is None

    def _ramp_z(self, dt: float) -> None:
        goal = 0.0 if self.mode in ("landing", "landed") else self.alt_m
        step = self.cfg.climb_rate_mps * dt
        self.z_ref_m = min(goal, self.z_ref_m + step) if goal > self.z_ref_m else max(goal, self.z_ref_m - step)

    def _start_takeoff(self, z_m: float) -> None:
        self.mode = "takeoff"
        self.alt_m = z_m
        pos = self.vehicle.pos_w
        self.hover_xy = (float(pos[0]), float(pos[1]))
        self.ref_m[:2] = self.hover_xy

    def _should_plan(self, now_s: float, pos: np.ndarray) -> bool:
        """Algorithm 1's trigger, ``swarm.pso.planner.should_plan``: every tau, and at once when a d_ij < c."""
        last = None if self._last_plan_s == -math.inf else self._last_plan_s
        # a stale entry (a silent peer) does not trigger re-planning every tick
        too_close = self.table.any_within(float(pos[0]), float(pos[1]), self.params.c_m, now_s, self.cfg.stale_s)
        return should_plan(now_s, last, 0.0 if too_close else math.inf, self.params)

    def _plan(self, now_s: float, pos: np.ndarray) -> None:
        x, y = float(pos[0]), float(pos[1])
        # late neighbours are kept (until keep_s), with the uncertainty of their age, unless they left
        # hearing (docs/network.md)
        cfg = self.cfg
        for gone, t in list(self._lost.items()):  # list(): a state callback may change it meanwhile
            if now_s - t > cfg.lost_s:
                self._lost.pop(gone, None)
                self.table.remove(gone, now_s, hold_s=cfg.stale_s)
        view = self.table.around(
            x, y, self.params.range_m, now_s, cfg.keep_s, cfg.peer_speed_mps,
            stale_s=cfg.stale_s, hear_m=cfg.hear_m, lost_s=cfg.lost_s,
        )
        ids, nbr, goals = view.ids, view.pos_m, view.goal_m
        obs = self.obstacles.sensed_points(x, y, self.params.d_obs_m)
        self.goal_status = self.progress.status(
            now_s, (x, y), self.target_m, self.radius_m, self.obstacles, view, self.params.c_m
        )
        if self.target_m is not None and self.goal_status != "unreachable":
            goal = np.array(self.target_m[:2])
            dd_ip = self.radius_m
            # the formation term only towards the neighbours that share this goal (target and radius)
            same = sharing(goals, goal, dd_ip)  # NaN rows: False
            self._hold_xy = None
        else:  # no target: hover; an unreachable one: hold where that was found, not push at it
            if self.target_m is not None and self._hold_xy is None:
                self._hold_xy = (x, y)
            goal = np.array(self.hover_xy if self.target_m is None else self._hold_xy)
            dd_ip = 0.0
            same = np.zeros(len(ids), dtype=bool)
        if len(ids):
            self.closest_m = min(self.closest_m, float(np.hypot(nbr[:, 0] - x, nbr[:, 1] - y).min()))
        nbr, desired, sep = neighbour_terms(view, same, math.hypot(goal[0] - x, goal[1] - y) - dd_ip, self.params)
        lost = self.table.lost_near(x, y, self.params.range_m, now_s, cfg.keep_s)
        nbr, self.health = guard_uncertain(pos[:2], nbr, view.age_s, lost, cfg)
        late_loop = lateness_factor(self.lateness_s, self.params.tau_s)
        if late_loop < self.health.speed:  # a loop that runs late reacts late: it steps less
            self.health = self.health._replace(speed=late_loop)
        gain = self.progress.pass_gain(now_s, self.goal_status, self.params.pass_gain)
        t0 = time.perf_counter()
        h, self.cost = self.planner.solve(
            pos[:2].copy(), goal, nbr, desired, obs, dd_ip_m=dd_ip, sep=sep, pass_gain=gain
        )
        self.plan_times_us.append((time.perf_counter() - t0) * 1e6)
        self.plans += 1
        h = h * self.health.speed  # slow, or hold, while the picture is too uncertain
        kept = keep_apart(pos[:2], h, view, obs, self.health.speed, cfg)  # never into a neighbour's guard
        if kept:
            self.kept_apart += 1
            self.evictions += kept == 2
        self.ref_m[0], self.ref_m[1] = x + h[0], y + h[1]  # eq. 8
        # the neighbours planned with; lost ones (too old, or gone from liveliness) are only kept clear of
        lost, keep_s = self._lost, cfg.keep_s
        self.neighbours = tuple(a for a, age in zip(ids, view.age_s, strict=True) if age <= keep_s and a not in lost)
        self._last_plan_s = now_s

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
        v = self.vehicle
        # Our own output is not validated: a vehicle pushed out of the wire's ranges (say, two 100 m/s
        # pushes at once) must not crash its agent. Receivers reject such a state and count it.
        msg = StateMsg.model_construct(
            v=1,
            id=self.cfg.id,
            seq=self.seq,
            t_s=t_s,
            pos_m=tuple(v.pos_w.tolist()),
            vel_mps=tuple(v.vel_w.tolist()),
            quat_wxyz=tuple(v.quat_wxyz.tolist()),
            ref_m=tuple(self.ref_m.tolist()),
            target_m=self.target_m,
            radius_m=self.radius_m,
            mode=self.mode,
            neighbours=self.neighbours,
            cost=float(self.cost),
            cmd_id=self.cmd_id,
            rejected=self.rejected,
            deadline_misses=self.deadline_misses,
            goal_status=self.goal_status,
            health=self.health_msg(),
        )
        self.seq += 1
        return msg

    def health_msg(self) -> HealthMsg:
        """The health published in the state (``swarm.wire.messages.HealthMsg``)."""
        h = self.health
        return HealthMsg.model_construct(
            late=h.late,
            lost=h.lost,
            uncertainty_m=round(h.uncertainty_m, 3),
            speed=round(h.speed, 3),
            lateness_ms=round(self.lateness_s * 1e3, 1),
            impaired=self.impaired,
            pace=self.pace,
        )
