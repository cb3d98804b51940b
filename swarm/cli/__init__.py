"""The `swarm` command (the console script `swarm = swarm.cli:main`): operator side, thin over the library.

`main` parses and dispatches; the verbs live by what they act on: `fleet_cmds` (a live fleet:
status, watch, target, push, takeoff, land, obstacle, router), `run_cmds` (flying a scenario: sim,
launch, demo), `record_cmds` (record, plot, replay), `agent_keys` (agent, keys); `_common` holds
what they share (the console, the fleet's name, opening a client, a recorder, the exit codes).
"""

from swarm.cli._common import FleetFailure, UsageError
from swarm.cli.fleet_cmds import state_row
from swarm.cli.main import build_parser, main
from swarm.cli.run_cmds import print_metrics
from swarm.run.outputs import passes, write_outputs

__all__ = [
    "FleetFailure",
    "UsageError",
    "build_parser",
    "main",
    "passes",
    "print_metrics",
    "state_row",
    "write_outputs",
]
