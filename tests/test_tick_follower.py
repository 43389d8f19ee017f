"""The lockstep wait for a tick's inputs: bounded in waiting, not in wall time, so a
process frozen mid-wait and thawed looks again before it gives up."""

from fleet.sim.tick_follower import NOT_RUNNING_GAP_S, poll_until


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
