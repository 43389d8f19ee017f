"""The lockstep wait for a tick's inputs: bounded in waiting, not in wall time, so a
process frozen mid-wait and thawed looks again before it gives up. And following the
clock: a tick sent while the participant was frozen is given back, not done."""

import threading

from fleet.messages import SimClock
from fleet.sim.tick_follower import NOT_RUNNING_GAP_S, TickFollower, poll_until


class FakeTime:
    """A clock that moves only when told: each sleep by `step_s`, or by a jump."""

    def __init__(self, step_s: float) -> None:
        self.now_s = 100.0
        self.step_s = step_s
        self.sleeps = 0
        self.jumps: dict[int, float] = {}  # after this many sleeps, the clock jumps

    def clock(self) -> float:
        return self.now_s

    def sleep(self, _s: float) -> None:
        self.sleeps += 1
        self.now_s += self.step_s + self.jumps.get(self.sleeps, 0.0)


def test_an_input_that_never_comes_is_given_up_after_the_timeout():
    fake = FakeTime(0.01)
    assert not poll_until(lambda: False, lambda: None, 2.0, fake.clock, fake.sleep)
    assert 199 <= fake.sleeps <= 201  # 2 s of 10 ms looks


def test_a_process_frozen_mid_wait_looks_again_after_the_thaw():
    fake = FakeTime(0.01)
    fake.jumps[5] = 3.0  # frozen for 3 s, past the whole timeout, after five looks
    arrives_at = 20  # what came meanwhile is taken a few looks after the thaw
    assert poll_until(lambda: fake.sleeps >= arrives_at, lambda: None, 2.0, fake.clock,
                      fake.sleep)  # fmt: skip
    assert fake.sleeps == arrives_at


def test_a_starved_process_still_reaches_the_end_of_its_wait():
    fake = FakeTime(1.0)  # a core only every second: each gap counts as the cap
    assert not poll_until(lambda: False, lambda: None, 2.0, fake.clock, fake.sleep)
    assert fake.sleeps == round(2.0 / NOT_RUNNING_GAP_S)


def clock_tick(k):
    return SimClock(tick=k, t_s=k * 0.02, period_s=0.02)


class Jumps:
    """A monotonic clock that jumps by `frozen_s` once, inside the next wait for a tick
    (between the wait's first and second reading)."""

    def __init__(self) -> None:
        self.now_s = 50.0
        self.frozen_s = 0.0
        self._readings = 0

    def __call__(self) -> float:
        self._readings += 1
        if self._readings % 2 == 0:  # the wait's end
            self.now_s += self.frozen_s
            self.frozen_s = 0.0
        return self.now_s


def later(delay_s, action):
    timer = threading.Timer(delay_s, action)
    timer.start()
    return timer


def test_a_tick_that_came_before_the_session_was_lost_is_given_back_and_taken_when_it_comes_anew():
    stop = threading.Event()
    follower = TickFollower()
    follower.on_clock("clock", clock_tick(150))
    follower.session_lost()  # the router dropped this session: its lease ran out
    tick = follower.next_tick(stop)
    assert tick.tick == 150 and not follower.after_gap
    assert follower.moved_on_from(tick, stop, 5.0)  # no wait without a gap
    assert follower.next_tick(stop, timeout_s=0.01) is None  # not handed out again
    follower.on_clock("clock", clock_tick(150))  # the clock sends it again, to the new session
    again = follower.next_tick(stop)
    assert again.tick == 150 and not follower.moved_on_from(again, stop, 5.0)


def test_a_tick_handed_out_after_the_process_did_not_run_waits_for_the_session_to_say():
    stop = threading.Event()
    jumps = Jumps()
    follower = TickFollower(clock=jumps)
    # thawed with tick 150 in hand; the session finds the router dropped it a moment later
    follower.on_clock("clock", clock_tick(150))
    follower.done = 149
    jumps.frozen_s = 3.0
    tick = follower.next_tick(stop)
    assert tick.tick == 150 and follower.after_gap
    timer = later(0.05, follower.session_lost)
    assert follower.moved_on_from(tick, stop, 5.0)
    timer.join()
    # or a newer tick comes: the clock passed over this participant
    follower.on_clock("clock", clock_tick(300))
    jumps.frozen_s = 3.0
    tick = follower.next_tick(stop)
    assert tick.tick == 300 and follower.after_gap
    timer = later(0.05, lambda: follower.on_clock("clock", clock_tick(301)))
    assert follower.moved_on_from(tick, stop, 5.0)
    timer.join()
    assert follower.next_tick(stop).tick == 301


def test_after_a_gap_with_no_loss_and_no_newer_tick_the_tick_is_done():
    stop = threading.Event()
    jumps = Jumps()
    follower = TickFollower(clock=jumps)
    follower.on_clock("clock", clock_tick(7))
    jumps.frozen_s = NOT_RUNNING_GAP_S + 0.3  # starved, not dropped: the clock waits for it
    tick = follower.next_tick(stop, timeout_s=0.2)
    assert follower.after_gap
    assert not follower.moved_on_from(tick, stop, 0.05)
    assert follower.done == 7
    # and a wait that lasted only its timeout is no gap
    follower.on_clock("clock", clock_tick(8))
    jumps.frozen_s = 0.2
    tick = follower.next_tick(stop, timeout_s=0.2)
    assert not follower.after_gap and not follower.moved_on_from(tick, stop, 5.0)
