import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fleet.diff_drive import DiffDriveGeometry, body_velocity
from fleet.formation import robot_command
from fleet.messages import Command, FleetStatus, RobotState, TargetState
from fleet.mission import load_mission
from robot_agent.core import AgentCore

MISSION = load_mission("paper-case-1", t0_s=1000.0)
GEOMETRY = DiffDriveGeometry()
MAX_WHEEL = 20.0


def target(stamp_s, x=1.5, y=-1.5, vx=0.0, vy=0.0):
    return TargetState(seq=0, stamp_s=stamp_s, x_m=x, y_m=y, vx_m_s=vx, vy_m_s=vy, source="model")


def neighbour(robot_id, stamp_s, bias=(0.0, 0.0), theta_rad=0.0, v_m_s=0.0, w_rad_s=0.0):
    return RobotState(
        robot_id=robot_id,
        seq=0,
        stamp_s=stamp_s,
        x_m=bias[0],
        y_m=bias[1],
        theta_rad=theta_rad,
        bias_x_m=bias[0],
        bias_y_m=bias[1],
        phase_rad=None,
        radius_m=None,
        v_m_s=v_m_s,
        w_rad_s=w_rad_s,
        mode="running",
        reason="",
        front_id=None,
        target_age_s=None,
        link="connected",
        rejected=0,
        deadline_misses=0,
    )


def running_core(robot_id="r2"):
    core = AgentCore(robot_id, GEOMETRY)
    core.set_mission(MISSION)
    core.apply_command(Command(seq=0, stamp_s=0.0, action="start"))
    return core


def tick(
    core, now_s=1010.0, pose=(4.0, -2.0, math.pi), link_ok=True, tgt="fresh", neighbours=None,
    present=None,
):  # fmt: skip
    if tgt == "fresh":
        tgt = target(now_s - 0.01)
    return core.tick(
        now_s,
        pose,
        link_ok,
        "connected" if link_ok else "disconnected",
        tgt,
        neighbours or {},
        MAX_WHEEL,
        present=present,
    )


def test_a_running_robot_gets_the_simulators_law_as_wheel_speeds():
    core = running_core("r2")
    others = {
        "r1": neighbour("r1", 1009.99, (3.6, -2.9)),
        "r3": neighbour("r3", 1009.99, (3.4, 1.0)),
    }
    result = tick(core, neighbours=others, tgt=target(1009.99, vx=0.1))
    assert result.mode == "running" and result.reason == ""
    assert result.front_id == "r1"
    expected = robot_command(
        1,
        (4.0, -2.0, math.pi),
        (1.5 + 0.1 * 0.01, -1.5),
        (0.1, 0.0),
        10.0,
        MISSION.formation.spec(),
        MISSION.control.gains(),
        (3.6, -2.9),
        np.concatenate(([o.position_m for o in MISSION.obstacles], [(3.6, -2.9), (3.4, 1.0)])),
        np.zeros(len(MISSION.obstacles) + 2),
    )
    v, w = body_velocity(*result.wheels_rad_s, GEOMETRY)
    assert v == pytest.approx(result.v_m_s) and w == pytest.approx(result.w_rad_s)
    if max(abs(s) for s in result.wheels_rad_s) < MAX_WHEEL * 0.999:
        assert (result.v_m_s, result.w_rad_s) == pytest.approx(
            (float(expected.v_m_s), float(expected.w_rad_s))
        )
    else:  # scaled down on the same arc
        assert result.w_rad_s * float(expected.v_m_s) == pytest.approx(
            float(expected.w_rad_s) * result.v_m_s
        )


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (dict(link_ok=False), "motor controller link disconnected"),
        (dict(tgt=None), "no target"),
        (dict(tgt=target(1009.0)), "target stale"),
        (dict(pose=(math.nan, 0.0, 0.0)), "the pose estimate is not finite"),
        (dict(pose=(2e6, 0.0, 0.0)), "the pose estimate is beyond ±1e+06 m"),
    ],
)
def test_a_missing_or_stale_input_means_waiting_with_zero_wheels(change, reason):
    result = tick(running_core(), **change)
    assert result.mode == "waiting"
    assert result.wheels_rad_s is None and result.v_m_s == 0.0 and result.w_rad_s == 0.0
    assert result.reason.startswith(reason)


def test_no_mission_and_not_in_the_ring_are_reasons_too():
    core = AgentCore("r2", GEOMETRY)
    core.apply_command(Command(seq=0, stamp_s=0.0, action="start"))
    assert tick(core).reason == "no mission"
    stranger = AgentCore("r9", GEOMETRY)
    stranger.set_mission(MISSION)
    stranger.apply_command(Command(seq=0, stamp_s=0.0, action="start"))
    assert tick(stranger).reason == "not in the mission's ring"


def test_a_stale_stranger_is_ignored_but_a_ring_member_that_left_still_repels():
    near = (3.9 - 0.2, -2.0)  # 0.2 m ahead of the bias point (3.9, -2): well within rho0
    fresh = tick(running_core(), neighbours={"r3": neighbour("r3", 1009.99, near)})
    left = tick(running_core(), neighbours={"r3": neighbour("r3", 1000.0, near)})
    stranger = tick(running_core(), neighbours={"x9": neighbour("x9", 1000.0, near)})
    alone = tick(running_core())
    assert stranger.wheels_rad_s == alone.wheels_rad_s
    assert fresh.wheels_rad_s != alone.wheels_rad_s
    assert left.wheels_rad_s != alone.wheels_rad_s  # it stopped there: do not drive through


def test_another_agent_publishing_as_this_robot_means_waiting_whatever_it_was_told():
    core = running_core("r2")
    dup = "00000000000000d2"
    result = core.tick(1010.0, (4.0, -2.0, math.pi), True, "connected", target(1009.99), {},
                       MAX_WHEEL, duplicate_session=dup)  # fmt: skip
    assert (result.mode, result.wheels_rad_s) == ("waiting", None)
    assert result.reason == f"duplicate robot id: another agent (session {dup}) publishes as r2"
    idle = AgentCore("r2", GEOMETRY)
    idle.set_mission(MISSION)
    assert idle.tick(1010.0, (4.0, -2.0, math.pi), True, "connected", None, {}, MAX_WHEEL,
                     duplicate_session=dup).reason.startswith("duplicate robot id")  # fmt: skip
    core.apply_command(Command(seq=1, stamp_s=0.0, action="estop"))
    assert core.tick(1010.0, (4.0, -2.0, math.pi), True, "connected", target(1009.99), {},
                     MAX_WHEEL, duplicate_session=dup).mode == "estop"  # fmt: skip


def test_both_robots_of_a_duplicate_id_repel_while_heard():
    near = (3.9 - 0.2, -2.0)  # 0.2 m ahead of the bias point: well within rho0
    far = neighbour("r3", 1009.99, (9.0, 9.0))

    def run(also_there):
        return running_core().tick(
            1010.0, (4.0, -2.0, math.pi), True, "connected", target(1009.99), {"r3": far},
            MAX_WHEEL, also_there=also_there,
        )  # fmt: skip

    alone = run([])
    second = run([neighbour("r3", 1009.99, near)])
    gone = run([neighbour("r3", 1000.0, near)])  # that agent no longer heard: no robot there
    assert second.wheels_rad_s != alone.wheels_rad_s
    assert gone.wheels_rad_s == alone.wheels_rad_s


def test_the_ring_is_relinked_over_a_robot_that_left():
    core = running_core("r4")
    everyone = {r: neighbour(r, 1009.99, (9.0, 9.0)) for r in ("r1", "r2", "r3", "r5")}
    assert tick(core, neighbours=everyone).front_id == "r3"
    without_r3 = dict(everyone, r3=neighbour("r3", 1000.0, (9.0, 9.0)))
    assert tick(core, neighbours=without_r3).front_id == "r2"
    assert tick(core, neighbours=everyone).front_id == "r3"  # back in its slot
    # a robot whose token has gone is out at once, however fresh its last state
    gone = tick(core, neighbours=everyone, present=frozenset({"r1", "r2", "r5"}))
    assert gone.front_id == "r2"


def test_without_robot_1_the_first_alive_robot_anchors_and_follows_no_one():
    core = running_core("r2")
    others = {r: neighbour(r, 1009.99, (9.0, 9.0)) for r in ("r3", "r4", "r5")}
    assert tick(core, neighbours=others).front_id is None
    assert tick(core, neighbours=dict(others, r1=neighbour("r1", 1009.99))).front_id == "r1"


def test_estop_latches_until_clear_and_clear_leaves_the_robot_idle():
    core = running_core()
    core.apply_command(Command(seq=1, stamp_s=0.0, action="estop"))
    assert tick(core).mode == "estop"
    assert core.apply_command(Command(seq=2, stamp_s=0.0, action="start"))
    assert tick(core).mode == "estop"  # start does not release an e-stop
    core.apply_command(Command(seq=3, stamp_s=0.0, action="clear"))
    assert tick(core).mode == "idle"
    core.apply_command(Command(seq=4, stamp_s=0.0, action="start"))
    assert tick(core).mode == "running"


def test_commands_for_another_robot_are_not_applied():
    core = running_core("r2")
    assert not core.apply_command(Command(seq=9, stamp_s=0.0, action="estop", robot_id="r3"))
    assert tick(core).mode == "running"


def test_fleet_status_sets_the_state_and_an_estopped_fleet_latches():
    core = AgentCore("r2", GEOMETRY)
    core.set_mission(MISSION)
    core.apply_status(FleetStatus(seq=1, stamp_s=0.0, state="running"))
    assert tick(core).mode == "running"
    core.apply_status(FleetStatus(seq=2, stamp_s=0.0, state="running", robots={"r2": "estop"}))
    assert tick(core).mode == "estop"
    core.apply_status(FleetStatus(seq=3, stamp_s=0.0, state="running"))
    assert tick(core).mode == "estop"  # only a clear releases it


finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
anything = st.floats(allow_nan=True, allow_infinity=True)


@settings(deadline=None, max_examples=200)
# found by this test: the scaling to the wheel limit left a wheel an ulp above it
@example(pose=(-0.00390625, -0.99609375, 0.0), target_xy=(0.0, 46594.0),
         target_v=(0.0, -790.6875), other=(0.0, 0.0))  # fmt: skip
@given(
    pose=st.tuples(anything, anything, anything),
    target_xy=st.tuples(finite, finite),
    target_v=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    other=st.tuples(finite, finite),
)
def test_wheels_are_never_non_finite_or_beyond_the_limit(pose, target_xy, target_v, other):
    core = running_core()
    tgt = target(1009.99, *target_xy, *target_v)
    result = tick(core, pose=pose, tgt=tgt, neighbours={"r1": neighbour("r1", 1009.99, other)})
    if result.wheels_rad_s is not None:
        assert all(math.isfinite(s) and abs(s) <= MAX_WHEEL for s in result.wheels_rad_s)
    assert math.isfinite(result.v_m_s) and math.isfinite(result.w_rad_s)


def test_a_state_heard_late_is_moved_on_by_the_command_its_robot_was_executing():
    state = neighbour("r1", 100.0, (1.0, 2.0), theta_rad=math.pi / 2, v_m_s=0.4, w_rad_s=0.5)
    bias_m = 0.1
    # the bias point's velocity (Eq. 3): v·u(θ) + d·ω·u⊥(θ) = (−0.05, 0.4) m/s here
    assert state.bias_at(100.2, bias_m, 0.5) == pytest.approx((1.0 - 0.01, 2.0 + 0.08))
    assert state.bias_at(101.0, bias_m, 0.5) == pytest.approx((1.0 - 0.025, 2.0 + 0.2))  # at most
    assert state.bias_at(99.0, bias_m, 0.5) == (1.0, 2.0)  # a stamp ahead: not moved back
    unknown = state.model_copy(update={"bias_x_m": None, "bias_y_m": None})
    assert unknown.bias_at(100.2, bias_m, 0.5) is None


def test_the_front_robot_and_the_repellers_are_where_their_commands_took_them():
    """r1 (r2's front) heard 0.3 s ago driving at 0.5 m/s along +x is followed where it is
    now, 0.15 m further on; r3, a ring member that has left (heard 2 s ago), repels from
    where it was last heard of."""
    now_s, pose, r1_at = 1010.0, (2.03, -0.97, 3 * math.pi / 4), (1.49, -0.75)
    others = {
        "r1": neighbour("r1", now_s - 0.3, r1_at, v_m_s=0.5),
        "r3": neighbour("r3", now_s - 2.0, (3.4, 1.0), v_m_s=0.5),
    }
    result = tick(running_core("r2"), now_s, pose, neighbours=others, tgt=target(now_s))
    obstacles = [o.position_m for o in MISSION.obstacles]

    def law(front):
        return robot_command(
            1, pose, (1.5, -1.5), (0.0, 0.0), 10.0, MISSION.formation.spec(),
            MISSION.control.gains(), front, np.array([*obstacles, front, (3.4, 1.0)]),
            np.zeros(len(obstacles) + 2),
        )  # fmt: skip

    moved, heard = law((r1_at[0] + 0.15, r1_at[1])), law(r1_at)
    # the two places give arcs far apart: the test tells them apart
    assert abs(moved.w_rad_s / moved.v_m_s - heard.w_rad_s / heard.v_m_s) > 1.0
    assert result.front_id == "r1" and result.wheels_rad_s is not None
    # the moved front's command, on its arc (the wheel-speed limit may slow it down)
    assert result.w_rad_s / result.v_m_s == pytest.approx(moved.w_rad_s / moved.v_m_s)
    assert abs(result.v_m_s) <= abs(float(moved.v_m_s)) + 1e-9
