"""How far this machine's clock is from the ground station's, from the ground's stamps.

The fleet extrapolates the target and the neighbours by their stamps (`stamp_s`), which
assumes synchronised clocks (chrony, docs/deploy.md). A robot whose clock is off would
extrapolate everything by its offset, silently. The ground station stamps each target it
publishes with the time it sends it, so `arrival − stamp` is the one-way delay plus the
offset of this clock from the ground's; the delay is never negative and is at its
smallest (a millisecond or two) often, so the smallest `arrival − stamp` over a window is
the offset plus that least delay (the filter NTP's clock filter uses for one way).

That holds only if the least delay is reached often: a window whose delays all sit
high and spread (a backlog released at once, as a WLAN link catching up or a session
back after a drop delivers it) has a least `arrival − stamp` that is delay, not offset.
Such a window gives no estimate: fewer than `quiet_share` of its samples lie within
`quiet_band_s` of its least.

Pure: arrivals and stamps are handed in.
"""

from __future__ import annotations

import collections

from fleet import defaults


class ClockOffset:
    """Feed `add(arrival_s, stamp_s)` per message; `estimate_s()` is this clock minus the
    sender's (positive: this one is ahead), or None before `min_samples` in the window and
    while its least delay is not reached often."""

    def __init__(
        self, window_s: float = 10.0, min_samples: int = 20,
        quiet_band_s: float = defaults.CLOCK_QUIET_BAND_S,
        quiet_share: float = defaults.CLOCK_QUIET_SHARE,
    ) -> None:  # fmt: skip
        self.window_s = window_s
        self.min_samples = min_samples
        self.quiet_band_s = quiet_band_s
        self.quiet_share = quiet_share
        self._samples: collections.deque[tuple[float, float]] = collections.deque(maxlen=4096)

    def add(self, arrival_s: float, stamp_s: float) -> None:
        self._samples.append((arrival_s, arrival_s - stamp_s))
        oldest_s = arrival_s - self.window_s
        while self._samples and self._samples[0][0] < oldest_s:
            self._samples.popleft()

    def estimate_s(self) -> float | None:
        """The offset, or None: too few samples, or a window whose least delay is not
        reached often (no floor to read the offset from)."""
        count = len(self._samples)
        if count < self.min_samples:
            return None
        least_s = min(difference for _, difference in self._samples)
        quiet = sum(
            1 for _, difference in self._samples if difference <= least_s + self.quiet_band_s
        )
        return least_s if quiet >= self.quiet_share * count else None
