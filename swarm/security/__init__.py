"""Mutual TLS and access control for a fleet: keys (`keystore` loads, `issuing` makes, `pki`) and Zenoh's `acl`."""

from swarm.security.acl import access_control, client_access_control, security_config, tls_block
from swarm.security.issuing import THROWAWAY_MARKER, add_identity, export_identity, init_keys, throwaway_keys
from swarm.security.keystore import (
    DEFAULT_HOSTS,
    ROLES,
    Identity,
    Member,
    Roster,
    list_identities,
    load_identity,
    load_roster,
)
from swarm.security.links import LinkPolicyError, check_links, checked_keys, node_security
from swarm.security.pki import KeysError

__all__ = [
    "DEFAULT_HOSTS",
    "ROLES",
    "THROWAWAY_MARKER",
    "Identity",
    "KeysError",
    "LinkPolicyError",
    "Member",
    "Roster",
    "access_control",
    "add_identity",
    "check_links",
    "checked_keys",
    "client_access_control",
    "export_identity",
    "init_keys",
    "list_identities",
    "load_identity",
    "load_roster",
    "node_security",
    "security_config",
    "throwaway_keys",
    "tls_block",
]
