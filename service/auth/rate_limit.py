"""The limit on failed authentications per client address: a sliding window, bounded in memory.

After ``limit`` failures within ``window_s`` seconds an address is refused (429, with the seconds until
its oldest failure leaves the window) for every request that carries a credential, right or wrong, so
that guessing keys costs a window per ``limit`` guesses. Per process: behind several API processes the
limit is per process. At most ``max_addresses`` addresses are remembered; the least recently failing
one is forgotten first.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from typing import Callable


class FailureLimiter:
    """Failed authentications by address within a sliding window."""

    def __init__(self, limit: int, window_s: float, max_addresses: int = 10_000,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limit, self.window_s, self.max_addresses, self.clock = limit, window_s, max_addresses, clock
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()
        self._lock = threading.Lock()  # the API's dependencies run in a thread pool

    def _recent(self, address: str, now: float) -> deque[float] | None:
        times = self._failures.get(address)
        if times is None:
            return None
        while times and times[0] <= now - self.window_s:
            times.popleft()
        if not times:
            del self._failures[address]
            return None
        return times

    def retry_after(self, address: str) -> float | None:
        """Seconds until ``address`` may try again, or None when it is not refused."""
        with self._lock:
            now = self.clock()
            times = self._recent(address, now)
            if times is None or len(times) < self.limit:
                return None
            return max(0.0, times[-self.limit] + self.window_s - now)

    def fail(self, address: str) -> None:
        """Count one failed authentication from ``address``."""
        with self._lock:
            now = self.clock()
            times = self._recent(address, now) or deque(maxlen=self.limit)
            times.append(now)
            self._failures[address] = times
            self._failures.move_to_end(address)
            while len(self._failures) > self.max_addresses:
                self._failures.popitem(last=False)
