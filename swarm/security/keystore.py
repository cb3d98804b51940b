"""A fleet's keys directory: its CA, one certificate per identity and the roster of names and roles.

Layout (part of the contract, docs/contract.md, "Security"; any Zenoh client can use a certificate from it)::

    DIR/ca.pem          the fleet CA's certificate (every node trusts it, and only it)
    DIR/ca.key          the CA's private key (mode 0600; needed only to add identities)
    DIR/<name>.pem      the certificate of identity <name>: CN = <name>, signed by the CA
    DIR/<name>.key      its private key (mode 0600)
    DIR/roster.json     {"v": 1, "fleet": F, "hosts": [...], "identities": [{"name": N, "role": R}, ...]}

Roles: ``agent`` (one per drone, name = its ``--id``), ``operator`` (commands the fleet, puts
obstacles), ``observer`` (reads only) and ``router`` (a fleet router, trusted to relay its clients).
The roster is what the access-control rules are generated from: a name not in it gets nothing.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.security.pki import (
    Credentials,
    KeysError,
    check_identity,
    make_ca,
    make_identity,
    read_file,
    write_credentials,
)
from swarm.wire.keys import check_name

ROLES = ("agent", "operator", "observer", "router")
ROSTER_FILE = "roster.json"
ROSTER_VERSION = 1
CA_CERT, CA_KEY = "ca.pem", "ca.key"
DEFAULT_HOSTS = ("127.0.0.1", "localhost")
STANDARD = (("operator", "operator"), ("observer", "observer"), ("router", "router"))


@dataclass(frozen=True)
class Member:
    """One identity of the roster."""

    name: str
    role: str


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

    def named(self, role: str) -> list[str]:
        """The names of the identities of `role`, in roster order."""
        return [m.name for m in self.members if m.role == role]

    def role_of(self, name: str) -> str | None:
        """The role of identity `name`, or None if the roster does not hold it."""
        return next((m.role for m in self.members if m.name == name), None)

    def to_json(self) -> dict[str, Any]:
        """The roster file's content (`roster.json`)."""
        return {
            "v": ROSTER_VERSION,
            "fleet": self.fleet,
            "hosts": list(self.hosts),
            "identities": [{"name": m.name, "role": m.role} for m in self.members],
        }

    @classmethod
    def from_json(cls, data: Any, where: str = "roster") -> Roster:
        """A roster from the content of `roster.json`; KeysError naming `where` if it is not one."""
        try:
            if data.get("v") != ROSTER_VERSION:
                raise KeysError(f"{where}: version {data.get('v')!r}, expected {ROSTER_VERSION}")
            members = tuple(Member(str(e["name"]), str(e["role"])) for e in data["identities"])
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


def _write_roster(keys_dir: Path, roster: Roster) -> None:
    tmp = keys_dir / (ROSTER_FILE + ".tmp")
    tmp.write_text(json.dumps(roster.to_json(), indent=2) + "\n")
    os.replace(tmp, keys_dir / ROSTER_FILE)


def init_keys(keys_dir: str | Path, fleet: str, agents: list[str], hosts: list[str] | None = None) -> Roster:
    """Make a fleet CA and the identities of `agents`, `operator`, `observer` and `router` in `keys_dir`.

    Refuses a directory that already holds a roster or a CA (never overwrites a key).
    """
    d = Path(keys_dir)
    hosts = list(hosts or DEFAULT_HOSTS)
    members = tuple(Member(check_name(a, "agent id"), "agent") for a in agents) + tuple(
        Member(n, r) for n, r in STANDARD
    )
    roster = Roster(check_name(fleet, "fleet"), members, tuple(hosts))  # validates before anything is written
    if (d / ROSTER_FILE).exists() or (d / CA_KEY).exists():
        raise KeysError(f"{d} already holds a fleet's keys: use `swarm keys add` or another directory")
    d.mkdir(parents=True, exist_ok=True)
    ca = make_ca(fleet)
    write_credentials(ca, d / CA_CERT, d / CA_KEY)
    for m in members:
        write_credentials(make_identity(ca, m.name, hosts), d / f"{m.name}.pem", d / f"{m.name}.key")
    _write_roster(d, roster)
    return roster


def add_identity(keys_dir: str | Path, name: str, role: str, hosts: list[str] | None = None) -> Member:
    """Sign one more identity with the directory's CA and add it to the roster."""
    d = Path(keys_dir)
    roster = load_roster(d)
    check_name(name, "identity name")
    if roster.role_of(name) is not None:
        raise KeysError(f"identity {name!r} is already in the roster of {d} (role {roster.role_of(name)})")
    member = Member(name, role)
    new = Roster(roster.fleet, (*roster.members, member), roster.hosts)  # validates the role
    ca = Credentials(read_file(d / CA_CERT, "the fleet CA certificate"), read_file(d / CA_KEY, "the fleet CA key"))
    write_credentials(make_identity(ca, name, list(hosts or roster.hosts)), d / f"{name}.pem", d / f"{name}.key")
    _write_roster(d, new)
    return member


def load_identity(keys_dir: str | Path, name: str, fleet: str | None = None) -> Identity:
    """The identity `name` of `keys_dir`, checked (see `check_identity`); KeysError naming what is wrong.

    `fleet`, if given, must be the roster's fleet: one fleet's keys never serve another.
    """
    d = Path(keys_dir)
    if not d.is_dir():
        raise KeysError(f"keys directory {d} does not exist (make one with `swarm keys init {d} ...`)")
    roster = load_roster(d)
    if fleet is not None and fleet != roster.fleet:
        raise KeysError(f"the keys in {d} are for fleet {roster.fleet!r}, not {fleet!r}")
    role = roster.role_of(name)
    if role is None:
        raise KeysError(f"identity {name!r} is not in the roster of {d} (add it with `swarm keys add`)")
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
