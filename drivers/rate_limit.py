"""Token buckets for command floods and for the log lines they cause.

Why: issue 17 fed the service 1,000 follows a second and 5 payloads of 2-3 MB. Every command path
answers each request, but a flood must neither be acted on at its full rate (the pipeline limits
follows per source with a `TokenBucket`) nor write one log line per request (11.8 MB of log from 5
payloads): `LogLimiter` lets a few lines a second through per kind and then says how many it held back.

Both run on real monotonic time by default, not the pipeline's clock: they protect real CPU and disk,
and a `ManualClock` that stands still in a test must not starve commands forever.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable


class TokenBucket:
    """`rate` tokens a second, at most `burst` saved up. Thread-safe."""

    def __init__(self, rate: float, burst: float, clock: Callable[[], float] = time.monotonic) -> None:
        if not (rate > 0 and burst >= 1):
            raise ValueError(f"TokenBucket needs rate > 0 and burst >= 1, got {rate}, {burst}")
        self.rate = float(rate)
        self.burst = float(burst)
        self._clock = clock
        self._tokens = float(burst)
        self._t = clock()
        self._lock = threading.Lock()

    def take(self) -> bool:
        """Spend one token if there is one (True), else False: the caller refuses or drops the request."""
        with self._lock:
            now = self._clock()
            self._tokens = min(self.burst, self._tokens + max(0.0, now - self._t) * self.rate)
            self._t = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            return False


class LogLimiter:
    """At most `burst` log lines per `kind` at once and `rate` a second after that; the rest are counted
    and the next line that gets through says how many were suppressed."""

    def __init__(self, logger: logging.Logger, rate: float = 1.0, burst: int = 5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._log = logger
        self._rate, self._burst, self._clock = rate, burst, clock
        self._buckets: dict[str, TokenBucket] = {}
        self._held: dict[str, int] = {}
        self._lock = threading.Lock()

    def log(self, level: int, kind: str, msg: str, *args: object, exc_info: bool = False) -> bool:
        """Log `msg % args` at `level` unless `kind` is over its budget; True if it was written."""
        with self._lock:
            bucket = self._buckets.get(kind)
            if bucket is None:
                if len(self._buckets) > 64:  # kinds are a handful of fixed strings; never grow without bound
                    self._buckets.clear()
                bucket = self._buckets[kind] = TokenBucket(self._rate, self._burst, self._clock)
            if not bucket.take():
                self._held[kind] = self._held.get(kind, 0) + 1
                return False
            held = self._held.pop(kind, 0)
        if held:
            self._log.log(level, msg + " (%d similar lines suppressed)", *args, held, exc_info=exc_info)
        else:
            self._log.log(level, msg, *args, exc_info=exc_info)
        return True

    def suppressed(self, kind: str) -> int:
        """Lines of `kind` held back since the last one written."""
        with self._lock:
            return self._held.get(kind, 0)


class NoticeThrottle:
    """At most `burst` notices at once and `rate` a second after that, for one kind of notice (the
    STATUSTEXT of a refused ground-station command: a flood of 1,000 follows a second must not become
    1,000 STATUSTEXTs on a 57,600 baud radio). `take()` answers how many were held back before this one
    (say so in the text), or None: hold this one back too."""

    def __init__(self, rate: float = 1.0, burst: int = 3, clock: Callable[[], float] = time.monotonic) -> None:
        self._bucket = TokenBucket(rate, burst, clock)
        self._held = 0
        self._lock = threading.Lock()

    def take(self) -> int | None:
        with self._lock:
            if not self._bucket.take():
                self._held += 1
                return None
            held, self._held = self._held, 0
            return held
