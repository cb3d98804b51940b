"""What a `agents.batch.CoreBatch` says of its agents: the peers they know, their modes and goals, and their states.

A mixin of `CoreBatch` (its arrays: `fs`, `xs`, `ist`, `nbrs`, its tables and its per-agent lists),
apart so that the batch's own module holds its inputs and its tick. `state_msg` builds the state
an agent publishes, now or as it was at a `snapshot` (lockstep builds each agent's last state at
the end of a run from the snapshot of its last publication).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import msgpack
import numpy as np

from agents import state_pack as sp
from agents import tick as tk
from agents.inbox import on_grid
from agents.rules import GOAL_NAMES
from sim.ready import VehicleHealth
from swarm.wire.grid import STATE_GRID, in_single_range
from swarm.wire.messages import HealthMsg, Refusal, StateMsg, pack_state, pack_state_on_grid

if TYPE_CHECKING:
    from swarm.world.neighbourhood import Tables

# The columns of `wire_kinematics`, each with its grid: position, velocity, attitude, reference, target, radius.
_G = STATE_GRID
_KIN_PER_UNIT = np.array(
    [_G["pos_m"]] * 3 + [_G["vel_mps"]] * 3 + [_G["quat_wxyz"]] * 4 + [_G["ref_m"]] * 3 + [_G["target_m"]] * 3
    + [_G["radius_m"]]
)  # fmt: skip


class BatchStates:
    """The reading half of `CoreBatch` (see the module docstring)."""

    ids: list[str]
    tables: Tables
    fs: np.ndarray
    xs: np.ndarray
    ist: np.ndarray
    nbrs: np.ndarray
    seq: np.ndarray
    cmd_id: list[str | None]
    refusal: list[Refusal | None]
    rejected: list[int]
    deadline_misses: list[int]
    impaired: list[bool]
    pace: list[int]
    vehicle_health: list[VehicleHealth | None]
    vehicle_health: list[VehicleHealth | None]  # a vehicle of its own: what it said at the last tick

    # -- reading ---------------------------------------------------------------------------------------
    def peer_ids(self, i: int) -> list[str]:
        """The peers agent i's table holds, in slot order."""
        t = self.tables
        return [t.names[k] for k in t.peer[i, : t.count[i]]]

    def neighbours(self, i: int) -> tuple[str, ...]:
        """The peers agent i planned with at its last plan."""
        names = self.tables.names
        return tuple(names[k] for k in self.nbrs[i, : self.ist[i, tk.I_NNB]])

    def mode(self, i: int) -> str:
        """Agent i's mode (messages.Mode)."""
        return tk.MODE_NAMES[self.ist[i, tk.I_MODE]]

    def goal_status(self, i: int) -> str:
        """Agent i's goal status (messages.GoalStatus)."""
        return GOAL_NAMES[self.ist[i, tk.I_GOAL]]

    def target(self, i: int) -> tuple[float, float, float] | None:
        """Agent i's own target, or None."""
        t = self.fs[i, tk.F_TGT : tk.F_TGT + 3]
        return None if math.isnan(t[0]) else (float(t[0]), float(t[1]), float(t[2]))

    def health_msg(self, i: int, at: BatchSnapshot | None = None) -> HealthMsg:
        """The health agent i publishes (``swarm.wire.messages.HealthMsg``), now or at a `snapshot`."""
        v = at or self
        fs, ist = v.fs[i], v.ist[i]
        if ist[tk.I_ESTOP] == 1:
            failsafe: str | None = "estop"
        elif ist[tk.I_BATTERY] >= tk.B_RETURN:
            failsafe = "battery"
        else:
            failsafe = "link_loss" if ist[tk.I_LOSS] != tk.L_NONE else None
        vehicle = _vehicle_fields(v.vehicle_health[i])
        charge = round(float(fs[tk.F_BATTERY]), 3)
        if ist[tk.I_SIM] == 1 and charge < 1.0:  # the simulated vehicle's, once it is no longer full
            vehicle["battery"] = charge
        return HealthMsg.model_construct(
            late=int(ist[tk.I_LATE]),
            lost=int(ist[tk.I_LOST]),
            uncertainty_m=round(float(fs[tk.F_UNC]), 3),
            speed=round(float(fs[tk.F_SPEED]), 3),
            lateness_ms=round(float(fs[tk.F_LATENESS]) * 1e3, 1),
            impaired=v.impaired[i],
            pace=v.pace[i],
            failsafe=failsafe,
            battery_low=bool(ist[tk.I_BATTERY] != tk.B_OK),
            **vehicle,
        )

    def health_wire(self, i: int) -> dict[str, object]:
        """`health_msg(i).model_dump()`, built from the arrays without a model (a host's agents, at every state)."""
        fs, ist = self.fs[i], self.ist[i]
        out: dict[str, object] = {
            "late": int(ist[tk.I_LATE]),
            "lost": int(ist[tk.I_LOST]),
            "uncertainty_m": round(float(fs[tk.F_UNC]), 3),
            "speed": round(float(fs[tk.F_SPEED]), 3),
            "lateness_ms": round(float(fs[tk.F_LATENESS]) * 1e3, 1),
            "impaired": self.impaired[i],
        }
        if self.pace[i] != 1:
            out["pace"] = self.pace[i]
        if ist[tk.I_ESTOP] == 1:
            out["failsafe"] = "estop"
        elif ist[tk.I_BATTERY] >= tk.B_RETURN:
            out["failsafe"] = "battery"
        elif ist[tk.I_LOSS] != tk.L_NONE:
            out["failsafe"] = "link_loss"
        vehicle = _vehicle_fields(self.vehicle_health[i])
        charge = round(float(fs[tk.F_BATTERY]), 3)
        if ist[tk.I_SIM] == 1 and charge < 1.0:
            vehicle["battery"] = charge
        for name in ("vehicle_link", "telemetry_age_ms", "battery", "vehicle_error"):
            if vehicle.get(name) is not None:
                out[name] = vehicle[name]
        if ist[tk.I_BATTERY] != tk.B_OK:
            out["battery_low"] = True
        return out

    def state_payloads(self, rows: Sequence[int], t_s: float, kin: np.ndarray) -> dict[int, tuple[bytes, bool]]:
        """`state_payload(i, t_s, health_wire(i), kin[i])` of the agents `rows`, in one compiled call.

        Each packed agent's (payload, whether its health is ok), by `agents.state_pack`; its seq goes
        up by one. An agent left out (a refusal to report, a vehicle of its own, a value the wire
        would refuse) is packed the usual way by its caller. `kin`: `wire_kinematics_array()` made since the last tick.
        """
        mine = [i for i in rows if self.refusal[i] is None and self.vehicle_health[i] is None]
        if not mine:
            return {}
        idx = np.array(mine, dtype=np.int64)
        fs, ist = self.fs[idx], self.ist[idx]
        unc = _rounded(fs[:, tk.F_UNC], 3)
        speed = _rounded(fs[:, tk.F_SPEED], 3)
        late_ms = _rounded(fs[:, tk.F_LATENESS] * 1e3, 1)
        charge = _rounded(fs[:, tk.F_BATTERY], 3)
        battery = np.where((ist[:, tk.I_SIM] == 1) & (charge < 1.0), charge, math.nan)
        health = np.stack([unc, speed, late_ms, battery], axis=1)
        fsafe = np.where(ist[:, tk.I_ESTOP] == 1, 1, np.where(ist[:, tk.I_BATTERY] >= tk.B_RETURN, 2,
                         np.where(ist[:, tk.I_LOSS] != tk.L_NONE, 3, 0)))  # fmt: skip
        low = ist[:, tk.I_BATTERY] != tk.B_OK
        impaired = np.array([self.impaired[i] for i in mine], dtype=bool)
        hflags = impaired * sp.H_IMPAIRED + low * sp.H_LOW + (fsafe << sp.H_FAILSAFE_SHIFT)
        counts = np.array([(self.rejected[i], self.deadline_misses[i], self.pace[i]) for i in mine], dtype=np.int64)
        cost = [in_single_range(x) for x in fs[:, tk.F_COST].tolist()]
        cmds = [_packed_cmd(self.cmd_id[i]) for i in mine]
        got = sp.pack_states(idx, self.seq, t_s, kin[idx], self.ist, cost, self.nbrs, self._packed_ids(),
                             self._packed_names(), cmds, counts, health, hflags)  # fmt: skip
        bad = (ist[:, tk.I_LATE] != 0) | (ist[:, tk.I_LOST] != 0) | impaired | low | (fsafe != 0)
        bad |= (speed < 1.0) | (late_ms > 20.0)
        return {i: (p, not b) for i, p, b in zip(mine, got, bad.tolist(), strict=True) if p is not None}

    def _packed_ids(self) -> tuple[np.ndarray, np.ndarray]:
        got = getattr(self, "_ids_packed", None)
        if got is None:
            got = self._ids_packed = sp.packed_table([msgpack.packb(a) for a in self.ids])
        return got

    def _packed_names(self) -> tuple[np.ndarray, np.ndarray]:
        """The peers' names packed, by peer index (made again when the tables interned or reused one)."""
        names = self.tables.names
        known: list[str] | None = getattr(self, "_names_known", None)
        if known is None or known != names:
            each: list[bytes] = getattr(self, "_names_each", [])
            known = known or []
            for k, name in enumerate(names):
                if k >= len(known) or known[k] != name:
                    packed = msgpack.packb(name)
                    if k < len(each):
                        each[k] = packed
                    else:
                        each.append(packed)
            self._names_each, self._names_known = each, list(names)
            self._names_packed = sp.packed_table(each)
        return self._names_packed

    def wire_kinematics_array(self) -> np.ndarray:
        """`wire_kinematics` as an array (N, 17)."""
        fs = self.fs
        x = np.concatenate((self.xs[:, 0:10], fs[:, tk.F_REF : tk.F_REF + 3], fs[:, tk.F_TGT : tk.F_TGT + 3],
                            fs[:, tk.F_RADIUS : tk.F_RADIUS + 1]), axis=1)  # fmt: skip
        with np.errstate(over="ignore", invalid="ignore"):
            return on_grid(x, _KIN_PER_UNIT) + 0.0  # + 0.0: -0.0 to 0.0, as round() gives it

    def wire_kinematics(self) -> list[list[float]]:
        """Every agent's kinematics on the wire's grids, rounded in one array operation (a host, per wake-up).

        Row i holds position, velocity, attitude, reference, target (NaN: none) and radius, each value
        `on_state_grid`'s double bit for bit; `state_payload(i, ..., kin=row)` packs it as it is.
        """
        return self.wire_kinematics_array().tolist()

    def state_payload(
        self, i: int, t_s: float, health: dict[str, object], kin: list[float] | None = None
    ) -> bytes:
        """`encode(state(i, t_s))` with `health` (`health_wire(i)`), packed from the arrays; increments `seq`.

        `kin`: row i of `wire_kinematics()` made since the last tick, if the caller has it.
        """
        seq = int(self.seq[i])
        self.seq[i] = seq + 1
        fs, ist = self.fs[i], self.ist[i]
        names = self.tables.names
        refusal = self.refusal[i]
        tail = (
            tk.MODE_NAMES[ist[tk.I_MODE]], [names[k] for k in self.nbrs[i, : ist[tk.I_NNB]].tolist()],
            float(fs[tk.F_COST]), self.cmd_id[i], self.rejected[i], self.deadline_misses[i],
            GOAL_NAMES[ist[tk.I_GOAL]], health, None if refusal is None else refusal.model_dump(),
        )  # fmt: skip
        if kin is not None:
            tgt = kin[13:16]
            return pack_state_on_grid(self.ids[i], seq, t_s, kin[0:3], kin[3:6], kin[6:10], kin[10:13],
                                      None if math.isnan(tgt[0]) else tgt, kin[16], *tail)  # fmt: skip
        x = self.xs[i].tolist()
        tgt = fs[tk.F_TGT : tk.F_TGT + 3].tolist()
        return pack_state(self.ids[i], seq, t_s, x[0:3], x[3:6], x[6:10], fs[tk.F_REF : tk.F_REF + 3].tolist(),
                          None if math.isnan(tgt[0]) else tgt, float(fs[tk.F_RADIUS]), *tail)  # fmt: skip

    def state(self, i: int, t_s: float) -> StateMsg:
        """Agent i's state to publish now (`t_s`: the sender's clock); increments its `seq`.

        Not validated: a vehicle pushed out of the wire's ranges must not crash its agent; receivers
        refuse such a state and count it.
        """
        seq = int(self.seq[i])
        self.seq[i] = seq + 1
        return self.state_msg(i, t_s, seq)

    def snapshot(self) -> BatchSnapshot:
        """What the agents' states are built from, as it is now (`state_msg(..., at=)` builds them later)."""
        arrays = (self.fs.copy(), self.xs.copy(), self.ist.copy(), self.nbrs.copy())
        lists = (self.cmd_id, self.rejected, self.deadline_misses, self.impaired, self.pace, self.vehicle_health)
        return BatchSnapshot(*arrays, *(list(x) for x in lists))

    def state_msg(self, i: int, t_s: float, seq: int, at: BatchSnapshot | None = None) -> StateMsg:
        """Agent i's state with `seq` (nothing counted), as it is now or as it was at a `snapshot`."""
        v = at or self
        fs, x, ist = v.fs[i], v.xs[i], v.ist[i]
        tgt = fs[tk.F_TGT : tk.F_TGT + 3]
        names = self.tables.names
        return StateMsg.model_construct(
            v=1,
            id=self.ids[i],
            seq=seq,
            t_s=t_s,
            pos_m=tuple(x[0:3].tolist()),
            vel_mps=tuple(x[3:6].tolist()),
            quat_wxyz=tuple(x[6:10].tolist()),
            ref_m=tuple(fs[tk.F_REF : tk.F_REF + 3].tolist()),
            target_m=None if math.isnan(tgt[0]) else (float(tgt[0]), float(tgt[1]), float(tgt[2])),
            radius_m=float(fs[tk.F_RADIUS]),
            mode=tk.MODE_NAMES[ist[tk.I_MODE]],
            neighbours=tuple(names[k] for k in v.nbrs[i, : ist[tk.I_NNB]]),
            cost=float(fs[tk.F_COST]),
            cmd_id=v.cmd_id[i],
            rejected=v.rejected[i],
            deadline_misses=v.deadline_misses[i],
            goal_status=GOAL_NAMES[ist[tk.I_GOAL]],
            health=self.health_msg(i, at),
            refusal=self.refusal[i],
        )


class BatchSnapshot(NamedTuple):
    """A batch's arrays and counters at one instant, from which its agents' states can be built later."""

    fs: np.ndarray
    xs: np.ndarray
    ist: np.ndarray
    nbrs: np.ndarray
    cmd_id: list[str | None]
    rejected: list[int]
    deadline_misses: list[int]
    impaired: list[bool]
    pace: list[int]
    vehicle_health: list[VehicleHealth | None]


def _rounded(a: np.ndarray, ndigits: int) -> np.ndarray:
    """Python's `round(x, ndigits)` of each of `a` (correctly rounded, as a one-agent state is), each value once.

    Most of a host's agents share their speed factor, lateness and charge: rounding each distinct
    value once took a host's 1,000 rounds per wake-up to a few dozen.
    """
    u, inv = np.unique(a, return_inverse=True)  # 0.0 and -0.0 are one value there, and every NaN
    r = np.array([round(x, ndigits) for x in u.tolist()], dtype=np.float64)[inv.reshape(-1)]
    return np.where(np.isnan(a), a, np.copysign(r, a))  # round keeps x's sign, and a NaN as it is


@functools.lru_cache(maxsize=4096)
def _packed_cmd(cmd_id: str | None) -> bytes:
    return msgpack.packb(cmd_id)


def _vehicle_fields(h: VehicleHealth | None) -> dict[str, object]:
    """The health's vehicle fields of a vehicle of its own (none for the simulated one: off the wire)."""
    if h is None:
        return {}
    age_ms = h.telemetry_age_s * 1e3
    return {
        "vehicle_link": "ok" if h.link_ok else "lost",
        "telemetry_age_ms": round(min(age_ms, 3.6e6), 1) if math.isfinite(age_ms) else 3.6e6,
        "battery": None if h.battery is None else round(min(max(h.battery, 0.0), 1.0), 3),
        "vehicle_error": None if h.error is None else h.error[:120],
    }
