"""The states a batch's agents took, kept as arrays until their memories are read.

Every agent remembers each peer's newest state and the command ids its states showed
(`agents.handover.MissionMemory`), for a peer's restart. Applied state by state, that memory is a
few dictionary operations per pair (receiver, state) on every tick: in a host of 100 agents that
each hear a dozen neighbours, over a thousand pairs a tick, and the largest part of a host's Python
after the tables themselves. Yet it is read only when a peer restarts or leaves, a command comes,
or a table lets a stranger go.

So a batch hands each tick's pairs to a `HeardLog` as the arrays it already has, and the log folds
them into the memories when one of them is next read or written, or every `FOLD_TAKES` takes. A
host's loop folds in its spare time instead (`spare_time`): after the tick's states are out, before
it sleeps, so that the fold (some 40 ms of CPU every 1.6 s in a host of 250 agents) does not make
that tick late; the log then folds by itself only once it holds `SPARE_TAKES_MAX` takes.
A fold does per distinct (receiver, peer) what a pair would have done: the peer's newest state and
its send time, in the order of their last hearing, and each change of the command id a peer's
states showed, in order. The memories end exactly as if every pair had been applied in turn
(tests/unit/test_heard.py); a receiver whose memory would overflow its bound during the fold has
its pairs applied one by one, since which peers it forgets then depends on the order.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from agents.handover import MissionMemory

FOLD_TAKES = 16  # takes kept before they are folded anyway (1.6 s at 10 Hz): the log's memory stays small
SPARE_TAKES_MAX = 4 * FOLD_TAKES  # with `spare_time`: the takes kept at most if the loop finds no spare time


class _Heard(Protocol):  # a StateMsg or a PackedState
    @property
    def id(self) -> str: ...
    @property
    def cmd_id(self) -> str | None: ...


_Entry = tuple[Sequence[_Heard], np.ndarray, np.ndarray, np.ndarray]  # (msgs, recv, which, sent_s) of one take


class HeardLog:
    """The pairs a batch's takes accepted, not yet in its agents' memories (`memories[row]`)."""

    def __init__(self) -> None:
        """An empty log; the batch sets `memories` (its agents' memories, by row)."""
        self.memories: list[MissionMemory] = []
        self._entries: list[_Entry] = []
        self._lock = threading.Lock()  # a memory may be read on another thread than the takes
        self.spare_time = False  # True: the loop folds the log in its spare time (`fold_due`), not `add`

    def add(self, msgs: Sequence[_Heard], recv: np.ndarray, which: np.ndarray, sent_s: np.ndarray) -> None:
        """Pair p: agent recv[p] accepted msgs[which[p]], sent at sent_s[p] (its clock); pairs in the order heard."""
        if len(recv):
            with self._lock:
                self._entries.append((msgs, recv, which, sent_s))
                full = len(self._entries) >= (SPARE_TAKES_MAX if self.spare_time else FOLD_TAKES)
            if full:
                self.fold()

    def fold_due(self) -> bool:
        """Whether the log holds `FOLD_TAKES` takes or more: a loop with `spare_time` folds it then."""
        return len(self._entries) >= FOLD_TAKES

    def fold(self) -> None:
        """Every pair logged so far into the memories (before one of them is read or changed)."""
        if not self._entries:
            return
        with self._lock:
            entries, self._entries = self._entries, []
            if entries:
                _fold(self.memories, entries)


def _fold(memories: list[MissionMemory], entries: list[_Entry]) -> None:
    msgs: list[_Heard] = []
    which_parts = []
    for ms, _r, w, _s in entries:
        which_parts.append(w + len(msgs))
        msgs.extend(ms)
    recv = np.concatenate([e[1] for e in entries]).astype(np.int64, copy=False)
    which = np.concatenate(which_parts).astype(np.int64, copy=False)
    sent = np.concatenate([e[3] for e in entries]).tolist()
    names: dict[str, int] = {}
    cmds: dict[str, int] = {}
    snd_m = np.fromiter((names.setdefault(m.id, len(names)) for m in msgs), np.int64, len(msgs))
    cmd_m = np.fromiter((-1 if (c := m.cmd_id) is None else cmds.setdefault(c, len(cmds)) for m in msgs),
                        np.int64, len(msgs))  # fmt: skip
    ids, cmd_ids = list(names), list(cmds)
    snd, cmd = snd_m[which], cmd_m[which]
    key = recv * len(ids) + snd  # one per (receiver, peer)
    order = np.argsort(key, kind="stable")  # by pair, then in the order heard
    k_o = key[order]
    newest = order[np.r_[k_o[1:] != k_o[:-1], True]]  # each pair's last hearing
    newest = newest[np.lexsort((newest, recv[newest]))]  # by receiver, each in the order of its last hearing
    r_new = recv[newest]
    cuts = np.flatnonzero(np.diff(r_new)) + 1
    exact: set[int] = set()
    w_new, s_new = which[newest].tolist(), snd[newest].tolist()  # only the newest hearings are read below
    for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(newest)], strict=True):
        i = int(r_new[a])
        mem = memories[i]
        last, sent_at = mem._last, mem._sent
        got = [ids[k] for k in s_new[a:b]]
        if len(last) + len(got) > mem.limit and len(last) + sum(1 for x in got if x not in last) > mem.limit:
            # it would forget some: in turn
            exact.add(i)
            mine = np.flatnonzero(recv == i).tolist()
            mem._heard_each([msgs[which[p]] for p in mine], [sent[p] for p in mine])
            continue
        for x, w, p in zip(got, w_new[a:b], newest[a:b].tolist(), strict=True):
            last.pop(x, None)  # to the end: the order heard
            last[x] = msgs[w]
            sent_at[x] = sent[p]
    has = cmd[order] >= 0  # the pairs that show a command, by pair then as heard
    if not has.any():
        return
    order = order[has]
    k_o, c_o = key[order], cmd[order]
    change = order[np.r_[True, (k_o[1:] != k_o[:-1]) | (c_o[1:] != c_o[:-1])]]  # a pair's first, or a new id
    for i, k, c in zip(recv[change].tolist(), snd[change].tolist(), cmd[change].tolist(), strict=True):
        if i in exact:
            continue
        mem, a, cid = memories[i], ids[k], cmd_ids[c]
        shown = mem._shown.get(a)  # most folds show a peer's same id again: nothing changes then
        if shown and shown[-1] == cid and (cid != mem._fleet_cmd_id or a in mem._showed):
            continue
        mem._shown_one(a, cid)
