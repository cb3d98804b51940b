"""How an agent reaches the fleet: its link options, and the Zenoh session they open."""

from __future__ import annotations

from dataclasses import dataclass

from swarm.transport import DEFAULT_LEASE_MS, open_agent_session
from swarm.zenoh_bus import ZenohTransport


@dataclass(frozen=True)
class LinkOptions:
    """How the agent reaches the fleet: None for `listen` and `connect` means the local seed range."""

    listen: list[str] | None = None
    connect: list[str] | None = None
    multicast: bool = False
    zenoh_config: str | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    mode: str = "peer"  # or "client": behind one or more routers (`swarm router`)


def open_runtime_session(link: LinkOptions) -> ZenohTransport:
    """Open the Zenoh session `link` describes, as a transport (RuntimeError or ValueError saying why not)."""
    session, _listen = open_agent_session(
        listen=link.listen,
        connect=link.connect,
        multicast=link.multicast,
        zenoh_config=link.zenoh_config,
        lease_ms=link.lease_ms,
        mode=link.mode,
    )
    return ZenohTransport(session)
