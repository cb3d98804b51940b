"""zenoh-swarm: a decentralised quadrotor fleet over Eclipse Zenoh (Belkadi et al., IFAC 2017).

How the pieces fit (docs/design.md has the table of layers; tests/unit/test_layers.py checks it):
  wire/        key expressions and messages: what crosses Zenoh, validated once where it arrives
  pso/         the planner: Table 1 parameters, the paper's cost and its numba PSO
  world/       what an agent knows: the neighbours it heard, the obstacles it senses
  bus/         the transport seam, over Zenoh or in memory; Zenoh's configuration; connection options
  security/    the fleet's CA, identities and roster; mutual TLS and access rules
  scenario/    scenario files, their events and placements
  scoring/     a run as an observer saw it, its metrics and its figure
  recording/   MCAP files of the wire, their reader, the live Foxglove view, replay
The agent (agents/) and the vehicle (sim/) build on these. The operator's side sits on top and may
run agents: client/ (`swarm.Fleet`), cli/ (the `swarm` command), run/ (`swarm launch`, what-if)
and testing/ (the pytest plugin). Old module paths keep importing (swarm/_moved.py).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from swarm import _moved

if TYPE_CHECKING:
    from swarm.client.fleet import CommandResult, Fleet, FleetError
    from swarm.pso.params import PlannerParams
    from swarm.pso.planner import PsoPlanner, cost, plan

__all__ = ["CommandResult", "Fleet", "FleetError", "PlannerParams", "PsoPlanner", "cost", "plan"]
__version__ = "0.4.0"
_moved.install()

# Imported on first use: operator commands (`swarm status`, ...) then start without loading numba,
# and an agent process can keep SciPy out before numba is imported (swarm.cli.cmd_agent).
_LAZY = {
    "PlannerParams": "swarm.pso.params",
    "PsoPlanner": "swarm.pso.planner",
    "cost": "swarm.pso.planner",
    "plan": "swarm.pso.planner",
    "Fleet": "swarm.client.fleet",
    "FleetError": "swarm.client.fleet",
    "CommandResult": "swarm.client.fleet",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'swarm' has no attribute {name!r}")
