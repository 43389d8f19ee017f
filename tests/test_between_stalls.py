"""Settling between stalls: the intervals between the links' stalls (every robot's,
merged), when the formation had settled in each, and whether it settled again after the
first interval it settled in."""

from __future__ import annotations

import numpy as np

from fleet.sim.between_stalls import Interval, intervals, merged, resettling


def test_stalls_of_several_robots_merge_where_they_overlap():
    stalls = [[13.0, 14.0], [33.0, 34.0], [13.2, 14.3], [40.0, 41.0], [34.0, 34.5]]
    assert merged(stalls) == [(13.0, 14.3), (33.0, 34.5), (40.0, 41.0)]
    assert merged([]) == []
    # clipped to the run: one that began before it, one past its end
    assert merged([[-0.05, 0.1], [13.95, 14.1], [14.02, 14.17]], 14.0) == [
        (0.0, 0.1),
        (13.95, 14.0),
    ]


def test_a_stall_at_the_very_start_or_end_leaves_no_empty_interval():
    t_s = np.arange(0, 1400) * 0.01
    found = intervals(t_s, t_s > 5.0, [[-0.05, 0.1], [13.99, 14.14], [14.02, 14.17]], 14.0)
    assert found == [Interval(0.1, 13.99, 5.01)]


def _settled(t_s: np.ndarray, spans: list[tuple[float, float]]) -> np.ndarray:
    return np.array([any(a <= t < b for a, b in spans) for t in t_s])


def test_each_interval_says_from_when_the_formation_stayed_settled_to_its_end():
    t_s = np.arange(0, 4000) * 0.01
    # settled from 26 s, knocked out by the stall at 33 s, settled again at 35.5 s
    settled = _settled(t_s, [(20.0, 21.0), (26.0, 33.0), (35.5, 40.0)])
    found = intervals(t_s, settled, [[13.0, 14.0], [33.0, 34.0]], 40.0)
    assert found == [
        Interval(0.0, 13.0, None),  # the approach
        Interval(14.0, 33.0, 26.0),  # the early good second does not count: it left again
        Interval(34.0, 40.0, 35.5),
    ]
    again = resettling(found)
    assert (again.due, again.settled) == (1, 1) and again.longest_s == 1.5


def test_an_interval_not_settled_at_its_end_is_a_failure_and_leaves_no_longest_time():
    t_s = np.arange(0, 6000) * 0.01
    settled = _settled(t_s, [(25.0, 33.0), (36.0, 52.0)])  # out again before the third stall
    found = intervals(t_s, settled, [[13.0, 14.0], [33.0, 34.0], [53.0, 54.0]], 60.0)
    assert [i.settled_at_s for i in found] == [None, 25.0, None, None]
    again = resettling(found)
    assert (again.due, again.settled, again.longest_s) == (2, 0, None)


def test_a_formation_settled_throughout_an_interval_settled_at_its_start():
    t_s = np.arange(0, 2000) * 0.01
    found = intervals(t_s, np.ones(t_s.shape, bool), [[10.0, 11.0]], 20.0)
    assert [i.settled_at_s for i in found] == [0.0, 11.0]
    assert resettling(found).longest_s == 0.0


def test_without_stalls_the_run_is_one_interval_and_nothing_is_due_again():
    t_s = np.arange(0, 1000) * 0.01
    found = intervals(t_s, t_s > 5.0, [], 10.0)
    assert found == [Interval(0.0, 10.0, 5.01)]
    assert resettling(found).due == 0 and resettling(found).longest_s is None
    never = intervals(t_s, np.zeros(t_s.shape, bool), [], 10.0)
    assert resettling(never) == resettling([])
