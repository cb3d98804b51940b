"""zenoh-swarm: a decentralised quadrotor fleet over Eclipse Zenoh (Belkadi et al., IFAC 2017).

How the pieces fit:
  keys, messages        the wire: key expressions and msgpack/pydantic messages (CONTRACT.md)
  params, pso/          the planner: Table 1 parameters, the paper's cost and its numba PSO
  neighbourhood         what an agent knows of the others (latest state per peer, staleness)
  obstacles             the obstacle map and what an agent senses of it
  scenario, metrics     scenario files and the scores of a run; plots draws them
  cli                   the `swarm` command (reaches up into agents/ to run them)
The agent itself (agents/) and the vehicle (sim/) build on these; this package never imports them,
except the CLI.
"""

from swarm.params import PlannerParams
from swarm.pso.planner import PsoPlanner, cost, plan

__all__ = ["PlannerParams", "PsoPlanner", "cost", "plan"]
__version__ = "0.1.0"
