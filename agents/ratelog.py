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
        if now_s - self._last >= self._period:
            extra = f" ({self._suppressed} more suppressed)" if self._suppressed else ""
            self._log.warning(msg + extra, *args)
            self._last, self._suppressed = now_s, 0
        else:
            self._suppressed += 1
