"""A rogue at the address of a node that went down, from the attacker's side, against real agents.

Behind a router: a fleet of two agents (a1, a2) with keys flies as clients of a `swarm router --keys`
(every node from its own folder of `swarm keys export`). The router goes down, and the attacker
starts a router-mode Zenoh session on the same loopback endpoint with a legitimate certificate of
the fleet that is not a router's: the observer's (a read-only credential) or agent a1's (a stolen
drone key). The agents, clients of that endpoint, link to it. It puts a fleet target and a target
addressed to a2, fake states (a2 at the wrong place, an agent nobody knows) and asks for the agents'
states and stats. Then the genuine router comes back on the endpoint, and the operator's target
through it is the positive control.

In a peer mesh the same happens at agent a1's address: a1 goes down, the rogue (a peer) listens on
a1's endpoint and a2, which dials a1 there, links to it.

With their defence the agents take nothing from the rogue: behind a router a client holds rules
that let only a router's certificate carry the fleet (`swarm.security.acl.client_access_control`),
and it tells the rogue nothing either; in a mesh every peer holds the fleet's rules and judges the
rogue by its certificate (an observer may read the states there, as anywhere). With the defence
switched off (`--inject weaken=router_only`, `weaken=peer_rules` in the mesh) the same attack is
shown to succeed: the agents take the rogue's target and believe its fake agent.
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

from swarm.bus.zenoh_config import build_config, build_router_session, free_port, open_session, router_config
from swarm.client.fleet import Fleet
from swarm.run.process_groups import spawn_group, stop_group
from swarm.security import export_identity, init_keys, node_security
from swarm.testing.wait import wait_until
from swarm.wire import keys
from swarm.wire.messages import CMD_ENCODING, StateMsg, TargetCmd, decode_stats, encode, parse_state
from tests.factories import state_msg

pytestmark = [pytest.mark.integration]
AGENTS = {"a1": (0.0, 0.0), "a2": (2.0, 0.0)}
ROGUE_TARGET = (7.0, 7.0)
SPOOF_POS_M = (9.0, 9.0, 4.0)
ATTACK_S = 4.0  # how long the rogue keeps commanding once the agents are linked to it
LINK_WAIT_S = 30.0  # a node dials an endpoint it lost again 1, 2, 4 ... s apart
WEAKEN = {"router": "router_only", "mesh": "peer_rules"}  # the defence of each topology (agents.config.DEFENCES)


@dataclass
class AttackedFleet:
    """a1 and a2 behind a router or in a mesh; `victim` is the node whose address the rogue takes."""

    topology: str
    weakened: bool
    keys: Path
    fleet: str
    endpoint: str  # the victim's: the router's, or a1's in the mesh
    entry: list[str]  # where the operator attaches
    logs: Path
    argv: dict[str, list[str]] = field(default_factory=dict)  # every node's command line, by name
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    @property
    def victim(self) -> str:
        return "router" if self.topology == "router" else "a1"

    @property
    def linked(self) -> set[str]:
        """The agents that link to the rogue at the victim's address."""
        return set(AGENTS) if self.topology == "router" else set(AGENTS) - {"a1"}

    def start(self, name: str) -> None:
        self.procs[name] = spawn_group(self.argv[name], self.logs / f"{name}-{time.monotonic_ns()}.log")

    def stop_victim(self) -> None:
        stop_group(self.procs.pop(self.victim), 5.0, signal.SIGKILL)  # gone at once, as a crash

    def operator(self) -> Fleet:
        def attempt() -> Fleet | None:
            try:
                return Fleet.connect(fleet=self.fleet, connect=self.entry, keys_dir=self.keys)
            except Exception:
                return None

        return wait_until(attempt, 30.0, f"an operator session ({self.topology})")

    def dump_logs(self) -> str:
        return "\n".join(f"----- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in self.logs.glob("*.log"))


def _flying(op: Fleet) -> dict[str, StateMsg] | None:
    st = op.states(timeout_s=0.5)
    return st if set(st) == set(AGENTS) and all(s.mode == "flying" for s in st.values()) else None


@pytest.fixture(scope="module", params=["router-defended", "router-weakened", "mesh-defended", "mesh-weakened"])
def attacked(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[AttackedFleet]:
    topology, how = request.param.split("-")
    tmp = tmp_path_factory.mktemp(f"rogue-{request.param}")
    fleet = f"t-{uuid.uuid4().hex[:10]}"
    keys_dir = tmp / "keys"
    init_keys(keys_dir, fleet, list(AGENTS), router="router" if topology == "router" else None)
    nodes = ("router", *AGENTS) if topology == "router" else tuple(AGENTS)
    for name in nodes:  # each node runs from its own export, as on its own machine
        export_identity(keys_dir, name, tmp / f"keys-{name}")
    cfg = tmp / "agent.toml"
    cfg.write_text("link_loss_s = 0.0\n")  # the attack leaves them without their links for a while: fly on
    eps = {n: f"tls/127.0.0.1:{free_port()}" for n in nodes}
    victim_ep = eps["router" if topology == "router" else "a1"]
    entry = [victim_ep] if topology == "router" else [eps["a1"], eps["a2"]]
    af = AttackedFleet(topology, how == "weakened", keys_dir, fleet, victim_ep, entry, tmp)
    if topology == "router":
        af.argv["router"] = [sys.executable, "-m", "swarm.cli", "router", "--keys", str(tmp / "keys-router")]
        af.argv["router"] += ["--listen", eps["router"]]
    for aid, (x, y) in AGENTS.items():
        argv = [sys.executable, "-m", "agents", "--id", aid, "--fleet", fleet, "--keys", str(tmp / f"keys-{aid}")]
        argv += ["--x0", str(x), "--y0", str(y), "--config", str(cfg), "-v"]
        if topology == "router":
            argv += ["--mode", "client", "--connect", eps["router"]]
        else:
            argv += ["--listen", eps[aid], *(["--connect", eps["a1"]] if aid != "a1" else [])]
        if af.weakened:
            argv += ["--inject", f"weaken={WEAKEN[topology]}"]
        af.argv[aid] = argv
    try:
        for name in af.argv:
            af.start(name)
        with af.operator() as op:
            wait_until(lambda: _flying(op), 90.0, f"a1 and a2 flying ({topology})")
        yield af
    except BaseException:
        print(af.dump_logs())
        raise
    finally:
        for name in reversed(list(af.procs)):  # agents first, the router last
            stop_group(af.procs[name], 5.0, signal.SIGINT)


class Rogue:
    """A session on the victim's endpoint with `identity`'s certificate and no rules: a router, or a mesh peer."""

    def __init__(self, rf: AttackedFleet, identity: str) -> None:
        """Listen on the victim's endpoint (as soon as the port can be bound again) and record what reaches it."""
        self.rf, self.identity = rf, identity
        sec = node_security(rf.keys, identity, enforce=False)

        def listen() -> zenoh.Session | None:
            try:
                if rf.topology == "router":
                    return build_router_session(router_config(listen=[rf.endpoint], security=sec))
                return open_session(build_config(mode="peer", listen=[rf.endpoint], connect=[], security=sec))
            except Exception:  # the port is not free yet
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

    def links(self) -> int:
        """How many agents have a transport to the rogue (clients of it, or peers in the mesh)."""
        kind = zenoh.WhatAmI.CLIENT if self.rf.topology == "router" else zenoh.WhatAmI.PEER
        return sum(1 for t in self.session.info.transports() if t.whatami == kind)

    def attack(self) -> None:
        """One round: a fleet target and one addressed to a2, a2's state at the wrong place and a ghost's."""
        fl = self.rf.fleet
        for key in (keys.fleet_cmd_key(fl, "target"), keys.agent_cmd_key(fl, "a2", "target")):
            cmd = TargetCmd(cmd_id=f"rogue-{uuid.uuid4().hex[:8]}", x_m=ROGUE_TARGET[0], y_m=ROGUE_TARGET[1])
            self.cmd_ids.add(cmd.cmd_id)
            self.session.put(key, encode(cmd), encoding=zenoh.Encoding(CMD_ENCODING))
        self.seq += 1
        for aid, pos in (("a2", SPOOF_POS_M), ("ghost", (0.0, 2.5, 4.0))):
            fake = state_msg(aid, seq=self.seq, t_s=time.time(), pos_m=pos, ref_m=pos)
            self.session.put(keys.state_key(fl, aid, (0, 0)), encode(fake))

    def obeyed(self) -> set[str]:
        """The agents whose states, heard by the rogue, carry one of its commands."""
        with self.lock:
            return {s.id for s in self.states if s.cmd_id in self.cmd_ids}

    def heard(self) -> tuple[int, int]:
        """The agents' states (not its own fakes, which a session always delivers to itself) and tokens it heard."""
        with self.lock:
            return len(self.genuine()), len(self.tokens)

    def genuine(self) -> list[StateMsg]:
        """The agents' own states among those heard (the caller holds the lock)."""
        return [s for s in self.states if s.id in AGENTS and s.pos_m != SPOOF_POS_M]

    def fresh_states(self, mark: int) -> int:
        """How many genuine states of a2 were heard after the first `mark` samples."""
        with self.lock:
            return sum(1 for s in self.states[mark:] if s.id == "a2" and s.pos_m != SPOOF_POS_M)

    def mark(self) -> int:
        with self.lock:
            return len(self.states)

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
def test_a_rogue_at_a_downed_nodes_address_is_not_obeyed_and_learns_nothing_more(
    attacked: AttackedFleet, identity: str
) -> None:
    af, victims = attacked, attacked.linked
    where = "the router's" if af.topology == "router" else "a1's"
    how = f"{identity} rogue at {where} address, {'weakened' if af.weakened else 'defended'}"
    af.stop_victim()
    rogue = Rogue(af, identity)
    try:
        wait_until(lambda: rogue.links() >= len(victims), LINK_WAIT_S, f"{sorted(victims)} linked to the {how}")
        mark, deadline = rogue.mark(), time.monotonic() + ATTACK_S
        while time.monotonic() < deadline and not (af.weakened and rogue.obeyed() == victims):
            rogue.attack()
            time.sleep(0.1)  # the attacker's pace: ten rounds a second
        stats = rogue.stats()
        heard_states, heard_tokens = rogue.heard()
        obeyed = rogue.obeyed()
        print(f"{how}: obeyed by {sorted(obeyed)}, heard {heard_states} states, {heard_tokens} tokens, "
              f"stats of {sorted(stats)}")  # fmt: skip
        if af.weakened:  # without the defence the attack succeeds: it commands them, is believed and reads them
            assert obeyed == victims, f"without the defence the agents took the rogue's target: {obeyed}"

            def believed() -> bool:
                rogue.attack()
                got = {a: st for a, st in rogue.stats().items() if a in victims}
                return set(got) == victims and all("ghost" in st["heard"] for st in got.values())

            wait_until(believed, 10.0, "the agents hearing the rogue's fake agent, and telling it their stats")
        elif af.topology == "router":  # a client tells anyone but a router nothing
            assert rogue.links() >= len(victims)  # they were linked to it all along
            assert not obeyed and (heard_states, heard_tokens, stats) == (0, 0, {})
        else:  # a mesh peer shows the rogue what its certificate may read: a2's states, flying on without obeying
            assert not obeyed
            wait_until(lambda: rogue.fresh_states(mark) >= 20, 10.0, "a2's states at the rogue, after its commands")
            assert not rogue.obeyed(), f"a2 took the rogue's target: {rogue.obeyed()}"
            assert all("ghost" not in st["heard"] for st in stats.values()), stats
    finally:
        rogue.close()
    # the genuine node comes back on the endpoint: the agents are linked to it again and obey the operator
    af.start(af.victim)
    with af.operator() as op:
        states = wait_until(lambda: _flying(op), LINK_WAIT_S, f"both agents flying with the genuine {af.victim}")
        took = {a for a, s in states.items() if s.cmd_id in rogue.cmd_ids or (s.target_m or ())[:2] == ROGUE_TARGET}
        heard = {a: set(s["heard"]) for a, s in op.stats(timeout_s=2.0).items()}
        print(f"with the genuine {af.victim} again: took the rogue's target {sorted(took)}; heard {heard}")
        believers = {a for a, h in heard.items() if "ghost" in h}  # a silent peer in range is kept (lost_s)
        if af.weakened:
            assert took >= victims, f"without the defence the rogue's target stays: {took}"
            assert believers, f"without the defence the rogue's fake agent stays in the agents' tables: {heard}"
        else:
            assert not took, f"agents that took the rogue's target: {took}"
            assert not believers, f"the rogue's fake agent is heard: {heard}"
            assert all(s.pos_m != SPOOF_POS_M for s in op.states(timeout_s=1.0).values())
        res = op.set_target(-1.0 if identity == "observer" else 1.0, 1.0, wait_s=10.0)  # the positive control
        assert res.accepted == sorted(AGENTS) and not res.missing
