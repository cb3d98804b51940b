"""Lockstep's batched rounds against the reference: every state encoded, decoded and taken one by one.

`run_lockstep` gives each round of publications to every receiver in one compiled call
(`agents.inbox`); `through_wire=True` takes the path of a state from the wire instead (msgpack,
validation, `CoreBatch.accept_state` per receiver). Both must fly the same flight bit for bit: the
same positions at every state, the same metrics, the same last states; on a plain network, under
delay, jitter, loss, a radio range and a partition, with obstacles and pushes; and at any number of
threads. The rows a round is made of are what a receiver decodes from the wire.
"""

from __future__ import annotations

import math
import struct

import numba
import numpy as np
import pytest

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.inbox import NR, R_GR, R_GX, R_GY, R_LANDED, R_LAT, R_PX, R_T, R_VX, publication_rows
from agents.lockstep import run_lockstep
from swarm.scenario import load_scenario
from swarm.scenario.spec import NetworkSpec, PartitionEvent, shipped_scenario
from swarm.wire import keys
from swarm.wire.messages import encode, parse_state


def _short(name: str, seconds: float, **update: object):
    scn = load_scenario(shipped_scenario(name))
    return scn.model_copy(update={"duration_s": seconds, **update})


def _flights(scn) -> tuple:
    ref = run_lockstep(scn, through_wire=True)
    got = run_lockstep(scn)
    return ref, got


def _same(ref, got) -> None:
    for a in ref.runlog.agents:
        assert got.runlog.t[a] == ref.runlog.t[a], a
        assert got.runlog.pos[a] == ref.runlog.pos[a], a  # bit for bit
        assert got.runlog.ref[a] == ref.runlog.ref[a], a
        assert got.runlog.last[a] == ref.runlog.last[a], a
    drop = {"plan_time_us"}  # timings
    assert {k: v for k, v in got.metrics.items() if k not in drop} == {
        k: v for k, v in ref.metrics.items() if k not in drop
    }


@pytest.mark.parametrize("name", ["paper-4.3", "paper-4.4", "random-goals", "swap-circle"])
def test_a_batched_round_flies_as_states_taken_one_by_one(name: str) -> None:
    ref, got = _flights(_short(name, 12.0))
    _same(ref, got)
    assert all(ref.runlog.t[a] for a in ref.runlog.agents)
    assert len(ref.runlog.agents) == 1 or ref.metrics["min_separation_m"] is not None


def test_the_same_under_delay_jitter_loss_radio_range_and_a_partition() -> None:
    scn = _short("swap-circle", 12.0)
    ids = [a.id for a in scn.agents_at(scn.seed)]
    half = len(ids) // 2
    cut = PartitionEvent(t_s=3.0, kind="partition", groups=(tuple(ids[:half]), tuple(ids[half:])), duration_s=4.0)
    net = NetworkSpec(delay_s=0.15, jitter_s=0.1, loss=0.3, radio_range_m=6.0, events=(cut,))
    ref, got = _flights(scn.model_copy(update={"net": net}))
    _same(ref, got)


def test_lockstep_gives_the_same_bytes_at_any_thread_count() -> None:
    scn = _short("swap-circle", 8.0)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run_lockstep(scn)
        numba.set_num_threads(max(2, before))
        many = run_lockstep(scn)
    finally:
        numba.set_num_threads(before)
    _same(one, many)


def test_a_round_holds_what_a_receiver_decodes_and_marks_what_it_refuses() -> None:
    rng = np.random.default_rng(7)
    n = 40
    b = CoreBatch([AgentConfig(id=f"a{i}", x0_m=float(i)) for i in range(n)])
    b.xs[:, 0:6] = rng.uniform(-50.0, 50.0, (n, 6))
    b.xs[:, 6:10] = rng.uniform(-1.0, 1.0, (n, 4))
    b.fs[:, tk.F_REF : tk.F_REF + 3] = rng.uniform(-50.0, 50.0, (n, 3))
    b.fs[::3, tk.F_TGT : tk.F_TGT + 3] = rng.uniform(-20.0, 20.0, (len(range(0, n, 3)), 3))
    b.fs[:, tk.F_RADIUS] = rng.uniform(0.0, 4.0, n)
    b.fs[::5, tk.F_LATENESS] = rng.uniform(0.0, 0.3, len(range(0, n, 5)))
    b.ist[::4, tk.I_MODE] = tk.M_LANDED
    b.xs[1, 0] = 2e4  # beyond the wire's coordinates
    b.xs[2, 4] = 150.0  # beyond its speeds
    b.fs[3, tk.F_REF] = math.nan
    b.fs[6, tk.F_TGT] = 1e5
    rows, ok = publication_rows(b.fs, b.xs, b.ist, 1234.5)
    assert rows.shape == (n, NR)
    for j in range(n):
        msg = b.state_msg(j, 1234.5, j)
        key = keys.state_key(b.cfgs[j].fleet, msg.id, (0, 0))
        try:
            dec = parse_state(key, encode(msg), b.cfgs[j].fleet)
        except ValueError:
            assert not ok[j], j
            continue
        assert ok[j], j
        assert list(rows[j, R_PX : R_PX + 3]) == list(dec.pos_m)
        assert list(rows[j, R_VX : R_VX + 3]) == list(dec.vel_mps)
        assert rows[j, R_T] == dec.t_s
        goal = [rows[j, R_GX], rows[j, R_GY], rows[j, R_GR]]
        if dec.target_m is None:
            assert all(math.isnan(g) for g in goal)
        else:
            assert goal == [dec.target_m[0], dec.target_m[1], dec.radius_m]
        assert (rows[j, R_LANDED] == 1.0) == (dec.mode == "landed")
        assert rows[j, R_LAT] == dec.health.lateness_ms
    assert not ok[[1, 2, 3, 6]].any()


def test_states_deferred_to_the_tick_leave_the_tables_as_taken_one_by_one() -> None:
    """A host's batch takes what its agents heard at the tick (`take_deferred`): the same tables,
    refusals and restart memory as `accept_state` per state, also past the tables' first capacity."""
    from tests.factories import state_msg

    rng = np.random.default_rng(11)
    cfgs = [AgentConfig(id=f"a{i}", x0_m=float(i)) for i in range(3)]
    one, deferred = CoreBatch(cfgs, capacity=2), CoreBatch(cfgs, capacity=2)
    heard = []
    for k in range(300):
        sender = f"p{rng.integers(0, 9)}"
        seq = int(rng.integers(0, 40)) if k % 50 else 2**62  # out of order, repeats, one far ahead
        msg = state_msg(sender, float(rng.uniform(-5, 5)), seq=seq, t_s=0.05 * seq)
        for i in rng.choice(3, size=int(rng.integers(1, 4)), replace=False):
            heard.append((int(i), msg, 0.01 * k, float(rng.uniform(0.0, 0.2))))
    for i, msg, now, transit in heard:
        one.accept_state(i, msg, now, transit)
        deferred.defer_state(i, msg, now, transit)
    deferred.take_deferred()
    a, b = one.tables, deferred.tables
    assert np.array_equal(a.count, b.count)
    for i in range(3):
        ids_a = [a.names[k] for k in a.peer[i, : a.count[i]]]
        ids_b = [b.names[k] for k in b.peer[i, : b.count[i]]]
        assert ids_a == ids_b
        assert np.array_equal(a.tf[i, : a.count[i]], b.tf[i, : b.count[i]], equal_nan=True)
        assert np.array_equal(a.seq[i, : a.count[i]], b.seq[i, : b.count[i]])
        assert one.memory[i].last_heard_sent_s == deferred.memory[i].last_heard_sent_s
    assert one.rejected == deferred.rejected and sum(one.rejected) > 0


def test_kinematics_rounded_all_at_once_are_the_grid_values_bit_for_bit() -> None:
    """`wire_kinematics` rounds every agent's kinematics in one array operation: each value must be the
    double `on_state_grid` gives, bit for bit (a state's bytes carry the sign of zero), at the grid's
    halves, at tiny negatives, beyond the grid, beyond single precision, at infinities and NaN."""
    from swarm.wire.grid import STATE_GRID, on_state_grid

    cfgs = [AgentConfig(id=f"a{i}", x0_m=float(i)) for i in range(8)]
    b = CoreBatch(cfgs)
    r = np.random.default_rng(5)
    odd = [0.0, -0.0, -1e-9, 1e-9, 0.5 / 1024, -0.5 / 1024, 1.5 / 1024, -2.5 / 1024, 16383.99, 16384.0, -16384.0,
           2.0**24, 1e39, -1e39, 3e38, math.inf, -math.inf, math.nan, 0.5 / 4096, -1.5 / 4096]  # fmt: skip
    cols = list(range(10)) + [tk.F_REF + k for k in range(3)] + [tk.F_TGT + k for k in range(3)] + [tk.F_RADIUS]
    units = [STATE_GRID[f] for f in ["pos_m"] * 3 + ["vel_mps"] * 3 + ["quat_wxyz"] * 4 + ["ref_m"] * 3]
    units += [STATE_GRID["target_m"]] * 3 + [STATE_GRID["radius_m"]]
    for trial in range(30):
        vals = r.choice(odd + list(r.uniform(-20, 20, 20)), (8, 17))
        for j, c in enumerate(cols):
            (b.xs if j < 10 else b.fs)[:, c] = vals[:, j]
        for i, row in enumerate(b.wire_kinematics()):
            for j, got in enumerate(row):
                want = on_state_grid(float(vals[i, j]), units[j])
                assert struct.pack("<d", got) == struct.pack("<d", want) or (math.isnan(got) and math.isnan(want)), (
                    trial, i, j, vals[i, j], got, want)  # fmt: skip


def test_a_state_packed_from_the_arrays_is_byte_for_byte_the_encoded_state() -> None:
    """A host packs its agents' states from the batch's arrays (`state_payload`, `health_wire`), without a
    model per state: the same bytes as `encode(state(...))`, the same health fields and the same `ok`,
    over random arrays that reach every optional field (failsafes, battery, pace, a vehicle of its own,
    a refusal, a command id, neighbours, no target)."""
    from sim.ready import VehicleHealth
    from swarm.wire.messages import HealthMsg, Refusal

    n = 40
    cfgs = [AgentConfig(id=f"a{i}", x0_m=float(i)) for i in range(n)]
    a, b = CoreBatch(cfgs), CoreBatch(cfgs)
    for k in range(6):
        a.tables.peer_index(f"p{k}")
        b.tables.peer_index(f"p{k}")
    seen_ok = set()
    for trial in range(25):
        for batch in (a, b):
            r = np.random.default_rng(trial)
            batch.xs[:] = r.uniform(-50, 50, batch.xs.shape)
            batch.fs[:] = r.uniform(0, 2, batch.fs.shape)
            batch.fs[:, tk.F_TGT][r.random(n) < 0.3] = math.nan
            batch.fs[:, tk.F_BATTERY] = r.choice([1.0, 0.42, 0.999], n)
            batch.fs[:, tk.F_LATENESS] = r.choice([0.0, 0.005, 0.05], n)
            batch.fs[:, tk.F_SPEED] = r.choice([1.0, 0.5], n)
            for col, hi in ((tk.I_MODE, 4), (tk.I_GOAL, 3), (tk.I_ESTOP, 2), (tk.I_LOSS, 3), (tk.I_BATTERY, 4),
                            (tk.I_SIM, 2), (tk.I_LATE, 2), (tk.I_LOST, 2), (tk.I_NNB, 4)):  # fmt: skip
                batch.ist[:, col] = r.integers(0, hi, n)
            batch.nbrs[:, :4] = r.integers(0, 6, (n, 4))
            batch.pace = [int(p) for p in r.choice([1, 1, 3], n)]
            batch.impaired = [bool(x) for x in r.random(n) < 0.2]
            batch.cmd_id = [None if x < 0.5 else f"c{trial}" for x in r.random(n)]
            batch.refusal = [None if x < 0.7 else Refusal(cmd_id="r1", reason="outside the fence") for x in r.random(n)]
            batch.vehicle_health = [
                None if x < 0.5 else VehicleHealth(bool(x < 0.8), float(x), None if x > 0.9 else 0.5, True, "OFFBOARD",
                                                   None if x < 0.7 else "denied")  # fmt: skip
                for x in r.random(n)
            ]
            for i in np.flatnonzero(r.random(n) < 0.4):  # healthy ones
                batch.ist[i, [tk.I_LATE, tk.I_LOST, tk.I_ESTOP, tk.I_LOSS, tk.I_BATTERY]] = 0
                batch.fs[i, [tk.F_SPEED, tk.F_BATTERY, tk.F_LATENESS]] = (1.0, 1.0, 0.0)
                batch.impaired[i], batch.vehicle_health[i] = False, None
        kin = b.wire_kinematics() if trial % 2 else None  # a host's rounding of all rows at once, or none
        for i in range(n):
            health = b.health_wire(i)
            model = a.health_msg(i)
            assert health == model.model_dump()
            assert HealthMsg.wire_ok(health) == model.ok
            seen_ok.add(model.ok)
            got = b.state_payload(i, 1000.0 + trial, health, None if kin is None else kin[i])
            assert got == encode(a.state(i, 1000.0 + trial)), (trial, i)
    assert seen_ok == {True, False}
    assert np.array_equal(a.seq, b.seq)
