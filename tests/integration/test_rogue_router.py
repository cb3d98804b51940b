"""A rogue at the router's address, from the attacker's side, against real client-mode agents.

A fleet of two agents (a1, a2) with keys flies behind a `swarm router --keys` (from a folder of `swarm
keys export`). The attack: the router goes down, and the attacker starts a router-mode Zenoh session
on the same loopback endpoint with a legitimate certificate of the fleet that is not a router's,
the observer's (a read-only credential) or agent a1's (a stolen drone key). The agents, clients of
that endpoint, link to it. It puts a fleet target and a target addressed to a2, fake states (a2 at
the wrong place, an agent nobody knows) and asks for the agents' states and stats. Then the genuine
router comes back on the endpoint, and the operator's target through it is the positive control.

With their defence (a client holds rules that let only a router's certificate carry the fleet,
`swarm.security.acl.client_access_control`) the agents take nothing from the rogue and tell it
nothing; with the defence switched off (`--inject weaken=router_only`) the same attack is shown to
succeed: the agents take the rogue's target and the rogue hears their states.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from swarm.bus.zenoh_config import build_router_session, free_port, router_config
from swarm.client.fleet import Fleet
from swarm.run.process_groups import spawn_group, stop_group
from swarm.security import export_identity, init_keys, node_security
from swarm.testing.wait import wait_until
from swarm.wire import keys
from swarm.wire.messages import CMD_ENCODING, StateMsg, TargetCmd, decode_stats, encode, parse_state

pytestmark = [pytest.mark.integration]
AGENTS = {"a1": (0.0, 0.0), "a2": (2.0, 0.0)}
ROGUE_TARGET = (7.0, 7.0)
SPOOF_POS_M = (9.0, 9.0, 4.0)
ATTACK_S = 4.0  # how long the rogue keeps commanding once both agents are linked to it
LINK_WAIT_S = 30.0  # a client dials its router again 1, 2, 4 ... s apart after losing it


@dataclass
class RouterFleet:
    weakened: bool
    keys: Path
    fleet: str
    endpoint: str
    logs: Path
    router_keys: Path
    agents: list[subprocess.Popen[bytes]] = field(default_factory=list)
    router: subprocess.Popen[bytes] | None = None

    def start_router(self) -> None:
        argv = [sys.executable, "-m", "swarm.cli", "router", "--keys", str(self.router_keys), "--listen", self.endpoint]
        self.router = spawn_group(argv, self.logs / f"router-{time.monotonic_ns()}.log")

    def stop_router(self) -> None:
        assert self.router is not None
        stop_group(self.router, 5.0, signal.SIGKILL)  # the router is gone at once, as a crash
        self.router = None

    def operator(self) -> Fleet:
        def attempt() -> Fleet | None:
            try:
                return Fleet.connect(fleet=self.fleet, connect=[self.endpoint], keys_dir=self.keys)
            except Exception:
                return None

        return wait_until(attempt, 30.0, "an operator session through the router")

    def dump_logs(self) -> str:
        return "\n".join(f"----- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in self.logs.glob("*.log"))


def _flying(op: Fleet) -> dict[str, StateMsg] | None:
    st = op.states(timeout_s=0.5)
    return st if set(st) == set(AGENTS) and all(s.mode == "flying" for s in st.values()) else None


@pytest.fixture(scope="module", params=["defended", "weakened"])
def router_fleet(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RouterFleet]:
    weakened = request.param == "weakened"
    tmp = tmp_path_factory.mktemp(f"rogue-{request.param}")
    fleet = f"t-{uuid.uuid4().hex[:10]}"
    keys_dir = tmp / "keys"
    init_keys(keys_dir, fleet, list(AGENTS), router="router")
    for name in ("router", *AGENTS):  # each node runs from its own export, as on its own machine
        export_identity(keys_dir, name, tmp / f"keys-{name}")
    cfg = tmp / "agent.toml"
    cfg.write_text("link_loss_s = 0.0\n")  # the attack leaves them without their router for a while: fly on
    rf = RouterFleet(weakened, keys_dir, fleet, f"tls/127.0.0.1:{free_port()}", tmp, tmp / "keys-router")
    try:
        rf.start_router()
        for aid, (x, y) in AGENTS.items():
            argv = [sys.executable, "-m", "agents", "--id", aid, "--fleet", fleet, "--keys", str(tmp / f"keys-{aid}")]
            argv += ["--x0", str(x), "--y0", str(y), "--config", str(cfg), "-v"]
            argv += ["--mode", "client", "--connect", rf.endpoint]
            if weakened:
                argv += ["--inject", "weaken=router_only"]
            rf.agents.append(spawn_group(argv, tmp / f"{aid}.log"))
        with rf.operator() as op:
            wait_until(lambda: _flying(op), 90.0, "a1 and a2 flying behind the router")
        yield rf
    except BaseException:
        print(rf.dump_logs())
        raise
    finally:
        for p in rf.agents:
            stop_group(p, 5.0, signal.SIGINT)
        if rf.router is not None:
            stop_group(rf.router, 5.0, signal.SIGINT)


class Rogue:
    """A router-mode session on the fleet router's endpoint with `identity`'s certificate and no rules."""

    def __init__(self, rf: RouterFleet, identity: str) -> None:
        """Listen on the router's endpoint (as soon as the port can be bound again) and record what reaches it."""
        self.rf, self.identity = rf, identity
        cfg = router_config(listen=[rf.endpoint], security=node_security(rf.keys, identity, enforce=False))

        def listen() -> zenoh.Session | None:
            try:
                return build_router_session(cfg)
            except RuntimeError:
                return None

        self.session: zenoh.Session = wait_until(listen, 10.0, f"the rogue {identity} listening on {rf.endpoint}")
        self.lock = threading.Lock()
        self.states: list[StateMsg] = []
        self.tokens: list[str] = []
        self.sub = self.session.declare_subscriber(keys.state_selector(rf.fleet), self._on_state)
        self.live = self.session.liveliness().declare_subscriber(
            keys.alive_selector(rf.fleet), lambda s: self._add(self.tokens, str(s.key_expr)), history=True
        )  # history: an agent may have linked, and declared its token, before this subscriber
        self.cmd_ids: set[str] = set()
        self.seq = 10**6

    def _add(self, into: list, item: object) -> None:
        with self.lock:
            into.append(item)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            self._add(self.states, parse_state(str(sample.key_expr), sample.payload.to_bytes(), self.rf.fleet))
        except ValueError:
            pass

    def clients(self) -> int:
        """How many clients (the agents) have a transport to the rogue."""
        return sum(1 for t in self.session.info.transports() if t.whatami == zenoh.WhatAmI.CLIENT)

    def attack(self) -> None:
        """One round: a fleet target and one addressed to a2, a2's state at the wrong place and a ghost's."""
        fl = self.rf.fleet
        for key in (keys.fleet_cmd_key(fl, "target"), keys.agent_cmd_key(fl, "a2", "target")):
            cmd = TargetCmd(cmd_id=f"rogue-{uuid.uuid4().hex[:8]}", x_m=ROGUE_TARGET[0], y_m=ROGUE_TARGET[1])
            self.cmd_ids.add(cmd.cmd_id)
            self.session.put(key, encode(cmd), encoding=zenoh.Encoding(CMD_ENCODING))
        self.seq += 1
        for aid, pos in (("a2", SPOOF_POS_M), ("ghost", (0.0, 2.5, 4.0))):
            fake = StateMsg(
                id=aid,
                seq=self.seq,
                t_s=time.time(),
                pos_m=pos,
                vel_mps=(0.0, 0.0, 0.0),
                quat_wxyz=(1.0, 0.0, 0.0, 0.0),
                ref_m=pos,
                target_m=None,
                radius_m=1.0,
                mode="flying",
                neighbours=(),
                cost=0.0,
                cmd_id=None,
                rejected=0,
                deadline_misses=0,
            )
            self.session.put(keys.state_key(fl, aid, (0, 0)), encode(fake))

    def obeyed(self) -> set[str]:
        """The agents whose states, heard by the rogue, carry one of its commands."""
        with self.lock:
            return {s.id for s in self.states if s.cmd_id in self.cmd_ids}

    def heard(self) -> tuple[int, int]:
        """The agents' states (not its own fakes, which a session always delivers to itself) and tokens it heard."""
        with self.lock:
            genuine = [s for s in self.states if s.id in AGENTS and s.pos_m != SPOOF_POS_M]
            return len(genuine), len(self.tokens)

    def stats(self) -> dict[str, dict]:
        """The agents' stats replies to the rogue's query, by agent id."""
        out = {}
        for r in self.session.get(keys.stats_selector(self.rf.fleet), timeout=1.0):
            if r.ok:
                msg = decode_stats(r.ok.payload.to_bytes())
                out[msg.id] = msg.wire()
        return out

    def close(self) -> None:
        self.session.close()


@pytest.mark.timeout(240)
@pytest.mark.parametrize("identity", ["observer", "a1"])
def test_a_rogue_at_the_routers_address_is_not_obeyed_and_learns_nothing(
    router_fleet: RouterFleet, identity: str
) -> None:
    rf = router_fleet
    rf.stop_router()
    rogue = Rogue(rf, identity)
    try:
        wait_until(lambda: rogue.clients() >= len(AGENTS), LINK_WAIT_S, f"both agents linked to the rogue {identity}")
        deadline = time.monotonic() + ATTACK_S
        while time.monotonic() < deadline and not (rf.weakened and rogue.obeyed() == set(AGENTS)):
            rogue.attack()
            time.sleep(0.1)  # the attacker's pace: ten rounds a second
        stats = rogue.stats()
        heard_states, heard_tokens = rogue.heard()
        obeyed = rogue.obeyed()
        print(f"{identity} rogue, {'weakened' if rf.weakened else 'defended'}: obeyed by {sorted(obeyed)}, heard "
              f"{heard_states} states, {heard_tokens} tokens, stats of {sorted(stats)}")  # fmt: skip
        if rf.weakened:  # without the defence the attack succeeds: it commands both, is believed and reads the fleet
            assert obeyed == set(AGENTS), f"without the defence the agents took the rogue's target: {obeyed}"

            def believed() -> bool:
                rogue.attack()
                got = rogue.stats()
                return set(got) == set(AGENTS) and all("ghost" in st["heard"] for st in got.values())

            wait_until(believed, 10.0, "the agents hearing the rogue's fake agent, and telling it their stats")
            wait_until(lambda: all(rogue.heard()), 10.0, "the rogue hearing the agents' states and tokens")
        else:
            assert rogue.clients() >= len(AGENTS)  # they were linked to it all along
            assert not obeyed and (heard_states, heard_tokens, stats) == (0, 0, {})
    finally:
        rogue.close()
    # the genuine router comes back on the endpoint: the agents are linked to it again and obey it
    rf.start_router()
    with rf.operator() as op:
        states = wait_until(lambda: _flying(op), LINK_WAIT_S, "both agents back behind the genuine router")
        took = {a for a, s in states.items() if s.cmd_id in rogue.cmd_ids or (s.target_m or ())[:2] == ROGUE_TARGET}
        assert took == (set(AGENTS) if rf.weakened else set()), f"agents that took the rogue's target: {took}"
        heard = {a: set(s["heard"]) for a, s in op.stats(timeout_s=2.0).items()}
        print(f"heard, behind the genuine router again: {heard}")
        believers = {a for a, h in heard.items() if "ghost" in h}  # a silent peer in range is kept (lost_s)
        if rf.weakened:
            assert believers, f"without the defence the rogue's fake agent stays in the agents' tables: {heard}"
        else:
            assert not believers, f"the rogue's fake agent is heard: {heard}"
            assert all(s.pos_m != SPOOF_POS_M for s in op.states(timeout_s=1.0).values())
        res = op.set_target(-1.0 if identity == "observer" else 1.0, 1.0, wait_s=10.0)  # the positive control
        assert res.accepted == sorted(AGENTS) and not res.missing
