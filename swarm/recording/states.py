"""States for the derived channels: the wire's own validation, run on many states at once.

A viewer draws every agent's latest state several times a second, and `decode_state` (the pydantic
model, one call per state) costs more than everything else the recorder does with it. `accept_states`
validates a batch of payloads against a TypedDict made from `StateMsg`'s own fields (the same
annotations, constraints and strictness, no extra fields, "v" required as `decode_state` requires
it) in one pydantic call that builds plain maps instead of models: about half the validation's cost.
When the batch holds a payload that fails, each of its payloads goes through `decode_state` for
its verdict and reason, so what is accepted and refused is exactly what an agent accepts and refuses.
"""

from __future__ import annotations

from typing import Annotated, Any, NotRequired, Required

import msgpack
from pydantic import ConfigDict, TypeAdapter, ValidationError
from typing_extensions import TypedDict  # pydantic needs this one below Python 3.12

from swarm.wire.messages import MAX_PAYLOAD_B, BadMessage, StateMsg, decode_state


def _wire_typeddict() -> Any:  # noqa: ANN401
    """A TypedDict with StateMsg's fields, as they are validated (required: those without a default, and v)."""
    fields: dict[str, Any] = {}
    for name, f in StateMsg.model_fields.items():
        ann = Annotated[(f.annotation, *f.metadata)] if f.metadata else f.annotation
        fields[name] = Required[ann] if f.is_required() or name == "v" else NotRequired[ann]
    td: Any = TypedDict("StateWire", fields)  # type: ignore[operator]
    cfg = StateMsg.model_config
    td.__pydantic_config__ = ConfigDict(strict=cfg.get("strict"), extra=cfg.get("extra"))
    return td


StateWire = _wire_typeddict()
_BATCH: TypeAdapter[list[dict[str, Any]]] = TypeAdapter(list[StateWire])


def _unpack(payload: bytes) -> Any:  # noqa: ANN401
    """The payload's map as decode_state unpacks it, or None when decode_state is to say why not."""
    if not isinstance(payload, bytes | bytearray | memoryview) or len(payload) > MAX_PAYLOAD_B:
        return None
    try:
        d = msgpack.unpackb(payload, raw=False, use_list=False, strict_map_key=True)
    except Exception:  # msgpack raises several unrelated types on garbage
        return None
    if type(d) is not dict or type(d.get("v")) is not int:  # decode_state requires the integer v
        return None
    return d


def accept_states(payloads: list[bytes]) -> list[dict[str, Any] | BadMessage]:
    """For each payload, the validated state as a plain map (field: value) or the BadMessage refusing it.

    A map holds the fields present on the wire (`goal_status` and `health` may be absent); `health`,
    when present, is a `swarm.wire.messages.HealthMsg`.
    """
    maps = [_unpack(p) for p in payloads]
    if None not in maps:
        try:
            return list(_BATCH.validate_python(maps))
        except ValidationError:
            pass  # at least one is refused: each on its own below, for its reason
    out: list[dict[str, Any] | BadMessage] = []
    for p, d in zip(payloads, maps, strict=True):
        try:
            decode_state(p)  # the verdict, and the reason of a refusal
        except BadMessage as exc:
            out.append(exc)
            continue
        out.append(_BATCH.validate_python([d])[0])  # the same map as in a batch of good ones
    return out
