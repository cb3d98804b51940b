"""Mutual TLS and access control for a fleet: keys (`keystore`, `pki`) and Zenoh's blocks (`acl`)."""

from swarm.security.acl import access_control, security_config, tls_block
from swarm.security.keystore import (
    DEFAULT_HOSTS,
    ROLES,
    Identity,
    Member,
    Roster,
    add_identity,
    init_keys,
    list_identities,
    load_identity,
    load_roster,
)
from swarm.security.links import LinkPolicyError, check_links, checked_keys, node_security
from swarm.security.pki import KeysError

__all__ = [
    "DEFAULT_HOSTS",
    "ROLES",
    "Identity",
    "KeysError",
    "LinkPolicyError",
    "Member",
    "Roster",
    "access_control",
    "add_identity",
    "check_links",
    "checked_keys",
    "init_keys",
    "list_identities",
    "load_identity",
    "load_roster",
    "node_security",
    "security_config",
    "tls_block",
]
