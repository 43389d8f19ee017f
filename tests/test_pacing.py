"""The fixed-rate loops' clock: ticks a period apart, a late one is a miss, no bursts."""

import threading
import time

from fleet.pacing import Pacer


def test_a_late_tick_is_one_miss_and_the_schedule_restarts_without_a_burst():
    pacer, stop = Pacer(), threading.Event()
    assert pacer.wait(0.01, stop)  # on schedule
    time.sleep(0.05)  # the loop's work ran five periods long
    started = time.monotonic()
    assert pacer.wait(0.01, stop)
    assert pacer.misses == 1 and pacer.late_max_s > 0.03
    assert pacer.wait(0.01, stop)  # the next tick is a period after the late one ...
    assert time.monotonic() - started >= 0.009  # ... not at once, to catch up
    assert pacer.misses == 1


def test_a_set_stop_ends_the_wait_at_once():
    pacer, stop = Pacer(), threading.Event()
    stop.set()
    started = time.monotonic()
    assert not pacer.wait(10.0, stop)
    assert time.monotonic() - started < 5.0


def test_a_stop_set_during_a_long_wait_ends_it_long_before_the_period():
    pacer, stop = Pacer(), threading.Event()
    threading.Timer(0.05, stop.set).start()
    started = time.monotonic()
    assert not pacer.wait(30.0, stop)  # looked at stop every STOP_CHECK_S, not after 30 s
    assert time.monotonic() - started < 10.0


def test_freeze_startup_objects_leaves_them_out_of_later_collections():
    import gc

    from fleet.pacing import freeze_startup_objects

    startup = [[k] for k in range(1000)]  # containers the collector tracks
    try:
        freeze_startup_objects()
        assert gc.get_freeze_count() >= len(startup)
        tracked = {id(o) for o in gc.get_objects()}
        assert not any(id(o) in tracked for o in startup)
        made_later = [0]
        assert gc.is_tracked(made_later) and id(made_later) in {id(o) for o in gc.get_objects()}
    finally:
        gc.unfreeze()


def test_run_thread_realtime_changes_the_calling_thread_alone():
    import os

    from fleet.pacing import run_thread_realtime

    seen: dict[str, object] = {}

    def loop_thread() -> None:
        seen["why_not"] = run_thread_realtime(10)
        seen["policy"] = os.sched_getscheduler(0)
        seen["priority"] = os.sched_getparam(0).sched_priority

    before = os.sched_getscheduler(0)
    thread = threading.Thread(target=loop_thread)
    thread.start()
    thread.join()
    if seen["why_not"] is None:
        assert (seen["policy"], seen["priority"]) == (os.SCHED_FIFO, 10)
    else:  # a user without the rtprio limit: told why, and nothing changed
        assert "not permitted" in str(seen["why_not"]) and seen["policy"] == before
    assert os.sched_getscheduler(0) == before  # the caller's other threads keep theirs
