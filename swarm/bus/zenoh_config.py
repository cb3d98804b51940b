"""Zenoh sessions for agents and operator tools: configuration, opening, and the default discovery.

Default discovery on one host sends nothing off the machine (docs/contract.md, "Command line"): agents listen on
``tcp/127.0.0.1`` ports of a fixed seed range and connect to that range; gossip spreads the other
locators; multicast scouting stays off unless asked for (`multicast=True`, LAN use). Operator tools
open a *client* session to the given endpoints (or the seed range): a client attached to any one
agent reaches the whole fleet (Zenoh routes between a client's peer and the rest of the mesh).

A user's own JSON5 config (`--zenoh-config`) is merged *under* ours: ours wins on the keys we set.
"""

from __future__ import annotations

import json
import os
import random
import socket
import time
from pathlib import Path
from typing import Any

import zenoh

from swarm.wire.messages import MAX_STATS_PAYLOAD_B

SEED_HOST = "127.0.0.1"
SEED_BASE_PORT = 7450
SEED_COUNT = 8
# The one default lease of agents and tools: a frozen agent leaves liveliness after about one lease.
DEFAULT_LEASE_MS = 3000
# A router's clients drop it after this long without a word from it. Longer than an agent's 3 s:
# a router serving hundreds of clients can be starved for seconds while they all start, and a
# dead router closes its sockets anyway. Each side waits out the other's lease, so an agent that
# freezes is still dropped after its own 3 s.
ROUTER_LEASE_MS = 10_000
# Zenoh refuses the 1,001st session by default (transport/unicast/max_sessions = 1000), and a
# 1,000-agent fleet also has its launcher, tools and other routers. (Zenoh's default of 100
# handshakes in progress stays: raising it to 1,000 did not help a 1,000-agent start.)
ROUTER_MAX_SESSIONS = 10_000

# Room for every reply of one get. Zenoh's default handler holds 256, and a session answers a
# liveliness get from the tokens it already knows inside `get()` itself, on the caller's thread and
# under the session's lock: with more than 256 members the 257th reply blocks that thread for good,
# and with it the session and the receive thread it shares with the process's other sessions
# (zenoh-python 1.10: a fleet of 300 never finished starting). The queue grows as replies come; it
# is not allocated up front.
MAX_REPLIES = 1 << 16


def replies() -> zenoh.handlers.FifoChannel:
    """The handler for every get of ours (pass it to `get` / `liveliness().get`)."""
    return zenoh.handlers.FifoChannel(MAX_REPLIES)


def seed_endpoints(base: int = SEED_BASE_PORT, count: int = SEED_COUNT, proto: str = "tcp") -> list[str]:
    """The `count` loopback endpoints of the seed range from port `base` (`proto` "tls" with keys)."""
    return [f"{proto}/{SEED_HOST}:{base + i}" for i in range(count)]


def port_free(port: int, host: str = SEED_HOST) -> bool:
    """Whether TCP `port` can be bound on `host` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return lo, hi
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


_handed_out: set[int] = set()  # ports this process gave out: never twice

# Processes that pick ports at the same time, each with its own `_handed_out` (parallel test workers
# and what they start), can each find the same port free before anyone binds it. Set to "K/N"
# (0 <= K < N), this process and its children pick only from the K-th of N equal slices of the range,
# so that N such groups never hand out the same port. The test kit sets it in each pytest-xdist worker.
# Slices nest: slice K*M+J of N*M lies within slice K of N (`port_slices`), so a process in a slice
# can give M children (or groups of them) disjoint slices of its own.
PORT_SLICE_ENV = "SWARM_PORT_SLICE"


def port_range() -> tuple[int, int]:
    """Where `free_port` picks: [lo, hi), below the ephemeral range, narrowed by SWARM_PORT_SLICE.

    Raises:
        ValueError: SWARM_PORT_SLICE is set but not "K/N" with 0 <= K < N.
    """
    eph_lo, _hi = _ephemeral_range()
    lo, hi = (20000, eph_lo) if eph_lo > 21000 else (eph_lo // 2, eph_lo)
    spec = os.environ.get(PORT_SLICE_ENV, "").strip()
    if not spec:
        return lo, hi
    try:
        k, n = (int(x) for x in spec.split("/"))
    except ValueError:
        k, n = -1, 0
    if not 0 <= k < n or (hi - lo) // n < 16:
        raise ValueError(f"{PORT_SLICE_ENV}={spec!r}: expected K/N with 0 <= K < N and N <= {(hi - lo) // 16}")
    return lo + k * (hi - lo) // n, lo + (k + 1) * (hi - lo) // n  # bounds at whole fractions: slices nest


def port_slices(m: int) -> list[str]:
    """`m` values of SWARM_PORT_SLICE that split this process's `port_range()` into disjoint parts.

    This process's slice K of N (the whole range when it is unset) gives K*M+J of N*M for J < M:
    children given these pick ports inside this process's slice, and never the same as each other.
    """
    spec = os.environ.get(PORT_SLICE_ENV, "").strip() or "0/1"
    port_range()  # a malformed spec raises here
    k, n = (int(x) for x in spec.split("/"))
    return [f"{k * m + j}/{n * m}" for j in range(m)]


def free_port(host: str = SEED_HOST) -> int:
    """A TCP port that is free now and outside the OS's ephemeral range.

    Tests and `swarm launch` give one to each agent to listen on. A port from the ephemeral range
    can be taken by any outgoing connection before the agent that was given it binds it, and a
    starting mesh opens thousands of connections. Ports below the range are only ever taken by
    someone binding them on purpose. The pick is random within `port_range()`.
    """
    lo, hi = port_range()
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(lo, hi)
        if port in _handed_out:  # not bound yet by whoever got it
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            _handed_out.add(port)
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # crowded below the range: let the OS choose
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_udp_port(host: str = SEED_HOST) -> int:
    """A port as `free_port` picks it that is also free for UDP on `host` (a MAVLink link listens on one)."""
    for _ in range(50):
        port = free_port(host)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
        return port
    raise RuntimeError(f"no free UDP port on {host}")


def free_ports(n: int, host: str = SEED_HOST) -> list[int]:
    """`n` distinct ports as `free_port` picks them."""
    return [free_port(host) for _ in range(n)]


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _load_user_config(path: str | Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"--zenoh-config {p}: {exc.strerror}") from None
    try:
        # zenoh parses JSON5; round-trip through it so comments and trailing commas work
        return json.loads(zenoh.Config.from_json5(text).get_json(""))
    except Exception as exc:
        raise ValueError(f"--zenoh-config {p}: not a valid Zenoh JSON5 config: {exc}") from None


# Defaults a user's --zenoh-config may override. Shared memory off: Zenoh 1.x sends any message over
# 3 KiB (a stats reply) through a 16 MiB segment per process, which every peer routing it then maps;
# a seed agent measured 308 MiB RSS, 177 MiB of it others' segments. States are ~400 B.
# The largest message a session reassembles before anything judges it (Zenoh's default is 1 GiB):
# twice the largest legitimate payload, a stats reply of at most MAX_STATS_PAYLOAD_B (1 MiB).
MAX_MESSAGE_B = 2 * MAX_STATS_PAYLOAD_B
ZENOH_MAX_MESSAGE_B = 1 << 30  # Zenoh's own default (a test tool's weakened agent keeps it)
_DEFAULTS: dict[str, Any] = {
    "transport": {"shared_memory": {"enabled": False}, "link": {"rx": {"max_message_size": MAX_MESSAGE_B}}}
}


def build_config(
    *,
    mode: str = "peer",
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    multicast: bool = False,
    zenoh_config: str | Path | None = None,
    lease_ms: int = DEFAULT_LEASE_MS,
    security: dict[str, Any] | None = None,
    to_peer: str = "greater-zid",
    max_message_b: int = MAX_MESSAGE_B,
) -> zenoh.Config:
    """A zenoh.Config for the fleet; ValueError with a clear message on a bad user config.

    `security` (swarm.security.node_security: mutual TLS and access control) is merged over
    everything else. `to_peer` is gossip's autoconnect strategy towards peers. `max_message_b`:
    the largest message the session reassembles (ZENOH_MAX_MESSAGE_B only for a test tool's attack).
    """
    ours: dict[str, Any] = {
        "mode": mode,
        "connect": {"endpoints": list(connect or [])},
        "scouting": {
            "multicast": {"enabled": bool(multicast)},
            "gossip": {"enabled": True, "autoconnect_strategy": {"to_peer": to_peer, "to_router": "always"}},
        },
        "transport": {"link": {"tx": {"lease": lease_ms, "keep_alive": 4}, "rx": {"max_message_size": max_message_b}}},
    }
    if mode != "client":
        ours["listen"] = {"endpoints": list(listen or [])}
    merged = _deep_merge(_deep_merge(_deep_merge(_DEFAULTS, _load_user_config(zenoh_config)), ours), security or {})
    try:
        return zenoh.Config.from_json5(json.dumps(merged))
    except Exception as exc:
        raise ValueError(f"invalid Zenoh configuration: {exc}") from None


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    """Open a Zenoh session with `cfg` (Zenoh's own logging at error level unless RUST_LOG says otherwise)."""
    zenoh.init_log_from_env_or("error")
    return zenoh.open(cfg)


def open_agent_session(
    *,
    listen: list[str] | None,
    connect: list[str] | None,
    multicast: bool = False,
    zenoh_config: str | Path | None = None,
    lease_ms: int = DEFAULT_LEASE_MS,
    mode: str = "peer",
    security: dict[str, Any] | None = None,
    max_message_b: int = MAX_MESSAGE_B,
) -> tuple[zenoh.Session, list[str]]:
    """Open a peer session; with no listen endpoint given, take the first free seed port (or any port).

    `mode = "client"`: a client of the routers in `connect` (large fleets, several hosts); it listens
    on nothing. `security`: the node's mutual-TLS and access-control block (the seeds are then
    ``tls/``). Returns the session and the endpoints it listens on.
    """
    proto = "tls" if security else "tcp"
    common: dict[str, Any] = {
        "multicast": multicast,
        "zenoh_config": zenoh_config,
        "lease_ms": lease_ms,
        "security": security,
        "max_message_b": max_message_b,
    }
    if mode == "client":
        if not connect:
            raise ValueError("--mode client needs --connect ROUTER_ENDPOINT (one or more)")
        cfg = build_config(mode="client", connect=connect, **common)
        try:
            return open_session(cfg), []
        except Exception as exc:
            raise RuntimeError(
                f"no router reachable at {', '.join(connect)}: start one (`swarm router`) ({exc})"
            ) from None
    if connect is None and listen is None:
        connect = seed_endpoints(proto=proto)
    if listen is None:
        candidates = [e for e in seed_endpoints(proto=proto) if port_free(int(e.rsplit(":", 1)[1]))]
        candidates.append(f"{proto}/{SEED_HOST}:{free_port()}")  # explicit: gossip must advertise a real port
        last: Exception | None = None
        for ep in candidates:
            own = [ep]
            peers = [c for c in (connect or []) if c != ep]
            try:
                return open_session(build_config(mode="peer", listen=own, connect=peers, **common)), own
            except ValueError:
                raise
            except Exception as exc:  # the port was taken between the probe and the bind
                last = exc
        raise RuntimeError(f"could not listen on any seed port or an ephemeral one: {last}")
    cfg = build_config(mode="peer", listen=listen, connect=connect, **common)
    try:
        return open_session(cfg), list(listen)
    except Exception as exc:
        raise RuntimeError(f"could not open a Zenoh peer session listening on {listen}: {exc}") from None


def open_client_session(
    *,
    connect: list[str] | None,
    multicast: bool = False,
    zenoh_config: str | Path | None = None,
    security: dict[str, Any] | None = None,
) -> zenoh.Session:
    """A session for operator tools; RuntimeError saying what to do when no agent answers.

    Without `security` a client session: the node it attaches to relays for it. With `security` a
    peer that listens on nothing and dials every node gossip tells it of: in a secure mesh each agent
    accepts a command only over a direct link from an identity that may send it, never relayed by
    another agent (whose own certificate may not command).
    """
    endpoints = list(connect) if connect else seed_endpoints(proto="tls" if security else "tcp")
    if security:
        cfg = build_config(
            mode="peer",
            listen=[],
            connect=endpoints,
            multicast=multicast,
            zenoh_config=zenoh_config,
            security=security,
            to_peer="always",
        )
    else:
        cfg = build_config(mode="client", connect=endpoints, multicast=multicast, zenoh_config=zenoh_config)
    try:
        session = open_session(cfg)
    except Exception:
        session = None
    if session is not None and security and not _await_link(session, LINK_WAIT_S):
        session.close()  # a peer's open does not fail when nothing accepts it: no link is the failure
        session = None
    if session is None:
        keys_hint = " and accept the certificate of --keys (the same fleet's CA)" if security else ""
        raise RuntimeError(
            f"no agent or router reachable at {', '.join(endpoints)}{keys_hint}: start agents "
            "(`swarm agent --id uav0`) or pass --connect ENDPOINT of one of them"
        ) from None
    return session


LINK_WAIT_S = 3.0  # how long a secure tool waits for its first mutual-TLS link


def _await_link(session: zenoh.Session, timeout_s: float) -> bool:
    """True once `session` has a link to a peer or a router, False if none came within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        if any(True for _ in session.info.peers_zid()) or any(True for _ in session.info.routers_zid()):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)


def router_config(
    *,
    listen: list[str],
    connect: list[str] | None = None,
    lease_ms: int = ROUTER_LEASE_MS,
    security: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON config of a fleet router: loopback or explicit endpoints, multicast off, other routers to join.

    The same dict serves a zenoh-python router (`swarm router`) and a Rust `zenohd -c FILE`
    (`swarm router --print-config > router.json5`). `security`: the router's mutual-TLS and
    access-control block (swarm.security.node_security), merged over the rest.
    """
    cfg = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect or [])},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {
            "unicast": {"max_sessions": ROUTER_MAX_SESSIONS},
            "link": {"tx": {"lease": lease_ms, "keep_alive": 4}, "rx": {"max_message_size": MAX_MESSAGE_B}},
            "shared_memory": {"enabled": False},
        },
    }
    return _deep_merge(cfg, security or {})


def build_router_session(cfg: dict[str, Any]) -> zenoh.Session:
    """Open a router session from `router_config`; RuntimeError with the reason if it cannot listen."""
    try:
        return open_session(zenoh.Config.from_json5(json.dumps(cfg)))
    except Exception as exc:
        raise RuntimeError(f"could not start a router on {cfg['listen']['endpoints']}: {exc}") from None
