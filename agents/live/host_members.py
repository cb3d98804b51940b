"""The fleet's members as a host's agents hear them: one liveliness subscription and one re-read for the host.

Every agent follows liveliness (`agents.live.runtime`): who joined, who left, and now and then a
re-read (`agents.live.membership`) for the joins its subscriber missed. In a host of K agents
sharing a session, K subscriptions would each take every token of the fleet, and K re-reads would
each be answered by every member: K * N replies per re-read, and a fleet's start would cost its
hosts and router N^2 liveliness replies. Here the host holds one subscription, whose events each of
its agents applies at its next tick as if its own subscriber had seen them, and one re-read on one
schedule, whose answer each agent checks against its own members (the same rules: a member is
dropped only on its DELETE, and one that left after the re-read went out is not added back).
"""

from __future__ import annotations

import logging
import math
import random
import threading
from collections.abc import Callable, Sequence

from agents.live.membership import Reconciler
from swarm.bus import PendingGet, Sample, Transport
from swarm.wire import keys

log = logging.getLogger("swarm.agent")

EVENTS_KEPT = 1 << 14  # the subscription's ring: a fleet's tokens at a host's start, with room


class HostView:
    """An agent's inbox on one of its host's subscriptions: `drain` gives this tick's samples, to every agent."""

    def __init__(self, tick: Callable[[], list[Sample]]) -> None:
        """`tick()`: the samples the host took at this tick."""
        self._tick = tick

    def drain(self) -> list[Sample]:
        """This tick's samples (the same list for every agent of the host)."""
        return self._tick()

    def undeclare(self) -> None:
        """Nothing: the host's subscription is the host's to undeclare."""


class HostMembers:
    """The liveliness subscription and re-reads of a host's agents that share one session."""

    def __init__(self, t: Transport, fleet: str, host_id: str, now: Callable[[], float]) -> None:
        """Subscribe on `t` (the tokens alive now first); `host_id` seeds the re-reads' jitter; `now()`: host clock."""
        self.t, self.fleet, self.now = t, fleet, now
        self._sub = t.liveliness_subscribe(keys.alive_selector(fleet), capacity=EVENTS_KEPT, history=True)
        self._lock = threading.Lock()  # agents start side by side
        self._early: list[Sample] = []  # drained while the agents start, handed to them at the first tick
        self.alive: set[str] = set()  # the ids of the tokens heard alive, as the subscription says
        self.events: list[Sample] = []  # this tick's, for every agent
        self.schedule = Reconciler(random.Random(host_id))
        self._get: PendingGet | None = None
        self._names: set[str] = set()
        self._departed: set[str] = set()
        self.found = 0

    def view(self) -> HostView:
        """An agent's liveliness inbox (in place of a subscription of its own)."""
        return HostView(lambda: self.events)

    def members_now(self) -> set[str]:
        """The ids alive as the subscription has said so far (a joiner's members, in place of a get of its own)."""
        with self._lock:
            self._early.extend(self._note(self._sub.drain()))
            return set(self.alive)

    def _note(self, events: list[Sample]) -> list[Sample]:
        for key, payload in events:
            aid = keys.last_chunk(key)
            if payload is None:
                self.alive.discard(aid)
                self._departed.add(aid)
            else:
                self.alive.add(aid)
        return events

    def joined(self, now_s: float) -> None:
        """The host's agents announced themselves: the first re-read comes in about RECONCILE_S."""
        self.schedule.joined(now_s)

    def pump(self, now_s: float, rows: Callable[[], Sequence[tuple[str, set[str]]]]) -> dict[str, list[str]]:
        """Once per host tick, before its agents take their inputs: this tick's events, and a re-read's answer.

        `rows()`: each agent's (id, members), asked when a re-read is over. Returns, per agent id, the
        members that re-read found that its members lacked, for it to take as joins.
        """
        with self._lock:
            early, self._early = self._early, []
            self.events = early + self._note(self._sub.drain())
        missed: dict[str, list[str]] = {}
        if self._get is not None:
            replies, done = self._get.poll()
            self._names.update(keys.last_chunk(r.key) for r in replies)
            if done:
                self._get = None
                # not what this tick's events bring: the agents take those as joins in a moment
                names = self._names - self._departed - {keys.last_chunk(k) for k, v in self.events if v is not None}
                each = rows()
                for aid, members in each:
                    m = sorted(names - members - {aid})
                    if m:
                        missed[aid] = m
                found = max((len(m) for m in missed.values()), default=0)
                self.found += found
                self.schedule.over(now_s, found, max((len(m) for _a, m in each), default=0))
                if missed:
                    log.info("host: reconciliation found %d member(s) the subscriber had missed", found)
        if self.schedule.due(now_s):
            self.schedule.started()
            self._names.clear()
            self._departed.clear()
            try:  # the replies queue up in the bus; the next ticks take them
                self._get = self.t.liveliness_get(keys.alive_selector(self.fleet), timeout_s=1.0)
            except Exception as exc:  # a failed get must not end the host; the subscriber still runs
                log.warning("host: liveliness reconciliation failed: %s", exc)
                self.schedule.failed(now_s)
        return missed

    def close(self) -> None:
        """Undeclare the subscription (before the session closes)."""
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._get = None
        self.schedule.next_s = math.inf
