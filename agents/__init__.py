"""The agent: one drone's autonomy (planner + vehicle) and the processes that run it.

``core.AgentCore`` is the sans-I/O agent (bytes in, state out, one `tick` at a time), with its own-goal
rules (``goals``), its handling of uncertain neighbours (``uncertainty``) and its mission across
restarts (``handover``); ``lockstep`` runs many of them in one process on a simulated clock.
``live`` runs them in real time on the fleet's bus: one per process, or K in one (``live.host``),
with ``live.entry`` the command line of `python -m agents`. Nothing here imports the operator's
side (``swarm.cli``, ``swarm.client``, ``swarm.run``, ``swarm.testing``).
"""

import swarm._moved  # noqa: F401  (importing swarm installs the old module paths, those of agents/ too)
