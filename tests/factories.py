"""Plain wire messages for tests: a valid state at a position, with any field overridden."""

from __future__ import annotations

from typing import Any

from swarm.wire.messages import StateMsg


def state_msg(aid: str = "a1", x_m: float = 1.0, **over: Any) -> StateMsg:  # noqa: ANN401
    """A valid, flying StateMsg of agent `aid` at (x_m, 0, 1), hovering there; `over` replaces fields."""
    base: dict[str, Any] = dict(
        id=aid,
        seq=0,
        t_s=1.0,
        pos_m=(x_m, 0.0, 1.0),
        vel_mps=(0.0, 0.0, 0.0),
        quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        ref_m=(x_m, 0.0, 1.0),
        target_m=None,
        radius_m=0.0,
        mode="flying",
        neighbours=(),
        cost=0.0,
        cmd_id=None,
        rejected=0,
        deadline_misses=0,
    )
    return StateMsg(**{**base, **over})
