"""Ports and configs the agents get: loopback only, and never a port someone else may take first."""

from __future__ import annotations

import socket

import pytest

from swarm.bus.zenoh_config import PORT_SLICE_ENV, _ephemeral_range, free_ports, port_range, port_slices


def test_free_ports_are_distinct_bindable_and_below_the_ephemeral_range() -> None:
    lo, _ = _ephemeral_range()
    ports = free_ports(300)
    assert len(set(ports)) == 300  # random picks, yet never the same port twice
    assert all(p < lo for p in ports)  # an outgoing connection cannot take them before the agent binds
    with socket.socket() as s:
        s.bind(("127.0.0.1", ports[0]))


def test_port_slices_split_the_range_and_each_process_picks_in_its_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """Parallel workers (and what they start) given K/N of SWARM_PORT_SLICE never hand out the same port."""
    monkeypatch.delenv(PORT_SLICE_ENV, raising=False)
    whole = port_range()
    slices = []
    for k in range(3):
        monkeypatch.setenv(PORT_SLICE_ENV, f"{k}/3")
        lo, hi = port_range()
        assert whole[0] <= lo < hi <= whole[1]
        assert all(lo <= p < hi for p in free_ports(50))
        slices.append((lo, hi))
    assert slices[0][1] <= slices[1][0] and slices[1][1] <= slices[2][0]  # disjoint, in order
    for bad in ("3/3", "-1/2", "1", "a/b", "0/0", "0/100000"):
        monkeypatch.setenv(PORT_SLICE_ENV, bad)
        with pytest.raises(ValueError, match=PORT_SLICE_ENV):
            port_range()


def test_port_slices_nest_exactly_within_the_slice_they_split(monkeypatch: pytest.MonkeyPatch) -> None:
    """A process in slice K of N gives M children slices that tile its own range, with no port outside it."""
    for parent in ("", "0/3", "1/3", "2/3", "5/7"):
        if parent:
            monkeypatch.setenv(PORT_SLICE_ENV, parent)
        else:
            monkeypatch.delenv(PORT_SLICE_ENV, raising=False)
        lo, hi = port_range()
        for m in (1, 2, 3):
            subs = port_slices(m)
            assert len(subs) == m
            ranges = []
            for spec in subs:
                monkeypatch.setenv(PORT_SLICE_ENV, spec)
                ranges.append(port_range())
            assert ranges[0][0] == lo and ranges[-1][1] == hi
            assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:], strict=False))  # tiles: disjoint, no gap
            assert all(r[0] < r[1] for r in ranges)
            if parent:
                monkeypatch.setenv(PORT_SLICE_ENV, parent)
            else:
                monkeypatch.delenv(PORT_SLICE_ENV)
    monkeypatch.setenv(PORT_SLICE_ENV, "2/2")
    with pytest.raises(ValueError, match=PORT_SLICE_ENV):
        port_slices(2)


def test_a_router_takes_more_than_zenohs_default_1000_sessions() -> None:
    """A 1,000-agent fleet plus its launcher and tools passes Zenoh's default cap; the keys must be real ones."""
    import json

    import zenoh

    from swarm.bus.zenoh_config import ROUTER_MAX_SESSIONS, router_config

    cfg = zenoh.Config.from_json5(json.dumps(router_config(listen=["tcp/127.0.0.1:7447"])))
    assert json.loads(cfg.get_json("transport/unicast/max_sessions")) == ROUTER_MAX_SESSIONS > 1000


def test_a_host_waits_for_a_router_that_is_late_or_busy_instead_of_ending() -> None:
    """`agents.live.host` retries a client's session open (a router starting hundreds of clients at once
    lets handshakes time out), and still gives up with the clear error once its patience is spent."""
    import threading
    import time

    import pytest

    from agents.live.host import open_patiently
    from agents.live.runtime import LinkOptions
    from swarm.bus.zenoh_config import build_router_session, free_port, router_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    link = LinkOptions(connect=[ep], mode="client")
    stop = threading.Event()
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="no router reachable"):
        open_patiently(link, stop, patience_s=2.5)  # nothing listens: tries at 0 and 1 s; 3 s is past it
    assert 1.0 <= time.monotonic() - t0 < 10.0
    router: list[object] = []
    late = threading.Timer(1.5, lambda: router.append(build_router_session(router_config(listen=[ep]))))
    late.start()
    try:
        session = open_patiently(link, stop, patience_s=30.0)  # the router comes up 1.5 s later
        session.close()
    finally:
        late.join()
        for r in router:
            r.close()  # type: ignore[attr-defined]


def test_every_session_the_project_opens_bounds_the_messages_it_reassembles() -> None:
    import json

    from swarm.bus.zenoh_config import MAX_MESSAGE_B, build_config, router_config
    from swarm.wire.messages import MAX_STATS_PAYLOAD_B

    assert MAX_STATS_PAYLOAD_B < MAX_MESSAGE_B <= 4 * MAX_STATS_PAYLOAD_B  # the largest reply fits, 1 GiB does not
    for mode in ("peer", "client"):
        rx = json.loads(build_config(mode=mode).get_json("transport/link/rx"))
        assert rx["max_message_size"] == MAX_MESSAGE_B, mode
    assert router_config(listen=["tcp/127.0.0.1:7447"])["transport"]["link"]["rx"]["max_message_size"] == MAX_MESSAGE_B
