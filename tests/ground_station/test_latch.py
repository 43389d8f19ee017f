"""Which robots an e-stop holds: the check every sender of `start` makes."""

import pytest

from fleet.errors import FleetError
from fleet.messages import FleetStatus, RobotState
from ground_station.latch import latched_robots, refuse_start_if_latched


def state(robot_id, mode, stamp_s):
    return RobotState(
        robot_id=robot_id, seq=0, stamp_s=stamp_s, x_m=None, y_m=None, theta_rad=None,
        bias_x_m=None, bias_y_m=None, phase_rad=None, radius_m=None, v_m_s=0.0, w_rad_s=0.0,
        mode=mode, reason="", front_id=None, target_age_s=None, link="connected",
        rejected=0, deadline_misses=0,
    )  # fmt: skip


def status(fleet_state, stamp_s, **robots):
    return FleetStatus(seq=1, stamp_s=stamp_s, state=fleet_state, robots=robots)


def test_robots_whose_newest_state_says_estop_are_latched_in_natural_order():
    states = [state("r10", "estop", 5.0), state("r2", "estop", 5.0), state("r3", "running", 5.0)]
    assert latched_robots(states, status("running", 4.0)) == ["r2", "r10"]
    assert latched_robots(states, None, robot_id="r3") == []
    with pytest.raises(FleetError, match=r"^e-stop latched on r2, r10: clear it first \(`gr"):
        refuse_start_if_latched(states, status("running", 4.0))
    refuse_start_if_latched(states, status("running", 4.0), robot_id="r3")  # not held


def test_a_clear_the_status_took_in_after_a_robots_last_state_releases_it():
    before_clear = [state("r1", "estop", 5.0)]
    assert latched_robots(before_clear, status("idle", 5.1)) == []  # cleared since
    assert latched_robots(before_clear, status("running", 5.1, r1="estop")) == ["r1"]


def test_a_fleet_estop_no_robot_has_spoken_since_is_the_fleets():
    assert latched_robots([], status("estop", 5.0)) == ["the fleet"]
    assert latched_robots([state("r1", "idle", 5.5)], status("estop", 5.0)) == []
    assert latched_robots([], status("estop", 5.0), robot_id="r4") == ["r4"]
