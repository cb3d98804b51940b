"""zenoh-swarm: a decentralised quadrotor fleet over Eclipse Zenoh (Belkadi et al., IFAC 2017).

How the pieces fit:
  keys, messages        the wire: key expressions and msgpack/pydantic messages (docs/contract.md)
  params, pso/          the planner: Table 1 parameters, the paper's cost and its numba PSO
  neighbourhood         what an agent knows of the others (latest state per peer, staleness)
  obstacles             the obstacle map and what an agent senses of it
  scenario, metrics     scenario files and the scores of a run; plots draws them
  events, placement     a scenario's events (wire messages, typed records) and its starts and sites
  bus                   the transport seam (zenoh_bus: over Zenoh; memory_bus: in memory, for tests)
  transport, options    Zenoh sessions and their configuration; the shared command-line options
  fleet                 the operator's Python API (`swarm.Fleet`)
  cli, launch           the `swarm` command and `swarm launch` (they reach into agents/ to run them)
  testing               the test kit: real fleets and lockstep runs inside a user's tests
The agent itself (agents/) and the vehicle (sim/) build on these; this package never imports them,
except the operator's side (cli, launch, testing). tests/unit/test_layers.py checks every arrow.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swarm.fleet import CommandResult, Fleet, FleetError
    from swarm.params import PlannerParams
    from swarm.pso.planner import PsoPlanner, cost, plan

__all__ = ["CommandResult", "Fleet", "FleetError", "PlannerParams", "PsoPlanner", "cost", "plan"]
__version__ = "0.1.0"

# Imported on first use: operator commands (`swarm status`, ...) then start without loading numba,
# and an agent process can keep SciPy out before numba is imported (swarm.cli.cmd_agent).
_LAZY = {
    "PlannerParams": "swarm.params",
    "PsoPlanner": "swarm.pso.planner",
    "cost": "swarm.pso.planner",
    "plan": "swarm.pso.planner",
    "Fleet": "swarm.fleet",
    "FleetError": "swarm.fleet",
    "CommandResult": "swarm.fleet",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'swarm' has no attribute {name!r}")
