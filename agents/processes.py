"""The process-group helpers of `swarm.processes`, under the names `swarm launch` and the benchmarks import.

They live in the library (`swarm/processes.py`) so that the test kit (`swarm.testing`) can start and
stop agents without importing `agents`; this module only re-exports them.
"""

from swarm.processes import signal_group, spawn_group, stop_group, stop_groups, wait_or_kill

__all__ = ["signal_group", "spawn_group", "stop_group", "stop_groups", "wait_or_kill"]
