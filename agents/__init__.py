"""The agent: one drone's autonomy (planner + vehicle) and the processes that run it.

``core.AgentCore`` is the sans-I/O agent (bytes in, state out, one `tick` at a time); ``lockstep``
runs many of them in one process on a simulated clock; ``runtime`` runs one in real time over Zenoh.
"""
