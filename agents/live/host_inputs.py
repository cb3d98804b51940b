"""The fleet-wide inputs of a host's agents: one subscription and one queryable per key for the host.

Every agent subscribes to the fleet's commands, obstacles, fence and operators, and answers the
fleet-wide queries of a joiner: the obstacle map, the fence, the fleet command in force and the
older form of a restart's mission query (`agents.live.runtime`). In a host of K agents sharing a
session, K subscriptions would each take every such sample, and K queryables would each take every
joiner's query: a fleet of N agents starting costs its hosts N * N query deliveries, each drained,
answered and finished in Python, and every tick K * 8 inboxes to drain, mostly empty.

Here the host declares each of them once. A tick's samples go to every agent of the host as if its
own subscription had taken them (each agent applies them by its own rules and counts its own
rejections). A query is answered by each agent as its own queryable would (its own memory, its own
bound on mission replies) and finished once; a reply that two agents of the host would both send
(the same key and payload) is sent once, which is what Zenoh's default consolidation left of them
anyway (docs/contract.md, "Queries"). The queryables are declared once the host's agents have
started: a joiner's gets go to the agents that fly already, not to its own host, whose loop
does not run yet.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from agents.live.host_members import HostView
from swarm.bus import Entity, Inbox, Query, Sample, Transport
from swarm.wire import keys

if TYPE_CHECKING:
    from agents.live.runtime import AgentRuntime

log = logging.getLogger("swarm.agent")

# (name, selector of a fleet, ring) per subscription, as an agent's own
SUBSCRIPTIONS: tuple[tuple[str, Callable[[str], str], int], ...] = (
    ("cmds_fleet", keys.fleet_cmd_selector, 64),
    ("obstacles", keys.obstacle_selector, 256),
    ("fence", keys.fence_key, 16),
    ("operators", keys.operator_selector, 16),
)
OWN_RING = 64  # commands kept per agent of the host between two ticks, as an agent's own subscription
_NONE: list[Sample] = []  # an agent's commands at a tick that brought none (never changed)
# (kind, key expression of a fleet, ring) per queryable: the queries every agent of a fleet answers
QUERYABLES: tuple[tuple[str, Callable[[str], str], int], ...] = (
    ("obstacle", keys.obstacle_selector, 64),
    ("mission", keys.mission_selector, 64),  # the form agents before 0.4.0 ask
    ("fleet_cmd", keys.fleet_cmd_selector, 64),
    ("fence", keys.fence_key, 16),
)


class HostInputs:
    """The fleet-wide subscriptions and queryables of a host's agents that share session `t`."""

    def __init__(self, t: Transport, fleet: str, n_agents: int = 1) -> None:
        """Subscribe on `t` (before the agents start: their first tick takes what came meanwhile).

        Besides the fleet-wide keys, one subscription takes the commands addressed to each agent
        (`agent/*/cmd/*`), with room for `OWN_RING` of them per agent of the host (`n_agents`),
        instead of one subscription per agent: every subscription a session holds costs it about
        0.3 us on each key it declares (a publisher on a new cell, at every crossing), and one
        inbox more to drain every tick. Each agent takes those addressed to it at its next tick, as
        its own subscription would have; those to agents of other hosts are dropped (behind a
        secure router none reaches the host: its rules send each identity its own agents' only).
        """
        self.t, self.fleet = t, fleet
        self._subs: dict[str, Inbox[Sample]] = {
            name: t.subscribe(sel(fleet), capacity=ring) for name, sel, ring in SUBSCRIPTIONS
        }
        self._own = t.subscribe(keys.agents_cmd_selector(fleet), capacity=OWN_RING * max(1, n_agents))
        self.own: dict[str, list[Sample]] = {}  # this tick's commands, by the agent id they are addressed to
        self._qbls: list[tuple[str, Inbox[Query]]] = []
        self.samples: dict[str, list[Sample]] = {name: [] for name in self._subs}
        self.queries: list[tuple[str, Query]] = []
        self.answered = 0  # queries answered for the host (each once, however many agents answered it)

    def view(self, name: str) -> Inbox[Sample]:
        """An agent's inbox for subscription `name` (in place of a subscription of its own)."""
        return HostView(lambda: self.samples[name])

    def own_view(self, agent_id: str) -> Inbox[Sample]:
        """Agent `agent_id`'s inbox for the commands addressed to it."""
        return HostView(lambda: self.own.get(agent_id, _NONE))

    def open_queryables(self) -> None:
        """Declare the queryables (once the host's agents have fetched what they need to join)."""
        self._qbls = [(kind, self.t.queryable(sel(self.fleet), ring)) for kind, sel, ring in QUERYABLES]

    def pump(self) -> None:
        """Once per host tick, before its agents take their inputs: this tick's samples and queries."""
        for name, sub in self._subs.items():
            self.samples[name] = sub.drain()
        own: dict[str, list[Sample]] = {}
        for smp in self._own.drain():  # swarm/<fleet>/agent/<id>/cmd/<verb>, any verb: the agent judges it
            parts = smp.key.split("/")
            if len(parts) == 6:
                own.setdefault(parts[3], []).append(smp)
        self.own = own
        self.queries = [(kind, q) for kind, qbl in self._qbls for q in qbl.drain()]

    def answer(self, agents: Sequence[AgentRuntime], now_s: float) -> None:
        """Answer this tick's queries from every agent (after their tick), each distinct reply once."""
        queries, self.queries = self.queries, []
        for kind, q in queries:
            sent: set[tuple[str, bytes]] = set()
            try:
                for a in agents:
                    for key, data, enc in a.fleet_answer(kind, q, now_s):
                        if (key, data) in sent:
                            continue
                        sent.add((key, data))
                        try:
                            q.reply(key, data, enc)
                        except ValueError as exc:  # one refused reply must not end the host
                            a.core.reject(now_s, q.key, str(exc))
            finally:
                q.finish()
            self.answered += 1

    def entities(self) -> list[Entity]:
        """The host's subscriptions and queryables."""
        return [*self._subs.values(), self._own, *(qbl for _k, qbl in self._qbls)]

    def close(self) -> None:
        """Undeclare everything (before the session closes)."""
        for e in self.entities():
            try:
                e.undeclare()
            except Exception:  # already gone with the session
                pass
        self._subs.clear()
        self._qbls = []
