"""How an agent reaches the fleet: its link options, and the Zenoh session they open."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

from swarm.bus.zenoh_bus import ZenohTransport
from swarm.bus.zenoh_config import DEFAULT_LEASE_MS, MAX_MESSAGE_B, ZENOH_MAX_MESSAGE_B, open_agent_session


@dataclass(frozen=True)
class LinkOptions:
    """How the agent reaches the fleet: None for `listen` and `connect` means the local seed range."""

    listen: list[str] | None = None
    connect: list[str] | None = None
    multicast: bool = False
    zenoh_config: str | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    mode: str = "peer"  # or "client": behind one or more routers (`swarm router`)
    keys: str | None = None  # a fleet's keys directory (swarm/security): mutual TLS and access control
    identity: str | None = None  # the agent's name in `keys` (its id)


def open_runtime_session(
    link: LinkOptions, unbounded: bool = False, *, weakened: Collection[str] = ()
) -> ZenohTransport:
    """Open the Zenoh session `link` describes, as a transport (RuntimeError or ValueError saying why not).

    With keys, a peer holds the fleet's access rules (every peer of a mesh must); a client holds a
    client's (only a router's certificate carries the fleet to and from it: whatever else answers
    at the router's address, an observer's or an agent's certificate, gets nothing and is not
    obeyed). The test tool switches either off with `weakened` ("router_only" for a client,
    "peer_rules" for a peer: agents.config.DEFENCES). `unbounded`: a test tool's weakened agent
    (defence "max_message_size" off) reassembles messages up to Zenoh's own 1 GiB default.
    """
    security = None
    if link.keys is not None:
        from swarm.security import KeysError, node_security

        client = link.mode == "client"
        enforce = ("router_only" if client else "peer_rules") not in weakened
        try:
            security = node_security(link.keys, link.identity or "", enforce=enforce, client=client)
        except KeysError as exc:  # a ValueError: what the keys hold will not change, so never tried again
            raise ValueError(str(exc)) from None
    session, _listen = open_agent_session(
        listen=link.listen,
        connect=link.connect,
        multicast=link.multicast,
        zenoh_config=link.zenoh_config,
        lease_ms=link.lease_ms,
        mode=link.mode,
        security=security,
        max_message_b=ZENOH_MAX_MESSAGE_B if unbounded else MAX_MESSAGE_B,
    )
    return ZenohTransport(session)
