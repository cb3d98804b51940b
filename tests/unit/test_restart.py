"""Nothing lost on restart (docs/network.md): a restarted agent adopts the mission its neighbours remember."""

from __future__ import annotations

from agents.config import AgentConfig
from agents.core import AgentCore
from sim.quadrotor import Quadrotor
from swarm.messages import CircleObstacleMsg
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
    assert core.target_m is not None and core.target_m[:2] == (1.0, 3.0) and core.radius_m == 1.0
    assert core.cmd_id == res.cmd_id and "p1" in core.obstacles.items
    assert core.mode in ("takeoff", "flying")


def test_a_late_joiner_adopts_the_fleet_command_in_force(bus: Bus) -> None:
    bus.agent("a0")
    fl = bus.fleet()
    res = fl.set_target(1.0, 3.0, wait_s=10.0)
    assert res.ok
    late = bus.agent("b7", x0_m=2.0)
    assert late.core.target_m is not None and late.core.target_m[:2] == (1.0, 3.0) and late.core.cmd_id == res.cmd_id


def test_a_late_joiner_of_an_idle_fleet_adopts_nothing(bus: Bus) -> None:
    bus.agent("a0")
    fresh = bus.agent("b7", x0_m=2.0)
    assert fresh.core.target_m is None and fresh.core.cmd_id is None


def test_a_takeoff_waits_on_the_ground_while_a_peer_flies_above() -> None:
    """A restarted vehicle on the ground where a peer now hovers climbs only once the peer has moved off."""
    core = AgentCore(AgentConfig(id="uav0", fleet="demo"), Quadrotor())
    core.peer_joined("uav1")
    t = 0.0
    for k in range(100):  # 2 s: the peer hovers 0.5 m away, 1 m up
        core.accept_state(state_msg("uav1", 0.5, seq=k, t_s=t), t)
        core.tick(t)
        t += core.control_dt_s
    assert core.mode == "takeoff" and core.vehicle.pos_w[2] < 0.01
    for k in range(100, 400):  # it moved 2 m off: the agent climbs and flies
        core.accept_state(state_msg("uav1", 2.0, seq=k, t_s=t), t)
        core.tick(t)
        t += core.control_dt_s
    assert core.mode == "flying"
