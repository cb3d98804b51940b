"""The operator's Python client of a live fleet: `Fleet` (members, states, stats, commands, obstacles).

Operator side: it talks to the fleet only over the bus, as any Zenoh client could.
"""

from swarm.client.fleet import CommandResult, Fleet, FleetError

__all__ = ["CommandResult", "Fleet", "FleetError"]
