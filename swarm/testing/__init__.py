"""zenoh-swarm's test kit: real fleets and lockstep runs inside a user's own tests (docs/testing.md).

How the pieces fit:
  plugin    the pytest plugin (entry point `swarm`): fixtures `swarm_fleet` and `swarm_sim`, the log
            tails of a failing test's agents attached to its report
  harness   SwarmFleet: agent processes on free loopback ports, each in its own process group, a
            connected `swarm.Fleet` client, waits with deadlines, cleanup
  control   kill / freeze / thaw / stop / restart one agent (AgentControl, a base of SwarmFleet)
  agent     one agent process: default start positions, config file, numba warm-up, its record
  process_set every process a fleet started, with its log, and the teardown that stops them all
  wait      wait_until: poll with a deadline, fail naming what was awaited and what was seen
  sim       run_sim: a scenario flown lockstep in-process, as `swarm sim` does

Everything is imported on first use, so that loading the plugin in every pytest run costs nothing.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swarm.testing.agent import AgentProcess, safe_spread
    from swarm.testing.harness import SwarmFleet
    from swarm.testing.sim import SimResult, run_sim
    from swarm.testing.wait import WaitTimeout, wait_until

__all__ = ["AgentProcess", "SimResult", "SwarmFleet", "WaitTimeout", "run_sim", "safe_spread", "wait_until"]

_LAZY = {
    "AgentProcess": "swarm.testing.agent",
    "SwarmFleet": "swarm.testing.harness",
    "safe_spread": "swarm.testing.agent",
    "SimResult": "swarm.testing.sim",
    "run_sim": "swarm.testing.sim",
    "WaitTimeout": "swarm.testing.wait",
    "wait_until": "swarm.testing.wait",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'swarm.testing' has no attribute {name!r}")
