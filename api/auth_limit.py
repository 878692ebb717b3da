"""Failed authentications, limited per client address, in bounded memory.

``FailureLimiter`` keeps, per remote address, the times of its last ``max_failures``
failed authentications. An address with ``max_failures`` of them within ``window_s``
is refused (429) until the oldest of them is ``window_s`` old. At most ``max_clients``
addresses are kept, the least recently failing forgotten first: an attacker with many
addresses costs ``max_clients`` × ``max_failures`` floats at most, and can only make
the limiter forget addresses, never grow it. Time is an argument (monotonic seconds).
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque


class FailureLimiter:
    """Failed authentications per client address (see the module's docstring)."""

    def __init__(self, max_failures: int, window_s: float, max_clients: int) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self.max_clients = max_clients
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._failures)

    def retry_after_s(self, client: str, now: float) -> int | None:
        """Whole seconds until ``client`` may try again, or None if it may now."""
        times = self._failures.get(client)
        if times is None:
            return None
        while times and now - times[0] >= self.window_s:
            times.popleft()
        if not times:
            del self._failures[client]
            return None
        if len(times) < self.max_failures:
            return None
        return max(1, math.ceil(times[0] + self.window_s - now))

    def failed(self, client: str, now: float) -> None:
        """Count one failed authentication of ``client``."""
        times = self._failures.pop(client, None)
        if times is None:
            times = deque(maxlen=self.max_failures)
            while len(self._failures) >= self.max_clients:
                self._failures.popitem(last=False)
        times.append(now)
        self._failures[client] = times  # the most recent last
