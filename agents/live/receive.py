"""The receive path of states: decode once, count, refuse what is bad, hand the rest to the core.

A state sample arrives on the bus's callback thread (or, with tick delivery, on the loop's). It is
validated where it arrives (docs/contract.md, "State" and "Bad input"); a bad one is counted and refused, never
raised into the bus's thread. A good one goes to the neighbour table, which has its own lock, or,
when the agent emulates a bad network (`agents.impair`), to the impairment queue the loop drains
when its emulated arrival is due. Our own id heard from another session (a stranger) is not
counted as heard.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable

from agents.core import AgentCore
from agents.impair import ImpairedInbox
from agents.live.stats import RxCounters, RxView
from swarm.bus import Sample
from swarm.wire.messages import StateMsg, parse_state

log = logging.getLogger("swarm.agent")
StateParser = Callable[[str, bytes, str], StateMsg]  # (key, payload, fleet) -> state, or ValueError


def shared_state_parser(maxsize: int = 4096) -> StateParser:
    """A state parser that decodes each payload once for every agent of the process that uses it.

    The agents of one process (agents per process > 1) hear many of the same states. A decoded
    state is a frozen message (wire data, not any agent's own state), so they can share it. An
    error is not cached: every bad sample is refused and counted by each agent that hears it. A
    lone agent never hears a payload twice, so it keeps the plain `parse_state`.
    """
    return functools.lru_cache(maxsize=maxsize)(parse_state)


class StateReceiver:
    """Takes the state samples of one agent: `receiver(sample)` never raises."""

    def __init__(
        self,
        core: AgentCore,
        fleet: str,
        parse: StateParser,
        rx: RxCounters | RxView,
        impaired: ImpairedInbox | None,
        now: Callable[[], float],
    ) -> None:
        """For `core` in `fleet`: decode with `parse`, count in `rx`, delay through `impaired` if set.

        `now()` is the agent's clock (s).
        """
        self.core, self.fleet, self.parse, self.rx, self.impaired, self.now = core, fleet, parse, rx, impaired, now
        self.agent_id = core.cfg.id

    def __call__(self, sample: Sample) -> None:
        """Take one state sample (a deletion is refused like any payload that is not a state)."""
        key, data = sample
        data = data or b""
        try:
            msg = self.parse(key, data, self.fleet)
        except ValueError as exc:
            self.rx.count(len(data))
            self.core.reject(self.now(), key, str(exc))
            return
        except Exception:  # a bug here must not die silently in the bus's thread
            log.exception("%s: unexpected error on a state sample", self.agent_id)
            return
        now = self.now()
        transit_s = time.time() - msg.t_s  # the sender's clock against ours (docs/network.md)
        if msg.id != self.agent_id:  # our own id from another session (a stranger) is not counted as heard
            self.rx.count(len(data), transit_s * 1e3)  # one clock when on one host
        if self.impaired is not None and msg.id != self.agent_id:
            self.impaired.offer(msg, now)  # taken by the loop when its emulated arrival is due
            return
        b = self.core.batch
        if b.deferring:  # a host's batch: taken with the others' at its next tick, in one compiled call
            b.defer_state(self.core.row, msg, now, transit_s)
        else:
            self.core.accept_state(msg, now, transit_s)  # the neighbour table's own lock
