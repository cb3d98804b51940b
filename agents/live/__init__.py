"""The agent in real time: the I/O shell around `agents.core.AgentCore` on the fleet's bus.

`runtime` runs one agent over the transport seam, `loop` is the wall-clock loop that steps the
agents of a process and paces them, `host` runs several agents in one process, `receive` is the
receive path of states, `membership` the liveliness re-reads, `stats` the stats reply, `link` the
Zenoh session an agent opens, `entry` the command line of `python -m agents`, and `footprint` what
a warm agent process keeps resident.
"""
