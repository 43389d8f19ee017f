"""Following the lockstep clock: keep the newest tick, hand each new one to the loop once.

Agents and the ground station both follow `sim/clock` this way: the Zenoh callback only
stores the tick and wakes the loop; the loop waits for a tick newer than the last one it
did, then (`poll_until`) for the previous tick's messages it takes as inputs.

A participant frozen (SIGSTOP, a laptop's lid) while the clock went on without it may,
once thawed, be handed a tick sent while it was frozen, before its session notices that
the router dropped it (its lease ran out): `moved_on_from` says so, and gives the tick
back, so that only a tick that comes anew is taken.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from fleet.messages import SimClock


class TickFollower:
    def __init__(
        self, lock: threading.Condition | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        self.lock = lock or threading.Condition()
        self.latest: SimClock | None = None
        self.done = -1  # the last tick handed out
        self._clock = clock
        # the session's losses so far (`session_lost`), and that count when the newest
        # tick arrived: a tick that came before a loss may be one the clock went on from
        self._losses = 0
        self._latest_losses = 0
        self._handed_losses = 0
        self._gap = False  # a wait in which the process did not run, since the last tick
        self.after_gap = False  # of the tick last handed out

    def on_clock(self, key: str, tick: SimClock) -> None:
        """The subscriber callback: keep the newest tick."""
        with self.lock:
            if self.latest is None or tick.tick > self.latest.tick:
                self.latest = tick
                self._latest_losses = self._losses
                self.lock.notify_all()

    def session_lost(self) -> None:
        """The session lost its router (Zenoh's thread; never blocks)."""
        with self.lock:
            self._losses += 1
            self.lock.notify_all()

    def next_tick(self, stop: threading.Event, timeout_s: float = 0.2) -> SimClock | None:
        """A tick newer than the last one handed out, or None after `timeout_s` or a stop."""
        with self.lock:
            started_s = self._clock()
            self.lock.wait_for(
                lambda: stop.is_set() or (self.latest is not None and self.latest.tick > self.done),
                timeout=timeout_s,
            )
            if self._clock() - started_s > timeout_s + NOT_RUNNING_GAP_S:
                self._gap = True  # the process did not run for a while: frozen, or starved
            tick = self.latest
            if stop.is_set() or tick is None or tick.tick <= self.done:
                return None
            self.done = tick.tick
            self.after_gap, self._gap = self._gap, False
            self._handed_losses = self._latest_losses
            return tick

    def moved_on_from(self, tick: SimClock, stop: threading.Event, confirm_s: float) -> bool:
        """Whether the clock has moved on from `tick`, the tick just handed out: it came
        before the session was lost, or, handed out after a wait in which the process did
        not run, the session is lost or a newer tick comes within `confirm_s` (a thawed
        client notices within a lease that the router dropped it). Such a tick is given
        back: it is taken again only if it comes anew (the clock sends a tick again while
        it waits for a participant)."""
        with self.lock:

            def newer() -> bool:
                return self.latest is not None and self.latest.tick > tick.tick

            if self.after_gap:
                self.lock.wait_for(
                    lambda: stop.is_set() or self._losses != self._handed_losses or newer(),
                    timeout=confirm_s,
                )
            stale = self._losses != self._handed_losses or (self.after_gap and newer())
            if stale:
                self.done = tick.tick - 1
                if self.latest is not None and self.latest.tick == tick.tick:
                    self.latest = None
            return stale


# How often a lockstep participant looks again for the previous tick's messages when they
# are not all in yet (rare: the clock counted them, so they are on their way).
LOCKSTEP_POLL_S = 0.0002
# Two looks further apart than this mean the process did not run in between (frozen, or
# starved of a core): such a gap counts as this much waiting, no more.
NOT_RUNNING_GAP_S = 0.25


def poll_until(
    arrived: Callable[[], bool], take: Callable[[], object], timeout_s: float,
    clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
) -> bool:  # fmt: skip
    """Take what came (`take`, from the subscriptions' rings), until `arrived()` or
    `timeout_s` of waiting passed; whether it arrived. A gap between two looks counts
    as NOT_RUNNING_GAP_S at most: a process frozen mid-wait (SIGSTOP, a laptop's lid)
    and thawed must not give up at once, before its threads could receive what came
    meanwhile; a starved one still reaches its end."""
    waited_s = 0.0
    last_s = clock()
    take()
    while not arrived():
        now_s = clock()
        waited_s += min(now_s - last_s, NOT_RUNNING_GAP_S)
        last_s = now_s
        if waited_s >= timeout_s:
            return False
        sleep(LOCKSTEP_POLL_S)
        take()
    return True
