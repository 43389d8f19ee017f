"""The lockstep clock's holds: before the first tick at or after each hold time it calls
its hold and waits for it, so what the runner does there (a dropout's freeze or thaw)
is in before any participant can do that tick."""

import threading

import pytest

from fleet.messages import SimClock
from fleet.sim.lockstep import LockstepClock


def test_the_clock_holds_once_before_the_first_tick_at_or_after_each_hold_time(bus_factory):
    clock_bus, listener = bus_factory(), bus_factory()
    heard: list[int] = []
    listener.subscribe(listener.keys.clock, SimClock, lambda _key, tick: heard.append(tick.tick))
    held: list[tuple[float, int]] = []
    clock: LockstepClock

    def hold(t_s: float) -> None:
        held.append((t_s, clock.ticks))  # ticks done so far: the next one is not out yet

    # no participants: the clock goes as fast as it can, holds apart
    clock = LockstepClock(clock_bus, 0.02, 0.2, None, [], holds_s=[0.1, 0.05, 0.1], on_hold=hold)
    clock.connect()
    clock.run(threading.Event())
    assert [t_s for t_s, _ in held] == [pytest.approx(0.06), pytest.approx(0.1)]
    assert [ticks for _, ticks in held] == [3, 5]
    assert clock.ticks == 11


def test_a_stop_during_a_hold_publishes_no_further_tick(bus_factory):
    stop = threading.Event()
    clock = LockstepClock(
        bus_factory(), 0.02, 0.2, None, [], holds_s=[0.04], on_hold=lambda _t_s: stop.set()
    )
    clock.connect()
    clock.run(stop)
    assert clock.ticks == 2


def test_holds_without_a_hold_are_refused(bus_factory):
    with pytest.raises(ValueError, match="on_hold"):
        LockstepClock(bus_factory(), 0.02, 0.2, None, [], holds_s=[1.0])
