"""Ports and configs the agents get: loopback only, and never a port someone else may take first."""

from __future__ import annotations

import socket

from swarm.transport import _ephemeral_range, free_ports


def test_free_ports_are_distinct_bindable_and_below_the_ephemeral_range() -> None:
    lo, _ = _ephemeral_range()
    ports = free_ports(300)
    assert len(set(ports)) == 300  # random picks, yet never the same port twice
    assert all(p < lo for p in ports)  # an outgoing connection cannot take them before the agent binds
    with socket.socket() as s:
        s.bind(("127.0.0.1", ports[0]))


def test_a_router_takes_more_than_zenohs_default_1000_sessions() -> None:
    """A 1,000-agent fleet plus its launcher and tools passes Zenoh's default cap; the keys must be real ones."""
    import json

    import zenoh

    from swarm.transport import ROUTER_MAX_SESSIONS, router_config

    cfg = zenoh.Config.from_json5(json.dumps(router_config(listen=["tcp/127.0.0.1:7447"])))
    assert json.loads(cfg.get_json("transport/unicast/max_sessions")) == ROUTER_MAX_SESSIONS > 1000
    assert json.loads(cfg.get_json("transport/unicast/accept_pending")) > 100
