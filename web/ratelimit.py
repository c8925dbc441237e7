"""Write rate limits per token and per client address (token buckets, in this process).

Every write route (uploads, baselines, re-processing, deletion) takes one token from the bucket
of the caller's API token and one from that of its address; an empty bucket answers 429 with
``Retry-After`` and a message naming the limit. A bucket holds a minute's worth of writes and
refills continuously, so a burst of the whole minute's allowance is fine and a steady stream
above it is not. Reads are never limited. Limits are settings (``write_limit_per_minute_token``,
``write_limit_per_minute_address``; 0 switches one off); with several server processes each
keeps its own buckets.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from wavebench.core.errors import TooManyRequests

#: Buckets kept per limiter; the least recently used are dropped beyond this (bounded memory).
MAX_KEYS = 10_000


class RateLimiter:
    """Token buckets of ``per_minute`` writes, one per key."""

    def __init__(self, per_minute: int, what: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.per_minute = per_minute
        self.what = what
        self._clock = clock
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()  # key -> (tokens, at)
        self._lock = threading.Lock()

    def take(self, key: str) -> None:
        """Take one write for ``key``.

        Raises:
            TooManyRequests: the key's bucket is empty; the message names the limit.
        """
        if self.per_minute <= 0:
            return
        rate = self.per_minute / 60.0  # [writes/s]
        with self._lock:
            now = self._clock()
            tokens, at = self._buckets.pop(key, (float(self.per_minute), now))
            tokens = min(float(self.per_minute), tokens + (now - at) * rate)
            if tokens < 1.0:
                self._buckets[key] = (tokens, now)
                raise TooManyRequests(f"too many writes: at most {self.per_minute} per minute per {self.what}; "
                                      f"retry in {(1.0 - tokens) / rate:.1f} s", retry_after_s=(1.0 - tokens) / rate)
            self._buckets[key] = (tokens - 1.0, now)
            while len(self._buckets) > MAX_KEYS:
                self._buckets.popitem(last=False)
