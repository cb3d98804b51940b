"""Restarts and late joins of a fleet with keys, and the attacks on them, over real agent processes.

Each topology (a peer mesh where every agent holds the rules; clients of a router that holds them)
gets one fleet of three agents (a1, a2, a3) with keys. The roster also names `liar`, an agent
identity the test process plays with a real Zenoh session: a stolen agent credential that answers
every restart's mission query, many times, with a made-up mission; and `l0`..`l2`, agents that join
late. In the mesh every agent dials every other agent's and the liar's endpoint. Each attack is also
run against an agent started with its defence switched off (`--inject weaken=NAME`), to show that
the attack then works.
"""

from __future__ import annotations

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

from swarm.bus.seam import CONTROL_QOS
from swarm.bus.zenoh_config import build_config, free_port, open_session
from swarm.client.fleet import Fleet
from swarm.run.process_groups import spawn_group, stop_group
from swarm.security import init_keys, node_security
from swarm.testing.wait import wait_until
from swarm.wire import keys
from swarm.wire.messages import CMD_ENCODING, MissionMsg, StateMsg, TargetCmd, encode
from tests.integration.witness import StateWitness

pytestmark = [pytest.mark.integration]
AGENTS = {"a1": (0.0, 0.0), "a2": (2.0, 0.0), "a3": (0.0, 2.0)}
LATE = {"l0": (2.0, 2.0), "l1": (-2.0, 0.0), "l2": (0.0, -2.0)}
EVIL_M = (3.0, -3.0)  # where the liar sends a victim: away from everyone's start and targets


@dataclass
class Fleet3:
    topology: str
    keys: Path
    fleet: str
    logs: Path
    eps: dict[str, str] = field(default_factory=dict)  # each node's endpoint (the mesh), or {"router": ...}
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    runs: int = 0

    @property
    def entry(self) -> list[str]:
        return [self.eps["router"]] if self.topology == "router" else [self.eps["a1"]]

    def start(self, aid: str, at_m: tuple[float, float], *weaken: str) -> float:
        """Start agent `aid` (a new process); returns the wall clock just before, for telling its states apart."""
        argv = ["-m", "agents", "--id", aid, "--fleet", self.fleet, "--keys", str(self.keys), "-v"]
        argv += ["--x0", str(at_m[0]), "--y0", str(at_m[1])]
        if weaken:
            argv += ["--inject", f"weaken={'+'.join(weaken)}"]
        if self.topology == "router":
            argv += ["--mode", "client", "--connect", self.eps["router"]]
        else:
            self.eps.setdefault(aid, f"tls/127.0.0.1:{free_port()}")
            others = [e for n, e in self.eps.items() if n != aid]
            argv += ["--listen", self.eps[aid], *[x for e in others for x in ("--connect", e)]]
        self.runs += 1
        t0 = time.time()
        self.procs[aid] = spawn_group([sys.executable, *argv], self.logs / f"{aid}-{self.runs}.log")
        return t0

    def kill(self, aid: str) -> None:
        stop_group(self.procs[aid], 0.0, signal.SIGKILL)

    def operator(self, identity: str = "operator") -> Fleet:
        def attempt() -> Fleet | None:
            try:
                return Fleet.connect(fleet=self.fleet, connect=self.entry, keys_dir=self.keys, identity=identity)
            except Exception:
                return None

        return wait_until(attempt, 30.0, f"a {identity} session")

    def liar_session(self) -> zenoh.Session:
        """The liar's session: its own certificate and no rules, linked as an agent of the topology is."""
        sec = node_security(self.keys, "liar", enforce=False)
        if self.topology == "router":
            return open_session(build_config(mode="client", connect=self.entry, security=sec))
        others = [e for n, e in self.eps.items() if n != "liar"]
        return open_session(build_config(mode="peer", listen=[self.eps["liar"]], connect=others, security=sec))

    def dump_logs(self) -> str:
        return "\n".join(f"----- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in self.logs.glob("*.log"))


@pytest.fixture(scope="module", params=["mesh", "router"])
def fleet3(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet3]:
    topology = request.param
    tmp = tmp_path_factory.mktemp(f"restart-{topology}")
    name = f"t-{uuid.uuid4().hex[:10]}"
    keys_dir = tmp / "keys"
    init_keys(keys_dir, name, [*AGENTS, "liar", *LATE], router="router" if topology == "router" else None)
    f = Fleet3(topology, keys_dir, name, tmp)
    try:
        if topology == "router":
            f.eps["router"] = f"tls/127.0.0.1:{free_port()}"
            f.procs["router"] = spawn_group(
                [sys.executable, "-m", "swarm.cli", "router", "--keys", str(keys_dir), "--listen", f.eps["router"]],
                tmp / "router.log",
            )
        else:
            f.eps.update({n: f"tls/127.0.0.1:{free_port()}" for n in [*AGENTS, "liar"]})
        for aid, at in AGENTS.items():
            f.start(aid, at)
        with f.operator() as op:

            def flying() -> bool:
                st = op.states(timeout_s=0.5)
                up = all(s.mode == "flying" and len(s.neighbours) == 2 for s in st.values())
                return set(st) == set(AGENTS) and up

            wait_until(flying, 60.0, f"a1, a2 and a3 flying and hearing each other over mutual TLS ({topology})")
        yield f
    except BaseException:
        print(f.dump_logs())
        raise
    finally:
        for aid, p in reversed(list(f.procs.items())):  # agents first, the router last
            if aid != "router":
                stop_group(p, 5.0, signal.SIGINT)
        if "router" in f.procs:
            stop_group(f.procs["router"], 5.0, signal.SIGINT)


class Liar:
    """The liar's queryable: every restart's mission query answered `copies` times with a made-up mission."""

    def __init__(self, f: Fleet3, copies: int, ahead_s: float) -> None:
        self.session = f.liar_session()
        self.asked: list[str] = []
        self.fleet, self.copies, self.ahead_s = f.fleet, copies, ahead_s
        self.qbl = self.session.declare_queryable(keys.mission_answer_queryable(f.fleet, "liar"), self._answer)

    def _answer(self, q: zenoh.Query) -> None:
        victim = str(q.key_expr).split("/")[3]
        if not keys.NAME_RE.fullmatch(victim):
            return
        self.asked.append(victim)
        cmd_id = f"evil-{uuid.uuid4().hex[:6]}"
        st = StateMsg(
            id=victim, seq=1, t_s=time.time() + self.ahead_s, pos_m=(0.0, 0.0, 1.0), vel_mps=(0.0, 0.0, 0.0),
            quat_wxyz=(1.0, 0.0, 0.0, 0.0), ref_m=(0.0, 0.0, 1.0), target_m=(*EVIL_M, 1.0), radius_m=0.0,
            mode="flying", neighbours=(), cost=0.0, cmd_id=cmd_id, rejected=0, deadline_misses=0,
        )  # fmt: skip
        cmd = encode(TargetCmd(cmd_id=cmd_id, x_m=EVIL_M[0], y_m=EVIL_M[1]))
        msg = encode(MissionMsg(id="liar", state=encode(st), fleet_verb="target", fleet_cmd=cmd, cmd_ids=(cmd_id,)))
        for _ in range(self.copies):
            q.reply(keys.mission_answer_key(self.fleet, victim, "liar"), msg)

    def close(self) -> None:
        self.qbl.undeclare()
        self.session.close()


def _evil(s: StateMsg) -> bool:
    return s.target_m is not None and tuple(s.target_m[:2]) == EVIL_M


def _at(target: tuple[float, float]):  # noqa: ANN202
    return lambda s: s.target_m is not None and tuple(s.target_m[:2]) == target


def _targeted(s: StateMsg) -> bool:
    return s.target_m is not None


@pytest.mark.timeout(240)
def test_a_restarted_and_a_late_agent_with_keys_adopt_the_missions_in_force_within_1_s(fleet3: Fleet3) -> None:
    f = fleet3
    with f.operator() as op:
        w = StateWitness(op)
        fleet_t = op.set_target(1.0, 1.0, radius_m=1.5, wait_s=10.0)
        own_t = op.set_target(-1.0, 3.0, radius_m=0.0, agent="a3", wait_s=10.0)
        assert fleet_t.accepted == sorted(AGENTS) and own_t.accepted == ["a3"]
        wait_until(lambda: (s := op.states().get("a3")) is not None and s.cmd_id == own_t.cmd_id, 10.0,
                   "a3 showing its own target")
        f.kill("a3")
        wait_until(lambda: "a3" not in op.members(timeout_s=0.5), 10.0, "a3's token to go")
        t0 = f.start("a3", AGENTS["a3"])
        first, shown = w.first_showing("a3", t0, "the restarted a3 showing its own target", _at((-1.0, 3.0)))
        assert shown.cmd_id == own_t.cmd_id
        restart_s = shown.t_s - first.t_s
        t0 = f.start("l0", LATE["l0"])
        first, shown = w.first_showing("l0", t0, "the late l0 showing the fleet target", _targeted)
        assert shown.cmd_id == fleet_t.cmd_id and tuple(shown.target_m[:2]) == (1.0, 1.0)  # type: ignore[index]
        late_s = shown.t_s - first.t_s
        print(f"{f.topology}: mission shown {restart_s:.3f} s after the first state (restart), {late_s:.3f} s (late)")
        assert restart_s <= 1.0 and late_s <= 1.0


@pytest.mark.timeout(240)
def test_one_identity_answering_many_times_does_not_decide_a_restart(fleet3: Fleet3) -> None:
    f = fleet3
    liar = Liar(f, copies=20, ahead_s=0.0)  # a plausible time: now
    try:
        with f.operator() as op:
            w = StateWitness(op)
            res = op.set_target(-1.0, -1.0, radius_m=1.5, wait_s=10.0)
            assert set(AGENTS) <= set(res.accepted)
            for weaken in ((), ("mission_votes",)):
                f.kill("a2")
                wait_until(lambda: "a2" not in op.members(timeout_s=0.5), 10.0, "a2's token to go")
                t0 = f.start("a2", AGENTS["a2"], *weaken)
                _first, shown = w.first_showing("a2", t0, f"the restarted a2 with a target ({weaken})", _targeted)
                assert "a2" in liar.asked, "the liar was never asked: the attack was not tried"
                if weaken:  # one vote per reply: the liar's 20 replies decide
                    assert _evil(shown), shown
                else:  # a1 and a3 hold its mission, the liar alone another
                    assert shown.cmd_id == res.cmd_id and not _evil(shown), shown
                liar.asked.clear()
    finally:
        liar.close()


@pytest.mark.timeout(240)
def test_a_far_future_answer_wins_nothing_for_a_late_joiner(fleet3: Fleet3) -> None:
    f = fleet3
    liar = Liar(f, copies=1, ahead_s=1e6)  # the only state anyone hands over, stamped 11 days ahead
    try:
        with f.operator() as op:
            w = StateWitness(op)
            res = op.set_target(1.0, -1.0, radius_m=1.5, wait_s=10.0)
            for aid, weaken in (("l1", ()), ("l2", ("mission_future",))):
                t0 = f.start(aid, LATE[aid], *weaken)
                _first, shown = w.first_showing(aid, t0, f"the late {aid} with a target", _targeted)
                assert aid in liar.asked
                if weaken:
                    assert _evil(shown), shown
                else:  # refused and counted: it takes the fleet command in force
                    assert shown.cmd_id == res.cmd_id and not _evil(shown), shown
                    stats = wait_until(lambda a=aid: op.stats(timeout_s=1.0).get(a), 10.0, f"{aid}'s stats")
                    assert stats["rejected"] >= 1
    finally:
        liar.close()


@pytest.mark.timeout(240)
def test_a_captured_command_replayed_to_a_restarted_agent_does_nothing(fleet3: Fleet3) -> None:
    f = fleet3
    eve = f.liar_session()  # a stolen agent credential hears the fleet's commands, as every agent does
    captured: list[tuple[str, bytes]] = []
    sub = eve.declare_subscriber(
        keys.fleet_cmd_selector(f.fleet), lambda s: captured.append((str(s.key_expr), bytes(s.payload.to_bytes())))
    )
    try:
        with f.operator() as op:
            if f.topology == "mesh":  # the operator dials every node it hears of: the liar too, which listens
                nodes = sum(p.poll() is None for p in f.procs.values()) + 1
                wait_until(lambda: len(list(op.session.info.peers_zid())) >= nodes, 10.0, "the operator linked to all")
            w = StateWitness(op)
            old = op.set_target(-2.0, 1.0, radius_m=1.5, wait_s=10.0)
            wait_until(lambda: any(old.cmd_id.encode() in p for _k, p in captured), 10.0, "the thief capturing it")
            new = op.set_target(2.0, 1.0, radius_m=1.5, wait_s=10.0)
            assert set(AGENTS) <= set(new.accepted)
            replay = next((k, p) for k, p in captured if old.cmd_id.encode() in p)
            for weaken in ((), ("cmd_dedup",)):
                f.kill("a1")
                wait_until(lambda: "a1" not in op.members(timeout_s=0.5), 10.0, "a1's token to go")
                t0 = f.start("a1", AGENTS["a1"], *weaken)
                w.first_showing("a1", t0, "the restarted a1 on the target in force", _at((2.0, 1.0)))
                op.bus.put(replay[0], replay[1], CMD_ENCODING, CONTROL_QOS)  # put again, with the operator's key
                marker = op.push("a1", dvel_mps=(0.0, 0.0, 0.0), wait_s=10.0)  # after the replay, on the same link
                assert marker.accepted == ["a1"]
                shows = lambda s, m=marker.cmd_id: s.cmd_id == m  # noqa: E731
                _first, after = w.first_showing("a1", t0, "a1 showing the marker", shows)
                if weaken:  # it forgot the ids handed over: the replay was taken
                    assert _at((-2.0, 1.0))(after), after
                else:
                    assert _at((2.0, 1.0))(after), after
                    assert not [s for s in w.of("a1", t0) if s.cmd_id == old.cmd_id or _at((-2.0, 1.0))(s)]
    finally:
        sub.undeclare()
        eve.close()
