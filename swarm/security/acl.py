"""What a secure Zenoh node needs from a keys directory: the mutual-TLS block and the access control.

The rules are generated from the roster (`swarm.security.keystore`) and judged by Zenoh per link,
by the CN of the remote's certificate: *ingress* is what this node accepts from that remote, *egress*
what it sends to it. Only the node holding the rules enforces them, so in a peer mesh every agent
holds them (each one refuses what its neighbours may not send), and behind routers the routers do.
Everything not allowed is denied; a denied message vanishes silently.

Every member of the roster may subscribe to, query and hear the fleet's keys. On top of that:

* agent ``a`` may put its own state (``swarm/<f>/state/*/*/a``) and, flying a MAVLink vehicle, its
  vehicle's telemetry (``swarm/<f>/vehicle/a``, since 0.4.0), hold its own liveliness token
  (``swarm/<f>/alive/a``), answer queries on its state, its stats key, the obstacle map and the fence, and is
  sent the commands addressed to it (``swarm/<f>/agent/a/cmd/*``) besides the fleet's; it answers a
  restarted agent's mission query on the key that names it (``swarm/<f>/agent/*/mission/a``), and only
  ``a`` is sent the answers to its own (``swarm/<f>/agent/a/mission/*``);
* a host (one process running several agents, behind a router, over one session) may do what each of
  the agents its roster entry names may, as them, and nothing as any other agent;
* an operator may put commands to the fleet and to any agent, and put or delete obstacles and the fence;
* an observer has nothing more: it can read and never put, declare a token or answer a query;
* a router may send and receive anything of the fleet: it relays its clients, and the rules it holds
  judge those clients.

A role's rules exist only when the roster holds an identity of it: a roster without a router (a peer
mesh) gives no certificate the right to relay, so no node of that fleet trusts one.

A client behind routers holds rules of its own too (`client_access_control`): its only links are to
whoever answers at its routers' addresses, and every identity's certificate is valid for the same
host names, so the address proves nothing. It sends and accepts the fleet's messages only over a link
whose certificate is one of the roster's routers; any other certificate there, the observer's or an
agent's, gets nothing from it and has nothing of its messages obeyed.
"""

from __future__ import annotations

from typing import Any

from swarm.security.keystore import Identity, Roster
from swarm.security.pki import KeysError
from swarm.wire import keys

READ_IN = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
DECLARE_OUT = [
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "query",
    "liveliness_query",
]
DATA = ["put", "delete", "reply"]
ALL_MESSAGES = sorted({*READ_IN, *DECLARE_OUT, *DATA})


# role -> its rules beyond the members' (id, flow, messages, key expressions under the fleet's prefix)
_ROLE_RULES: dict[str, list[tuple[str, str, list[str], list[str]]]] = {
    "operator": [
        ("command-in", "ingress", ["put", "delete"], ["cmd/*", "agent/*/cmd/*", "obstacle/*", "fence", "operator/*"])
    ],
    "router": [("router-in", "ingress", ALL_MESSAGES, ["**"]), ("router-out", "egress", ALL_MESSAGES, ["**"])],
}


def _rule(rid: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


OWN_RULES = ("in", "obstacles-in", "token-in", "cmd-out", "mission-in", "mission-out")  # `_own_rules`, by suffix


def _own_rules(p: str, own: str, ids: list[str]) -> list[dict[str, Any]]:
    """What the identity speaking for agents `ids` may do as them (rule ids prefixed `own`)."""
    return [
        _rule(
            f"{own}-in",
            "ingress",
            ["put", "delete", "declare_queryable", "reply"],
            [k for a in ids for k in (f"{p}/state/*/*/{a}", f"{p}/agent/{a}/stats", f"{p}/vehicle/{a}")],
        ),
        _rule(f"{own}-obstacles-in", "ingress", ["declare_queryable", "reply"], [f"{p}/obstacle/*", f"{p}/fence"]),
        _rule(f"{own}-token-in", "ingress", ["liveliness_token"], [f"{p}/alive/{a}" for a in ids]),
        _rule(f"{own}-cmd-out", "egress", ["put"], [f"{p}/agent/{a}/cmd/*" for a in ids]),
        # a restart's mission answers: each agent answers on the key that names it, and they go to the asker only
        _rule(
            f"{own}-mission-in", "ingress", ["declare_queryable", "reply"], [f"{p}/agent/*/mission/{a}" for a in ids]
        ),
        _rule(f"{own}-mission-out", "egress", ["reply"], [f"{p}/agent/{a}/mission/*" for a in ids]),
    ]


def access_control(roster: Roster) -> dict[str, Any]:
    """The ``access_control`` section of every secure node of the roster's fleet (default deny)."""
    p = keys.fleet_prefix(roster.fleet)
    everyone = [m.name for m in roster.members]
    rules = [
        _rule("read-in", "ingress", READ_IN, [f"{p}/**"]),
        _rule("declare-out", "egress", DECLARE_OUT, [f"{p}/**"]),
        _rule(
            "data-out",
            "egress",
            DATA,
            [f"{p}/state/**", f"{p}/alive/*", f"{p}/obstacle/*", f"{p}/fence", f"{p}/cmd/*", f"{p}/agent/*/stats",
             f"{p}/vehicle/*"],  # fmt: skip
        ),
    ]
    subjects: list[dict[str, Any]] = [{"id": "members", "cert_common_names": everyone}]
    policies: list[dict[str, Any]] = [{"rules": ["read-in", "declare-out", "data-out"], "subjects": ["members"]}]
    for role, role_rules in _ROLE_RULES.items():
        names = roster.named(role)
        if names:  # no identity of the role, no rule of it: a mesh without a router trusts no relay
            rules += [_rule(rid, flow, msgs, [f"{p}/{k}" for k in kx]) for rid, flow, msgs, kx in role_rules]
            subjects.append({"id": f"{role}s", "cert_common_names": names})
            policies.append({"rules": [r[0] for r in role_rules], "subjects": [f"{role}s"]})
    # Each agent speaks for itself; a host identity (one session for the agents of one process) for
    # exactly the agents its roster entry names, with the same rules as theirs.
    speakers = [(f"agent-{i}", f"own-{i}", [a]) for i, a in enumerate(roster.named("agent"))]
    speakers += [(f"host-{i}", f"host-{i}", list(roster.agents_of(h))) for i, h in enumerate(roster.named("host"))]
    names = roster.named("agent") + roster.named("host")
    for (subject, own, ids), name in zip(speakers, names, strict=True):
        rules += _own_rules(p, own, ids)
        subjects.append({"id": subject, "cert_common_names": [name]})
        policies.append({"rules": [f"{own}-{r}" for r in OWN_RULES], "subjects": [subject]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def client_access_control(roster: Roster) -> dict[str, Any]:
    """The ``access_control`` section of a client of the fleet's routers: a router's link carries all, any other none.

    KeysError when the roster holds no router: such a client would accept nothing, and its keys
    were made for a mesh (`swarm keys add DIR router --role router` adds one).
    """
    routers = roster.named("router")
    if not routers:
        raise KeysError(
            f"the roster of fleet {roster.fleet!r} holds no router identity, so a client-mode agent would trust no "
            "link: behind a router, add one with `swarm keys add DIR router --role router` (and run the router as "
            "it, and hand the agents the new roster), or run the agents as peers of a mesh"
        )
    p = keys.fleet_prefix(roster.fleet)
    rules = [_rule(rid, flow, msgs, [f"{p}/{k}" for k in kx]) for rid, flow, msgs, kx in _ROLE_RULES["router"]]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": "routers", "cert_common_names": routers}],
        "policies": [{"rules": [r["id"] for r in rules], "subjects": ["routers"]}],
    }


def tls_block(identity: Identity) -> dict[str, Any]:
    """``transport/link/tls``: trust the fleet CA only, present the identity's certificate both ways."""
    cert, key = str(identity.cert), str(identity.key)
    return {
        "root_ca_certificate": str(identity.ca),
        "enable_mtls": True,  # on the connecting side too, or it sends no certificate
        "verify_name_on_connect": True,  # the endpoint must be in the SANs; never off (it would trust Web PKI roots)
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
    }


def security_config(identity: Identity, *, enforce: bool = True, client: bool = False) -> dict[str, Any]:
    """The part of a node's Zenoh config that makes it a secure member of the identity's fleet.

    `enforce`: hold access-control rules: the fleet's (`access_control`: every peer of a mesh, every
    router, every operator tool), or with `client` those of a client of the routers
    (`client_access_control`: a client-mode agent, whose every link should be a router). Without
    `enforce` the node holds none and trusts whatever answers at the addresses it dials.
    """
    out: dict[str, Any] = {"transport": {"link": {"protocols": ["tls"], "tls": tls_block(identity)}}}
    if enforce:
        roster = identity.roster
        out["access_control"] = client_access_control(roster) if client else access_control(roster)
    return out
