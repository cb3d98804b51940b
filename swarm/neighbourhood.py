"""What an agent knows of the others: the latest state of each peer, in preallocated arrays.

Zenoh callbacks (or the lockstep bus) store decoded states here; the planner reads positions as
one (q, 2) array per plan. Staleness is judged on the *receiver's* clock (time of receipt), never
on the sender's ``t_s``, because clocks of different hosts are not synchronised.
"""

from __future__ import annotations

import numpy as np

from swarm.messages import StateMsg


class NeighbourTable:
    """Latest state per peer id: position, velocity, receipt time and seq, in arrays of `capacity`."""

    def __init__(self, capacity: int = 64) -> None:
        self._slot: dict[str, int] = {}
        self._ids: list[str] = []
        self.pos_m = np.zeros((capacity, 3))  # (cap, 3) float64, world
        self.vel_mps = np.zeros((capacity, 3))  # (cap, 3) float64, world
        self.rx_s = np.zeros(capacity)  # (cap,) receiver clock at receipt
        self.sent_s = np.zeros(capacity)  # (cap,) sender clock t_s
        self.seq = np.zeros(capacity, dtype=np.int64)  # (cap,)

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, agent_id: str) -> bool:
        return agent_id in self._slot

    @property
    def ids(self) -> list[str]:
        return list(self._ids)

    def update(self, msg: StateMsg, now_s: float) -> bool:
        """Store `msg` as the peer's latest state; False if it is older than what the table holds.

        A restarted peer starts its `seq` again from 0, so an older seq is accepted when the
        sender's clock moved forward.
        """
        i = self._slot.get(msg.id)
        if i is None:
            i = len(self._ids)
            if i == len(self.rx_s):
                self._grow()
            self._slot[msg.id] = i
            self._ids.append(msg.id)
        elif msg.seq <= self.seq[i] and msg.t_s <= self.sent_s[i]:
            return False
        self.pos_m[i] = msg.pos_m
        self.vel_mps[i] = msg.vel_mps
        self.rx_s[i] = now_s
        self.sent_s[i] = msg.t_s
        self.seq[i] = msg.seq
        return True

    def remove(self, agent_id: str) -> None:
        """Forget a peer at once (it left: liveliness DELETE). Swaps the last slot into its place."""
        i = self._slot.pop(agent_id, None)
        if i is None:
            return
        last = len(self._ids) - 1
        if i != last:
            moved = self._ids[last]
            self._ids[i] = moved
            self._slot[moved] = i
            for arr in (self.pos_m, self.vel_mps, self.rx_s, self.sent_s, self.seq):
                arr[i] = arr[last]
        self._ids.pop()

    def within(
        self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float
    ) -> tuple[list[str], np.ndarray]:
        """Ids and (q, 2) positions of fresh peers within `range_m` of (x, y): the paper's Xi_i (eq. 2)."""
        n = len(self._ids)
        if n == 0:
            return [], np.empty((0, 2))
        p = self.pos_m[:n, :2]
        d2 = (p[:, 0] - x_m) ** 2 + (p[:, 1] - y_m) ** 2
        mask = (d2 <= range_m * range_m) & (now_s - self.rx_s[:n] <= stale_s)
        idx = np.flatnonzero(mask)
        return [self._ids[i] for i in idx], p[idx].copy()

    def _grow(self) -> None:
        for name in ("pos_m", "vel_mps", "rx_s", "sent_s", "seq"):
            arr = getattr(self, name)
            setattr(self, name, np.concatenate([arr, np.zeros_like(arr)]))
