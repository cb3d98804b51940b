"""What an operator's session hears of a fleet's states, for the attack tests: a witness of what shows."""

from __future__ import annotations

import threading
from collections.abc import Callable

from swarm.client.fleet import Fleet
from swarm.testing.wait import wait_until
from swarm.wire.messages import StateMsg


class StateWitness:
    """Every state a session hears (a subscriber on all of the fleet's states), in arrival order."""

    def __init__(self, fl: Fleet) -> None:
        self.lock = threading.Lock()
        self.states: list[StateMsg] = []
        fl.subscribe(self._on)

    def _on(self, st: StateMsg) -> None:
        with self.lock:
            self.states.append(st)

    def mark(self) -> int:
        """How many states were heard so far (`since` takes those after it)."""
        with self.lock:
            return len(self.states)

    def since(self, mark: int) -> list[StateMsg]:
        with self.lock:
            return list(self.states[mark:])

    def of(self, aid: str, since_t_s: float) -> list[StateMsg]:
        """The states of `aid` stamped at or after `since_t_s` (its process started then: the same host clock)."""
        with self.lock:
            return [s for s in self.states if s.id == aid and s.t_s >= since_t_s]

    def wait_states(self, mark: int, n: int, ids: set[str], what: str) -> list[StateMsg]:
        """Wait until each of `ids` published `n` states after `mark`; returns those states."""

        def enough() -> list[StateMsg] | None:
            got = self.since(mark)
            return got if all(sum(s.id == i for s in got) >= n for i in ids) else None

        return wait_until(enough, 30.0, what)

    def first_showing(
        self, aid: str, since_t_s: float, what: str, cond: Callable[[StateMsg], bool]
    ) -> tuple[StateMsg, StateMsg]:
        """Wait until a state of `aid` since `since_t_s` satisfies `cond`; (its first state, that state)."""

        def got() -> tuple[StateMsg, StateMsg] | None:
            sts = self.of(aid, since_t_s)
            hit = next((s for s in sts if cond(s)), None)
            return (sts[0], hit) if hit is not None else None

        return wait_until(got, 60.0, what)
