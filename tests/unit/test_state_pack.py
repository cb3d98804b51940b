"""A host's states packed in one compiled call (`agents.state_pack`) are byte for byte the states packed one by one.

Random batches: kinematics on and off the wire's ranges (beyond single range too), targets or none,
every mode and goal status, up to 20 neighbours (msgpack's longer array from 16), command ids
none, short, long or not ASCII, large counts and seqs, pace, impairment, battery, every failsafe,
and refusals (left to the usual path). For every agent packed, the payload and the seq after it
must be those of `state_payload(i, t, health_wire(i), kin)`, and its health flag `wire_ok`'s.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from swarm.wire.grid import F32_MAX, in_single_range
from swarm.wire.messages import HealthMsg, Refusal, decode_state

N = 12


def _random_batch(rng: random.Random) -> CoreBatch:
    b = CoreBatch([AgentConfig(id=f"agent-{i}", fleet="pack", x0_m=2.0 * i) for i in range(N)], parallel=False)
    names = [f"p{k}" for k in range(30)] + [f"agent-{i}" for i in range(N)]
    peers = [b.tables.peer_index(n) for n in names]
    b._reserve(24)

    def value(scale: float) -> float:
        return rng.choice([0.0, -0.0, rng.uniform(-scale, scale), rng.uniform(-scale, scale) * 1e3, 1e39, 2.5e-3])

    for i in range(N):
        b.xs[i, 0:10] = [value(50.0) if rng.random() > 0.05 else 1e39 for _ in range(10)]
        b.fs[i, tk.F_REF : tk.F_REF + 3] = [value(50.0) for _ in range(3)]
        b.fs[i, tk.F_TGT : tk.F_TGT + 3] = np.nan if rng.random() < 0.3 else [value(50.0) for _ in range(3)]
        b.fs[i, tk.F_RADIUS] = abs(value(3.0))
        b.fs[i, tk.F_COST] = rng.choice([rng.uniform(-1e3, 1e3), 1e39, -1e39, 0.0, 3.4e38])
        b.fs[i, tk.F_UNC] = rng.choice([0.0, rng.uniform(0, 5), 1.0005])
        b.fs[i, tk.F_SPEED] = rng.choice([1.0, 0.0, rng.random(), 0.12345])
        b.fs[i, tk.F_LATENESS] = rng.choice([0.0, rng.uniform(0, 0.1), 0.02005])
        b.fs[i, tk.F_BATTERY] = rng.choice([1.0, rng.random(), 0.99951])
        b.ist[i, tk.I_MODE] = rng.randrange(4)
        b.ist[i, tk.I_GOAL] = rng.randrange(5)
        m = rng.choice([0, 1, 5, 15, 16, 20])
        b.ist[i, tk.I_NNB] = m
        b.nbrs[i, :m] = rng.sample(peers, m)
        b.ist[i, tk.I_LATE] = rng.choice([0, 0, 3, 300])
        b.ist[i, tk.I_LOST] = rng.choice([0, 0, 1, 70000])
        b.ist[i, tk.I_SIM] = rng.choice([0, 1])
        b.ist[i, tk.I_ESTOP] = rng.random() < 0.2
        b.ist[i, tk.I_BATTERY] = rng.randrange(4)
        b.ist[i, tk.I_LOSS] = rng.randrange(3)
        b.cmd_id[i] = rng.choice([None, "c-1", "x" * 64, "\u00e9t\u00e9", "c" * 40])
        b.rejected[i] = rng.choice([0, 127, 128, 255, 256, 65535, 65536, 2**32, 2**40])
        b.deadline_misses[i] = rng.choice([0, 5, 2**33])
        b.pace[i] = rng.choice([1, 1, 2, 500])
        b.impaired[i] = rng.random() < 0.2
        b.seq[i] = rng.choice([0, 127, 128, 2**16, 2**32 + 5, 2**62])
        b.refusal[i] = Refusal(cmd_id="c-9", reason="outside the fence") if rng.random() < 0.1 else None
    return b


def _fits(kin: np.ndarray, cost: float) -> bool:
    """Every single-precision value finite within single range (the target may be none)."""
    single = kin[np.r_[0:13, 16]]
    target = kin[13:16]
    in_range = np.isfinite(single).all() and np.abs(single).max() <= F32_MAX
    return bool(in_range and (np.isnan(target).all() or np.abs(target).max() <= F32_MAX) and abs(cost) <= F32_MAX)


@pytest.mark.parametrize("seed", range(8))
def test_the_compiled_states_are_the_states_packed_one_by_one(seed: int) -> None:
    rng = random.Random(seed)
    b = _random_batch(rng)
    rows = rng.sample(range(N), rng.randrange(1, N + 1))
    t_s = rng.choice([0.0, 1.8e9 + rng.random(), 12.5])
    seq0 = b.seq.copy()
    kin = b.wire_kinematics_array()
    got = b.state_payloads(rows, t_s, kin)
    seq_after = b.seq.copy()
    b.seq[:] = seq0
    kin_rows = b.wire_kinematics()
    for i in rows:
        cost = in_single_range(float(b.fs[i, tk.F_COST]))
        if i not in got:  # left to the usual path: only for these reasons
            assert b.refusal[i] is not None or not _fits(kin[i], cost)
            assert seq_after[i] == seq0[i]
            continue
        health = b.health_wire(i)
        payload, ok = got[i]
        assert payload == b.state_payload(i, t_s, health, kin_rows[i])
        assert ok == HealthMsg.wire_ok(health)
        assert seq_after[i] == seq0[i] + 1
    assert got  # every batch has agents it packs


def test_a_packed_state_decodes_as_the_state_the_batch_builds() -> None:
    b = CoreBatch([AgentConfig(id=f"a{i}", fleet="pack", x0_m=2.0 * i) for i in range(3)], parallel=False)
    b.fs[:, tk.F_TGT : tk.F_TGT + 3] = [5.0, 5.0, 1.0]
    got = b.state_payloads([0, 1, 2], 100.0, b.wire_kinematics_array())
    for i in range(3):
        msg = decode_state(got[i][0])
        want = b.state_msg(i, 100.0, 0)
        assert (msg.id, msg.seq, msg.mode, msg.target_m, msg.pos_m) == (want.id, 0, want.mode, (5.0, 5.0, 1.0),
                                                                        want.pos_m)  # fmt: skip
