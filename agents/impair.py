"""A test tool: emulate a bad network on an agent's receive path (`swarm agent --impair ...`).

``delay_s=0.3,jitter_s=0.05,loss=0.2``: each neighbour state that arrives is dropped with probability
`loss`, or held back for delay_s plus a uniform jitter in [-jitter_s, jitter_s] (never below 0) before
the agent takes it, as the lockstep bus's network model does (docs/network.md). Only states are
impaired (commands, obstacles and liveliness are not); the agent's health says ``impaired``.

This emulates the network for tests and benchmarks on one machine. It is not a network model of a
real radio, and a fleet in service runs without it.
"""

from __future__ import annotations

import heapq
import random
import threading
from typing import NamedTuple

from swarm.wire.messages import StateMsg

_KEYS = ("delay_s", "jitter_s", "loss")
MAX_HELD = 4096  # states held back at most; beyond it the one due first is dropped (and counted)


class Impairment(NamedTuple):
    """The receive-path impairment: delay and jitter [s], loss probability."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0

    @property
    def active(self) -> bool:
        """Whether anything is impaired."""
        return self.delay_s > 0.0 or self.jitter_s > 0.0 or self.loss > 0.0

    def spec(self) -> str:
        """The text form, as `parse_impairment` reads it ("" when nothing is impaired)."""
        return ",".join(f"{k}={getattr(self, k):g}" for k in _KEYS if getattr(self, k)) if self.active else ""


def parse_impairment(text: str) -> Impairment:
    """``"delay_s=0.3,jitter_s=0.05,loss=0.2"`` (any subset; "" for none); ValueError saying what is wrong."""
    values: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, raw = part.partition("=")
        key = key.strip()
        if not sep or key not in _KEYS:
            raise ValueError(f"impair: {part!r} is not one of {', '.join(k + '=<number>' for k in _KEYS)}")
        try:
            x = float(raw)
        except ValueError:
            raise ValueError(f"impair: {key} = {raw!r} is not a number") from None
        if not (0.0 <= x <= (1.0 if key == "loss" else 10.0)):
            raise ValueError(f"impair: {key} = {x:g} is out of range ({'0..1' if key == 'loss' else '0..10 s'})")
        values[key] = x
    return Impairment(**values)


class ImpairedInbox:
    """States held back by an `Impairment`: `offer` from the bus's thread, `due` from the loop's."""

    def __init__(self, imp: Impairment, seed: str) -> None:
        """Impair with `imp`; the draws are seeded by `seed` (the agent id), so a run repeats."""
        self.imp = imp
        self._rng = random.Random(f"impair:{seed}")
        self._heap: list[tuple[float, int, StateMsg]] = []
        self._n = 0
        self._lock = threading.Lock()
        self.dropped = 0

    def offer(self, msg: StateMsg, now_s: float) -> None:
        """A state that arrived at `now_s`: dropped, or held until its emulated arrival."""
        with self._lock:
            if self.imp.loss and self._rng.random() < self.imp.loss:
                self.dropped += 1
                return
            jitter = self._rng.uniform(-self.imp.jitter_s, self.imp.jitter_s) if self.imp.jitter_s else 0.0
            self._n += 1
            heapq.heappush(self._heap, (now_s + max(0.0, self.imp.delay_s + jitter), self._n, msg))
            if len(self._heap) > MAX_HELD:
                heapq.heappop(self._heap)
                self.dropped += 1

    def due(self, now_s: float) -> list[StateMsg]:
        """The states whose emulated arrival is at or before `now_s`, in that order."""
        out = []
        with self._lock:
            while self._heap and self._heap[0][0] <= now_s:
                out.append(heapq.heappop(self._heap)[2])
        return out
