"""Polling with a deadline: the only way the test kit waits for a fleet to do something.

A multi-process test never sleeps and hopes. It asks a question again and again (every
`period_s`) until the answer is truthy or the deadline passes; at the deadline it fails with
what it was waiting for and what it saw last, so that the failure explains itself.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TypeVar

from swarm.wire.messages import StateMsg

T = TypeVar("T")


class WaitTimeout(AssertionError):
    """A condition did not hold within its deadline; the message names it and the last state seen.

    An AssertionError, so that pytest reports it as a test failure (not an error in the harness).
    """


def wait_until(
    predicate: Callable[[], T],
    timeout_s: float,
    what: str,
    *,
    period_s: float = 0.05,
    describe: Callable[[], str] | None = None,
) -> T:
    """Call `predicate()` every `period_s` until it returns something truthy, and return that.

    Args:
        predicate: asked with no argument; its first truthy answer is returned (so it can return the
            thing it found, e.g. a dict of states).
        timeout_s: the deadline, from the call.
        what: what is awaited, in words ("uav1 to leave"): the error message names it.
        period_s: the pause between two questions.
        describe: called once at the deadline; its text (e.g. the fleet's last states) is appended to
            the error message.

    Returns:
        The predicate's first truthy answer.

    Raises:
        WaitTimeout: the deadline passed; the predicate was asked at least once, and once more at
            the deadline itself.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        last_chance = time.monotonic() >= deadline
        got = predicate()
        if got:
            return got
        if last_chance:
            break
        time.sleep(min(period_s, max(0.0, deadline - time.monotonic())))
    msg = f"timed out after {timeout_s:g} s waiting for {what}"
    if describe is not None:
        try:
            msg += "\n" + describe()
        except Exception as exc:  # the description must not hide the timeout itself
            msg += f"\n(could not describe the fleet: {exc!r})"
    raise WaitTimeout(msg)


def arrival_error_m(s: StateMsg) -> float:
    """How far `s` is from having arrived (m): off its target's circle, or its speed (m/s); inf without a target."""
    if s.target_m is None:
        return math.inf
    d = math.hypot(s.pos_m[0] - s.target_m[0], s.pos_m[1] - s.target_m[1])
    return max(abs(d - s.radius_m), math.hypot(s.vel_mps[0], s.vel_mps[1]))


def state_line(s: StateMsg) -> str:
    """One line of what a state says: mode, position, target, radius, sequence number and neighbours."""
    pos = ", ".join(f"{v:.2f}" for v in s.pos_m)
    tgt = "none" if s.target_m is None else ", ".join(f"{v:.2f}" for v in s.target_m)
    return f"{s.id}: {s.mode} at ({pos}) target ({tgt}) r {s.radius_m:g} seq {s.seq} neighbours {list(s.neighbours)}"
