"""Loading the compiled kernels before an agent joins: a member that answers is ready to fly.

The vehicle's, the planner's and the agents' numba kernels compile on a cold cache (tens of
seconds) or load from it (about a second). An agent process calls `warm_up` before it declares
anything, so that no kernel is first met inside the control loop, where loading it would stall
every period for that long (tests/unit/test_footprint.py checks that flying meets no kernel the
warm-up missed). It flies two agents of a batch of its own for a few ticks, next to a neighbour and
an obstacle, through a departure and a return: every path of the tick, the plan and the tables.
"""

from __future__ import annotations

import numpy as np

from agents import tick as tk
from agents.batch import PARALLEL_MIN, CoreBatch
from agents.config import AgentConfig
from agents.state_scan import scan_states
from swarm.pso.planner import PsoPlanner
from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg, StateMsg, encode
from swarm.world.neighbourhood import NeighbourTable


def _peer_state(x: float, landed: bool = False) -> StateMsg:
    return StateMsg.model_construct(
        id="warm-up-peer", seq=1, t_s=0.0, pos_m=(x, 0.0, 0.1 if landed else 1.0), vel_mps=(0.0, 0.0, 0.0),
        target_m=(3.0, 0.0, 1.0), radius_m=0.0, mode="landed" if landed else "flying", health=None, cmd_id=None,
    )  # fmt: skip


def warm_up(cfg: AgentConfig, agents: int = 1, host: bool = False) -> None:
    """Compile (cold numba cache) or load (warm) every kernel an agent of `cfg` flies with.

    `agents`: how many agents the process runs in one batch (from PARALLEL_MIN on, its tick runs on
    every core, a kernel of its own). `host`: the process is a host, whose batch takes the states
    its agents heard at the tick (`CoreBatch.take_deferred`) and ticks on one thread.
    """
    fleet = cfg.fleet
    cfgs = [cfg.model_copy(update={"id": f"warm-up-{k}", "x0_m": 3.0 * k, "y0_m": 0.0}) for k in range(2)]
    batch = CoreBatch(cfgs)
    batch.collect_plan_times = False
    batch.handle_obstacle(
        f"swarm/{fleet}/obstacle/w0", encode(CircleObstacleMsg(kind="circle", centre_m=(1.5, 2.0), radius_m=0.3)), 0.0
    )
    batch.handle_obstacle(f"swarm/{fleet}/obstacle/w1", encode(SegmentObstacleMsg(
        kind="segment", a_m=(-2.0, -2.0), b_m=(2.0, -2.0), radius_m=0.1)), 0.0)  # fmt: skip
    target = encode_target(fleet)
    for i in range(2):
        batch.accept_state(i, _peer_state(0.5), 0.0)
        batch.handle_command(i, f"swarm/{fleet}/cmd/target", target, 0.0)
    dt = batch.control_dt_s
    t = 0.0
    for k in range(40):
        t = k * dt
        batch.accept_state(0, _peer_state(0.5, landed=k < 20).model_copy(update={"seq": 2 + k, "t_s": t}), t)
        batch.tick(t)
    if host:
        batch.defer_state(1, _peer_state(0.6).model_copy(update={"seq": 99, "t_s": t}), t, 0.01)
        batch.take_deferred()
        scan_states([b"\x80"])  # the host's scan of the states it hears (agents.live.host_states)
        batch.state_payloads([0, 1], t, batch.wire_kinematics_array())  # and its packing of its agents' states
    batch.peer_left(0, "warm-up-peer", t)
    batch.peer_joined(0, "warm-up-peer")
    batch.plan_now(1, t, np.array([1.0, 0.0, 1.0]))
    batch.ist[1, tk.I_PLANNED] = tk.P_DUE  # a tick's plans, after its vehicles (CoreBatch.tick)
    tb, (obs, n_obs) = batch.tables, batch.obstacles.arrays()
    tk.plan_due_each(batch._all, t, batch.fs, batch.ist, batch.rng, batch.pp, batch.cf, batch.nbrs, tb.count, tb.peer,
                     tb.tf, tb.seq, tb.flags, tb.gone, tb.n_gone, obs, n_obs, batch.fence.rows)  # fmt: skip
    if agents >= PARALLEL_MIN:
        big = CoreBatch([cfg.model_copy(update={"id": f"warm-up-{k}", "x0_m": 2.0 * k}) for k in range(PARALLEL_MIN)])
        big.tick(0.0)
        big.ist[:, tk.I_PLANNED] = tk.P_DUE
        tb, (obs, n_obs) = big.tables, big.obstacles.arrays()
        tk.plan_due(big._all, 0.0, big.fs, big.ist, big.rng, big.pp, big.cf, big.nbrs, tb.count, tb.peer, tb.tf,
                    tb.seq, tb.flags, tb.gone, tb.n_gone, obs, n_obs, big.fence.rows)  # fmt: skip
    # the public planner, and a table of its own (the Fleet's tools and the tests use them)
    PsoPlanner(cfg.params, seed=0).solve(
        np.zeros(2), np.ones(2), np.full((1, 2), 2.0), np.ones(1), np.full((1, 2), 1.5), dd_ip_m=cfg.params.dd_ip_m
    )
    table = NeighbourTable()
    table.update(_peer_state(1.0), 0.0)
    table.around(0.0, 0.0, 3.0, 0.0, 3.0, 1.2, stale_s=0.5, hear_m=3.0, lost_s=np.inf)


def warm_every_kernel() -> None:
    """Compile (a fresh checkout) or load every kernel the agents and lockstep fly with, in this process.

    An agent's and a host's kernels, and lockstep's rounds and ticks on one thread and on all (a batch
    of PARALLEL_MIN or more agents). The test suite and the quick benchmarks run it in one child
    before their parallel lanes start: lanes and the agents they start would otherwise all compile the
    same kernels at once on a cold cache, each several times slower, racing to write the cache.
    """
    from agents.lockstep import run_lockstep
    from swarm.scenario import load_scenario, shipped_scenario

    cfg = AgentConfig(id="fill", fleet="fill")
    warm_up(cfg, agents=64)
    warm_up(cfg, agents=4, host=True)
    run_lockstep(load_scenario(shipped_scenario("paper-4.4")), until=lambda cores: True)
    run_lockstep(load_scenario(shipped_scenario("scale-lattice")).with_agents(20), until=lambda cores: True)


def encode_target(fleet: str) -> bytes:
    """A target command (warm-up traffic)."""
    import msgpack

    return msgpack.packb({"v": 1, "cmd_id": f"warm-up-{fleet}", "x_m": 3.0, "y_m": 1.0, "radius_m": 0.0})
