"""The transport seam: what the agent runtime and `Fleet` need of a pub/sub/query bus, as a Protocol.

Two implementations satisfy it: `swarm.bus.zenoh_bus.ZenohTransport` over a Zenoh session (what agents
and tools use), and `swarm.bus.memory_bus.MemoryTransport`, an in-memory fake that unit tests run the
runtime and `Fleet` on, without Zenoh and deterministically. Nothing here imports Zenoh.

The seam speaks in plain values: keys are strings, payloads bytes, a deletion (of a put key or of a
liveliness token) is a `Sample` whose payload is None. Inputs a loop polls arrive in an `Inbox`
(drained once per tick, never blocking); inputs that must not wait for a tick (neighbour states)
arrive in a callback on the transport's thread.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol, TypeVar

T_co = TypeVar("T_co", covariant=True)


class Sample(NamedTuple):
    """A publication (or a reply) as the seam delivers it."""

    key: str
    payload: bytes | None  # None: the key (or a liveliness token) was deleted


OnSample = Callable[[Sample], None]  # a subscription's callback


@dataclass(frozen=True)
class QoS:
    """How a put travels (the QoS table of docs/contract.md, "Keys").

    Attributes:
        block: wait for room when congested (commands) instead of dropping (states).
        priority: ``"data_high"`` (states), ``"interactive_high"`` (commands, obstacles) or
            ``"real_time"`` (the emergency stop).
        express: send at once instead of batching with other messages.
    """

    block: bool
    priority: str
    express: bool = False


STATE_QOS = QoS(block=False, priority="data_high", express=True)
CONTROL_QOS = QoS(block=True, priority="interactive_high")
ESTOP_QOS = QoS(block=True, priority="real_time", express=True)  # the emergency stop overtakes everything


class Entity(Protocol):
    """Something declared on the bus (a subscription, a token, ...) that is withdrawn by `undeclare`."""

    def undeclare(self) -> None:
        """Withdraw it; the bus forgets it (a token's withdrawal reaches the liveliness subscribers)."""


class Inbox(Entity, Protocol[T_co]):
    """A bounded queue the bus fills and a loop drains (the oldest are dropped when it is full)."""

    def drain(self) -> list[T_co]:
        """Everything queued now, oldest first; never blocks (a callback subscription gives [])."""
        ...


class Publisher(Entity, Protocol):
    """A declared publisher on one key."""

    def put(self, payload: bytes) -> None:
        """Publish `payload` on the publisher's key."""


class Query(Protocol):
    """A get that reached one of our queryables; answered with `reply`, closed with `finish`."""

    @property
    def key(self) -> str:
        """The key expression the get asked for (may hold wildcards)."""
        ...

    @property
    def parameters(self) -> str:
        """The selector's parameters (after ``?``), e.g. ``brief``."""
        ...

    def reply(self, key: str, payload: bytes, encoding: str) -> None:
        """Send one reply; ValueError (or the bus's error) if the bus refuses it."""

    def finish(self) -> None:
        """No more replies: the asker's get is over once every queryable it reached has finished."""


class PendingGet(Protocol):
    """A get in flight: its replies, taken as they come (`poll`) or all at the end (`wait`)."""

    def poll(self) -> tuple[list[Sample], bool]:
        """The replies that arrived since the last poll, and whether the get is over; never blocks."""
        ...

    def wait(self) -> list[Sample]:
        """Block until the get is over (every answer in, or its timeout); the replies not yet polled."""
        ...


class Transport(Protocol):
    """One session on the fleet's bus: publish, subscribe, answer queries, liveliness, get."""

    def publisher(self, key: str, encoding: str, qos: QoS) -> Publisher:
        """Declare a publisher on `key`."""
        ...

    def put(self, key: str, payload: bytes, encoding: str, qos: QoS) -> None:
        """Publish once on `key` without a declared publisher."""

    def delete(self, key: str, qos: QoS) -> None:
        """Delete `key`: its subscribers get a Sample with payload None."""

    def subscribe(
        self, selector: str, callback: OnSample | None = None, *, capacity: int = 64, remote_only: bool = False
    ) -> Inbox[Sample]:
        """Subscribe to `selector`: into `callback` (on the bus's thread) or else into an inbox of `capacity`.

        `remote_only`: leave out this session's own publications.
        """
        ...

    def queryable(self, key: str, capacity: int = 64) -> Inbox[Query]:
        """Declare a queryable on `key` (may hold wildcards); its queries queue in an inbox."""
        ...

    def get(self, selector: str, timeout_s: float, parameters: str = "") -> PendingGet:
        """Ask every queryable that intersects `selector`; the replies come in the returned get."""
        ...

    def liveliness_token(self, key: str) -> Entity:
        """Announce `key` while this session lives (or until undeclared)."""
        ...

    def liveliness_subscribe(self, selector: str, capacity: int = 1024, history: bool = True) -> Inbox[Sample]:
        """Tokens that appear (payload b"") and vanish (payload None); `history`: the present ones first."""
        ...

    def liveliness_get(self, selector: str, timeout_s: float) -> PendingGet:
        """The tokens alive now that match `selector` (one reply per token, payload b"")."""
        ...

    def close(self) -> None:
        """Close the session: its tokens vanish for the others."""
