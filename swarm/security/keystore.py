"""A fleet's keys directory as a node reads it: the CA certificate, its identities and the roster.

Layout (part of the contract, docs/contract.md, "Security"; any Zenoh client can use a certificate from it)::

    DIR/ca.pem          the fleet CA's certificate (every node trusts it, and only it)
    DIR/<name>.pem      the certificate of identity <name>: CN = <name>, signed by the CA
    DIR/<name>.key      its private key (mode 0600: a key others may read is refused)
    DIR/roster.json     {"v": 1, "fleet": F, "hosts": [...], "identities": [{"name": N, "role": R}, ...]};
                        a host's entry also has "agents": [ids]
    DIR/ca/ca.key       the CA's private key, apart (mode 0600, folder 0700; or `keys init --ca-dir`
                        elsewhere): needed only to issue identities (swarm.security.issuing), never by a node

A node loads ``ca.pem``, its own ``<name>.pem`` and ``<name>.key`` and ``roster.json``, nothing else
(`swarm keys export` writes exactly those). A folder of the earlier layout, ``DIR/ca.key`` beside the
identities, still loads; a node warns, once, when it finds the CA's key in its keys folder at all.

Roles: ``agent`` (one per drone, name = its ``--id``), ``operator`` (commands the fleet, puts
obstacles), ``observer`` (reads only) and ``router`` (a fleet router, trusted to relay its clients;
made only when asked), ``host`` (one process running several agents behind a router with one
session: it may speak for exactly the agents its entry names, no others). The roster is what the
access-control rules are generated from: a name not in it gets nothing.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.security.pki import KeysError, check_identity, read_file
from swarm.wire.keys import check_name

ROLES = ("agent", "operator", "observer", "router", "host")
ROSTER_FILE = "roster.json"
ROSTER_VERSION = 1
CA_CERT, CA_KEY = "ca.pem", "ca.key"
CA_DIR = "ca"  # DIR/ca/: the CA's own folder (its key and a copy of its certificate)
DEFAULT_HOSTS = ("127.0.0.1", "localhost")
log = logging.getLogger("swarm.security")
_warned_ca_key: set[Path] = set()  # keys folders whose CA key this process has warned of already


@dataclass(frozen=True)
class Member:
    """One identity of the roster."""

    name: str
    role: str
    agents: tuple[str, ...] = ()  # a host's: the agents its process runs, the only ones it may speak for


@dataclass(frozen=True)
class Roster:
    """The fleet's identities; validated on construction."""

    fleet: str
    members: tuple[Member, ...]
    hosts: tuple[str, ...] = DEFAULT_HOSTS

    def __post_init__(self) -> None:
        check_name(self.fleet, "fleet")
        seen: set[str] = set()
        for m in self.members:
            check_name(m.name, "identity name")
            if m.role not in ROLES:
                raise KeysError(f"identity {m.name!r} has role {m.role!r}: expected one of {', '.join(ROLES)}")
            if m.name in seen or m.name == "ca":
                raise KeysError(f"identity name {m.name!r} is used twice (or is 'ca')")
            seen.add(m.name)
        agents = set(self.named("agent"))
        for m in self.members:
            if m.role != "host" and m.agents:
                raise KeysError(f"identity {m.name!r} has role {m.role!r}: only a host speaks for agents")
            if m.role == "host":
                if not m.agents:
                    raise KeysError(f"host {m.name!r} speaks for no agent: a host identity names the agents it runs")
                strangers = [a for a in m.agents if a not in agents]
                if strangers:
                    raise KeysError(f"host {m.name!r} speaks for {', '.join(strangers)}, not agents of the roster")

    def named(self, role: str) -> list[str]:
        """The names of the identities of `role`, in roster order."""
        return [m.name for m in self.members if m.role == role]

    def agents_of(self, name: str) -> tuple[str, ...]:
        """The agents host `name` speaks for (empty for any other identity)."""
        return next((m.agents for m in self.members if m.name == name), ())

    def host_for(self, agent_ids: list[str]) -> str | None:
        """The host identity that speaks for exactly `agent_ids` (in any order), or None."""
        want = set(agent_ids)
        return next((m.name for m in self.members if m.role == "host" and set(m.agents) == want), None)

    def role_of(self, name: str) -> str | None:
        """The role of identity `name`, or None if the roster does not hold it."""
        return next((m.role for m in self.members if m.name == name), None)

    def to_json(self) -> dict[str, Any]:
        """The roster file's content (`roster.json`)."""
        return {
            "v": ROSTER_VERSION,
            "fleet": self.fleet,
            "hosts": list(self.hosts),
            "identities": [
                {"name": m.name, "role": m.role, **({"agents": list(m.agents)} if m.agents else {})}
                for m in self.members
            ],
        }

    @classmethod
    def from_json(cls, data: Any, where: str = "roster") -> Roster:
        """A roster from the content of `roster.json`; KeysError naming `where` if it is not one."""
        try:
            if data.get("v") != ROSTER_VERSION:
                raise KeysError(f"{where}: version {data.get('v')!r}, expected {ROSTER_VERSION}")
            members = tuple(
                Member(str(e["name"]), str(e["role"]), tuple(str(a) for a in e.get("agents", ())))
                for e in data["identities"]
            )
            return cls(str(data["fleet"]), members, tuple(str(h) for h in data.get("hosts", DEFAULT_HOSTS)))
        except KeysError:
            raise
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise KeysError(f"{where}: not a valid roster ({exc})") from None


@dataclass(frozen=True)
class Identity:
    """A checked identity of a keys directory: who it is and where its files are."""

    name: str
    role: str
    ca: Path
    cert: Path
    key: Path
    roster: Roster = field(repr=False)


def load_roster(keys_dir: str | Path) -> Roster:
    """The roster of `keys_dir`; KeysError naming the file if it is missing or malformed."""
    path = Path(keys_dir) / ROSTER_FILE
    raw = read_file(path, "the roster")
    try:
        data = json.loads(raw)
    except ValueError as exc:
        raise KeysError(f"the roster {path} is not JSON: {exc}") from None
    return Roster.from_json(data, str(path))


def write_roster(keys_dir: Path, roster: Roster) -> None:
    """Write `roster` as `keys_dir`/roster.json, whole or not at all (through a temporary file)."""
    tmp = keys_dir / (ROSTER_FILE + ".tmp")
    tmp.write_text(json.dumps(roster.to_json(), indent=2) + "\n")
    os.replace(tmp, keys_dir / ROSTER_FILE)


def ca_keys_in(keys_dir: Path) -> list[Path]:
    """The CA private keys found in `keys_dir`: the earlier layout's DIR/ca.key and the CA folder's DIR/ca/ca.key."""
    return [p for p in (keys_dir / CA_KEY, keys_dir / CA_DIR / CA_KEY) if p.exists()]


def _warn_ca_key(keys_dir: Path) -> None:
    """Warn, once per folder and process, that a node's keys folder holds the CA's private key.

    A node never needs it, and whoever takes it from a drone can make identities of any role.
    """
    found = ca_keys_in(keys_dir)
    where = keys_dir.resolve()
    if not found or where in _warned_ca_key:
        return
    _warned_ca_key.add(where)
    old, apart = keys_dir / CA_KEY, keys_dir / CA_DIR
    hint = f" (the earlier layout: move it apart with `mkdir -m 700 {apart} && mv {old} {apart}/`)"
    log.warning(
        "the keys folder %s holds the fleet CA's private key (%s), which a node never needs: whoever takes it "
        "can make identities of any role. Give nodes a folder of `swarm keys export %s NAME OUT` instead%s",
        keys_dir,
        ", ".join(map(str, found)),
        keys_dir,
        hint if old in found else "",
    )


def load_identity(keys_dir: str | Path, name: str, fleet: str | None = None) -> Identity:
    """The identity `name` of `keys_dir` as a node loads it: checked (`read_identity`), warned of a CA key beside it."""
    identity = read_identity(keys_dir, name, fleet)
    _warn_ca_key(Path(keys_dir))
    return identity


def read_identity(keys_dir: str | Path, name: str, fleet: str | None = None) -> Identity:
    """The identity `name` of `keys_dir`, checked (see `check_identity`); KeysError naming what is wrong.

    `fleet`, if given, must be the roster's fleet: one fleet's keys never serve another. The key
    file must be its owner's alone (mode 0600).
    """
    d = Path(keys_dir)
    if not d.is_dir():
        raise KeysError(f"keys directory {d} does not exist (make one with `swarm keys init {d} ...`)")
    roster = load_roster(d)
    if fleet is not None and fleet != roster.fleet:
        raise KeysError(f"the keys in {d} are for fleet {roster.fleet!r}, not {fleet!r}")
    role = roster.role_of(name)
    if role is None:
        raise KeysError(
            f"identity {name!r} is not in the roster of {d} (add it with `swarm keys add {d} {name} --role ROLE`)"
        )
    ca, cert, key = d / CA_CERT, d / f"{name}.pem", d / f"{name}.key"
    check_identity(ca, cert, key, name)
    return Identity(name, role, ca.resolve(), cert.resolve(), key.resolve(), roster)


def list_identities(keys_dir: str | Path) -> list[dict[str, Any]]:
    """Each identity of the roster with its role, its certificate's expiry and whether it checks out."""
    d = Path(keys_dir)
    roster = load_roster(d)
    out = []
    for m in roster.members:
        row: dict[str, Any] = {"name": m.name, "role": m.role}
        try:
            cert = check_identity(d / CA_CERT, d / f"{m.name}.pem", d / f"{m.name}.key", m.name)
            row["expires"] = cert.not_valid_after_utc.strftime("%Y-%m-%d")
            row["ok"] = True
        except KeysError as exc:
            row["ok"], row["problem"] = False, str(exc)
        out.append(row)
    return out
