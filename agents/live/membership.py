"""Membership reconciliation: when to re-read liveliness, and which members that re-read adds.

A liveliness subscriber can miss tokens after a mass start, so an agent re-reads the members now
and then with a liveliness get (docs/contract.md, "Keys"). This module is the pure part of it:
no I/O and no clock of its own. The runtime tells it the time, the names a get returned and the
departures it saw, and it says when the next get is due and which members the subscriber missed.

* The get runs in the background; its answer is used at a later tick, as joins the subscriber
  missed. A missing member is only ever dropped on its DELETE, never by a re-read.
* A member whose DELETE came after the get went out is not added back by that get's answer.
* The gap between re-reads backs off while they find nothing: every get is answered by every
  member, so at a fixed gap a fleet's re-reads would cost N^2 replies per gap.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable

RECONCILE_S = 5.0  # the first re-read comes about this long after joining, and again after one finds a miss
RECONCILE_MAX_S = 60.0  # each re-read that finds nothing doubles the gap, up to this (or N / 10 s)


def reconcile_gap_s(gap_s: float, found: int, n_members: int) -> float:
    """The gap to the next membership re-read.

    Args:
        gap_s: the gap used before this re-read.
        found: members this re-read found that the subscriber had missed.
        n_members: members known now.

    Returns:
        RECONCILE_S after a re-read that found a miss; else twice `gap_s`, up to RECONCILE_MAX_S or
        n_members / 10 s, whichever is longer (the fleet's re-read replies stay about N * 10 per s).
    """
    if found:
        return RECONCILE_S
    return min(2.0 * gap_s, max(RECONCILE_MAX_S, n_members / 10.0))


class Reconciler:
    """The schedule and bookkeeping of one agent's liveliness re-reads (one get in flight at most)."""

    def __init__(self, rng: random.Random) -> None:
        """Create it idle: nothing is due until `joined` is called.

        Args:
            rng: the jitter of the schedule (seeded per agent, so a fleet's re-reads spread out).
        """
        self._rng = rng
        self.next_s = math.inf  # when the next get is due (inf: a get is in flight, or not joined)
        self.gap_s = RECONCILE_S
        self.in_flight = False
        self._names: set[str] = set()  # ids the get in flight has returned so far
        self._departed: set[str] = set()  # members that left since that get went out
        self.found = 0  # members found by re-reads that the subscriber had missed, in all

    def joined(self, now_s: float) -> None:
        """The agent announced itself at `now_s`: the first re-read comes in about RECONCILE_S."""
        self.next_s = now_s + RECONCILE_S * (0.5 + self._rng.random())

    def due(self, now_s: float) -> bool:
        """Whether a get should go out now."""
        return not self.in_flight and now_s >= self.next_s

    def started(self) -> None:
        """A get went out: its names are collected from now on."""
        self.in_flight = True
        self.next_s = math.inf  # until this get is answered
        self._names.clear()
        self._departed.clear()

    def failed(self, now_s: float) -> None:
        """The get could not be sent: try again after the current gap."""
        self.in_flight = False
        self._schedule(now_s)

    def left(self, agent_id: str) -> None:
        """Liveliness said `agent_id` left: the get in flight must not bring it back."""
        self._departed.add(agent_id)

    def heard(self, names: Iterable[str]) -> None:
        """Ids the get in flight returned."""
        self._names.update(names)

    def finish(self, now_s: float, members: set[str], own_id: str) -> list[str]:
        """The get is over: the members it found that `members` lacks, sorted; schedules the next one."""
        missed = sorted(self._names - members - self._departed - {own_id})
        self._names.clear()
        self.over(now_s, len(missed), len(members))
        return missed

    def over(self, now_s: float, found: int, n_members: int) -> None:
        """A get is over that found `found` missed members of `n_members`: schedules the next one."""
        self.in_flight = False
        self.found += found
        self.gap_s = reconcile_gap_s(self.gap_s, found, n_members)
        self._schedule(now_s)  # the next re-read counts from this one's answer, with the new gap

    def _schedule(self, now_s: float) -> None:
        self.next_s = now_s + self.gap_s * (0.75 + 0.5 * self._rng.random())
