"""`ZenohTransport`: the transport seam (`swarm.bus.Transport`) over one Zenoh session.

Inboxes are Zenoh `RingChannel`s (the newest kept when a loop falls behind, a slow loop never
blocks Zenoh's receive path); callback subscriptions run on Zenoh's thread. Every get takes its
replies in a FIFO with room for all of them (`swarm.bus.zenoh_config.replies`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh
from zenoh import handlers

from swarm.bus import OnSample, PendingGet, QoS, Sample
from swarm.bus.zenoh_config import replies

_PRIORITY = {
    "data_high": zenoh.Priority.DATA_HIGH,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "real_time": zenoh.Priority.REAL_TIME,
}
_DELETE = zenoh.SampleKind.DELETE
T = TypeVar("T")


def _sample(s: zenoh.Sample) -> Sample:
    return Sample(str(s.key_expr), None if s.kind == _DELETE else s.payload.to_bytes())


# A put or a reply names its encoding and QoS each time: made once per value (a state put on the
# session, while its publisher waits its turn, cost 5.3 us with them made anew and 4.0 us with these).
@functools.lru_cache(maxsize=64)
def _qos(qos: QoS) -> dict[str, object]:
    cc = zenoh.CongestionControl.BLOCK if qos.block else zenoh.CongestionControl.DROP
    return {"congestion_control": cc, "priority": _PRIORITY[qos.priority], "express": qos.express}


@functools.lru_cache(maxsize=64)
def _encoding(name: str) -> zenoh.Encoding:
    return zenoh.Encoding(name)


class _Inbox(Generic[T]):
    """A Zenoh subscriber or queryable whose items are converted as they are drained."""

    def __init__(
        self,
        entity: zenoh.Subscriber[handlers.RingChannel[zenoh.Sample]]
        | zenoh.Subscriber[None]
        | zenoh.Queryable[handlers.RingChannel[zenoh.Query]],
        convert: Callable[[object], T] | None,
    ) -> None:
        self._entity = entity
        self._convert = convert
        # a callback subscription queues nothing here; else the channel's try_recv, looked up once
        self._recv = None if convert is None else entity.try_recv  # type: ignore[union-attr]

    def drain(self) -> list[T]:
        recv = self._recv  # most inboxes are empty at most ticks: that case makes no list
        if recv is None or (item := recv()) is None:
            return []
        convert = self._convert
        out: list[T] = [convert(item)]  # type: ignore[misc]
        while (item := recv()) is not None:
            out.append(convert(item))  # type: ignore[misc]
        return out

    def undeclare(self) -> None:
        self._entity.undeclare()


class _Publisher:
    def __init__(self, pub: zenoh.Publisher) -> None:
        self._pub = pub
        self.put = pub.put  # the hot path: no wrapper frame per state

    def undeclare(self) -> None:
        self._pub.undeclare()


class ZenohQuery:
    """A Zenoh query behind the seam's `Query`."""

    __slots__ = ("_q",)

    def __init__(self, q: zenoh.Query) -> None:
        """Wrap `q`."""
        self._q = q

    @property
    def key(self) -> str:
        """The key expression the get asked for."""
        return str(self._q.key_expr)

    @property
    def parameters(self) -> str:
        """The selector's parameters."""
        return str(self._q.parameters)

    def reply(self, key: str, payload: bytes, encoding: str) -> None:
        """One reply; ValueError if Zenoh refuses it."""
        try:
            self._q.reply(key, payload, encoding=_encoding(encoding))
        except zenoh.ZError as exc:
            raise ValueError(f"reply refused: {exc}") from None

    def finish(self) -> None:
        """Finalise the query: the asker's get ends when every queryable it reached has."""
        self._q.drop()


class _Pending:
    """A get's FIFO of replies: polled without blocking, or iterated to its end."""

    def __init__(self, fifo: handlers.FifoChannel[zenoh.Reply]) -> None:
        self._fifo = fifo
        self._done = False

    def poll(self) -> tuple[list[Sample], bool]:
        out: list[Sample] = []
        if self._done:
            return out, True
        try:
            while (r := self._fifo.try_recv()) is not None:
                if r.ok:
                    out.append(_sample(r.ok))
        except zenoh.ZError:  # "channel is empty and closed": every reply is in
            self._done = True
        return out, self._done

    def wait(self) -> list[Sample]:
        if self._done:
            return []
        self._done = True
        return [_sample(r.ok) for r in self._fifo if r.ok]


class ZenohTransport:
    """The seam over `session`; `close()` (or leaving a `with` block) closes the session."""

    def __init__(self, session: zenoh.Session) -> None:
        """Wrap an open `session`."""
        self.session = session

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def publisher(self, key: str, encoding: str, qos: QoS) -> _Publisher:
        """A Zenoh publisher on `key`."""
        return _Publisher(self.session.declare_publisher(key, encoding=_encoding(encoding), **_qos(qos)))

    def put(self, key: str, payload: bytes, encoding: str, qos: QoS) -> None:
        """One put on `key`."""
        self.session.put(key, payload, encoding=_encoding(encoding), **_qos(qos))

    def delete(self, key: str, qos: QoS) -> None:
        """A delete of `key`."""
        self.session.delete(key, **_qos(qos))

    def subscribe(
        self, selector: str, callback: OnSample | None = None, *, capacity: int = 64, remote_only: bool = False
    ) -> _Inbox[Sample]:
        """A subscriber on `selector`: a callback on Zenoh's thread, or a ring channel of `capacity`."""
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        if callback is None:
            sub = self.session.declare_subscriber(selector, handlers.RingChannel(capacity), allowed_origin=origin)
            return _Inbox(sub, _sample)  # type: ignore[arg-type]

        def on_sample(s: zenoh.Sample) -> None:
            callback(Sample(str(s.key_expr), None if s.kind == _DELETE else s.payload.to_bytes()))

        return _Inbox(self.session.declare_subscriber(selector, on_sample, allowed_origin=origin), None)

    def queryable(self, key: str, capacity: int = 64) -> _Inbox[ZenohQuery]:
        """A queryable on `key` whose queries queue in a ring channel."""
        return _Inbox(self.session.declare_queryable(key, handlers.RingChannel(capacity)), ZenohQuery)  # type: ignore[arg-type]

    def get(self, selector: str, timeout_s: float, parameters: str = "") -> PendingGet:
        """A get on `selector` (with `parameters`), its replies in a FIFO."""
        sel = f"{selector}?{parameters}" if parameters else selector
        return _Pending(self.session.get(sel, replies(), timeout=timeout_s))

    def liveliness_token(self, key: str) -> zenoh.LivelinessToken:
        """A liveliness token on `key`."""
        return self.session.liveliness().declare_token(key)

    def liveliness_subscribe(self, selector: str, capacity: int = 1024, history: bool = True) -> _Inbox[Sample]:
        """A liveliness subscriber on `selector` (with `history`: the present tokens first)."""
        sub = self.session.liveliness().declare_subscriber(selector, handlers.RingChannel(capacity), history=history)
        return _Inbox(sub, _sample)  # type: ignore[arg-type]

    def liveliness_get(self, selector: str, timeout_s: float) -> PendingGet:
        """A liveliness get on `selector`."""
        return _Pending(self.session.liveliness().get(selector, replies(), timeout=timeout_s))

    def close(self) -> None:
        """Close the session (a close that times out is ignored: nothing more can be done)."""
        try:
            self.session.close()
        except Exception:  # "close operation timed out", or closed already: nothing more to do from here
            pass
