"""The agent: one drone's autonomy (planner + vehicle) and the processes that run it.

``core.AgentCore`` is the sans-I/O agent (bytes in, state out, one `tick` at a time); ``lockstep``
runs many of them in one process on a simulated clock; ``runtime`` runs one in real time on the
fleet's bus (``swarm.bus``), with ``membership`` (liveliness re-reads), ``stats`` (its stats reply),
``loop`` (the wall-clock loop and signals) and ``link`` (its Zenoh session). ``host`` runs K of them
in one process; ``entry`` is the command line of `python -m agents`. Nothing here imports the
operator's tools (``swarm.cli``, ``swarm.fleet``, ``swarm.launch``).
"""
