"""A warning logged at most once per period, with a count of the ones suppressed in between."""

from __future__ import annotations

import logging
import math


class RateLimitedLog:
    """Log a rejection at most once per `period_s`, saying how many were suppressed in between."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0) -> None:
        """Log to `logger`, at most one line per `period_s` (seconds of the caller's `now_s`)."""
        self._log, self._period, self._last, self._suppressed = logger, period_s, -math.inf, 0

    def warn(self, now_s: float, msg: str, *args: object) -> None:
        """Warn `msg % args` at `now_s` (s) unless the last warning is younger than `period_s`; else count it."""
        if self.due(now_s):
            self.emit(now_s, msg, *args)

    def due(self, now_s: float) -> bool:
        """Whether a warning at `now_s` would be logged; if not, it is counted as suppressed.

        For a warning whose text is costly to make: `if log.due(now): log.emit(now, msg, make())`.
        """
        if now_s - self._last >= self._period:
            return True
        self._suppressed += 1
        return False

    def emit(self, now_s: float, msg: str, *args: object) -> None:
        """Log `msg % args` now, with the count suppressed since the last one (after `due` said so)."""
        extra = f" ({self._suppressed} more suppressed)" if self._suppressed else ""
        self._log.warning(msg + extra, *args)
        self._last, self._suppressed = now_s, 0


class TokenBucket:
    """At most `rate_hz` events per second on average, in bursts of up to `burst` (twice the rate by default).

    Starts full, so a quiet agent answers a burst at once; each event takes one token, and tokens
    come back at `rate_hz`. An infinite rate lets everything through.
    """

    def __init__(self, rate_hz: float, burst: float | None = None) -> None:
        """A full bucket of `burst` tokens (default `2 * rate_hz`, at least 1) refilled at `rate_hz`."""
        self.rate_hz = rate_hz
        self.burst = max(1.0, 2.0 * rate_hz if burst is None else burst)
        self._tokens = self.burst
        self._last = -math.inf

    def take(self, now_s: float) -> bool:
        """Take a token at `now_s` (s, any monotonic clock): True if there was one."""
        if math.isinf(self.rate_hz):
            return True
        if self._last > -math.inf:
            self._tokens = min(self.burst, self._tokens + (now_s - self._last) * self.rate_hz)
        self._last = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
