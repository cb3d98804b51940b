"""The bus: how agents and tools reach each other.

The transport seam (`seam`), its implementations over Zenoh (`zenoh_bus`) and in memory
(`memory_bus`, for tests), the Zenoh sessions' configuration (`zenoh_config`) and the connection
options that the `swarm` command and the agent's command line share (`options`).

The seam's names are importable from here (`from swarm.bus import Transport, Sample`).
"""

from swarm.bus.seam import (
    CONTROL_QOS,
    ESTOP_QOS,
    STATE_QOS,
    Entity,
    Inbox,
    OnSample,
    PendingGet,
    Publisher,
    QoS,
    Query,
    Sample,
    Transport,
)

__all__ = [
    "CONTROL_QOS",
    "ESTOP_QOS",
    "STATE_QOS",
    "Entity",
    "Inbox",
    "OnSample",
    "PendingGet",
    "Publisher",
    "QoS",
    "Query",
    "Sample",
    "Transport",
]
