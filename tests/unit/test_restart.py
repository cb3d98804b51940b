"""Nothing lost on restart (docs/network.md): a restarted agent adopts the mission its neighbours remember."""

from __future__ import annotations

from agents.config import AgentConfig
from agents.core import AgentCore
from sim.quadrotor import Quadrotor
from swarm.wire.messages import CircleObstacleMsg
from tests.factories import state_msg
from tests.unit.test_seam import Bus


def test_a_restarted_agent_resumes_its_target_and_the_obstacles(bus: Bus) -> None:
    bus.agent("a0")
    a1 = bus.agent("a1", x0_m=2.0)
    fl = bus.fleet()
    fl.add_obstacle("p1", CircleObstacleMsg(kind="circle", centre_m=(5.0, 5.0), radius_m=0.3))
    res = fl.set_target(1.0, 3.0, radius_m=1.0, wait_s=10.0)
    assert res.ok
    bus.step(10)  # a0 hears a1's state with the command's id
    a1.close()  # killed: its token goes, its process state is lost
    bus.agents.remove(a1)
    bus.step(5)
    again = bus.agent("a1", x0_m=2.0)  # a new process: no target of its own
    core = again.core
    assert (
        core.mission.target_m is not None and core.mission.target_m[:2] == (1.0, 3.0) and core.mission.radius_m == 1.0
    )
    assert core.mission.cmd_id == res.cmd_id and "p1" in core.picture.obstacles.items
    assert core.flight.mode in ("takeoff", "flying")


def test_a_late_joiner_adopts_the_fleet_command_in_force(bus: Bus) -> None:
    bus.agent("a0")
    fl = bus.fleet()
    res = fl.set_target(1.0, 3.0, wait_s=10.0)
    assert res.ok
    late = bus.agent("b7", x0_m=2.0)
    assert (
        late.core.mission.target_m is not None
        and late.core.mission.target_m[:2] == (1.0, 3.0)
        and late.core.mission.cmd_id == res.cmd_id
    )


def test_a_late_joiner_of_an_idle_fleet_adopts_nothing(bus: Bus) -> None:
    bus.agent("a0")
    fresh = bus.agent("b7", x0_m=2.0)
    assert fresh.core.mission.target_m is None and fresh.core.mission.cmd_id is None


def test_a_takeoff_waits_on_the_ground_while_a_peer_flies_above() -> None:
    """A restarted vehicle on the ground where a peer now hovers climbs only once the peer has moved off."""
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    core.peer_joined("uav1")
    t = 0.0
    for k in range(100):  # 2 s: the peer hovers 0.5 m away, 1 m up
        core.accept_state(state_msg("uav1", 0.5, seq=k, t_s=t), t)
        core.tick(t)
        t += core.control_dt_s
    assert core.flight.mode == "takeoff" and core.vehicle.pos_w[2] < 0.01
    for k in range(100, 400):  # it moved 2 m off: the agent climbs and flies
        core.accept_state(state_msg("uav1", 2.0, seq=k, t_s=t), t)
        core.tick(t)
        t += core.control_dt_s
    assert core.flight.mode == "flying"


def test_an_agent_restarted_under_a_crowd_takes_off_once_the_one_above_steps_away() -> None:
    """Ten agents settle around one target (room for 3), then an agent starts on the ground beneath
    the third nearest the middle: that one steps away from it (``agents.uncertainty.keep_apart``)
    although the crowd packs it in, and the newcomer climbs; no two airborne agents come within c.
    Simulated time, every state heard at once, as in lockstep."""
    import math

    from agents.uncertainty import EVICT_MARGIN_M
    from swarm.testing.harness import safe_spread
    from swarm.wire import keys
    from swarm.wire.messages import TargetCmd, encode

    cores = [
        AgentCore(AgentConfig(id=f"u{i}", fleet="demo", x0_m=1.3 * x, y0_m=1.3 * y, seed=i), Quadrotor())
        for i, (x, y) in enumerate(safe_spread(10))
    ]
    dt = cores[0].control_dt_s
    t = 0.0
    closest = math.inf

    def run(seconds: float, until: AgentCore | None = None) -> None:
        nonlocal t, closest
        for _ in range(round(seconds / dt)):
            states = [c.state(t) for c in cores]
            for c in cores:
                for s in states:
                    if s.id != c.cfg.id:
                        c.accept_state(s, t)
            for c in cores:
                c.tick(t)
            t += dt
            up = [c.vehicle.pos_w for c in cores if c.vehicle.pos_w[2] > 0.2]
            for i, p in enumerate(up):
                for q in up[i + 1 :]:
                    closest = min(closest, math.hypot(p[0] - q[0], p[1] - q[1]))
            if until is not None and until.flight.mode == "flying":
                return

    def join(core: AgentCore) -> None:
        for c in cores:
            core.peer_joined(c.cfg.id)
            c.peer_joined(core.cfg.id)
        cores.append(core)

    for c in list(cores):
        cores.remove(c)
        join(c)
    run(3.0)
    cmd = encode(TargetCmd(cmd_id="t1", x_m=0.0, y_m=0.0))
    for c in cores:
        c.handle_command(keys.fleet_cmd_key("demo", "target"), cmd, t)
    run(20.0)
    before = closest
    mid = sorted(cores, key=lambda c: math.hypot(*c.position_xy))[2]  # boxed in: the guard's cost alone holds it
    x, y = mid.position_xy
    newcomer = AgentCore(AgentConfig(id="g", fleet="demo", x0_m=x + 0.05, y0_m=y, seed=99), Quadrotor())
    join(newcomer)
    t0 = t
    run(15.0, until=newcomer)
    print(f"flying after {t - t0:.1f} s; closest airborne pair {before:.3f} m before it, {closest:.3f} m in all")
    assert newcomer.flight.mode == "flying", f"still {newcomer.flight.mode} after 15 s"
    assert mid.counters.evictions > 0
    assert closest >= mid.params.c_m + EVICT_MARGIN_M  # 0.874 m


def _peer_x(core: AgentCore, aid: str) -> float:
    t = core.batch.tables
    return float(t.tf[0, t.peer[0, : t.count[0]].tolist().index(t.known(aid)), 0])


def _heard_for_a_while(weaken: tuple[str, ...] = ()) -> AgentCore:
    """An agent that heard member p1 at x = 1 for 2 s (seq 0..39 at 20 Hz, p1's clock 100 s)."""
    core = AgentCore(AgentConfig(id="a0", fleet="demo", inject_weaken=weaken), Quadrotor())
    core.peer_joined("p1")
    for k in range(40):
        core.accept_state(state_msg("p1", 1.0, seq=k, t_s=100.0 + 0.05 * k), 0.05 * k)
    return core


def test_a_fake_restart_of_a_live_peer_is_refused_and_counted() -> None:
    """A state with seq 0 and p1's clock just ahead, on p1's key while p1 lives (its token held): refused
    and counted, p1's entry kept; p1's genuine states go on being taken. A token p1 already holds
    renews nothing (Zenoh may report it twice)."""
    core = _heard_for_a_while()
    core.peer_joined("p1")  # the same token again
    core.accept_state(state_msg("p1", 9.0, seq=0, t_s=102.0), 2.0)
    assert core.counters.rejected == 1 and _peer_x(core, "p1") == 1.0
    core.accept_state(state_msg("p1", 1.1, seq=40, t_s=102.0), 2.0)
    assert _peer_x(core, "p1") == 1.1


def test_with_the_restart_check_off_a_fake_restart_is_taken() -> None:
    core = _heard_for_a_while(weaken=("seq_restart",))
    core.accept_state(state_msg("p1", 9.0, seq=0, t_s=102.0), 2.0)
    assert core.counters.rejected == 0 and _peer_x(core, "p1") == 9.0


def test_a_restarted_peer_that_left_near_is_taken_at_once_with_its_new_token() -> None:
    """p1 stops (silent 1 s: longer than stale_s) and leaves liveliness while near, so it is kept as lost;
    restarted, it declares a new token: its seq 0 on a clock from 0 is taken at once, well within
    the lease of its last state."""
    core = _heard_for_a_while()
    core.peer_left("p1", 3.0)
    assert "p1" in core.batch.tables.names and _peer_x(core, "p1") == 1.0  # lost, kept
    core.peer_joined("p1")  # a new token: a new process
    core.accept_state(state_msg("p1", 1.2, seq=0, t_s=0.1), 3.1)
    assert core.counters.rejected == 0 and _peer_x(core, "p1") == 1.2
