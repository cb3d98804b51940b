"""Making a fleet's keys: its CA (kept apart), identities, one node's export and a run's throwaway folder.

This is the side that holds the CA's private key; a node never runs any of it (swarm.security.keystore
loads what a node needs). The CA's key lives in its own folder, ``DIR/ca/`` by default or any
``ca_dir`` (``swarm keys init --ca-dir``), with a copy of the CA certificate so that the folder
alone can sign; identities are issued only by that key, and only the identities asked for are made
(a ``router`` only with ``router=NAME``: a mesh without a router has no identity its agents relay for).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from swarm.security.keystore import (
    CA_CERT,
    CA_DIR,
    CA_KEY,
    DEFAULT_HOSTS,
    ROSTER_FILE,
    Member,
    Roster,
    ca_keys_in,
    load_roster,
    read_identity,
    write_roster,
)
from swarm.security.pki import (
    Credentials,
    KeysError,
    check_key_mode,
    load_cert,
    make_ca,
    make_identity,
    read_file,
    serialization,
    write_credentials,
)
from swarm.wire.keys import check_name

STANDARD = (("operator", "operator"), ("observer", "observer"))
DIR_MODE = 0o700
THROWAWAY_MARKER = ".swarm-throwaway"  # in a keys folder `swarm launch --secure` made, and may replace


def _private_dir(d: Path) -> None:
    """Make `d` (and its parents) and give it mode 0700: a folder of private keys is its owner's alone."""
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, DIR_MODE)


def init_keys(
    keys_dir: str | Path,
    fleet: str,
    agents: list[str],
    hosts: list[str] | None = None,
    *,
    router: str | None = None,
    ca_dir: str | Path | None = None,
    keep_ca: bool = True,
    host_groups: dict[str, list[str]] | None = None,
) -> Roster:
    """Make a fleet CA and the identities of `agents`, `operator`, `observer` (and `router`, if named).

    `host_groups`: host identities, each name with the agents it speaks for (`Roster`, role "host").

    The CA's key goes to `ca_dir` (default `keys_dir`/ca), never beside the identities; with
    `keep_ca=False` it is never written at all (a throwaway CA: nobody can issue one more identity).
    Refuses a directory that already holds a roster or a CA (never overwrites a key).
    """
    d = Path(keys_dir)
    ca_home = Path(ca_dir) if ca_dir is not None else d / CA_DIR
    hosts = list(hosts or DEFAULT_HOSTS)
    members = tuple(Member(check_name(a, "agent id"), "agent") for a in agents) + tuple(
        Member(n, r) for n, r in STANDARD
    )
    if router is not None:
        members += (Member(check_name(router, "router name"), "router"),)
    members += tuple(Member(check_name(h, "host name"), "host", tuple(ids)) for h, ids in (host_groups or {}).items())
    roster = Roster(check_name(fleet, "fleet"), members, tuple(hosts))  # validates before anything is written
    if ca_home.resolve() == d.resolve():
        raise KeysError(f"--ca-dir {ca_home} is the keys directory itself: the CA's key is kept apart from identities")
    if (d / ROSTER_FILE).exists() or ca_keys_in(d) or (ca_home / CA_KEY).exists():
        raise KeysError(f"{d} already holds a fleet's keys: use `swarm keys add` or another directory")
    _private_dir(d)
    ca = make_ca(fleet)
    (d / CA_CERT).write_bytes(ca.cert_pem)
    if keep_ca:
        _private_dir(ca_home)
        write_credentials(ca, ca_home / CA_CERT, ca_home / CA_KEY)
    for m in members:
        write_credentials(make_identity(ca, m.name, hosts), d / f"{m.name}.pem", d / f"{m.name}.key")
    write_roster(d, roster)
    return roster


def _spki(public_key: Any) -> bytes:
    return public_key.public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)


def find_ca(keys_dir: Path, ca_dir: str | Path | None = None) -> Credentials:
    """The CA of `keys_dir` with its private key: from `ca_dir`, DIR/ca/ or the earlier layout's DIR/ca.key.

    Refuses a CA key others may read, and one that is not the key of `keys_dir`/ca.pem (it would
    sign identities the fleet's nodes do not trust).
    """
    places = [Path(ca_dir) / CA_KEY] if ca_dir is not None else [keys_dir / CA_DIR / CA_KEY, keys_dir / CA_KEY]
    key_path = next((p for p in places if p.exists()), None)
    if key_path is None:
        raise KeysError(
            f"no CA key for {keys_dir}: looked for {' and '.join(map(str, places))}. If `swarm keys init --ca-dir` "
            "put it elsewhere, give that folder with --ca-dir"
        )
    check_key_mode(key_path, "the fleet CA key")
    cert = load_cert(keys_dir / CA_CERT, "the fleet CA certificate")
    key_pem = read_file(key_path, "the fleet CA key")
    try:
        key = serialization.load_pem_private_key(key_pem, password=None)
    except (ValueError, TypeError):
        raise KeysError(f"the fleet CA key {key_path} is not an unencrypted PEM private key") from None
    if _spki(key.public_key()) != _spki(cert.public_key()):
        raise KeysError(f"the CA key {key_path} is not the key of {keys_dir / CA_CERT}: it is another fleet's CA")
    cert_pem = cert.public_bytes(serialization.Encoding.PEM)
    return Credentials(cert_pem, key_pem)


def add_identity(
    keys_dir: str | Path,
    name: str,
    role: str,
    hosts: list[str] | None = None,
    *,
    ca_dir: str | Path | None = None,
    agents: tuple[str, ...] = (),
) -> Member:
    """Sign one more identity with the directory's CA (found by `find_ca`) and add it to the roster.

    `agents`: a host's, the agents of the roster it speaks for (KeysError for any other role).
    """
    d = Path(keys_dir)
    roster = load_roster(d)
    check_name(name, "identity name")
    if roster.role_of(name) is not None:
        raise KeysError(f"identity {name!r} is already in the roster of {d} (role {roster.role_of(name)})")
    member = Member(name, role, tuple(agents))
    new = Roster(roster.fleet, (*roster.members, member), roster.hosts)  # validates the role
    ca = find_ca(d, ca_dir)
    write_credentials(make_identity(ca, name, list(hosts or roster.hosts)), d / f"{name}.pem", d / f"{name}.key")
    write_roster(d, new)
    return member


EXPORTED = (CA_CERT, ROSTER_FILE)  # with the identity's NAME.pem and NAME.key: all a node loads


def _clear_for_export(out: Path, keys_dir: Path, force: bool) -> None:
    """Make sure writing an export into `out` destroys nothing but an earlier export (with `force`)."""
    if out.resolve() == keys_dir.resolve():
        raise KeysError(f"{out} is the keys directory itself: export to another folder")
    entries = sorted(out.iterdir()) if out.is_dir() else []
    if out.exists() and not out.is_dir():
        raise KeysError(f"{out} exists and is not a folder")
    if entries and not force:
        raise KeysError(f"{out} is not empty: refusing to overwrite it (give --force to replace an earlier export)")
    foreign = [e for e in entries if not e.is_file() or not (e.suffix in (".pem", ".key") or e.name == ROSTER_FILE)]
    if foreign:
        raise KeysError(
            f"{out} holds {foreign[0].name}, which no export writes: refusing to replace it even with --force "
            "(an export's folder holds only .pem, .key and roster.json files)"
        )
    for e in entries:
        e.unlink()


def export_identity(keys_dir: str | Path, name: str, out: str | Path, *, force: bool = False) -> list[Path]:
    """Write into `out` exactly what the node `name` loads: ca.pem, NAME.pem, NAME.key and roster.json.

    Never the CA's key nor another identity's. The identity is checked first; `out` is made mode
    0700 (the key 0600); a non-empty `out` is refused unless `force`, and even then only an earlier
    export's files are replaced. Returns the files written.
    """
    d, o = Path(keys_dir), Path(out)
    ident = read_identity(d, name)  # not a node: no warning of the CA key it sits beside
    _clear_for_export(o, d, force)
    _private_dir(o)
    own = Credentials(ident.cert.read_bytes(), ident.key.read_bytes())
    write_credentials(own, o / f"{name}.pem", o / f"{name}.key")  # the key mode 0600 from its creation
    (o / CA_CERT).write_bytes(ident.ca.read_bytes())
    write_roster(o, ident.roster)
    return [o / f"{name}.pem", o / f"{name}.key", *(o / f for f in EXPORTED)]


def throwaway_keys(
    keys_dir: Path,
    fleet: str,
    agent_ids: list[str],
    *,
    router: str | None = None,
    hosts: list[str] | None = None,
    host_groups: dict[str, list[str]] | None = None,
) -> Path:
    """A fresh CA and identities for one run (`--secure`), replacing only a folder this function made.

    The folder gets a marker file (THROWAWAY_MARKER) when it is made; a folder without it is never
    deleted, whatever it holds: KeysError saying so. The CA's key is not kept (nothing is added to a
    run's fleet), and a router identity is made only when the run has a router.
    """
    if keys_dir.exists() and not keys_dir.is_dir():
        raise KeysError(f"{keys_dir} exists and is not a folder: refusing to replace it")
    if keys_dir.exists() and any(keys_dir.iterdir()):
        if not (keys_dir / THROWAWAY_MARKER).is_file():
            raise KeysError(
                f"{keys_dir} exists and was not made by --secure (it has no {THROWAWAY_MARKER} marker): refusing to "
                "replace it. Move it away or choose another --out; to fly with the keys it holds, give --keys"
            )
        shutil.rmtree(keys_dir)
    _private_dir(keys_dir)
    (keys_dir / THROWAWAY_MARKER).write_text(  # first: a run stopped half-way leaves a folder the next may replace
        "made by `swarm launch --secure` / `swarm demo --secure` for one run; the next run replaces this folder\n"
    )
    init_keys(keys_dir, fleet, agent_ids, hosts, router=router, keep_ca=False, host_groups=host_groups)
    return keys_dir
