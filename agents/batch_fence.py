"""What the geofence does to a batch's agents (docs/contract.md, "Fence"): a mixin of `agents.batch.CoreBatch`.

The fence itself is `swarm.world.fence.Fence`, shared by the batch's agents as the obstacles are; the
compiled plan keeps every step inside it (`agents.tick.plan_agent`). Here is what happens in Python,
once per command or fence: a target or takeoff altitude outside the fence is refused (the state says
which command and why, `StateMsg.refusal`), a push is shortened so that it ends inside, and a new
fence drops each target it leaves outside and brings the altitude in force within its floor and ceiling.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from agents import tick as tk
from swarm.wire import keys
from swarm.wire.messages import PushCmd, Refusal, TakeoffCmd, TargetCmd, decode_fence
from swarm.world.fence import Fence

if TYPE_CHECKING:
    import numpy as np

    from sim.quadrotor import Quadrotor

log = logging.getLogger("swarm.agent")


class BatchFence:
    """The fence of a batch and the refusals it causes; `CoreBatch` holds the arrays it reads."""

    fence: Fence
    refusal: list[Refusal | None]
    fs: np.ndarray
    ist: np.ndarray
    ids: list[str]
    cmd_id: list[str | None]
    vehicles: list[Quadrotor]
    cfgs: list

    def refuses(self, i: int, cmd: object) -> str | None:
        """Why agent i refuses `cmd` under the fence in force, or None (every command but these passes)."""
        if isinstance(cmd, TargetCmd):
            return self.fence.refuses(cmd.x_m, cmd.y_m, cmd.z_m)
        if isinstance(cmd, TakeoffCmd) and self.fence.msg is not None:
            lo, hi = self.fence.rows[0]
            if not lo <= cmd.z_m <= hi:
                return f"altitude {cmd.z_m:g} m is outside the fence's {lo:g} to {hi:g} m"
        return None

    def refuse(self, i: int, cmd_id: str, reason: str) -> None:
        """Agent i refused `cmd_id`: its states say so until another command is refused."""
        self.refusal[i] = Refusal(cmd_id=cmd_id, reason=reason)
        log.info("%s: refused %s: %s", self.ids[i], cmd_id, reason)

    def push_inside(self, i: int, cmd: PushCmd) -> PushCmd:
        """The push, its horizontal displacement shortened so that it ends inside the fence's margin."""
        if self.fence.msg is None or cmd.dpos_m is None:
            return cmd
        pos = self.vehicles[i].pos_w
        dx, dy = self.fence.clip_push(float(pos[0]), float(pos[1]), cmd.dpos_m[0], cmd.dpos_m[1])
        return cmd.model_copy(update={"dpos_m": (dx, dy, cmd.dpos_m[2])})

    def handle_fence(self, key: str, payload: bytes | None, now_s: float, agents: Sequence[int] = ()) -> None:
        """A fence put (payload) or delete (None: no fence), for the whole batch; a bad one is refused by `agents`."""
        try:
            if not keys.is_fence_key(key) or key != keys.fence_key(self.cfgs[0].fleet):
                raise ValueError(f"not this fleet's fence key: {key!r}")
            msg = None if payload is None else decode_fence(payload)
        except ValueError as exc:
            for i in agents or range(len(self.ids)):
                self.reject(i, now_s, key, str(exc))  # type: ignore[attr-defined]
            return
        self.fence.set(msg)
        self.fs[:, tk.F_LAST_PLAN] = -math.inf
        if msg is None:
            return
        lo, hi = self.fence.rows[0]
        for i in range(len(self.ids)):
            fs = self.fs[i]
            fs[tk.F_ALT] = min(max(fs[tk.F_ALT], lo), hi)
            if math.isnan(fs[tk.F_TGT]):
                continue
            why = self.fence.refuses(float(fs[tk.F_TGT]), float(fs[tk.F_TGT + 1]))
            if why is not None:  # the new fence leaves the target outside: hold (inside) instead
                fs[tk.F_TGT : tk.F_TGT + 3] = math.nan
                pos = self.vehicles[i].pos_w
                fs[tk.F_HOVER], fs[tk.F_HOVER + 1] = float(pos[0]), float(pos[1])
                self.refuse(i, self.cmd_id[i] or "fence", f"{why} (the fence changed)")
