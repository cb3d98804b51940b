"""A batch's log of taken states folds into its agents' memories exactly as the pairs one by one would."""

from __future__ import annotations

import random
from dataclasses import dataclass

import numpy as np
import pytest

from agents.handover import MissionMemory
from agents.heard import FOLD_TAKES, SPARE_TAKES_MAX, HeardLog


@dataclass(frozen=True)
class Msg:
    id: str
    cmd_id: str | None
    seq: int


def snapshot(m: MissionMemory) -> tuple[object, ...]:
    return (
        [(a, msg.seq) for a, msg in m.last_heard.items()],  # the order heard, too
        dict(m.last_heard_sent_s),
        {a: list(d) for a, d in m.shown_ids.items()},
        set(m._showed),
        m.mission_of("p0"),
    )


def run(seed: int, receivers: int, peers: int, limit: int) -> None:
    rng = random.Random(seed)
    log = HeardLog()
    logged = [MissionMemory(limit, log) for _ in range(receivers)]
    log.memories = logged
    plain = [MissionMemory(limit) for _ in range(receivers)]
    cmd_of = {f"p{k}": None for k in range(peers)}
    seq = 0
    for step in range(120):
        for p in cmd_of:  # now and then a peer shows another command, or none
            if rng.random() < 0.08:
                cmd_of[p] = rng.choice([None, "c1", "c2", "c3", f"c{step}"])
        msgs = []
        for p in rng.sample(sorted(cmd_of), rng.randint(0, peers)):
            for _ in range(rng.choice([1, 1, 1, 2])):  # a peer heard twice in one take (a catch-up)
                seq += 1
                msgs.append(Msg(p, cmd_of[p], seq))
                if rng.random() < 0.1:
                    cmd_of[p] = rng.choice(["c1", "c2", None])
        pairs = [(r, j) for j in range(len(msgs)) for r in range(receivers) if rng.random() < 0.7]
        rng.shuffle(pairs)
        pairs.sort(key=lambda rj: rj[0])  # by receiver, each in the order heard (as a batch's take gives them)
        recv = np.array([r for r, _j in pairs], dtype=np.int64)
        which = np.array([j for _r, j in pairs], dtype=np.int64)
        sent = np.array([step + 0.01 * j for _r, j in pairs])
        log.add(msgs, recv, which, sent)
        for r, j in pairs:
            plain[r].heard(msgs[j], float(sent[pairs.index((r, j))]))  # type: ignore[arg-type]
        roll = rng.random()
        if roll < 0.05:  # a fleet command: what came before showed the old one
            cmd = rng.choice(["c1", "c2", "c3"])
            for m in (*logged, *plain):
                m.fleet_command("swarm/f/cmd/goto", b"", cmd, float(step))
        elif roll < 0.08:
            gone = rng.choice(sorted(cmd_of))
            for m in (*logged, *plain):
                m.forget(gone)
        elif roll < 0.1:
            gone = rng.choice(sorted(cmd_of))
            for m in (*logged, *plain):
                m.departed(gone, float(step) * 40.0, set())
        if rng.random() < 0.15:  # read between folds now and then
            r = rng.randrange(receivers)
            assert snapshot(logged[r]) == snapshot(plain[r])
    for a, b in zip(logged, plain, strict=True):
        assert snapshot(a) == snapshot(b)


@pytest.mark.parametrize("seed", range(12))
def test_a_fold_leaves_the_memories_as_the_pairs_one_by_one(seed: int) -> None:
    run(seed, receivers=5, peers=9, limit=1000)


@pytest.mark.parametrize("seed", range(8))
def test_a_memory_that_overflows_its_bound_during_a_fold_forgets_the_same_peers(seed: int) -> None:
    run(seed, receivers=4, peers=12, limit=5)


def test_the_log_folds_by_itself_after_its_takes() -> None:
    log = HeardLog()
    m = MissionMemory(100, log)
    log.memories = [m]
    one = np.zeros(1, dtype=np.int64)
    for k in range(FOLD_TAKES):
        log.add([Msg(f"p{k}", None, k)], one, one, np.zeros(1))
    assert not log._entries and len(m._last) == FOLD_TAKES  # read without folding: it was folded


def test_a_log_folded_in_spare_time_waits_for_the_loop_but_stays_bounded() -> None:
    log = HeardLog()
    log.spare_time = True
    m = MissionMemory(100, log)
    log.memories = [m]
    one = np.zeros(1, dtype=np.int64)
    for k in range(SPARE_TAKES_MAX - 1):
        log.add([Msg(f"p{k}", None, k)], one, one, np.zeros(1))
        assert log.fold_due() == (k + 1 >= FOLD_TAKES)
    assert len(log._entries) == SPARE_TAKES_MAX - 1 and not m._last  # nothing folded by the takes themselves
    log.add([Msg("last", None, SPARE_TAKES_MAX)], one, one, np.zeros(1))
    assert not log._entries and len(m._last) == SPARE_TAKES_MAX  # the bound: it folded by itself
    assert list(m.last_heard)[-1] == "last"


def test_a_departed_peer_is_forgotten_after_mission_keep_s_from_its_last_departure() -> None:
    from agents.handover import MISSION_KEEP_S

    m = MissionMemory(100)
    for k, p in enumerate(["a", "b", "c", "back"]):
        m.heard(Msg(p, None, k), 0.0)  # type: ignore[arg-type]
    m.departed("a", 0.0, set())
    m.departed("back", 1.0, set())
    m.departed("b", 10.0, set())
    m.departed("back", 20.0, set())  # left again: its time counts from now
    m.departed("c", MISSION_KEEP_S + 5.0, {"a"})  # "a" came back (a member): it is not forgotten
    assert set(m.last_heard) == {"a", "b", "c", "back"}
    m.departed("c", MISSION_KEEP_S + 15.0, set())
    assert set(m.last_heard) == {"a", "c", "back"}  # "b": gone for longer than MISSION_KEEP_S
    m.departed("c", MISSION_KEEP_S + 25.0, set())
    assert set(m.last_heard) == {"a", "c"}
