"""A fixed-rate loop's clock: wake every period on the monotonic clock, no catch-up bursts.

`Pacer.wait(period_s, stop)` sleeps until the next tick (the period may change from one
call to the next) and says whether to go on. A tick already more than one period late
is a miss: the schedule starts again from now instead of firing a burst of late ticks.
"""

from __future__ import annotations

import threading
import time


class Pacer:
    def __init__(self) -> None:
        self._next_s: float | None = None
        self.misses = 0  # ticks more than one period late
        self.late_max_s = 0.0  # the latest a tick was found, however little

    def wait(self, period_s: float, stop: threading.Event) -> bool:
        """Sleep until the next tick; False if `stop` is set (then do not tick)."""
        now_s = time.monotonic()
        self._next_s = (now_s if self._next_s is None else self._next_s) + period_s
        delay_s = self._next_s - now_s
        if delay_s > 0:
            stop.wait(delay_s)
        else:
            self.late_max_s = max(self.late_max_s, -delay_s)
            if -delay_s > period_s:
                self.misses += 1
                self._next_s = time.monotonic()
        return not stop.is_set()

    @property
    def lateness_s(self) -> float:
        """How late this tick started, now (the loop's jitter)."""
        return 0.0 if self._next_s is None else time.monotonic() - self._next_s
