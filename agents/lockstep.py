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
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from agents.config import AgentConfig
from agents.core import AgentCore, publication_due
from sim.quadrotor import Quadrotor
from swarm.scenario import NetworkSpec, Scenario
from swarm.scenario.events import event_messages, obstacle_msg, obstacle_payload
from swarm.scoring.metrics import score_scenario
from swarm.scoring.runlog import RunLog
from swarm.wire import keys
from swarm.wire.messages import encode, parse_state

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
            **scn.agent,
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
) -> LockstepResult:
    """Fly the whole scenario in simulated time and score it; `progress(t_s, duration_s)` each second.

    `tap(t_s, key, payload)` sees every sample put on the bus, as a recorder on the wire would: the
    liveliness of each agent at t = 0 (payload b""), each event (None: a delete) and each state.
    `until(cores)`, asked each simulated second, ends the flight early when it returns True (a benchmark
    stops once every agent has arrived); the metrics then see no states after that instant.
    """
    seed = scn.seed if seed is None else seed
    cfgs = agent_configs(scn, seed)
    cores = [AgentCore(c, Quadrotor(dt_s=c.sim_dt_s)) for c in cfgs]
    by_id = {core.cfg.id: core for core in cores}
    for core in cores:  # membership, as liveliness would report it
        for other in cfgs:
            core.peer_joined(other.id)
    if tap is not None:
        for c in cfgs:
            tap(0.0, keys.alive_key(scn.fleet, c.id), b"")
    fleet = scn.fleet
    dt = cores[0].control_dt_s
    n_ticks = round(scn.duration_s / dt)
    rec = RunLog(agents=[c.id for c in cfgs])
    pending = deque(
        sorted(((round(t / dt), k, p, ev) for t, k, p, ev in event_messages(scn, fleet, seed)), key=lambda e: e[0])
    )
    net = NetworkBus(scn.net, [c.id for c in cfgs], dt, seed)
    # Who hears a publication: everyone within range_m plus HEAR_MARGIN_M. An agent plans only with
    # peers within range_m (eq. 2), so this is the same view as the 3 x 3 cell subscription of a real
    # agent, without decoding states it would drop.
    hear_m2 = (scn.params.range_m + HEAR_MARGIN_M) ** 2
    ticks_per_s = round(1.0 / dt)

    for k in range(n_ticks + 1):
        now = k * dt
        while pending and pending[0][0] <= k:
            _, key, payload, ev = pending.popleft()
            rec.add_scenario_event(now, ev, scn, seed)
            if tap is not None:
                tap(now, key, payload)
            if keys.is_obstacle_key(key):
                for core in cores:
                    core.handle_obstacle(key, payload, now)
                continue
            _, agent, _ = keys.parse_cmd_key(key)  # an agent's own command reaches that agent only
            for core in cores if agent is None else [by_id[agent]]:
                core.handle_command(key, payload, now)
        arrivals = net.due(k)
        if arrivals:
            pos = np.array([core.position_xy for core in cores])  # (N, 2) receivers, now
            for key, payload, sender_xy, receivers in arrivals:
                try:
                    msg = parse_state(key, payload, fleet)  # once per publication, as each receiver would
                except ValueError as exc:
                    for i in receivers:
                        cores[i].reject(now, key, str(exc))
                    continue
                d2 = ((pos[receivers] - sender_xy) ** 2).sum(axis=1)
                for i in receivers[d2 <= min(hear_m2, net.radio_m2)]:
                    cores[i].accept_state(msg, now, transit_s=now - msg.t_s)  # one simulated clock
        for core in cores:
            core.tick(now)
        if publication_due(k - 1, k, cfgs[0]):
            for j, core in enumerate(cores):
                msg = core.state(now)
                payload = encode(msg)
                key = keys.state_key(fleet, msg.id, core.cell())
                net.send(k, j, key, payload, np.array(msg.pos_m[:2]))
                if tap is not None:
                    tap(now, key, payload)
                rec.add_state(now, msg)
        if k % ticks_per_s == 0:
            if progress is not None:
                progress(now, scn.duration_s)
            if until is not None and until(cores):
                break

    plan_times = [t for c in cores for t in c.counters.plan_times_us]
    metrics = score_scenario(rec, scn, seed, plan_times)
    return LockstepResult(rec, cores, metrics, seed)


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
        self._heap: list[tuple[int, int, str, bytes, np.ndarray, np.ndarray]] = []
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

    def send(self, tick: int, sender: int, key: str, payload: bytes, sender_xy: np.ndarray) -> None:
        """A publication of agent `sender` at `tick`: queue its deliveries."""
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
        for d in np.unique(ticks):
            self._count += 1
            heapq.heappush(self._heap, (tick + int(d), self._count, key, payload, sender_xy, receivers[ticks == d]))

    def due(self, tick: int) -> list[tuple[str, bytes, np.ndarray, np.ndarray]]:
        """The deliveries due by `tick`, in the order they were sent: (key, payload, sender_xy, receivers)."""
        out = []
        while self._heap and self._heap[0][0] <= tick:
            _, _, key, payload, xy, receivers = heapq.heappop(self._heap)
            out.append((key, payload, xy, receivers))
        return out
