"""A fixed-rate loop's clock: wake every period on the monotonic clock, no catch-up bursts.

`Pacer.wait(period_s, stop)` sleeps until the next tick (the period may change from one
call to the next) and says whether to go on; a `stop` set meanwhile is seen within
`STOP_CHECK_S`. A tick already more than one period late is a miss: the schedule starts
again from now instead of firing a burst of late ticks. `freeze_startup_objects()` and
`run_thread_realtime()` are what a process calls once before its loop starts.
"""

from __future__ import annotations

import gc
import os
import threading
import time

# How long the loop may sleep before it looks at `stop` again.
STOP_CHECK_S = 0.1


def _sleep(delay_s: float, stop: threading.Event) -> None:
    """Sleep `delay_s`, looking at `stop` at least every STOP_CHECK_S.

    time.sleep rather than `stop.wait`: a loop wakes 20 to 50 times a second, and each
    Event.wait makes a lock and goes through a Condition, which on the development VM cost
    twice a sleep's CPU per wake (an empty loop at 50 Hz: 1.5 % of a core against 0.9 %).
    """
    end_s = time.monotonic() + delay_s
    while not stop.is_set():
        left_s = end_s - time.monotonic()
        if left_s <= 0:
            return
        time.sleep(min(left_s, STOP_CHECK_S))


def freeze_startup_objects() -> None:
    """Keep what the process built to start (modules, schemas, the Zenoh session, the
    mission) out of every later garbage collection.

    Python's cyclic collector now and then traverses every object it tracks: in a robot
    agent about 40,000, a full collection of 11 ms in the middle of a tick, half a 50 Hz
    period, about once a minute. Frozen, they are never traversed again, and the
    collections that remain look only at what the loop made since (the largest tick in
    3000 went from 11.4 to 1.1 ms). It changes the whole process, so the commands call
    it, not the library.
    """
    gc.collect()
    gc.freeze()


def run_thread_realtime(priority: int) -> str | None:
    """Put the calling thread (only it: threads made before keep their policy) under
    SCHED_FIFO at `priority`; None if done, else why not.

    As ros2_control's controller manager does for its update loop: a FIFO thread is not
    preempted by the machine's ordinary processes, so a tick starts on time and runs
    through. The loop sleeps between ticks; only ticks that each took longer than the
    period would keep it from sleeping, and then the kernel's real-time throttling still
    leaves the core's other threads 5 % of it.
    """
    if not hasattr(os, "sched_setscheduler"):
        return "this system has no SCHED_FIFO (Linux only)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "not permitted (raise the rtprio limit: LimitRTPRIO in a systemd unit)"
    except OSError as err:
        return f"refused: {err.strerror or err}"
    return None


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
            _sleep(delay_s, stop)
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
