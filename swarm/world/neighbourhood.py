"""What agents know of the others: each receiver's latest state of each peer, in preallocated arrays.

`Tables` holds the tables of R receivers at once (the agents of a lockstep run or of a host
process): receiver r's peers in slots 0..count[r] - 1 of arrays shaped (R, K, ...), so that compiled
kernels read and update them for all receivers in one call, with no Python per state. A
`NeighbourTable` is one receiver's table, a view of one row (its own `Tables` of one when built
alone); its methods are the rules, and the kernels below are their only implementation.

Freshness (``stale_s``) is judged on the *receiver's* clock (time of receipt). The age of the
information itself adds the transit time the receiver measured at receipt (``transit_s``: its wall
clock minus the sender's ``t_s``, bounded; docs/network.md) and the lateness the sender reports of
its own loop, so a state that spent 0.3 s on the way is 0.3 s old when it lands. A peer removed
(it left) is held out for a while: its late states are refused until then. Removal moves the
last slot into the freed one, so that a row stays dense.

A `NeighbourTable` has its own lock, held for microseconds by each access: a Zenoh callback thread
may store a state while the agent's loop reads its view.
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np

from swarm.kernels import njit
from swarm.wire.messages import StateMsg

# tf: (R, K, TF) float64 per slot
T_PX, T_PY, T_PZ = 0, 1, 2  # last known position (world, m)
T_VX, T_VY, T_VZ = 3, 4, 5  # last known velocity (m/s)
T_RX = 6  # receiver clock at receipt (s)
T_SENT = 7  # sender clock t_s (s)
T_SEEN = 8  # receiver clock of the instant the state describes: receipt - transit - lag (s)
T_GX, T_GY, T_GR = 9, 10, 11  # the peer's target x, y and radius (NaN: none)
T_LOST = 12  # when the peer went from liveliness while it flew near (agents.core; NaN: not lost)
TF = 13
# freshness (update_slot): how far a peer's clock and seq may run ahead of the receiver's time since
# its last accepted state, beyond the transit the receiver allows (docs/contract.md, "Bad input")
AHEAD_MARGIN_S = 2.0
MAX_SEQ_RATE_HZ = 1000.0  # states per second a peer can publish at the most (state_rate_hz <= 500)
TAKEN, REFUSED, FULL, AHEAD, RESTART = 1, 0, -1, -2, -3  # update_slot's results
# update_slot's checks (a bit mask; a test tool may switch one off: agents.config.DEFENCES)
CHECK_AHEAD = 1  # a seq or t_s may run ahead only as far as the time since the last accepted state explains
CHECK_RESTART = 2  # a seq may go back (a restart) only with a new liveliness token or once the lease ran out
CHECK_ALL = CHECK_AHEAD | CHECK_RESTART
# tflags: (R, K) uint8 bits
LANDED = 1  # its mode is "landed"
LEFT = 2  # fell silent out of hearing (`around`), until heard again
RENEWED = 4  # its liveliness token was declared again since the state held: its next state may restart seq
HEARD_FLAGS = LANDED | LEFT  # what the state and hearing say (RENEWED is about the token)


class PeerView(NamedTuple):
    """The peers within a range of a receiver, as its table read them (q rows each)."""

    ids: list[str]
    pos_m: np.ndarray  # (q, 2) last known positions
    vel_mps: np.ndarray  # (q, 2) last known velocities
    age_s: np.ndarray  # (q,) age of each state: receiver time since it arrived, plus its transit time
    goal_m: np.ndarray  # (q, 3) target x, y and radius; NaN rows: no target
    landed: np.ndarray  # (q,) bool, mode "landed"
    z_m: np.ndarray | None = None  # (q,) last known altitudes (None from callers that build a view themselves)


class Tables:
    """The neighbour tables of `receivers` receivers, `capacity` slots each at first (doubling as needed).

    Peers are named by an integer index (`peer_index`), interned per `Tables`; `names[k]` is peer k's id.
    An index no slot, hold or plan refers to any more can be given back (`release`) and is then
    reused, so that the names of peers forgotten (strangers a full table let go) do not pile up.
    """

    def __init__(self, receivers: int, capacity: int = 64) -> None:
        """Empty tables for `receivers` receivers."""
        self.count = np.zeros(receivers, dtype=np.int64)  # (R,)
        self.peer = np.full((receivers, capacity), -1, dtype=np.int64)  # (R, K) peer index per slot
        self.tf = np.zeros((receivers, capacity, TF))  # (R, K, TF)
        self.seq = np.zeros((receivers, capacity), dtype=np.int64)  # (R, K)
        self.flags = np.zeros((receivers, capacity), dtype=np.uint8)  # (R, K)
        self.gone = np.zeros((receivers, 4, 2))  # (R, G, 2): (peer index, until when its states are refused)
        self.n_gone = np.zeros(receivers, dtype=np.int64)  # (R,)
        self.names: list[str] = []
        self._index: dict[str, int] = {}
        self._free: list[int] = []  # released indices, reused first

    @property
    def capacity(self) -> int:
        """Slots per receiver now."""
        return self.peer.shape[1]

    def peer_index(self, agent_id: str) -> int:
        """The index of `agent_id` (a new one is interned)."""
        k = self._index.get(agent_id)
        if k is None:
            if self._free:
                k = self._free.pop()
                self.names[k] = agent_id
            else:
                k = len(self.names)
                self.names.append(agent_id)
            self._index[agent_id] = k
        return k

    def release(self, k: int, *also: np.ndarray) -> bool:
        """Give index `k` back for reuse if nothing refers to it; True if it was released.

        Referring to it: a slot of any receiver, a hold (`gone`), or a row of one of the `also`
        arrays of peer indices (what each agent planned with). The caller holds the tables' lock.
        """
        if not 0 <= k < len(self.names) or self._index.get(self.names[k]) != k:
            return False
        slots = np.arange(self.capacity)[None, :] < self.count[:, None]
        held = np.arange(self.gone.shape[1])[None, :] < self.n_gone[:, None]
        if (self.peer[slots] == k).any() or (self.gone[:, :, 0][held] == k).any() or any((a == k).any() for a in also):
            return False
        del self._index[self.names[k]]
        self.names[k] = ""
        self._free.append(k)
        return True

    def known(self, agent_id: str) -> int:
        """The index of `agent_id`, or -1 if it was never interned."""
        return self._index.get(agent_id, -1)

    def reserve(self, needed: int) -> None:
        """Make room for `needed` slots per receiver (doubling)."""
        cap = self.capacity
        if needed <= cap:
            return
        while cap < needed:
            cap *= 2
        r, k = self.peer.shape
        grow = cap - k
        self.peer = np.concatenate([self.peer, np.full((r, grow), -1, dtype=np.int64)], axis=1)
        self.tf = np.concatenate([self.tf, np.zeros((r, grow, TF))], axis=1)
        self.seq = np.concatenate([self.seq, np.zeros((r, grow), dtype=np.int64)], axis=1)
        self.flags = np.concatenate([self.flags, np.zeros((r, grow), dtype=np.uint8)], axis=1)

    def reserve_gone(self) -> None:
        """Make room for one more hold per receiver."""
        if int(self.n_gone.max(initial=0)) + 1 >= self.gone.shape[1]:
            self.gone = np.concatenate([self.gone, np.zeros_like(self.gone)], axis=1)


# -- kernels: one receiver row r of a Tables' arrays ------------------------------------------------
@njit(cache=True, nogil=True)
def find_slot(count: np.ndarray, peer: np.ndarray, r: int, k: int) -> int:
    """The slot of peer index `k` in receiver `r`'s table, or -1."""
    for i in range(count[r]):
        if peer[r, i] == k:
            return i
    return -1


@njit(cache=True, nogil=True)
def update_slot(
    count: np.ndarray,
    peer: np.ndarray,
    tf: np.ndarray,
    seq: np.ndarray,
    flags: np.ndarray,
    gone: np.ndarray,
    n_gone: np.ndarray,
    r: int,
    k: int,
    now_s: float,
    px: float,
    py: float,
    pz: float,
    vx: float,
    vy: float,
    vz: float,
    sent_s: float,
    msg_seq: int,
    gx: float,
    gy: float,
    gr: float,
    landed: bool,
    transit_s: float,
    lag_s: float,
    max_transit_s: float = 1.0,
    quiet_s: float = 3.0,
    checks: int = CHECK_ALL,
) -> int:
    """Store a state of peer `k` as receiver `r`'s latest: TAKEN (1), REFUSED (0), FULL (-1), AHEAD or RESTART.

    REFUSED: the peer is held out (it left, and `now_s` is before the hold's end), or the state's seq
    is not above the one held and its sender clock is not ahead either (a duplicate, or one overtaken
    on the way). A held-out peer whose hold is over is taken again and the hold dropped.

    RESTART: the seq is not above the one held while its clock is ahead: a claim that the peer
    restarted (a new process counts its seq from 0 again). A sequence may restart only with a new
    liveliness token (the RENEWED flag, set by `renew_peer` when a departed peer joins again, as a
    restarted process does) or once the peer's lease has run out: the held state arrived longer
    than `quiet_s` ago (the receivers pass keep_s, the fleet's lease of 3 s, the agents' Zenoh lease).
    A restart without either is refused, so a forged state with a low seq from a live peer can
    neither reset its entry nor, by its low seq, make its genuine states that follow look too far
    ahead. Any state that looks older (RESTART or REFUSED) is taken once the lease ran out or after
    a new token: a genuine restarted peer is refused for one lease at the most. The first state taken
    clears RENEWED.

    AHEAD: the state's clock or seq ran further ahead of the held one than the receiver's own time
    since it took that one can explain: more than that time plus `max_transit_s` plus
    AHEAD_MARGIN_S in seconds, or MAX_SEQ_RATE_HZ states a second of it in seq. No clock is
    compared with the receiver's: only differences of the peer's own clock. So one forged state
    with a seq or a time far ahead cannot make the genuine ones that follow look old.

    `checks`: which of CHECK_AHEAD and CHECK_RESTART apply (all, but for a test tool's weakened
    agent: without CHECK_RESTART a seq that goes back with its clock ahead is taken, as before).
    """
    for g in range(n_gone[r]):
        if gone[r, g, 0] == k:
            if now_s < gone[r, g, 1]:
                return 0
            last = n_gone[r] - 1
            gone[r, g, 0] = gone[r, last, 0]
            gone[r, g, 1] = gone[r, last, 1]
            n_gone[r] = last
            break
    i = find_slot(count, peer, r, k)
    if i < 0:
        i = count[r]
        if i == peer.shape[1]:
            return -1
        count[r] = i + 1
        peer[r, i] = k
        tf[r, i, T_LOST] = np.nan
    else:
        since = now_s - tf[r, i, T_RX]
        if msg_seq <= seq[r, i]:
            restart = flags[r, i] & RENEWED or since > quiet_s
            if not restart:
                if sent_s <= tf[r, i, T_SENT]:
                    return REFUSED
                if checks & CHECK_RESTART:
                    return RESTART
        if msg_seq > seq[r, i] or sent_s > tf[r, i, T_SENT]:
            room = max(since, 0.0) + max_transit_s + AHEAD_MARGIN_S
            ahead = sent_s - tf[r, i, T_SENT] > room or (msg_seq - seq[r, i]) > room * MAX_SEQ_RATE_HZ
            if ahead and checks & CHECK_AHEAD:
                return AHEAD
    tf[r, i, T_PX] = px
    tf[r, i, T_PY] = py
    tf[r, i, T_PZ] = pz
    tf[r, i, T_VX] = vx
    tf[r, i, T_VY] = vy
    tf[r, i, T_VZ] = vz
    tf[r, i, T_RX] = now_s
    tf[r, i, T_SENT] = sent_s
    tf[r, i, T_SEEN] = now_s - max(0.0, transit_s) - max(0.0, lag_s)
    seq[r, i] = msg_seq
    tf[r, i, T_GX] = gx
    tf[r, i, T_GY] = gy
    tf[r, i, T_GR] = gr
    flags[r, i] = LANDED if landed else 0  # LEFT cleared: it is heard
    return 1


@njit(cache=True, nogil=True)
def remove_slot(
    count: np.ndarray, peer: np.ndarray, tf: np.ndarray, seq: np.ndarray, flags: np.ndarray, r: int, k: int
) -> None:
    """Forget peer `k` in receiver `r`'s table: the last slot moves into its place (nothing if unknown)."""
    i = find_slot(count, peer, r, k)
    if i < 0:
        return
    last = count[r] - 1
    if i != last:
        peer[r, i] = peer[r, last]
        for f in range(tf.shape[2]):
            tf[r, i, f] = tf[r, last, f]
        seq[r, i] = seq[r, last]
        flags[r, i] = flags[r, last]
    peer[r, last] = -1
    count[r] = last


@njit(cache=True, nogil=True)
def hold_out(gone: np.ndarray, n_gone: np.ndarray, r: int, k: int, now_s: float, hold_s: float) -> None:
    """Refuse peer `k`'s states at receiver `r` until now_s + hold_s; holds already over are dropped first."""
    g = 0
    while g < n_gone[r]:
        if gone[r, g, 1] <= now_s:
            last = n_gone[r] - 1
            gone[r, g, 0] = gone[r, last, 0]
            gone[r, g, 1] = gone[r, last, 1]
            n_gone[r] = last
        else:
            g += 1
    for g in range(n_gone[r]):
        if gone[r, g, 0] == k:
            gone[r, g, 1] = now_s + hold_s
            return
    gone[r, n_gone[r], 0] = k
    gone[r, n_gone[r], 1] = now_s + hold_s
    n_gone[r] += 1


@njit(cache=True, nogil=True)
def readmit_peer(gone: np.ndarray, n_gone: np.ndarray, r: int, k: int) -> None:
    """Peer `k` joined (again): its states are taken at once by receiver `r`."""
    for g in range(n_gone[r]):
        if gone[r, g, 0] == k:
            last = n_gone[r] - 1
            gone[r, g, 0] = gone[r, last, 0]
            gone[r, g, 1] = gone[r, last, 1]
            n_gone[r] = last
            return


@njit(cache=True, nogil=True)
def renew_peer(count: np.ndarray, peer: np.ndarray, flags: np.ndarray, r: int, k: int) -> None:
    """Peer `k` declared a new liveliness token (it had left): its next state at receiver `r` may restart its seq."""
    i = find_slot(count, peer, r, k)
    if i >= 0:
        flags[r, i] |= RENEWED


@njit(cache=True, nogil=True)
def around_slots(
    count: np.ndarray,
    tf: np.ndarray,
    flags: np.ndarray,
    r: int,
    x_m: float,
    y_m: float,
    range_m: float,
    now_s: float,
    keep_s: float,
    reach_mps: float,
    stale_s: float,
    hear_m: float,
    lost_s: float,
    out: np.ndarray,
) -> int:
    """The slots of every peer that could be within `range_m` of (x, y) now, into `out`; how many.

    That is: heard within `keep_s`, and its last position within range_m + reach_mps x its age;
    except a peer that *left hearing*: silent for longer than `stale_s`, and whose last state,
    followed along its velocity for `stale_s`, lies farther than `hear_m` from (x, y). Within
    `hear_m` every peer is heard while the network works, so that silence is explained by distance,
    not by a failure; a peer that falls silent nearer is kept, with the uncertainty of its age.
    That judgement is kept (the LEFT flag) until the peer is heard again. A peer silent for longer
    than `keep_s` is still kept while it is *lost*: last heard within `range_m`, not landed, and
    silent for at most `lost_s`.
    """
    q = 0
    with_hear = hear_m < np.inf
    for i in range(count[r]):
        dx = tf[r, i, T_PX] - x_m
        dy = tf[r, i, T_PY] - y_m
        age = now_s - tf[r, i, T_SEEN]
        reach = range_m + reach_mps * max(age, 0.0)
        d2 = dx * dx + dy * dy
        silent = now_s - tf[r, i, T_RX]
        keep = d2 <= reach * reach and silent <= keep_s
        if lost_s > keep_s and not keep:
            keep = keep_s < silent <= lost_s and d2 <= range_m * range_m and not (flags[r, i] & LANDED)
        if with_hear:
            ex = tf[r, i, T_PX] + tf[r, i, T_VX] * stale_s - x_m
            ey = tf[r, i, T_PY] + tf[r, i, T_VY] * stale_s - y_m
            if silent > stale_s and ex * ex + ey * ey > hear_m * hear_m:
                flags[r, i] |= LEFT
            if flags[r, i] & LEFT:
                keep = False
        if keep:
            out[q] = i
            q += 1
    return q


@njit(cache=True, nogil=True)
def any_within(
    count: np.ndarray, tf: np.ndarray, r: int, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float
) -> bool:
    """Whether a fresh peer of receiver `r` is strictly closer than `range_m` to (x, y)."""
    for i in range(count[r]):
        dx = tf[r, i, T_PX] - x_m
        dy = tf[r, i, T_PY] - y_m
        if dx * dx + dy * dy < range_m * range_m and now_s - tf[r, i, T_RX] <= stale_s:
            return True
    return False


@njit(cache=True, nogil=True)
def airborne_within(
    count: np.ndarray,
    tf: np.ndarray,
    flags: np.ndarray,
    r: int,
    x_m: float,
    y_m: float,
    range_m: float,
    now_s: float,
    stale_s: float,
    min_z_m: float,
) -> int:
    """The first slot of a fresh peer in the air (at least `min_z_m` up, not landed) strictly within range, or -1."""
    for i in range(count[r]):
        dx = tf[r, i, T_PX] - x_m
        dy = tf[r, i, T_PY] - y_m
        if dx * dx + dy * dy < range_m * range_m and now_s - tf[r, i, T_RX] <= stale_s:
            if tf[r, i, T_PZ] >= min_z_m and not (flags[r, i] & LANDED):
                return i
    return -1


@njit(cache=True, nogil=True)
def lost_near(
    count: np.ndarray, tf: np.ndarray, r: int, x_m: float, y_m: float, range_m: float, now_s: float, keep_s: float
) -> int:
    """How many peers of receiver `r` were last heard within `range_m` of (x, y), longer than `keep_s` ago."""
    n = 0
    for i in range(count[r]):
        dx = tf[r, i, T_PX] - x_m
        dy = tf[r, i, T_PY] - y_m
        if dx * dx + dy * dy <= range_m * range_m and now_s - tf[r, i, T_RX] > keep_s:
            n += 1
    return n


@njit(cache=True, nogil=True)
def within_slots(
    count: np.ndarray,
    tf: np.ndarray,
    r: int,
    x_m: float,
    y_m: float,
    range_m: float,
    now_s: float,
    stale_s: float,
    out: np.ndarray,
) -> int:
    """The slots of fresh peers within `range_m` of (x, y) (the paper's Xi_i, eq. 2), into `out`; how many."""
    q = 0
    for i in range(count[r]):
        dx = tf[r, i, T_PX] - x_m
        dy = tf[r, i, T_PY] - y_m
        if dx * dx + dy * dy <= range_m * range_m and now_s - tf[r, i, T_RX] <= stale_s:
            out[q] = i
            q += 1
    return q


def state_fields(msg: StateMsg) -> tuple[float, ...]:
    """A state's position, velocity, t_s, seq, goal (x, y, radius; NaN without a target) and landed flag."""
    p, v, tgt = msg.pos_m, msg.vel_mps, msg.target_m
    gx, gy, gr = (math.nan, math.nan, math.nan) if tgt is None else (tgt[0], tgt[1], msg.radius_m)
    return (p[0], p[1], p[2], v[0], v[1], v[2], msg.t_s, msg.seq, gx, gy, gr, msg.mode == "landed")


class NeighbourTable:
    """One receiver's latest state per peer id: a row of a `Tables` (its own, of one row, when built alone)."""

    def __init__(
        self, capacity: int = 64, tables: Tables | None = None, row: int = 0, lock: threading.Lock | None = None
    ) -> None:
        """Row `row` of `tables` (guarded by `lock`), or a table of its own with room for `capacity` peers."""
        self.tables = tables if tables is not None else Tables(1, capacity)
        self.row = row
        self._lock = lock if lock is not None else threading.Lock()

    def __len__(self) -> int:
        return int(self.tables.count[self.row])

    def __contains__(self, agent_id: str) -> bool:
        t = self.tables
        k = t.known(agent_id)
        return k >= 0 and find_slot(t.count, t.peer, self.row, k) >= 0

    @property
    def ids(self) -> list[str]:
        """The peers held, in slot order."""
        t = self.tables
        return [t.names[k] for k in t.peer[self.row, : t.count[self.row]]]

    # read-only windows on the row, slot by slot (capacity rows)
    @property
    def pos_m(self) -> np.ndarray:
        """(capacity, 3) last known positions."""
        return self.tables.tf[self.row, :, T_PX : T_PZ + 1]

    @property
    def seq(self) -> np.ndarray:
        """(capacity,) last seq."""
        return self.tables.seq[self.row]

    @property
    def rx_s(self) -> np.ndarray:
        """(capacity,) receiver clock at receipt."""
        return self.tables.tf[self.row, :, T_RX]

    def update(self, msg: StateMsg, now_s: float, transit_s: float = 0.0, lag_s: float = 0.0) -> bool:
        """Store `msg` as the peer's latest state; False if it is refused (`update_slot`), or held out.

        `transit_s` (>= 0) is how long the state was on its way; `lag_s` (>= 0) how far behind its
        own loop says it runs: both add to the state's age.
        """
        f = state_fields(msg)
        with self._lock:
            t = self.tables
            k = t.peer_index(msg.id)
            while True:
                got = update_slot(t.count, t.peer, t.tf, t.seq, t.flags, t.gone, t.n_gone, self.row, k, now_s,
                                  *f[:6], f[6], f[7], f[8], f[9], f[10], f[11], transit_s, lag_s, 1.0, 3.0,
                                  CHECK_ALL)  # fmt: skip  (every argument: the kernels compiled ahead have no defaults)
                if got != FULL:
                    return got == TAKEN
                t.reserve(t.capacity + 1)

    def remove(self, agent_id: str, now_s: float = 0.0, hold_s: float = 0.0) -> None:
        """Forget a peer at once (it left: liveliness DELETE); the last slot moves into its place.

        With `hold_s`, states of that peer that come after its removal are refused until now_s + hold_s
        (or `readmit`): a state still in a callback when the DELETE was applied must not bring the
        departed peer back into the view. The hold is bounded, so that a peer that did come back, and
        whose join was missed, is heard again after it.
        """
        with self._lock:
            t = self.tables
            k = t.peer_index(agent_id)
            remove_slot(t.count, t.peer, t.tf, t.seq, t.flags, self.row, k)
            if hold_s > 0.0:
                t.reserve_gone()
                hold_out(t.gone, t.n_gone, self.row, k, now_s, hold_s)

    def readmit(self, agent_id: str) -> None:
        """The peer joined again (a new liveliness token): its states are taken at once, its seq may restart."""
        with self._lock:
            t = self.tables
            k = t.known(agent_id)
            if k >= 0:
                readmit_peer(t.gone, t.n_gone, self.row, k)
                renew_peer(t.count, t.peer, t.flags, self.row, k)

    def within(
        self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float
    ) -> tuple[list[str], np.ndarray]:
        """Ids and (q, 2) positions of fresh peers within `range_m` of (x, y): the paper's Xi_i (eq. 2)."""
        with self._lock:
            idx = self._slots(within_slots, x_m, y_m, range_m, now_s, stale_s)
            t = self.tables
            return [t.names[t.peer[self.row, i]] for i in idx], np.ascontiguousarray(
                t.tf[self.row, idx, T_PX : T_PY + 1]
            )

    def within_goals(self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float) -> PeerView:
        """As ``within``, plus each peer's velocity, age, goal and landed flag, from the same read of the table."""
        with self._lock:
            return self._view(self._slots(within_slots, x_m, y_m, range_m, now_s, stale_s), now_s)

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
        """Every peer that could be within `range_m` of (x, y) now (`around_slots`; docs/network.md)."""
        with self._lock:
            t = self.tables
            out = np.empty(max(1, int(t.count[self.row])), dtype=np.int64)
            q = around_slots(t.count, t.tf, t.flags, self.row, x_m, y_m, range_m, now_s, keep_s, reach_mps,
                             stale_s, hear_m, lost_s, out)  # fmt: skip
            return self._view(out[:q], now_s)

    def silent_near(
        self, agent_id: str, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float, lost_s: float
    ) -> bool:
        """Whether `agent_id` fell silent near (x, y): for more than `stale_s`, at most `lost_s`.

        Last heard flying (not landed) within `range_m`, and not out of hearing (``around``).
        """
        with self._lock:
            t = self.tables
            k = t.known(agent_id)
            i = find_slot(t.count, t.peer, self.row, k) if k >= 0 else -1
            if i < 0:
                return False
            f = t.tf[self.row, i]
            d2 = (f[T_PX] - x_m) ** 2 + (f[T_PY] - y_m) ** 2
            silent = now_s - f[T_RX]
            heard = t.flags[self.row, i] & HEARD_FLAGS
            return bool(d2 <= range_m * range_m and stale_s < silent <= lost_s and not heard)

    def lost_near(self, x_m: float, y_m: float, range_m: float, now_s: float, keep_s: float) -> int:
        """How many held peers were last heard within `range_m` of (x, y), longer than `keep_s` ago."""
        with self._lock:
            t = self.tables
            return int(lost_near(t.count, t.tf, self.row, x_m, y_m, range_m, now_s, keep_s))

    def any_within(self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float) -> bool:
        """Whether a fresh peer is strictly closer than `range_m` to (x, y)."""
        with self._lock:
            t = self.tables
            return bool(any_within(t.count, t.tf, self.row, x_m, y_m, range_m, now_s, stale_s))

    def airborne_within(
        self, x_m: float, y_m: float, range_m: float, now_s: float, stale_s: float, min_z_m: float
    ) -> str | None:
        """A fresh peer in the air (at least `min_z_m` up, not landed) strictly within `range_m` of (x, y)."""
        with self._lock:
            t = self.tables
            i = airborne_within(t.count, t.tf, t.flags, self.row, x_m, y_m, range_m, now_s, stale_s, min_z_m)
            return None if i < 0 else t.names[t.peer[self.row, i]]

    def _slots(self, kernel: object, *args: float) -> np.ndarray:
        t = self.tables
        out = np.empty(max(1, int(t.count[self.row])), dtype=np.int64)
        q = kernel(t.count, t.tf, self.row, *args, out)  # type: ignore[operator]
        return out[:q]

    def _view(self, idx: np.ndarray, now_s: float) -> PeerView:
        t, r = self.tables, self.row
        f = t.tf[r, idx]
        c = np.ascontiguousarray
        return PeerView(
            [t.names[t.peer[r, i]] for i in idx],
            c(f[:, T_PX : T_PY + 1]),
            c(f[:, T_VX : T_VY + 1]),
            np.maximum(now_s - f[:, T_SEEN], 0.0),
            c(f[:, T_GX : T_GR + 1]),
            (t.flags[r, idx] & LANDED) > 0,
            c(f[:, T_PZ]),
        )
