"""Message-rate statistics as ``ros2 topic hz`` prints them (plain Python, times passed in).

:class:`RateWindow` keeps the arrival times of the last ``window`` messages; :meth:`RateWindow.stats`
gives the average rate (1 / mean period), the min/max period and the (population) standard
deviation of the periods over that window, and :func:`format_stats` the ros2-style lines.
"""
from __future__ import annotations

import collections
import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class RateStats:
    rate_hz: float          # 1 / mean period over the window
    min_s: float            # shortest period
    max_s: float            # longest period
    std_s: float            # population standard deviation of the periods
    periods: int            # periods in the window (messages - 1)


class RateWindow:
    """Arrival times [s] of the last ``window`` messages (``window`` >= 2)."""

    def __init__(self, window: int = 10000) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 2:
            raise ValueError(f"window must be an integer >= 2 (messages), got {window!r}")
        self._times: collections.deque[float] = collections.deque(maxlen=window)
        self.count = 0

    def add(self, t_s: float) -> None:
        """One message received at ``t_s`` (any monotonic clock)."""
        if self._times and t_s < self._times[-1]:
            raise ValueError(f"arrival times must not decrease: {t_s} after {self._times[-1]}")
        self._times.append(t_s)
        self.count += 1

    @property
    def last_s(self) -> float | None:
        return self._times[-1] if self._times else None

    def stats(self) -> RateStats | None:
        """Statistics over the window, or None with fewer than two messages (or zero elapsed time)."""
        t = list(self._times)
        if len(t) < 2:
            return None
        periods = [b - a for a, b in zip(t, t[1:])]
        mean = (t[-1] - t[0]) / len(periods)
        if mean <= 0.0:
            return None
        var = sum((p - mean) ** 2 for p in periods) / len(periods)
        return RateStats(rate_hz=1.0 / mean, min_s=min(periods), max_s=max(periods),
                         std_s=math.sqrt(var), periods=len(periods))


def format_stats(s: RateStats | None) -> str:
    """``ros2 topic hz``'s report lines ('no new messages' when ``s`` is None)."""
    if s is None:
        return "no new messages"
    return (f"average rate: {s.rate_hz:.3f}\n"
            f"\tmin: {s.min_s:.6f}s max: {s.max_s:.6f}s std dev: {s.std_s:.6f}s window: {s.periods + 1}")
