"""What an agent knows of the others: the latest state of each peer, in preallocated arrays.

Zenoh callbacks (or the lockstep bus) store decoded states here; the planner reads positions as
one (q, 2) array per plan. Freshness (``stale_s``) is judged on the *receiver's* clock (time of
receipt). The age of the information itself adds the transit time the receiver measured at receipt
(``transit_s``: its wall clock minus the sender's ``t_s``, bounded; docs/network.md), so a state that
spent 0.3 s on the way is 0.3 s old when it lands.

The table has its own lock, held for a few microseconds by each update, removal and read: Zenoh's
callback thread stores a state while the agent's loop steps the vehicle and plans, and neither
waits for the other's work, only for the other's access to the table.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

from swarm.wire.messages import StateMsg


class PeerView(NamedTuple):
    """The fresh peers within a range, as ``NeighbourTable.within_goals`` read them (q rows each)."""

    ids: list[str]
    pos_m: np.ndarray  # (q, 2) last known positions
    vel_mps: np.ndarray  # (q, 2) last known velocities
    age_s: np.ndarray  # (q,) age of each state: receiver time since it arrived, plus its transit time
    goal_m: np.ndarray  # (q, 3) target x, y and radius; NaN rows: no target
    landed: np.ndarray  # (q,) bool, mode "landed"
    z_m: np.ndarray | None = None  # (q,) last known altitudes (None from callers that build a view themselves)


class NeighbourTable:
    """Latest state per peer id: position, velocity, receipt time and seq, in arrays of `capacity`."""

    def __init__(self, capacity: int = 64) -> None:
        """Room for `capacity` peers at first; the arrays double when a peer more comes."""
        self._slot: dict[str, int] = {}
        self._ids: list[str] = []
        self.pos_m = np.zeros((capacity, 3))  # (cap, 3) float64, world
        self.vel_mps = np.zeros((capacity, 3))  # (cap, 3) float64, world
        self.rx_s = np.zeros(capacity)  # (cap,) receiver clock at receipt
        self.sent_s = np.zeros(capacity)  # (cap,) sender clock t_s
        self.seen_s = np.zeros(capacity)  # (cap,) receiver clock of the instant the state describes (rx - transit)
        self.seq = np.zeros(capacity, dtype=np.int64)  # (cap,)
        self.goal_m = np.full((capacity, 3), np.nan)  # (cap, 3) the peer's target x, y and radius; NaN: none
        self.landed = np.zeros(capacity, dtype=bool)  # (cap,) the peer's mode is "landed"
        self.left = np.zeros(capacity, dtype=bool)  # (cap,) fell silent out of hearing (``around``), until heard
        self._gone: dict[str, float] = {}  # departed peer id -> until when its late states are refused
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, agent_id: str) -> bool:
        return agent_id in self._slot

    @property
    def ids(self) -> list[str]:
        """The peers held, in slot order."""
        return list(self._ids)

    def update(self, msg: StateMsg, now_s: float, transit_s: float = 0.0, lag_s: float = 0.0) -> bool:
        """Store `msg` as the peer's latest state; False if it is older than what the table holds.

        A restarted peer starts its `seq` again from 0, so an older seq is accepted when the
        sender's clock moved forward. `transit_s` (>= 0) is how long the state was on its way;
        `lag_s` (>= 0) how far behind its own loop says it runs: both add to the state's age.
        """
        with self._lock:
            return self._update(msg, now_s, transit_s, lag_s)

    def _update(self, msg: StateMsg, now_s: float, transit_s: float = 0.0, lag_s: float = 0.0) -> bool:
        if self._gone:
            until = self._gone.get(msg.id)
            if until is not None:
                if now_s < until:
                    return False
                del self._gone[msg.id]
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
        self.seen_s[i] = now_s - max(0.0, transit_s) - max(0.0, lag_s)
        self.seq[i] = msg.seq
        tgt = msg.target_m
        if tgt is None:
            self.goal_m[i] = np.nan
        else:
            self.goal_m[i, 0], self.goal_m[i, 1], self.goal_m[i, 2] = tgt[0], tgt[1], msg.radius_m
        self.landed[i] = msg.mode == "landed"
        self.left[i] = False
        return True

    def remove(self, agent_id: str, now_s: float = 0.0, hold_s: float = 0.0) -> None:
        """Forget a peer at once (it left: liveliness DELETE). Swaps the last slot into its place.

        With `hold_s`, states of that peer that come after its removal are refused until now_s + hold_s
        (or `readmit`): a state still in a callback when the DELETE was applied must not bring the
        departed peer back into the view. The hold is bounded, so that a peer that did come back, and
        whose join was missed, is heard again after it.
        """
        with self._lock:
            self._remove(agent_id)
            if hold_s > 0.0:
                for gone in [g for g, until in self._gone.items() if until <= now_s]:
                    del self._gone[gone]
                self._gone[agent_id] = now_s + hold_s

    def readmit(self, agent_id: str) -> None:
        """The peer joined (again): its states are taken at once."""
        with self._lock:
            self._gone.pop(agent_id, None)

    def _remove(self, agent_id: str) -> None:
        i = self._slot.pop(agent_id, None)
        if i is None:
            return
        last = len(self._ids) - 1
        if i != last:
            moved = self._ids[last]
            self._ids[i] = moved
            self._slot[moved] = i
            for arr in (
                self.pos_m,
                self.vel_mps,
                self.rx_s,
                self.sent_s,
                self.seen_s,
                self.seq,
                self.goal_m,
                self.landed,
                self.left,
            ):
                arr[i] = arr[last]
        self._ids.pop()

    def within(
        self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float
    ) -> tuple[list[str], np.ndarray]:
        """Ids and (q, 2) positions of fresh peers within `range_m` of (x, y): the paper's Xi_i (eq. 2)."""
        with self._lock:
            idx = self._within(x_m, y_m, range_m, now_s, stale_s)
            return [self._ids[i] for i in idx], self.pos_m[idx, :2]  # fancy indexing: a copy

    def within_goals(self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float) -> PeerView:
        """As ``within``, plus each peer's velocity, age, goal and landed flag, from the same read of the table."""
        with self._lock:
            return self._view(self._within(x_m, y_m, range_m, now_s, stale_s), now_s)

    def around(
        self,
        x_m: float,
        y_m: float,
        range_m: float,
        now_s: float,
        keep_s: float,
        reach_mps: float,
        stale_s: float = float("inf"),
        hear_m: float = float("inf"),
        lost_s: float = 0.0,
    ) -> PeerView:
        """Every peer that could be within `range_m` of (x, y) now (late peers are kept, docs/network.md).

        That is: heard within `keep_s`, and its last position within range_m + reach_mps x its age;
        except a peer that *left hearing*: silent for longer than `stale_s`, and whose last state,
        followed along its velocity for `stale_s`, lies farther than `hear_m` from (x, y). Within
        `hear_m` every peer is heard while the network works, so that silence is explained by distance,
        not by a failure; a peer that falls silent nearer is kept, with the uncertainty of its age.
        That judgement is kept until the peer is heard again. A peer silent for longer than `keep_s`
        is still kept while it is *lost*: last heard within `range_m`, not landed, and silent for at
        most `lost_s`.
        """
        with self._lock:
            n = len(self._ids)
            if n == 0:
                return self._view(np.empty(0, dtype=np.intp), now_s)
            p = self.pos_m[:n]
            age = now_s - self.seen_s[:n]
            reach = range_m + reach_mps * np.maximum(age, 0.0)
            d2 = (p[:, 0] - x_m) ** 2 + (p[:, 1] - y_m) ** 2
            silent = now_s - self.rx_s[:n]
            keep = (d2 <= reach * reach) & (silent <= keep_s)
            if lost_s > keep_s:
                keep |= (silent > keep_s) & (silent <= lost_s) & (d2 <= range_m * range_m) & ~self.landed[:n]
            if hear_m < float("inf"):
                # judged from where this agent is when the peer's silence passes stale_s, and kept until
                # the peer is heard again: a peer that left is not a ghost when this agent later flies
                # to where it was
                v = self.vel_mps[:n]
                ex, ey = p[:, 0] + v[:, 0] * stale_s - x_m, p[:, 1] + v[:, 1] * stale_s - y_m
                self.left[:n] |= (silent > stale_s) & (ex * ex + ey * ey > hear_m * hear_m)
                keep &= ~self.left[:n]
            return self._view(np.flatnonzero(keep), now_s)

    def silent_near(
        self, agent_id: str, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float, lost_s: float
    ) -> bool:
        """Whether `agent_id` fell silent near (x, y): for more than `stale_s`, at most `lost_s`.

        Last heard flying (not landed) within `range_m`, and not out of hearing (``around``).
        """
        with self._lock:
            i = self._slot.get(agent_id)
            if i is None:
                return False
            d2 = (self.pos_m[i, 0] - x_m) ** 2 + (self.pos_m[i, 1] - y_m) ** 2
            silent = now_s - self.rx_s[i]
            return bool(
                d2 <= range_m * range_m and stale_s < silent <= lost_s and not self.landed[i] and not self.left[i]
            )

    def lost_near(self, x_m: float, y_m: float, range_m: float, now_s: float, keep_s: float) -> int:
        """How many held peers were last heard within `range_m` of (x, y), longer than `keep_s` ago."""
        with self._lock:
            n = len(self._ids)
            p = self.pos_m[:n]
            d2 = (p[:, 0] - x_m) ** 2 + (p[:, 1] - y_m) ** 2
            return int(((d2 <= range_m * range_m) & (now_s - self.rx_s[:n] > keep_s)).sum())

    def _view(self, idx: np.ndarray, now_s: float) -> PeerView:
        return PeerView(
            [self._ids[i] for i in idx],
            self.pos_m[idx, :2],
            self.vel_mps[idx, :2],
            np.maximum(now_s - self.seen_s[idx], 0.0),
            self.goal_m[idx],
            self.landed[idx],
            self.pos_m[idx, 2],
        )

    def any_within(self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float) -> bool:
        """Whether a fresh peer is strictly closer than `range_m` to (x, y)."""
        with self._lock:
            return len(self._within(x_m, y_m, range_m, now_s, stale_s, strict=True)) > 0

    def airborne_within(
        self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float, min_z_m: float
    ) -> str | None:
        """A fresh peer in the air (at least `min_z_m` up, not landed) strictly within `range_m` of (x, y)."""
        with self._lock:
            idx = self._within(x_m, y_m, range_m, now_s, stale_s, strict=True)
            up = [i for i in idx if self.pos_m[i, 2] >= min_z_m and not self.landed[i]]
            return self._ids[up[0]] if up else None

    def _within(
        self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float, strict: bool = False
    ) -> np.ndarray:
        n = len(self._ids)
        if n == 0:
            return np.empty(0, dtype=np.intp)
        p = self.pos_m[:n]
        d2 = (p[:, 0] - x_m) ** 2 + (p[:, 1] - y_m) ** 2
        near = d2 < range_m * range_m if strict else d2 <= range_m * range_m
        return np.flatnonzero(near & (now_s - self.rx_s[:n] <= stale_s))

    def _grow(self) -> None:
        for name in ("pos_m", "vel_mps", "rx_s", "sent_s", "seen_s", "seq", "goal_m", "landed", "left"):
            arr = getattr(self, name)
            setattr(self, name, np.concatenate([arr, np.zeros_like(arr)]))
