"""Fleet keys, their checks, and the Zenoh blocks made from them (swarm/security)."""

from __future__ import annotations

import json
import shutil
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from swarm.security import (
    KeysError,
    LinkPolicyError,
    access_control,
    add_identity,
    check_links,
    client_access_control,
    init_keys,
    list_identities,
    load_identity,
    load_roster,
    node_security,
)


@pytest.fixture(scope="module")
def keys_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("keys") / "f"
    init_keys(d, "f", ["a1", "a2"], hosts=["127.0.0.1", "localhost", "drone.lab"], router="router")
    return d


def _copy(keys_dir: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(keys_dir, d)
    return d


def test_init_makes_a_ca_and_one_identity_per_agent_operator_observer_and_the_router_asked_for(keys_dir: Path) -> None:
    roster = load_roster(keys_dir)
    assert roster.fleet == "f"
    assert [(m.name, m.role) for m in roster.members] == [
        ("a1", "agent"),
        ("a2", "agent"),
        ("operator", "operator"),
        ("observer", "observer"),
        ("router", "router"),
    ]
    for name in ("a1", "a2", "operator", "observer", "router"):
        assert (keys_dir / f"{name}.pem").is_file()
        assert stat.S_IMODE((keys_dir / f"{name}.key").stat().st_mode) == 0o600
    assert (keys_dir / "ca.pem").is_file() and not (keys_dir / "ca.key").exists()  # the CA's key is kept apart
    assert stat.S_IMODE((keys_dir / "ca" / "ca.key").stat().st_mode) == 0o600
    cert = x509.load_pem_x509_certificate((keys_dir / "a1.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "a1"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "drone.lab"]
    assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    ca = x509.load_pem_x509_certificate((keys_dir / "ca.pem").read_bytes())
    cert.verify_directly_issued_by(ca)
    assert json.loads((keys_dir / "roster.json").read_text())["v"] == 1


def test_init_refuses_a_directory_that_has_keys_and_bad_names(keys_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(KeysError, match="already holds"):
        init_keys(keys_dir, "f", ["a3"])
    with pytest.raises(ValueError, match="agent id 'A/1'"):
        init_keys(tmp_path / "x", "f", ["A/1"])
    assert not (tmp_path / "x").exists()  # nothing written for a refused roster


def test_add_signs_one_more_identity_and_lists_them(keys_dir: Path, tmp_path: Path) -> None:
    d = _copy(keys_dir, tmp_path)
    add_identity(d, "a3", "agent")
    add_identity(d, "ground", "observer")
    assert load_roster(d).role_of("a3") == "agent"
    assert load_identity(d, "a3").role == "agent"
    with pytest.raises(KeysError, match="already in the roster"):
        add_identity(d, "a3", "agent")
    with pytest.raises(KeysError, match="role 'pilot'"):
        add_identity(d, "p1", "pilot")
    assert not (d / "p1.key").exists()
    rows = list_identities(d)
    assert [r["name"] for r in rows][-2:] == ["a3", "ground"] and all(r["ok"] for r in rows)


def test_a_missing_or_unreadable_file_is_refused_naming_it(keys_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(KeysError, match="keys directory .* does not exist"):
        load_identity(tmp_path / "nowhere", "a1")
    d = _copy(keys_dir, tmp_path)
    (d / "a1.key").unlink()
    with pytest.raises(KeysError, match=r"private key of 'a1' .*a1.key does not exist"):
        load_identity(d, "a1")
    (d / "a2.pem").unlink()
    (d / "a2.pem").mkdir()  # a directory in place of the file: unreadable whoever runs this
    with pytest.raises(KeysError, match=r"certificate of 'a2' .*a2.pem cannot be read"):
        load_identity(d, "a2")
    (d / "operator.pem").write_text("not a certificate")
    with pytest.raises(KeysError, match="operator.pem is not a PEM certificate"):
        load_identity(d, "operator")
    with pytest.raises(KeysError, match="'stranger' is not in the roster"):
        load_identity(d, "stranger")


def test_a_certificate_of_another_ca_another_name_or_key_is_refused(keys_dir: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    init_keys(other, "f", ["a1"])
    d = _copy(keys_dir, tmp_path)
    shutil.copy(other / "a1.pem", d / "a1.pem")
    shutil.copy(other / "a1.key", d / "a1.key")
    with pytest.raises(KeysError, match="a1.pem is not signed by the fleet CA"):
        load_identity(d, "a1")
    shutil.copy(d / "a2.pem", d / "observer.pem")
    shutil.copy(d / "a2.key", d / "observer.key")
    with pytest.raises(KeysError, match="is for CN='a2', not for the identity 'observer'"):
        load_identity(d, "observer")
    shutil.copy(d / "operator.key", d / "router.key")
    with pytest.raises(KeysError, match="router.key does not belong to the certificate"):
        load_identity(d, "router")
    with pytest.raises(KeysError, match="for fleet 'f', not 'g'"):
        load_identity(d, "a2", fleet="g")


def test_the_acl_is_default_deny_and_gives_each_agent_its_own_keys_only(keys_dir: Path) -> None:
    acl = access_control(load_roster(keys_dir))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    granted: dict[str, list[dict]] = {}
    for pol in acl["policies"]:
        for subj in pol["subjects"]:
            for cn in subjects[subj]:
                granted.setdefault(cn, []).extend(rules[r] for r in pol["rules"])

    def allowed(cn: str, flow: str, message: str, key: str) -> bool:
        import zenoh

        return any(
            flow in r["flows"]
            and message in r["messages"]
            and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
            for r in granted.get(cn, [])
        )

    assert allowed("a1", "ingress", "put", "swarm/f/state/0/-1/a1")
    assert not allowed("a1", "ingress", "put", "swarm/f/state/0/-1/a2")
    assert allowed("a1", "ingress", "liveliness_token", "swarm/f/alive/a1")
    assert not allowed("a1", "ingress", "liveliness_token", "swarm/f/alive/a2")
    assert not allowed("a1", "ingress", "put", "swarm/f/cmd/land")
    assert not allowed("a1", "ingress", "reply", "swarm/f/agent/a2/stats")
    assert allowed("a1", "egress", "put", "swarm/f/agent/a1/cmd/push")
    assert not allowed("a1", "egress", "put", "swarm/f/agent/a2/cmd/push")
    assert allowed("operator", "ingress", "put", "swarm/f/cmd/land")
    assert allowed("operator", "ingress", "put", "swarm/f/agent/a2/cmd/push")
    assert allowed("operator", "ingress", "delete", "swarm/f/obstacle/o1")
    assert not allowed("operator", "ingress", "put", "swarm/f/state/0/0/a1")
    for msg in ("put", "delete", "reply", "liveliness_token", "declare_queryable"):
        assert not allowed("observer", "ingress", msg, "swarm/f/cmd/land")
        assert not allowed("observer", "ingress", msg, "swarm/f/state/0/0/a1")
    assert allowed("observer", "ingress", "declare_subscriber", "swarm/f/state/**")
    assert allowed("observer", "egress", "put", "swarm/f/state/3/4/a2")
    assert not allowed("observer", "ingress", "declare_subscriber", "swarm/g/state/**")  # another fleet
    assert not allowed("stranger", "ingress", "declare_subscriber", "swarm/f/state/**")
    # a restart's mission answers: each agent on the key naming it, sent to the asker only; nobody else answers
    assert allowed("a1", "ingress", "reply", "swarm/f/agent/a2/mission/a1")
    assert allowed("a1", "ingress", "declare_queryable", "swarm/f/agent/*/mission/a1")
    assert allowed("a2", "egress", "reply", "swarm/f/agent/a2/mission/a1")
    assert not allowed("a1", "egress", "reply", "swarm/f/agent/a2/mission/a1")
    for cn in ("a1", "observer", "operator"):
        assert not allowed(cn, "ingress", "reply", "swarm/f/agent/a2/mission/a2")
        assert not allowed(cn, "ingress", "reply", "swarm/f/agent/a2/mission")  # the form before 0.4.0
        assert not allowed(cn, "ingress", "reply", "swarm/f/cmd/target")
    assert not allowed("observer", "ingress", "declare_queryable", "swarm/f/agent/*/mission/observer")
    assert not allowed("observer", "egress", "reply", "swarm/f/agent/a2/mission/a1")


def test_the_security_block_is_a_config_zenoh_accepts(keys_dir: Path) -> None:
    import zenoh

    from swarm.bus.zenoh_config import build_config, router_config

    sec = node_security(keys_dir, "a1", "f")
    cfg = build_config(mode="peer", listen=["tls/127.0.0.1:7450"], connect=[], security=sec)
    assert json.loads(cfg.get_json("transport/link/protocols")) == ["tls"]
    tls = json.loads(cfg.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and tls["verify_name_on_connect"]
    assert Path(tls["connect_certificate"]).name == "a1.pem" and Path(tls["root_ca_certificate"]).name == "ca.pem"
    assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"
    rc = router_config(listen=["tls/127.0.0.1:7447"], security=node_security(keys_dir, "router", "f"))
    zenoh.Config.from_json5(json.dumps(rc))
    assert rc["access_control"]["enabled"] and rc["transport"]["unicast"]["max_sessions"] > 1000
    assert "access_control" not in node_security(keys_dir, "a1", enforce=False)


def test_a_client_trusts_the_rosters_routers_only(keys_dir: Path, tmp_path: Path) -> None:
    import zenoh

    roster = load_roster(keys_dir)
    acl = client_access_control(roster)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert acl["subjects"] == [{"id": "routers", "cert_common_names": ["router"]}]  # no agent, operator or observer
    (policy,) = acl["policies"]
    rules = [r for r in acl["rules"] if r["id"] in policy["rules"]]
    assert {f for r in rules for f in r["flows"]} == {"ingress", "egress"}
    assert all(r["key_exprs"] == ["swarm/f/**"] and r["permission"] == "allow" for r in rules)
    sec = node_security(keys_dir, "a1", "f", client=True)
    assert sec["access_control"] == acl
    zenoh.Config.from_json5(json.dumps(sec))  # a config Zenoh takes
    # several routers: each of them, and only they
    more = _copy(keys_dir, tmp_path)
    add_identity(more, "router2", "router")
    assert client_access_control(load_roster(more))["subjects"][0]["cert_common_names"] == ["router", "router2"]
    # keys of a mesh (no router): a client would trust nobody; the message says what to run
    mesh = tmp_path / "mesh"
    init_keys(mesh, "f", ["a1"])
    with pytest.raises(KeysError, match="holds no router identity.*swarm keys add DIR router --role router"):
        node_security(mesh, "a1", "f", client=True)
    assert "access_control" in node_security(mesh, "a1", "f")  # a peer of the mesh holds the fleet's rules


@pytest.mark.parametrize(
    ("listen", "connect", "secure", "insecure", "why"),
    [
        (["tcp/127.0.0.1:7450"], None, True, False, "is not tls/"),
        (None, ["tcp/127.0.0.1:7450"], True, False, "is not tls/"),
        (["tcp/0.0.0.0:7450"], None, False, False, "refusing to listen on 'tcp/0.0.0.0:7450' without --keys"),
        (["tcp/192.168.1.5:7450"], None, False, False, "refusing to listen"),
        (["tcp/drone.lab:7450"], None, False, False, "refusing to listen"),
        (["tcp/[::]:7450"], None, False, False, "refusing to listen"),
        (["garbage"], None, False, False, "not of the form"),
    ],
)
def test_links_that_contradict_the_security_are_refused(
    listen: list[str] | None, connect: list[str] | None, secure: bool, insecure: bool, why: str
) -> None:
    with pytest.raises(LinkPolicyError, match=why):
        check_links(listen, connect, secure=secure, insecure=insecure)


def test_loopback_without_keys_tls_with_keys_and_insecure_on_purpose_are_accepted() -> None:
    for ep in ("tcp/127.0.0.1:7450", "tcp/localhost:7450", "tcp/[::1]:7450", "tcp/127.0.0.2:7450#iface=lo"):
        check_links([ep], ["tcp/10.0.0.1:7450"], secure=False)
    check_links(["tls/0.0.0.0:7450"], ["tls/127.0.0.1:7451"], secure=True)
    check_links(["tcp/0.0.0.0:7450"], None, secure=False, insecure=True)


def test_swarm_keys_init_add_list(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from swarm.cli import main

    d = str(tmp_path / "k")
    assert main(["keys", "init", d, "--fleet", "f", "--agents", "a1,a2", "--hosts", "127.0.0.1,localhost"]) == 0
    assert main(["keys", "init", d, "--fleet", "f", "--agents", "a1"]) == 2  # never over a fleet's keys
    assert main(["keys", "add", d, "ground", "--role", "observer"]) == 0
    assert main(["keys", "add", d, "a1", "--role", "agent"]) == 2
    capsys.readouterr()
    assert main(["keys", "list", d, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["name"], r["role"], r["ok"]) for r in rows][-1] == ("ground", "observer", True)
    Path(d, "a2.pem").write_text("broken")
    assert main(["keys", "list", d]) == 1  # a broken identity is shown and fails the listing


def test_verbs_refuse_links_their_security_forbids_before_opening_anything(keys_dir: Path) -> None:
    from swarm.cli import main

    k = str(keys_dir)
    assert main(["router", "--listen", "tcp/0.0.0.0:7447"]) == 2
    assert main(["router", "--listen", "tcp/0.0.0.0:7447", "--insecure", "--print-config"]) == 0
    assert main(["router", "--keys", k, "--listen", "tcp/127.0.0.1:7447"]) == 2
    assert main(["router", "--keys", k, "--as", "a1", "--print-config"]) == 0  # any identity of the roster
    assert main(["status", "--keys", k, "--fleet", "g"]) == 2  # another fleet's keys
    assert main(["status", "--keys", str(keys_dir.parent / "missing"), "--fleet", "f"]) == 2
    assert main(["target", "1", "2", "--keys", k, "--fleet", "f", "--connect", "tcp/127.0.0.1:7450"]) == 2
    assert main(["land", "--keys", k, "--fleet", "f", "--as", "stranger"]) == 2


@pytest.mark.timeout(60)
def test_an_agent_refuses_tcp_with_keys_and_a_non_loopback_listen_without(keys_dir: Path, tmp_path: Path) -> None:
    import subprocess
    import sys

    mesh = tmp_path / "mesh"
    init_keys(mesh, "f", ["a1"])  # no router: a client-mode agent of these keys is refused before it opens anything

    base = [sys.executable, "-m", "agents", "--id", "a1", "--fleet", "f"]
    for extra, why in (
        (["--keys", str(keys_dir), "--listen", "tcp/127.0.0.1:7450"], "is not tls/"),
        (["--listen", "tcp/0.0.0.0:7450"], "refusing to listen on 'tcp/0.0.0.0:7450' without --keys"),
        (["--keys", str(keys_dir), "--as", "a2"], "an agent's identity is its --id"),
        (["--keys", str(mesh), "--mode", "client", "--connect", "tls/127.0.0.1:7447"], "holds no router identity"),
    ):
        res = subprocess.run([*base, *extra], capture_output=True, text=True, timeout=50, stdin=subprocess.DEVNULL)
        assert res.returncode == 2 and why in res.stderr, res.stderr
