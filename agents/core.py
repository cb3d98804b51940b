"""The agent as a pure state machine: bytes from the network in, one `tick` at a time, state out.

`AgentCore` does no I/O and reads no clock: every input carries `now_s`. The lockstep simulator
and the real-time Zenoh runtime feed it the *same* bytes (state messages encoded exactly as on the
wire), so what is tested in one process is what flies over the network.

Per tick (docs/paper.md, Algorithm 1): step the vehicle one control period towards the reference; if
any known neighbour is closer than c, or tau has passed since the last plan, find the neighbours
within range l, sense the obstacles within d_obs, minimise L_i(h) with the PSO and set the new
reference Y_d(t + tau) = Y(t) + h* (eq. 8, from the *measured* position).

An `AgentCore` is one row of a `agents.batch.CoreBatch` (its own batch of one when built alone):
its state lives in the batch's arrays, and its tick is the batch's compiled kernel
(`agents.tick`). Its state is a few records that other modules read (agents/records.py): `flight` (what the vehicle is
asked to do), `mission` (the target and the commands taken), `picture` (what the agent knows of the
others and of the world), `counters` and `loop` (how its own loop keeps time). They change only
through the methods below; `memory` (`agents.handover.MissionMemory`) is what it keeps for its
peers' restarts.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.records import Counters, Flight, LoopHealth, Mission, Picture, Progress
from agents.rules import GOAL_NAMES
from agents.vehicle import Vehicle
from swarm.pso.planner import PsoPlanner
from swarm.wire import keys
from swarm.wire.messages import HealthMsg, StateMsg, parse_state

log = logging.getLogger("swarm.agent")

LAND_Z_M = tk.LAND_Z_M
TAKEOFF_TOL_M = tk.TAKEOFF_TOL_M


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

    def __init__(
        self,
        cfg: AgentConfig,
        vehicle: Vehicle,
        planner: PsoPlanner | None = None,
        *,
        batch: CoreBatch | None = None,
        row: int = 0,
    ) -> None:
        """Put `vehicle` landed at the configured start (alone, or as row `row` of `batch`).

        `planner` (a `PsoPlanner`) only gives its random stream: the plan is the batch's kernel.
        """
        if batch is None:
            batch = CoreBatch([cfg], [vehicle])
            if planner is not None:
                st = planner._rng.bit_generator.state["state"]
                batch.rng[0] = [st["state"] >> 64, st["state"] & (2**64 - 1), st["inc"] >> 64, st["inc"] & (2**64 - 1)]
        self.batch, self.row = batch, row
        self.cfg = cfg
        self.vehicle = vehicle
        self.params = cfg.params
        self.control_dt_s = batch.control_dt_s
        self.flight = Flight(batch, row)
        self.mission = Mission(batch, row)
        self.picture = Picture(batch, row)
        self.counters = Counters(batch, row)
        self.loop = LoopHealth(batch, row)
        self.memory = batch.memory[row]

    # -- inputs -------------------------------------------------------------------------------
    def reject(self, now_s: float, key: str, reason: str) -> None:
        """Count and (rate-limited) log a bad message; nothing else changes (docs/contract.md, "Bad input")."""
        self.batch.reject(self.row, now_s, key, reason)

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
        self.batch.accept_state(self.row, msg, now_s, transit_s)

    def adopt_mission(self, msg: StateMsg, now_s: float) -> bool:
        """Take over the mission of our own last state, as a neighbour remembered it (restart, late join).

        Only before any command reached this agent: its target, radius and altitude, a land order
        (landing or landed: stay down), or a flight (take off again to its altitude). The command id
        is marked seen, so a retry of the same command is not applied twice. True if adopted.
        """
        b, i = self.batch, self.row
        if b.cmd_id[i] is not None or msg.id != self.cfg.id or msg.cmd_id is None:
            return False
        b.cmd_id[i] = msg.cmd_id
        b.seen[i].append(msg.cmd_id)
        f = self.flight
        if msg.target_m is not None:
            self.mission.target_m, self.mission.radius_m = tuple(msg.target_m), msg.radius_m  # type: ignore[assignment]
            f.alt_m = msg.target_m[2]
            b.fs[i, tk.F_LAST_PLAN] = -math.inf
            self.mission.progress.reset()
        if msg.mode in ("flying", "takeoff") and f.mode in ("landed", "landing"):
            b.start_takeoff(i, msg.target_m[2] if msg.target_m is not None else max(msg.pos_m[2], LAND_Z_M * 10))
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
        self.batch.peer_joined(self.row, agent_id)

    def peer_left(self, agent_id: str, now_s: float) -> None:
        """Liveliness said `agent_id` is gone: it leaves the neighbourhood at once.

        A state of it that was still on its way when the DELETE came does not bring it back (for
        `stale_s`). A process that ends (cleanly, or killed: its sessions close) leaves while its
        state is fresh. But a peer whose state had stopped coming before it left, while it flew within
        range, went because its lease ran out: a broken link or a frozen host, with its vehicle still in
        the air. It is *lost*, not absent: kept clear of, with the uncertainty of its age, until it is
        heard again or `lost_s` has passed, and no longer one of `neighbours` (docs/network.md).
        """
        self.batch.peer_left(self.row, agent_id, now_s)

    def handle_command(self, key: str, payload: bytes, now_s: float) -> None:
        """A fleet or own command; a repeated cmd_id is ignored so that senders may retry."""
        self.batch.handle_command(self.row, key, payload, now_s)

    def handle_obstacle(self, key: str, payload: bytes | None, now_s: float) -> None:
        """An obstacle put (payload) or delete (None) on ``swarm/<fleet>/obstacle/<oid>``."""
        self.batch.handle_obstacle(key, payload, now_s, (self.row,))

    def heard_operator(self, now_s: float, gone: bool = False) -> None:
        """An operator's heartbeat (or, `gone`, its goodbye) on ``swarm/<fleet>/operator/*``."""
        self.batch.heard_operator(self.row, now_s, gone)

    def handle_fence(self, key: str, payload: bytes | None, now_s: float) -> None:
        """A fence put (payload) or delete (None: no fence) on ``swarm/<fleet>/fence``."""
        self.batch.handle_fence(key, payload, now_s, (self.row,))

    # -- what the loop reports ----------------------------------------------------------------------
    def late_period(self, lateness_s: float) -> None:
        """The loop woke `lateness_s` late: a deadline miss, and the lateness the health shows."""
        b, i = self.batch, self.row
        b.deadline_misses[i] += 1
        b.fs[i, tk.F_LATENESS] = max(lateness_s, b.fs[i, tk.F_LATENESS])

    def punctual_period(self, fade: float) -> None:
        """The loop woke on time: the lateness shown fades by `fade` (it fades within about a second)."""
        self.batch.fs[self.row, tk.F_LATENESS] *= fade

    def set_pace(self, pace: int) -> None:
        """The loop steps `pace` control periods per wake-up from now on (published in the health)."""
        self.batch.pace[self.row] = pace

    def set_impaired(self, impaired: bool) -> None:
        """Whether the receive path emulates a bad network (published in the health)."""
        self.batch.impaired[self.row] = impaired

    def resume(self, st: StateMsg) -> None:
        """Put the agent in the flight of state `st` at once (a what-if re-flight of an agent in the air)."""
        f, m = self.flight, self.mission
        self.vehicle.reset(st.pos_m, st.vel_mps)
        f.mode = st.mode if st.mode in ("flying", "landed") else "flying"
        f.alt_m = f.z_ref_m = st.pos_m[2] if st.mode != "landed" else 0.0
        f.ref_m = np.array(st.ref_m, dtype=float)
        m.target_m, m.radius_m = st.target_m, st.radius_m
        f.hover_xy = (st.pos_m[0], st.pos_m[1])
        self.batch.fs[self.row, tk.F_POS : tk.F_POS + 3] = st.pos_m

    # -- time ---------------------------------------------------------------------------------
    def tick(self, now_s: float, periods: int = 1) -> None:
        """Advance by `periods` control periods: fly towards the reference, then Algorithm 1."""
        self.batch.tick(now_s, periods, np.array([self.row], dtype=np.int64))

    def _plan(self, now_s: float, pos: np.ndarray) -> None:
        """Plan now, from the vehicle at `pos` (tests call it; the tick plans when Algorithm 1 says so)."""
        self.batch.plan_now(self.row, now_s, pos)

    # -- output -------------------------------------------------------------------------------
    @property
    def position_xy(self) -> tuple[float, float]:
        """The vehicle's horizontal position at the last tick."""
        p = self.batch.fs[self.row, tk.F_POS : tk.F_POS + 2]
        return float(p[0]), float(p[1])

    def cell(self) -> tuple[int, int]:
        """The (cx, cy) key cell, of side `cell_m` (m), the vehicle is in: its states are published under it."""
        x, y = self.position_xy
        return keys.cell_of(x, y, self.cfg.cell_m)

    def state(self, t_s: float) -> StateMsg:
        """The state to publish now (`t_s`: the sender's clock); increments `seq`."""
        return self.batch.state(self.row, t_s)

    def health_msg(self) -> HealthMsg:
        """The health published in the state (``swarm.wire.messages.HealthMsg``)."""
        return self.batch.health_msg(self.row)


__all__ = ["GOAL_NAMES", "AgentCore", "Counters", "Flight", "LoopHealth", "Mission", "Picture", "Progress",
           "publication_due"]
