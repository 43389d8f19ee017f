"""The simulated motion-capture feed: its rate, its latency and its noise, as configured."""

import math
import statistics

import pytest

from fleet.messages import SimTruth
from fleet.sim.mocap import MocapFeed

TICK_S = 0.01


def truth(robot_id, t_s):
    # a robot driving a circle: its pose is known exactly at every tick
    return SimTruth(robot_id=robot_id, stamp_s=t_s, x_m=math.cos(t_s), y_m=math.sin(t_s),
                    theta_rad=math.remainder(t_s + math.pi / 2, math.tau), v_m_s=1.0,
                    w_rad_s=1.0)  # fmt: skip


def run(feed, seconds, robots=("r1", "r2")):
    """Every fix the feed gives over `seconds` of 100 Hz ticks, with the tick it came at."""
    out = []
    for k in range(round(seconds / TICK_S) + 1):
        now_s = k * TICK_S
        for robot_id in robots:
            feed.add(truth(robot_id, now_s))
        out += [(now_s, robot_id, fix) for robot_id, fix in feed.fixes(now_s)]
    return out


def test_fixes_come_at_the_rate_from_the_latency_ago_with_the_noise_asked_for():
    feed = MocapFeed(rate_hz=25.0, std_xy_m=0.01, std_theta_rad=0.02, latency_s=0.03, seed=4)
    fixes = run(feed, 80.0)
    per_robot = [f for f in fixes if f[1] == "r1"]
    assert abs(len(per_robot) - 25.0 * 80.0) <= 2  # 25 Hz
    assert {r for _, r, _ in fixes} == {"r1", "r2"}
    for now_s, _, fix in per_robot:
        # stamped when the pose was true: the newest tick at least the latency before now
        assert 0.03 - 1e-9 <= now_s - fix.stamp_s < 0.03 + TICK_S
    exact = [(fix, truth("r1", fix.stamp_s)) for _, _, fix in per_robot if fix.stamp_s > 0]
    dx = [fix.x_m - true.x_m for fix, true in exact]
    dtheta = [math.remainder(fix.theta_rad - true.theta_rad, math.tau) for fix, true in exact]
    assert abs(statistics.fmean(dx)) < 0.001 and abs(statistics.stdev(dx) - 0.01) < 0.001
    assert abs(statistics.stdev(dtheta) - 0.02) < 0.002
    assert all(fix.std_xy_m == 0.01 and fix.std_theta_rad == 0.02 for _, _, fix in per_robot)
    assert [fix.seq for _, _, fix in fixes] == list(range(len(fixes)))


def test_the_same_seed_gives_the_same_fixes_and_another_does_not():
    def xs(seed):
        return [f.x_m for _, _, f in run(MocapFeed(30.0, 0.01, 0.01, 0.02, seed), 2.0)]

    assert xs(1) == xs(1) and xs(1) != xs(2)


def test_no_fix_before_the_latency_has_passed():
    feed = MocapFeed(rate_hz=50.0, std_xy_m=0.01, std_theta_rad=0.01, latency_s=0.1)
    assert next(now_s for now_s, _, _ in run(feed, 0.5)) >= 0.1 - 1e-9


@pytest.mark.parametrize("args", [(0.0, 0.01, 0.01, 0.0), (30.0, 0.0, 0.01, 0.0),
                                  (30.0, 0.01, -1.0, 0.0), (30.0, 0.01, 0.01, -0.1)])  # fmt: skip
def test_a_feed_that_cannot_be_is_refused(args):
    with pytest.raises(ValueError, match="mocap"):
        MocapFeed(*args)
