"""A host's identity behind a router, from the attacker's side: it speaks for its own agents and no others.

One fleet behind `swarm router --keys`: a host process runs agents h1 and h2 over one session under
the identity `host-0`, which the roster lets speak for exactly them, and agent a3 runs alone. The
test process holds host-0's stolen credential: it may put a state as h1 (the positive control: the
credential works), and nothing it puts as a3 (a state, a token) shows; commands for h1 reach it,
commands for a3 never do.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from agents.config import AgentConfig
from swarm.bus.zenoh_config import build_config, free_port, open_session
from swarm.client.fleet import Fleet
from swarm.run.process_groups import spawn_group, stop_group
from swarm.security import init_keys, node_security
from swarm.testing.wait import wait_until
from swarm.wire import keys
from swarm.wire.messages import encode
from tests.factories import state_msg
from tests.integration.witness import StateWitness

pytestmark = [pytest.mark.integration]
HOSTED = {"h1": (0.0, 0.0), "h2": (2.0, 0.0)}
ALONE = {"a3": (0.0, 2.0)}
AGENTS = {**HOSTED, **ALONE}
SPOOF_POS_M = (9.0, 9.0, 4.0)


@dataclass
class HostedFleet:
    keys: Path
    fleet: str
    router: str
    logs: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def operator(self) -> Fleet:
        return wait_until(self._try_operator, 30.0, "an operator session")

    def _try_operator(self) -> Fleet | None:
        try:
            return Fleet.connect(fleet=self.fleet, connect=[self.router], keys_dir=self.keys, identity="operator")
        except Exception:
            return None

    def stolen(self, identity: str) -> zenoh.Session:
        """A client of the router holding `identity`'s certificate, and no rules of its own."""
        sec = node_security(self.keys, identity, enforce=False)
        return open_session(build_config(mode="client", connect=[self.router], security=sec))

    def dump_logs(self) -> str:
        return "\n".join(f"----- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in self.logs.glob("*.log"))


@pytest.fixture(scope="module")
def hosted(tmp_path_factory: pytest.TempPathFactory) -> Iterator[HostedFleet]:
    tmp = tmp_path_factory.mktemp("host-identity")
    fleet = f"t-{uuid.uuid4().hex[:10]}"
    keys_dir = tmp / "keys"
    init_keys(keys_dir, fleet, list(AGENTS), router="router", host_groups={"host-0": list(HOSTED)})
    hf = HostedFleet(keys_dir, fleet, f"tls/127.0.0.1:{free_port()}", tmp)
    link = {"mode": "client", "connect": [hf.router], "keys": str(keys_dir), "identity": "host-0"}
    spec = {
        "agents": [
            {"config": AgentConfig(id=a, fleet=fleet, x0_m=x, y0_m=y).model_dump(), "link": link}
            for a, (x, y) in HOSTED.items()
        ]
    }
    (tmp / "host.json").write_text(json.dumps(spec))
    try:
        hf.procs.append(spawn_group([sys.executable, "-m", "swarm.cli", "router", "--keys", str(keys_dir), "--listen",
                                     hf.router, "--as", "router"], tmp / "router.log"))  # fmt: skip
        host = [sys.executable, "-m", "agents.live.host", str(tmp / "host.json")]
        hf.procs.append(spawn_group(host, tmp / "host.log"))
        (x, y), = ALONE.values()
        hf.procs.append(spawn_group([sys.executable, "-m", "agents", "--id", "a3", "--fleet", fleet, "--keys",
                                     str(keys_dir), "--mode", "client", "--connect", hf.router, "--x0", str(x),
                                     "--y0", str(y), "-v"], tmp / "a3.log"))  # fmt: skip
        with hf.operator() as op:

            def flying() -> bool:
                st = op.states(timeout_s=0.5)
                return set(st) == set(AGENTS) and all(s.mode == "flying" for s in st.values())

            wait_until(flying, 60.0, "h1, h2 (one host session) and a3 flying behind the router")
        yield hf
    except BaseException:
        print(hf.dump_logs())
        raise
    finally:
        for p in reversed(hf.procs):  # agents first, the router last
            stop_group(p, 5.0, signal.SIGINT)


def test_the_host_runs_its_agents_over_one_session(hosted: HostedFleet) -> None:
    log = (hosted.logs / "host.log").read_text()
    assert "2 agents in this process, one Zenoh session: h1, h2" in log, log[-2000:]
    # behind the secure router, the host's one subscription on agent/*/cmd/* brings each of its
    # agents the commands addressed to it: each acknowledges its own
    with hosted.operator() as op:
        for aid in ("h1", "h2"):
            assert op.push(aid, dvel_mps=(0.0, 0.0, 0.0), wait_s=10.0).accepted == [aid]


def _spoof(aid: str) -> bytes:
    return encode(state_msg(aid, seq=10**9, t_s=time.time(), pos_m=SPOOF_POS_M, ref_m=SPOOF_POS_M))


@pytest.mark.timeout(120)
def test_a_stolen_host_credential_speaks_for_its_agents_and_no_other(hosted: HostedFleet) -> None:
    hf = hosted
    thief = hf.stolen("host-0")
    entities: list[object] = []
    try:
        with hf.operator() as op:
            witness = StateWitness(op)
            wait_until(lambda: {s.id for s in witness.since(0)} >= set(AGENTS), 20.0, "the witness hearing all")
            # the positive control: as h1 the credential's puts arrive (a state at the spoofed position)
            h1_key = keys.state_key(hf.fleet, "h1", (0, 0))

            def h1_spoof_heard() -> bool:
                thief.put(h1_key, _spoof("h1"))
                return any(s.id == "h1" and s.pos_m == SPOOF_POS_M for s in witness.since(0))

            wait_until(h1_spoof_heard, 20.0, "host-0's state put as h1 reaching the operator", period_s=0.1)
            # as a3 nothing arrives: states on a3's key, and a token under its name
            entities.append(thief.liveliness().declare_token(keys.alive_key(hf.fleet, "ghost-of-host")))
            a3_key = keys.state_key(hf.fleet, "a3", (0, 0))
            mark = witness.mark()
            for _ in range(20):
                thief.put(a3_key, _spoof("a3"))
                time.sleep(0.05)  # spread over a second of genuine states
            wait_until(lambda: sum(s.id == "a3" for s in witness.since(mark)) >= 10, 20.0, "a3's genuine states")
            heard = witness.since(mark)
            assert not [s for s in heard if s.id == "a3" and s.pos_m == SPOOF_POS_M], "a state put as a3 was heard"
            assert "ghost-of-host" not in op.members()
    finally:
        for e in entities:
            e.undeclare()  # type: ignore[attr-defined]
        thief.close()


@pytest.mark.timeout(120)
def test_a_stolen_host_credential_hears_its_agents_commands_only(hosted: HostedFleet) -> None:
    hf = hosted
    thief = hf.stolen("host-0")
    got: list[str] = []
    commands = f"{keys.fleet_prefix(hf.fleet)}/agent/*/cmd/*"
    sub = thief.declare_subscriber(commands, lambda s: got.append(str(s.key_expr)))
    try:
        with hf.operator() as op:
            assert op.push("a3", dvel_mps=(0.0, 0.0, 0.0), wait_s=10.0).accepted == ["a3"]

            def own_heard() -> bool:
                op.push("h2", dvel_mps=(0.0, 0.0, 0.0), wait_s=0)  # for h2: the host's, so heard
                return any("/agent/h2/" in k for k in list(got))

            wait_until(own_heard, 10.0, "host-0's credential hearing a command addressed to h2", period_s=0.2)
            assert op.push("a3", dvel_mps=(0.0, 0.0, 0.0), wait_s=10.0).accepted == ["a3"]  # after h2's, same links
        assert not [k for k in got if "/agent/a3/" in k], got
    finally:
        sub.undeclare()
        thief.close()
