"""Mutual TLS and access control, from the attacker's side, against real agent processes.

Each topology gets one fleet of two agents (a1, a2) with keys: a peer mesh where every agent holds
the rules, and clients of a router that holds them (the mesh's keys have no router identity). a2
and the router run from folders of `swarm keys export`, what one node loads and nothing more; a1
from the fleet's folder. The test process plays the attackers with real Zenoh sessions: no
certificate, a self-signed one, another fleet's, the observer's and a stolen agent certificate
(a1's). An attacker's session holds no rules of its own (it would only filter what it sends).
Zenoh drops a denied message silently, so every check looks at what the fleet did: the agents'
states never show an attacker's command while they show the operator's, and a witness subscribed
with the operator's identity saw 0 spoofed samples in a window where it saw the genuine ones.
"""

from __future__ import annotations

import datetime as dt
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from swarm.bus.zenoh_config import build_config, free_port, open_session
from swarm.client.fleet import Fleet
from swarm.run.process_groups import spawn_group, stop_group
from swarm.security import export_identity, init_keys, node_security
from swarm.testing.wait import wait_until
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    CircleObstacleMsg,
    EstopCmd,
    FenceMsg,
    LandCmd,
    StateMsg,
    TargetCmd,
    encode,
)
from tests.integration.witness import StateWitness

pytestmark = [pytest.mark.integration]
AGENTS = {"a1": (0.0, 0.0), "a2": (2.0, 0.0)}
SPOOF_POS_M = (9.0, 9.0, 4.0)


@dataclass
class SecureFleet:
    topology: str
    keys: Path
    fleet: str
    entry: list[str]  # where tools attach: the router, or the first agent
    logs: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def operator(self, identity: str = "operator") -> Fleet:
        return Fleet.connect(fleet=self.fleet, connect=self.entry, keys_dir=self.keys, identity=identity)

    def attacker(self, identity: str) -> zenoh.Session:
        """A session with `identity`'s certificate and no rules, linked as an agent of the topology is:
        in the mesh a peer that listens and dials every node it hears of, else a client of the router."""
        sec = node_security(self.keys, identity, enforce=False)
        if self.topology == "router":
            return open_session(build_config(mode="client", connect=self.entry, security=sec))
        cfg = build_config(
            mode="peer", listen=[f"tls/127.0.0.1:{free_port()}"], connect=self.entry, security=sec, to_peer="always"
        )
        s = open_session(cfg)
        wait_until(lambda: len(list(s.info.peers_zid())) >= len(AGENTS), 10.0, f"{identity}'s links to the agents")
        return s

    def dump_logs(self) -> str:
        return "\n".join(f"----- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in self.logs.glob("*.log"))


def _spawn(sf: SecureFleet, name: str, *argv: str) -> None:
    sf.procs.append(spawn_group([sys.executable, *argv], sf.logs / f"{name}.log"))


@pytest.fixture(scope="module", params=["mesh", "router"])
def secure_fleet(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureFleet]:
    topology = request.param
    tmp = tmp_path_factory.mktemp(f"sec-{topology}")
    fleet = f"t-{uuid.uuid4().hex[:10]}"
    keys_dir = tmp / "keys"
    init_keys(keys_dir, fleet, list(AGENTS), router="router" if topology == "router" else None)
    node_keys = {n: tmp / f"keys-{n}" for n in ("a2", "router")[: 2 if topology == "router" else 1]}
    for name, folder in node_keys.items():  # a2 and the router run from `swarm keys export`: all a node loads
        export_identity(keys_dir, name, folder)
    sf = SecureFleet(topology, keys_dir, fleet, [], tmp)
    try:
        eps = {a: f"tls/127.0.0.1:{free_port()}" for a in AGENTS}
        if topology == "router":
            router = f"tls/127.0.0.1:{free_port()}"
            sf.entry = [router]
            _spawn(sf, "router", "-m", "swarm.cli", "router", "--keys", str(node_keys["router"]), "--listen", router)
        else:
            sf.entry = [eps["a1"]]
        for aid, (x, y) in AGENTS.items():
            argv = ["-m", "agents", "--id", aid, "--fleet", fleet, "--keys", str(node_keys.get(aid, keys_dir)), "-v"]
            argv += ["--x0", str(x), "--y0", str(y)]
            if topology == "router":
                argv += ["--mode", "client", "--connect", sf.entry[0]]
            else:
                argv += ["--listen", eps[aid], *(["--connect", eps["a1"]] if aid != "a1" else [])]
            _spawn(sf, aid, *argv)
        with _connect(sf) as op:

            def flying() -> bool:
                st = op.states(timeout_s=0.5)
                return set(st) == set(AGENTS) and all(s.mode == "flying" for s in st.values())

            wait_until(flying, 60.0, f"a1 and a2 flying over mutual TLS ({topology})")
        yield sf
    except BaseException:
        print(sf.dump_logs())
        raise
    finally:
        for p in reversed(sf.procs):  # agents first, the router last
            stop_group(p, 5.0, signal.SIGINT)


def _connect(sf: SecureFleet, identity: str = "operator") -> Fleet:
    def attempt() -> Fleet | None:
        try:
            return sf.operator(identity)
        except Exception:
            return None

    return wait_until(attempt, 30.0, f"a {identity} session")


def _self_signed(tmp: Path, cn: str) -> tuple[Path, Path]:
    """A self-signed certificate with CN `cn` and the loopback SANs (not issued by any fleet CA)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
    now = dt.datetime.now(dt.UTC)
    import ipaddress

    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost")]),
            critical=False,
        )
        .sign(key, hashes.SHA256())
    )
    c, k = tmp / f"self-{cn}.pem", tmp / f"self-{cn}.key"
    c.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    k.write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return c, k


def _stranger(keys_dir: Path, tmp: Path) -> dict[str, Any]:
    """The TLS block of `stranger`: signed by the fleet's CA, yet in no roster."""
    from swarm.security.pki import Credentials, make_identity

    ca = Credentials((keys_dir / "ca.pem").read_bytes(), (keys_dir / "ca" / "ca.key").read_bytes())
    creds = make_identity(ca, "stranger", ["127.0.0.1", "localhost"])
    cert, key = tmp / "stranger.pem", tmp / "stranger.key"
    cert.write_bytes(creds.cert_pem)
    key.write_bytes(creds.key_pem)
    return _tls(keys_dir / "ca.pem", cert, key)


def _tls(ca: Path, cert: Path | None, key: Path | None) -> dict[str, Any]:
    tls: dict[str, Any] = {"root_ca_certificate": str(ca), "verify_name_on_connect": True, "enable_mtls": False}
    if cert is not None:
        tls |= {
            "enable_mtls": True,
            "connect_certificate": str(cert),
            "connect_private_key": str(key),
            "listen_certificate": str(cert),
            "listen_private_key": str(key),
        }
    return {"transport": {"link": {"protocols": ["tls"], "tls": tls}}}


@pytest.mark.timeout(120)
def test_no_certificate_a_self_signed_or_another_fleets_cannot_connect(secure_fleet: SecureFleet) -> None:
    sf = secure_fleet
    other = sf.logs / "other-fleet"
    if not other.exists():
        init_keys(other, sf.fleet, ["a1"])  # the same fleet name and agent id, another CA
    self_cert, self_key = _self_signed(sf.logs, "a1")
    ca = sf.keys / "ca.pem"
    attackers = {
        "no certificate": _tls(ca, None, None),
        "self-signed CN=a1": _tls(ca, self_cert, self_key),
        "another fleet's a1": _tls(other / "ca.pem", other / "a1.pem", other / "a1.key"),
        "another fleet's a1 trusting this CA": _tls(ca, other / "a1.pem", other / "a1.key"),
    }
    for what, block in attackers.items():
        # a client's open fails at once when no link comes up: nothing connected, nothing to read from
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            open_session(build_config(mode="client", connect=sf.entry, security=block)).close()
        print(f"{sf.topology}: {what}: refused")
    # a certificate of the fleet's CA for a name the roster does not hold: it connects and gets nothing
    stranger = _stranger(sf.keys, sf.logs)
    s = open_session(build_config(mode="client", connect=sf.entry, security=stranger))
    try:
        assert not [r for r in s.liveliness().get(keys.alive_selector(sf.fleet), timeout=1.0) if r.ok]
        assert not [r for r in s.get(keys.state_selector(sf.fleet), timeout=1.0) if r.ok]
    finally:
        s.close()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):  # plain TCP to the TLS port
        open_session(build_config(mode="client", connect=["tcp/" + sf.entry[0].split("/", 1)[1]])).close()
    # the same attempt with the fleet's observer certificate connects and reads the fleet (a client holds
    # no rules: in a mesh, what it reads is relayed by the agent it attaches to, whose rules judged it)
    observer = node_security(sf.keys, "observer", enforce=False)
    genuine = open_session(build_config(mode="client", connect=sf.entry, security=observer))
    try:
        got = genuine.liveliness().get(keys.alive_selector(sf.fleet), timeout=2.0)
        assert {keys.last_chunk(str(r.ok.key_expr)) for r in got if r.ok} == set(AGENTS)
    finally:
        genuine.close()


def _attack_commands(s: zenoh.Session, fleet: str, tag: str) -> set[str]:
    """Put a target, a land and an estop to the fleet and to a2, an obstacle and a fence; returns the cmd_ids."""
    ids = set()
    for key_of in (lambda v: keys.fleet_cmd_key(fleet, v), lambda v: keys.agent_cmd_key(fleet, "a2", v)):
        t = TargetCmd(cmd_id=f"{tag}{uuid.uuid4().hex[:8]}", x_m=7.0, y_m=7.0)
        land = LandCmd(cmd_id=f"{tag}{uuid.uuid4().hex[:8]}")
        stop = EstopCmd(cmd_id=f"{tag}{uuid.uuid4().hex[:8]}")
        for verb, cmd in (("target", t), ("land", land), ("estop", stop)):
            s.put(key_of(verb), encode(cmd), encoding=zenoh.Encoding(CMD_ENCODING))
            ids.add(cmd.cmd_id)
    obstacle = CircleObstacleMsg(kind="circle", centre_m=(1.0, 1.0), radius_m=0.5)
    s.put(keys.obstacle_key(fleet, f"{tag}-obs"), encode(obstacle))
    s.put(keys.fence_key(fleet), encode(FenceMsg(polygon_m=((20.0, 20.0), (22.0, 20.0), (22.0, 22.0)))))
    return ids


@pytest.mark.timeout(120)
def test_the_observers_and_an_agents_commands_have_no_effect_the_operators_do(secure_fleet: SecureFleet) -> None:
    sf = secure_fleet
    with _connect(sf) as op:
        witness = StateWitness(op)
        witness.wait_states(0, 2, set(AGENTS), "the witness hearing both agents")
        spoofed: set[str] = set()
        for who in ("observer", "a1"):
            attacker = sf.attacker(who)
            try:
                mark = witness.mark()
                for _ in range(3):  # several tries, each followed by a few state periods
                    spoofed |= _attack_commands(attacker, sf.fleet, f"x{who}")
                    witness.wait_states(witness.mark(), 3, set(AGENTS), f"states after {who}'s commands")
            finally:
                attacker.close()
            after = witness.since(mark)
            assert not [s for s in after if s.cmd_id in spoofed], f"{who}'s command was accepted"
            assert all(s.mode == "flying" and s.target_m != (7.0, 7.0, s.target_m[2]) for s in after if s.target_m)
            assert not [s for s in after if s.health and s.health.failsafe], f"{who}'s emergency stop was obeyed"
        assert op.fence() is None, "an attacker's fence is held"
        # the operator's commands work, in the same fleet, seconds later
        res = op.set_target(-1.0, 1.0, wait_s=10.0)
        assert res.accepted == sorted(AGENTS) and not res.missing
        obstacles = op.obstacles()
        assert not [o for o in obstacles if o.startswith("x")], f"an attacker's obstacle is known: {obstacles}"
        op.add_obstacle("genuine", CircleObstacleMsg(kind="circle", centre_m=(-5.0, -5.0), radius_m=0.2))
        wait_until(lambda: "genuine" in op.obstacles(), 10.0, "the operator's obstacle in the agents' map")
        op.set_fence([(-9.0, -9.0), (9.0, -9.0), (9.0, 9.0), (-9.0, 9.0)])
        wait_until(lambda: op.fence() is not None, 10.0, "the operator's fence held by the agents")
        assert not [s for s in witness.since(0) if s.cmd_id in spoofed]


@pytest.mark.timeout(120)
def test_an_agents_certificate_cannot_put_anothers_state_token_or_answer(secure_fleet: SecureFleet) -> None:
    sf = secure_fleet
    with _connect(sf) as op:
        witness = StateWitness(op)
        witness.wait_states(0, 2, set(AGENTS), "the witness hearing both agents")
        attacker = sf.attacker("a1")  # a1's stolen key, while a1 flies
        entities: list[Any] = []
        try:
            spoof = {
                "id": "a2",
                "seq": 10**9,
                "t_s": time.time(),
                "pos_m": SPOOF_POS_M,
                "vel_mps": (0.0, 0.0, 0.0),
                "quat_wxyz": (1.0, 0.0, 0.0, 0.0),
                "ref_m": SPOOF_POS_M,
                "target_m": None,
                "radius_m": 1.0,
                "mode": "flying",
                "neighbours": (),
                "cost": 0.0,
                "cmd_id": None,
                "rejected": 0,
                "deadline_misses": 0,
            }
            a2_key = keys.state_key(sf.fleet, "a2", (0, 0))
            ghost = StateMsg(**{**spoof, "id": "ghost"})
            ghost_key = keys.state_key(sf.fleet, "ghost", (0, 0))
            a2_payload, ghost_payload = encode(StateMsg(**spoof)), encode(ghost)

            def answer(q: zenoh.Query) -> None:
                q.reply(a2_key, a2_payload)

            entities += [
                attacker.liveliness().declare_token(keys.alive_key(sf.fleet, "ghost")),
                attacker.declare_queryable(a2_key, answer),
            ]
            mark = witness.mark()
            for _ in range(20):
                attacker.put(a2_key, a2_payload)
                attacker.put(ghost_key, ghost_payload)
                witness.wait_states(witness.mark(), 1, {"a2"}, "a genuine state of a2")
            heard = witness.since(mark)
            genuine_a2 = [s for s in heard if s.id == "a2" and s.pos_m != SPOOF_POS_M]
            fakes = [s for s in heard if s.pos_m == SPOOF_POS_M]
            assert len(genuine_a2) >= 20 and not fakes, f"{len(fakes)} spoofed states heard"
            assert op.members() == sorted(AGENTS)  # no ghost token
            states = op.states(timeout_s=2.0)  # the attacker's queryable answered no one
            assert set(states) == set(AGENTS) and states["a2"].pos_m != SPOOF_POS_M
            stats = op.stats(timeout_s=2.0)
            assert "ghost" not in stats["a2"]["heard"] and "a1" in stats["a2"]["heard"]
        finally:
            for e in entities:
                e.undeclare()
            attacker.close()


@pytest.mark.timeout(120)
def test_an_agent_hears_its_own_commands_not_anothers(secure_fleet: SecureFleet) -> None:
    sf = secure_fleet
    attacker = sf.attacker("a1")
    got: list[str] = []
    sub = attacker.declare_subscriber(
        f"{keys.fleet_prefix(sf.fleet)}/agent/*/cmd/*", lambda s: got.append(str(s.key_expr))
    )
    try:
        with _connect(sf) as op:
            first = op.push("a2", dvel_mps=(0.0, 0.0, 0.0), wait_s=10.0)  # for a2: a1's certificate never hears it
            assert first.accepted == ["a2"]

            def own_heard() -> bool:
                op.push("a1", dvel_mps=(0.0, 0.0, 0.0), wait_s=0)  # for a1: heard once the subscription is known
                return any("/agent/a1/" in k for k in list(got))

            wait_until(own_heard, 10.0, "a1's certificate hearing a command addressed to a1", period_s=0.2)
            op.push("a2", dvel_mps=(0.0, 0.0, 0.0), wait_s=10.0)  # after a1's, on the same links
        assert not [k for k in got if "/agent/a2/" in k], got
    finally:
        sub.undeclare()
        attacker.close()
