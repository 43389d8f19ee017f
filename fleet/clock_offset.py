"""How far this machine's clock is from the ground station's, from the ground's stamps.

The fleet extrapolates the target and the neighbours by their stamps (`stamp_s`), which
assumes synchronised clocks (chrony, docs/deploy.md). A robot whose clock is off would
extrapolate everything by its offset, silently. The ground station stamps each target it
publishes with the time it sends it, so `arrival − stamp` is the one-way delay plus the
offset of this clock from the ground's; the delay is never negative and is at its
smallest (a millisecond or two) often, so the smallest `arrival − stamp` over a window is
the offset plus that least delay (the filter NTP's clock filter uses for one way).

Pure: arrivals and stamps are handed in.
"""

from __future__ import annotations

import collections


class ClockOffset:
    """Feed `add(arrival_s, stamp_s)` per message; `estimate_s()` is this clock minus the
    sender's (positive: this one is ahead), or None before `min_samples` in the window."""

    def __init__(self, window_s: float = 10.0, min_samples: int = 20) -> None:
        self.window_s = window_s
        self.min_samples = min_samples
        self._samples: collections.deque[tuple[float, float]] = collections.deque(maxlen=4096)

    def add(self, arrival_s: float, stamp_s: float) -> None:
        self._samples.append((arrival_s, arrival_s - stamp_s))
        oldest_s = arrival_s - self.window_s
        while self._samples and self._samples[0][0] < oldest_s:
            self._samples.popleft()

    def estimate_s(self) -> float | None:
        if len(self._samples) < self.min_samples:
            return None
        return min(difference for _, difference in self._samples)
