"""Keys handled like ssh keys (swarm/security): the CA's key apart, one node's export, private modes, no unasked router.

Each rule is checked from the side of whoever it protects: a user whose key file leaked to other
users of the machine is refused with the file and the fix, a user whose own folder sits where
`--secure` writes finds it untouched, a drone's folder holds no key but its own.
"""

from __future__ import annotations

import json
import logging
import os
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarm.security import (
    THROWAWAY_MARKER,
    KeysError,
    access_control,
    add_identity,
    export_identity,
    init_keys,
    list_identities,
    load_identity,
    load_roster,
    node_security,
    throwaway_keys,
)

NODE_FILES = {"ca.pem", "a1.pem", "a1.key", "roster.json"}


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def _snapshot(d: Path) -> dict[str, bytes]:
    """Every file under `d` by relative path, with its bytes."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture
def keys(tmp_path: Path) -> Path:
    d = tmp_path / "fleet-keys"
    init_keys(d, "f", ["a1", "a2"])
    return d


@pytest.fixture
def old_layout(tmp_path: Path) -> Path:
    """A folder as `swarm keys init` made it before the CA's key was kept apart: DIR/ca.key beside the identities."""
    d = tmp_path / "old-keys"
    init_keys(d, "f", ["a1", "a2"], router="router")  # the earlier init made a router identity every time
    (d / "ca" / "ca.key").rename(d / "ca.key")
    (d / "ca" / "ca.pem").unlink()
    (d / "ca").rmdir()
    return d


@pytest.fixture
def zero_umask() -> Iterator[None]:
    old = os.umask(0)
    try:
        yield
    finally:
        os.umask(old)


# -- 1. the CA's key apart ------------------------------------------------------------------------
def test_init_keeps_the_ca_key_in_its_own_folder_and_add_finds_it_there(keys: Path) -> None:
    assert not (keys / "ca.key").exists()
    assert _mode(keys / "ca") == 0o700 and _mode(keys / "ca" / "ca.key") == 0o600
    assert (keys / "ca" / "ca.pem").read_bytes() == (keys / "ca.pem").read_bytes()  # the CA folder alone can sign
    tops = {p.name for p in keys.iterdir() if p.suffix == ".key"}
    assert tops == {"a1.key", "a2.key", "operator.key", "observer.key"}  # identities' keys only
    add_identity(keys, "a3", "agent")
    assert load_identity(keys, "a3").role == "agent"


def test_a_ca_dir_elsewhere_holds_the_key_and_add_needs_it(tmp_path: Path) -> None:
    d, ca = tmp_path / "k", tmp_path / "offline-ca"
    init_keys(d, "f", ["a1"], ca_dir=ca)
    assert not (d / "ca").exists() and not (d / "ca.key").exists()
    assert _mode(ca) == 0o700 and _mode(ca / "ca.key") == 0o600
    with pytest.raises(KeysError, match="no CA key for .*give that folder with --ca-dir"):
        add_identity(d, "a2", "agent")
    add_identity(d, "a2", "agent", ca_dir=ca)
    assert load_identity(d, "a2").role == "agent"
    with pytest.raises(KeysError, match="is the keys directory itself"):
        init_keys(tmp_path / "same", "f", ["a1"], ca_dir=tmp_path / "same")  # that is the earlier layout again
    assert not (tmp_path / "same").exists()


def test_add_refuses_another_fleets_ca_key_and_a_ca_key_others_can_read(keys: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    init_keys(other, "f", ["a1"])
    with pytest.raises(KeysError, match="is not the key of .*ca.pem: it is another fleet's CA"):
        add_identity(keys, "a3", "agent", ca_dir=other / "ca")
    (keys / "ca" / "ca.key").chmod(0o644)
    with pytest.raises(KeysError, match=r"chmod 600 .*ca\.key"):
        add_identity(keys, "a3", "agent")
    assert load_roster(keys).role_of("a3") is None


def test_a_folder_of_the_earlier_layout_loads_warns_once_and_still_issues(
    old_layout: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="swarm.security"):
        assert load_identity(old_layout, "a1", "f").role == "agent"
        node_security(old_layout, "a1", "f")  # a node loads its identity twice: checked, then configured
        load_identity(old_layout, "router")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, warnings
    assert str(old_layout / "ca.key") in warnings[0] and "swarm keys export" in warnings[0]
    assert "mkdir -m 700" in warnings[0]  # how to move it apart
    add_identity(old_layout, "a3", "agent")  # the CA key where the earlier layout kept it still signs
    assert load_identity(old_layout, "a3").role == "agent"


def test_a_node_warns_of_the_ca_folder_too_and_not_of_an_export(
    keys: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    export_identity(keys, "a1", tmp_path / "a1-keys")
    with caplog.at_level(logging.WARNING, logger="swarm.security"):
        load_identity(tmp_path / "a1-keys", "a1")
        assert not caplog.records
        load_identity(keys, "a1")
    assert len(caplog.records) == 1 and str(keys / "ca" / "ca.key") in caplog.records[0].getMessage()


# -- 2. export ----------------------------------------------------------------------------------
def test_export_writes_exactly_what_one_node_loads_and_no_other_key(keys: Path, tmp_path: Path) -> None:
    out = tmp_path / "drone-a1"
    export_identity(keys, "a1", out)
    assert {p.name for p in out.iterdir()} == NODE_FILES
    assert _mode(out) == 0o700 and _mode(out / "a1.key") == 0o600
    assert (out / "a1.key").read_bytes() == (keys / "a1.key").read_bytes()
    assert load_roster(out) == load_roster(keys)  # the whole roster: the rules are made from it
    assert node_security(out, "a1", "f")["access_control"] == node_security(keys, "a1", "f")["access_control"]
    # whoever takes the drone's folder holds no other private key
    others = [(keys / "ca" / "ca.key").read_bytes()] + [(keys / f"{n}.key").read_bytes() for n in ("a2", "operator")]
    stolen = b"".join(p.read_bytes() for p in out.iterdir())
    assert not any(k in stolen for k in others)
    with pytest.raises(KeysError):
        load_identity(out, "a2")


def test_export_refuses_a_non_empty_folder_unless_force_and_never_deletes_a_users_file(
    keys: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    export_identity(keys, "a2", out)
    with pytest.raises(KeysError, match="is not empty: refusing to overwrite it .*--force"):
        export_identity(keys, "a1", out)
    export_identity(keys, "a1", out, force=True)  # an earlier export is replaced: a2's key is gone
    assert {p.name for p in out.iterdir()} == NODE_FILES
    (out / "notes.txt").write_text("mine")
    with pytest.raises(KeysError, match="holds notes.txt, which no export writes"):
        export_identity(keys, "a1", out, force=True)
    assert (out / "notes.txt").read_text() == "mine"
    with pytest.raises(KeysError, match="is the keys directory itself"):
        export_identity(keys, "a1", keys, force=True)
    assert len(list_identities(keys)) == 4


def test_swarm_keys_export_on_the_command_line(keys: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from swarm.cli import main

    out = str(tmp_path / "a1-keys")
    assert main(["keys", "export", str(keys), "a1", out]) == 0
    assert main(["keys", "export", str(keys), "a1", out]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["keys", "export", str(keys), "a1", out, "--force"]) == 0
    assert main(["keys", "export", str(keys), "nobody", str(tmp_path / "n")]) == 2
    assert {p.name for p in Path(out).iterdir()} == NODE_FILES


# -- 3. private modes ---------------------------------------------------------------------------
@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660])
def test_a_private_key_others_can_read_is_refused_naming_the_file_and_the_fix(keys: Path, mode: int) -> None:
    key = keys / "a1.key"
    key.chmod(mode)
    with pytest.raises(KeysError) as exc:
        load_identity(keys, "a1")
    assert str(key) in str(exc.value) and f"chmod 600 {key}" in str(exc.value) and f"{mode:04o}" in str(exc.value)
    row = next(r for r in list_identities(keys) if r["name"] == "a1")
    assert not row["ok"] and "chmod 600" in row["problem"]
    with pytest.raises(KeysError, match="chmod 600"):
        export_identity(keys, "a1", keys.parent / "out")  # a leaked key is not copied on either
    key.chmod(0o400)  # read-only for its owner is as private
    assert load_identity(keys, "a1").name == "a1"


@pytest.mark.timeout(60)
def test_an_agent_and_a_tool_refuse_to_run_on_a_key_another_user_can_read(
    keys: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from swarm.cli import main

    (keys / "a1.key").chmod(0o644)  # another user of the machine copied it, or could
    (keys / "operator.key").chmod(0o644)
    cmd = [sys.executable, "-m", "agents", "--id", "a1", "--fleet", "f", "--keys", str(keys)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=50, stdin=subprocess.DEVNULL)
    assert res.returncode == 2 and f"chmod 600 {keys / 'a1.key'}" in res.stderr, res.stderr
    assert main(["status", "--fleet", "f", "--keys", str(keys)]) == 2
    assert f"chmod 600 {keys / 'operator.key'}" in capsys.readouterr().err


def test_every_key_and_folder_the_project_writes_is_private_whatever_the_umask(
    tmp_path: Path, zero_umask: None
) -> None:
    d = tmp_path / "k"
    init_keys(d, "f", ["a1"], router="router", ca_dir=tmp_path / "ca")
    add_identity(d, "a2", "agent", ca_dir=tmp_path / "ca")
    export_identity(d, "a1", tmp_path / "export")
    throwaway_keys(tmp_path / "run" / "keys", "f", ["a1"], router="router")
    keys = list(tmp_path.rglob("*.key"))
    assert len(keys) == 1 + 5 + 1 + 4 and all(_mode(k) == 0o600 for k in keys)
    for folder in (d, tmp_path / "ca", tmp_path / "export", tmp_path / "run" / "keys"):
        assert _mode(folder) == 0o700, folder
    for k in keys:  # what the project wrote, a node loads (no refusal of its own files)
        if k.parent.name != "ca":
            load_identity(k.parent, k.stem)


# -- 4. a router identity only when asked -------------------------------------------------------
def _grants_everything(acl: dict) -> set[str]:
    """The names some policy lets send or receive every message of the fleet (a relay)."""
    wide = {r["id"] for r in acl["rules"] if r["key_exprs"] == ["swarm/f/**"] and "put" in r["messages"]}
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    return {n for p in acl["policies"] if wide & set(p["rules"]) for s in p["subjects"] for n in subjects[s]}


def test_a_mesh_has_no_router_identity_and_no_node_trusts_a_relay(keys: Path) -> None:
    roster = load_roster(keys)
    assert roster.named("router") == [] and not (keys / "router.key").exists()
    acl = access_control(roster)
    assert _grants_everything(acl) == set()
    assert not any("router" in r["id"] for r in acl["rules"])
    assert "router" not in str(acl["subjects"])  # a certificate named 'router' gets what a stranger gets
    with pytest.raises(KeysError, match="'router' is not in the roster"):
        load_identity(keys, "router")


def test_a_router_identity_is_made_when_asked_and_is_the_only_relay(tmp_path: Path) -> None:
    init_keys(tmp_path / "k", "f", ["a1"], router="relay1")
    roster = load_roster(tmp_path / "k")
    assert roster.named("router") == ["relay1"]
    assert _grants_everything(access_control(roster)) == {"relay1"}


def test_swarm_keys_init_makes_a_router_only_with_the_option(tmp_path: Path) -> None:
    from swarm.cli import main

    for extra, routers in (([], []), (["--router"], ["router"]), (["--router", "r9"], ["r9"])):
        d = tmp_path / f"k{len(routers)}{''.join(routers)}"
        assert main(["keys", "init", str(d), "--fleet", "f", "--agents", "a1", *extra]) == 0
        assert load_roster(d).named("router") == routers
    assert main(["router", "--keys", str(tmp_path / "k0"), "--print-config"]) == 2  # no router to run as
    assert main(["router", "--keys", str(tmp_path / "k1router"), "--print-config"]) == 0


def test_a_launch_with_a_router_asks_for_its_identity_by_name(keys: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import swarm.run.launched as launched
    from swarm.run.launch import ROUTER_IDENTITY, LaunchError, check_roster

    with pytest.raises(LaunchError, match=f"--router needs a router identity '{ROUTER_IDENTITY}'"):
        check_roster(keys, "f", ["a1", "a2"], "operator", ROUTER_IDENTITY)
    check_roster(keys, "f", ["a1", "a2"], "operator", None)  # a mesh needs none
    started: list[list[str]] = []
    monkeypatch.setattr(launched, "spawn_group", lambda cmd, _log: started.append(cmd))
    run = launched.Launch(router="tls/127.0.0.1:7447", router_log=keys / "router.log", keys_dir=keys)
    run.start_router()
    assert started[0][-2:] == ["--as", ROUTER_IDENTITY]


# -- 5. --secure replaces only a folder it made ---------------------------------------------------
def test_throwaway_keys_are_marked_keep_no_ca_key_and_replace_only_their_own(tmp_path: Path) -> None:
    d = tmp_path / "out" / "keys"
    throwaway_keys(d, "f", ["a1", "a2"])
    assert (d / THROWAWAY_MARKER).is_file()
    assert not list(d.rglob("ca.key"))  # nobody can issue one more identity of a run's CA
    assert load_roster(d).named("router") == []
    first = (d / "ca.pem").read_bytes()
    throwaway_keys(d, "f", ["a1"], router="router")  # the next run replaces its own folder
    assert (d / "ca.pem").read_bytes() != first and load_roster(d).named("router") == ["router"]
    (d / THROWAWAY_MARKER).unlink()
    with pytest.raises(KeysError, match=f"was not made by --secure .*{THROWAWAY_MARKER}"):
        throwaway_keys(d, "f", ["a1"])


@pytest.mark.timeout(60)
@pytest.mark.parametrize("foreign", ["a fleet's keys", "any folder"])
def test_demo_secure_leaves_a_users_own_folder_at_out_keys_untouched(
    tmp_path: Path, foreign: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from swarm.cli import main

    out = tmp_path / "demo"
    if foreign == "a fleet's keys":
        init_keys(out / "keys", "demo", ["uav0", "uav1", "uav2"])  # the user's real fleet, made by `keys init`
    else:
        (out / "keys").mkdir(parents=True)
        (out / "keys" / "thesis.tex").write_text("years of work")
    before = _snapshot(out / "keys")
    assert main(["demo", "--secure", "--out", str(out), "--no-mcap"]) == 1
    err = capsys.readouterr().err
    assert "was not made by --secure" in err and "refusing to replace it" in err, err
    assert _snapshot(out / "keys") == before
    assert not list((out / "agents").glob("*.log"))  # refused before any process started


def test_swarm_keys_help_says_where_the_ca_key_lives_and_the_permission_rule(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from swarm.cli import main

    with pytest.raises(SystemExit):
        main(["keys", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for needle in ("DIR/ca/ca.key", "--ca-dir", "swarm keys export DIR NAME OUT", "chmod 600 FILE", "export"):
        assert needle in text


def test_a_json_command_keeps_stdout_for_its_json_when_native_code_writes_to_it(keys: Path) -> None:
    """Zenoh's Rust side logs to file descriptor 1: with --json that line must go to stderr, not into the JSON."""
    code = (
        "import os, sys, importlib\n"
        f"sys.argv = ['swarm', 'keys', 'list', {str(keys)!r}, '--json']\n"
        "importlib.import_module('swarm.cli.main')\n"
        "mm = sys.modules['swarm.cli.main']\n"
        "swap = mm._native_output_to_stderr\n"
        "def then_a_native_line():\n"
        "    swap()\n"
        "    os.write(1, b'ERROR zenoh::api::session: a line of Zenoh\\n')\n"
        "mm._native_output_to_stderr = then_a_native_line\n"
        "sys.exit(mm.main())\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert [r["name"] for r in json.loads(res.stdout)][:1] == ["a1"]
    assert "a line of Zenoh" in res.stderr
