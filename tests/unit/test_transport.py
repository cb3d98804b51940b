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
