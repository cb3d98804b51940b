"""An in-memory bus behind the transport seam, for unit tests of the runtime and of `Fleet`.

A `MemoryNetwork` is one fleet's bus in one process; each `MemoryTransport` made from it is a
session. Puts reach the matching subscribers at once (a callback runs in the putting thread, an
inbox keeps its newest `capacity` items like Zenoh's ring channel); a token's appearance and
withdrawal reach the liveliness subscribers; a get reaches every queryable whose key intersects
its selector and is over when each has finished (or at its timeout).

The runtime answers queries in its loop, so a get made in the thread that would run that loop
could only time out. `MemoryNetwork.pumps` closes that loop deterministically: while a get waits,
the network calls each pump (a test steps its agents there), so the queries are answered in the
waiting thread, without sleeping and without threads.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from swarm.bus import OnSample, QoS, Sample
from swarm.wire.keys import intersects


class _Queue:
    """A bounded inbox (the oldest dropped when full), or a callback when one is given."""

    def __init__(self, capacity: int, callback: Callable[[Sample], None] | None = None) -> None:
        self.items: deque[object] = deque(maxlen=capacity)
        self.callback = callback
        self.dropped = 0

    def push(self, item: object) -> None:
        if len(self.items) == self.items.maxlen:
            self.dropped += 1
        self.items.append(item)


@dataclass(eq=False)
class _Decl:
    """One declaration of a session: a subscription, a liveliness subscription, a queryable or a token."""

    net: MemoryNetwork
    session: int
    kind: str  # "sub", "alive-sub", "queryable", "token", "publisher"
    key: str
    queue: _Queue = field(default_factory=lambda: _Queue(1))
    remote_only: bool = False

    def drain(self) -> list[object]:
        out: list[object] = []
        while self.queue.items:
            out.append(self.queue.items.popleft())
        return out

    def undeclare(self) -> None:
        self.net._undeclare(self)

    def put(self, payload: bytes) -> None:  # a publisher's
        self.net._publish(self.session, self.key, payload)


class MemoryQuery:
    """A get as one queryable sees it."""

    def __init__(self, pending: MemoryPendingGet, key: str, parameters: str) -> None:
        """A query of the get `pending` on selector `key`."""
        self._pending = pending
        self._key = key
        self._parameters = parameters
        self._open = True

    @property
    def key(self) -> str:
        """The selector the get asked for."""
        return self._key

    @property
    def parameters(self) -> str:
        """The selector's parameters."""
        return self._parameters

    def reply(self, key: str, payload: bytes, encoding: str) -> None:
        """One reply; ValueError once finished or outside the selector (as Zenoh refuses it)."""
        if not self._open:
            raise ValueError("reply refused: the query is finished")
        if not intersects(key, self._key):
            raise ValueError(f"reply refused: {key!r} is not in {self._key!r}")
        self._pending._add(Sample(key, bytes(payload)))

    def finish(self) -> None:
        """This queryable is done with the query."""
        if self._open:
            self._open = False
            self._pending._finish_one()


class MemoryPendingGet:
    """Replies of one get; over when every queryable it reached has finished, or at its deadline."""

    def __init__(self, net: MemoryNetwork, timeout_s: float) -> None:
        """Over after `timeout_s` at the latest."""
        self._net = net
        self._cond = threading.Condition()
        self._replies: list[Sample] = []
        self._outstanding = 0
        self._deadline = time.monotonic() + timeout_s

    def _add(self, s: Sample) -> None:
        with self._cond:
            if not self._over():
                self._replies.append(s)

    def _finish_one(self) -> None:
        with self._cond:
            self._outstanding -= 1
            self._cond.notify_all()

    def _over(self) -> bool:
        return self._outstanding <= 0 or time.monotonic() >= self._deadline

    def poll(self) -> tuple[list[Sample], bool]:
        """The replies since the last poll, and whether the get is over."""
        with self._cond:
            out, self._replies = self._replies, []
            return out, self._over()

    def wait(self) -> list[Sample]:
        """Pump the network (or wait) until the get is over; the replies not yet polled."""
        while True:
            with self._cond:
                if self._over():
                    out, self._replies = self._replies, []
                    self._outstanding = 0  # over: late replies are dropped, as Zenoh drops them
                    return out
            if not self._net._pump():
                with self._cond:
                    self._cond.wait(max(0.0, min(0.05, self._deadline - time.monotonic())))


class MemoryNetwork:
    """One bus in memory; `transport()` opens a session on it."""

    def __init__(self) -> None:
        """An empty bus."""
        self._lock = threading.RLock()
        self._decls: list[_Decl] = []
        self._ids = itertools.count()
        self._pumping = False
        self.pumps: list[Callable[[], None]] = []  # called while a get waits (see the module's docstring)
        self.puts = 0  # publications and deletions so far

    def transport(self) -> MemoryTransport:
        """A new session on this bus."""
        return MemoryTransport(self, next(self._ids))

    def _pump(self) -> bool:
        """Run the pumps once (not re-entrantly); False if there is none to run."""
        if self._pumping or not self.pumps:
            return False
        self._pumping = True
        try:
            for pump in list(self.pumps):
                pump()
        finally:
            self._pumping = False
        return True

    def _declare(self, d: _Decl) -> _Decl:
        with self._lock:
            self._decls.append(d)
            if d.kind == "token":
                self._deliver_alive(d.key, b"")
        return d

    def _undeclare(self, d: _Decl) -> None:
        with self._lock:
            if d not in self._decls:
                return
            self._decls.remove(d)
            if d.kind == "token" and not any(t.kind == "token" and t.key == d.key for t in self._decls):
                self._deliver_alive(d.key, None)

    def _deliver_alive(self, key: str, payload: bytes | None) -> None:
        for d in self._decls:
            if d.kind == "alive-sub" and intersects(d.key, key):
                d.queue.push(Sample(key, payload))

    def _publish(self, origin: int, key: str, payload: bytes | None) -> None:
        callbacks: list[Callable[[Sample], None]] = []
        sample = Sample(key, payload)
        with self._lock:
            self.puts += 1
            for d in self._decls:
                if d.kind != "sub" or (d.remote_only and d.session == origin) or not intersects(d.key, key):
                    continue
                if d.queue.callback is not None:
                    callbacks.append(d.queue.callback)
                else:
                    d.queue.push(sample)
        for cb in callbacks:  # outside the lock, as a Zenoh callback runs outside the caller's locks
            cb(sample)

    def _get(self, selector: str, timeout_s: float, parameters: str) -> MemoryPendingGet:
        pending = MemoryPendingGet(self, timeout_s)
        with self._lock:
            targets = [d for d in self._decls if d.kind == "queryable" and intersects(d.key, selector)]
            pending._outstanding = len(targets)
            for d in targets:
                d.queue.push(MemoryQuery(pending, selector, parameters))
        return pending

    def _alive_get(self, selector: str) -> MemoryPendingGet:
        pending = MemoryPendingGet(self, 0.0)
        with self._lock:
            pending._replies = [
                Sample(k, b"")
                for k in sorted({d.key for d in self._decls if d.kind == "token"})
                if intersects(k, selector)
            ]
        return pending

    def _close(self, session: int) -> None:
        with self._lock:
            for d in [d for d in self._decls if d.session == session]:
                self._undeclare(d)


class MemoryTransport:
    """A session on a `MemoryNetwork` (satisfies `swarm.bus.Transport`)."""

    def __init__(self, net: MemoryNetwork, session: int) -> None:
        """Session number `session` on `net` (use `MemoryNetwork.transport`)."""
        self.net = net
        self.id = session
        self.closed = False

    def __enter__(self) -> MemoryTransport:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _check(self) -> None:
        if self.closed:
            raise RuntimeError("session closed")

    def _decl(self, kind: str, key: str, queue: _Queue | None = None, remote_only: bool = False) -> _Decl:
        self._check()
        return self.net._declare(_Decl(self.net, self.id, kind, key, queue or _Queue(1), remote_only))

    def publisher(self, key: str, encoding: str, qos: QoS) -> _Decl:
        """A publisher on `key` (encoding and QoS make no difference in memory)."""
        return self._decl("publisher", key)

    def put(self, key: str, payload: bytes, encoding: str, qos: QoS) -> None:
        """Deliver `payload` to the subscribers of `key`."""
        self._check()
        self.net._publish(self.id, key, bytes(payload))

    def delete(self, key: str, qos: QoS) -> None:
        """Deliver a deletion of `key` (payload None)."""
        self._check()
        self.net._publish(self.id, key, None)

    def subscribe(
        self, selector: str, callback: OnSample | None = None, *, capacity: int = 64, remote_only: bool = False
    ) -> _Decl:
        """Subscribe into `callback`, or else into an inbox of `capacity`."""
        return self._decl("sub", selector, _Queue(capacity, callback), remote_only)

    def queryable(self, key: str, capacity: int = 64) -> _Decl:
        """Queue the queries that intersect `key`."""
        return self._decl("queryable", key, _Queue(capacity))

    def get(self, selector: str, timeout_s: float, parameters: str = "") -> MemoryPendingGet:
        """Queue a query on every queryable that intersects `selector`."""
        self._check()
        return self.net._get(selector, timeout_s, parameters)

    def liveliness_token(self, key: str) -> _Decl:
        """Announce `key` until undeclared or closed."""
        return self._decl("token", key)

    def liveliness_subscribe(self, selector: str, capacity: int = 1024, history: bool = True) -> _Decl:
        """Tokens that appear and vanish under `selector` (with `history`, the present ones first)."""
        d = _Decl(self.net, self.id, "alive-sub", selector, _Queue(capacity))
        self._check()
        with self.net._lock:
            if history:
                for k in sorted({t.key for t in self.net._decls if t.kind == "token"}):
                    if intersects(selector, k):
                        d.queue.push(Sample(k, b""))
            return self.net._declare(d)

    def liveliness_get(self, selector: str, timeout_s: float) -> MemoryPendingGet:
        """The tokens alive now under `selector` (answered at once)."""
        self._check()
        return self.net._alive_get(selector)

    def close(self) -> None:
        """Withdraw every declaration of this session (its tokens vanish for the others)."""
        if not self.closed:
            self.closed = True
            self.net._close(self.id)
