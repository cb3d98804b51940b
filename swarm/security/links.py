"""Which endpoints a node may use: with keys only ``tls/``; without keys, listening only on loopback.

A node without keys has no authentication and no access control, so it may listen only where no
other machine can reach it, unless its user says `--insecure` on purpose. Host names other than
``localhost`` are not resolved here: they count as reachable from elsewhere.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Any

from swarm.security.acl import client_access_control, security_config
from swarm.security.keystore import load_identity


class LinkPolicyError(ValueError):
    """An endpoint the node's security settings refuse; the message says why and what to do."""


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """``proto/host:port[#opts]`` -> (proto, host); a ValueError for anything else."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or not proto or not rest:
        raise LinkPolicyError(f"endpoint {endpoint!r} is not of the form proto/host:port (e.g. tls/127.0.0.1:7447)")
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    if addr.startswith("["):  # [v6]:port
        host = addr[1 : addr.find("]")] if "]" in addr else addr
    else:
        host = addr.rsplit(":", 1)[0]
    return proto, host


def is_loopback(host: str) -> bool:
    """Whether `host` (an IP address or ``localhost``) is this machine's loopback; names are not resolved."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_links(listen: list[str] | None, connect: list[str] | None, *, secure: bool, insecure: bool = False) -> None:
    """Refuse endpoints that contradict the node's security; LinkPolicyError saying why."""
    for ep in [*(listen or []), *(connect or [])]:
        proto, host = endpoint_host(ep)
        if secure and proto != "tls":
            raise LinkPolicyError(
                f"endpoint {ep!r} is not tls/: with --keys every link is mutual TLS (use tls/{ep.partition('/')[2]})"
            )
    if secure or insecure:
        return
    for ep in listen or []:
        _proto, host = endpoint_host(ep)
        if not is_loopback(host):
            raise LinkPolicyError(
                f"refusing to listen on {ep!r} without --keys: anyone who can reach that address could read the "
                "fleet and command every drone. Give --keys DIR (mutual TLS and access control; see `swarm keys "
                "init`), listen on 127.0.0.1, or pass --insecure to accept the risk"
            )


def checked_keys(
    args: Any,
    identity: str,
    fleet: str | None,
    listen: list[str] | None,
    connect: list[str] | None,
    *,
    client: bool = False,
) -> str | None:
    """Check a node's endpoints and identity against its `--keys` / `--insecure` options (`args`).

    `client`: the node is a client of the fleet's routers, so its roster must hold one (the only
    certificates it will trust; `swarm.security.acl.client_access_control`).

    Returns:
        The keys directory, or None for a node without keys (it may listen on loopback only, unless
        `args.insecure`).

    Raises:
        LinkPolicyError: an endpoint the node's security refuses.
        KeysError: the identity cannot be loaded or checked (naming the file and the reason).
    """
    keys_dir = getattr(args, "keys", None)
    check_links(listen, connect, secure=keys_dir is not None, insecure=getattr(args, "insecure", False))
    if keys_dir is not None:
        loaded = load_identity(keys_dir, identity, fleet)
        if client:
            client_access_control(loaded.roster)  # KeysError (what to run) when the roster holds no router
    return keys_dir


def node_security(
    keys_dir: str | Path, name: str, fleet: str | None = None, *, enforce: bool = True, client: bool = False
) -> dict[str, Any]:
    """The Zenoh config block of identity `name` of `keys_dir` (checked: KeysError naming what is wrong).

    `enforce` and `client`: which rules the node holds (`swarm.security.acl.security_config`).
    """
    return security_config(load_identity(keys_dir, name, fleet), enforce=enforce, client=client)
