"""The monitor's rows: who is out and for how long, whom each robot follows, and errors
judged on the ring the robots still in it fly."""

import math

import pytest

from fleet.messages import RobotState
from fleet.mission import load_mission
from ground_station.monitor import fleet_rows, render

MISSION = load_mission("paper-case-1", t0_s=0.0)
SPEC = MISSION.formation.spec()
NOW_S = 100.0


def on_slot(robot_id, stamp_s=NOW_S, front_id=None, phase_offset_rad=0.0):
    i = MISSION.ring.index(robot_id)
    phase = math.remainder(SPEC.desired_phase_rad[i] + phase_offset_rad, math.tau)
    return RobotState(
        robot_id=robot_id, seq=1, stamp_s=stamp_s, x_m=0.0, y_m=0.0, theta_rad=0.0,
        bias_x_m=0.0, bias_y_m=0.0, phase_rad=phase, radius_m=MISSION.formation.radii_m[i],
        v_m_s=0.0, w_rad_s=0.0, mode="running", reason="", front_id=front_id,
        target_age_s=0.01, link="connected", rejected=0, deadline_misses=0,
    )  # fmt: skip


def test_a_whole_formation_on_its_slots_is_settled():
    states = {r: on_slot(r) for r in MISSION.ring}
    rows, settled = fleet_rows(states, MISSION, NOW_S)
    assert settled
    assert [row.robot_id for row in rows] == MISSION.ring
    assert all(abs(row.spacing_err_rad) < 1e-9 for row in rows)


def test_a_robot_out_of_the_ring_is_shown_with_how_long_and_the_rest_can_settle():
    states = {r: on_slot(r) for r in MISSION.ring}
    states["r3"] = on_slot("r3", stamp_s=NOW_S - 4.0)
    states["r4"] = on_slot("r4", front_id="r2")
    rows, settled = fleet_rows(states, MISSION, NOW_S)
    by_id = {row.robot_id: row for row in rows}
    assert by_id["r3"].mode == "out" and by_id["r3"].reason == "no state for 4.0 s (was running)"
    assert by_id["r3"].age_s == pytest.approx(4.0)
    assert by_id["r4"].front_id == "r2"
    # r2's spacing is now to r4, over the gap: on their slots, no error
    assert by_id["r2"].spacing_err_rad == pytest.approx(0.0, abs=1e-9)
    assert by_id["r3"].spacing_err_rad is None
    assert settled


def test_an_error_on_the_relinked_ring_is_seen_and_the_formation_is_not_settled():
    states = {r: on_slot(r) for r in MISSION.ring}
    states["r3"] = on_slot("r3", stamp_s=NOW_S - 4.0)
    states["r4"] = on_slot("r4", phase_offset_rad=0.2)
    rows, settled = fleet_rows(states, MISSION, NOW_S)
    by_id = {row.robot_id: row for row in rows}
    assert by_id["r2"].spacing_err_rad == pytest.approx(0.2)
    assert not settled


def test_a_robot_never_heard_of_keeps_the_formation_unsettled():
    states = {r: on_slot(r) for r in MISSION.ring if r != "r5"}
    _, settled = fleet_rows(states, MISSION, NOW_S)
    assert not settled


def test_the_table_renders_the_follows_column():
    from rich.console import Console

    states = {r: on_slot(r, front_id="r9") for r in MISSION.ring}
    rows, settled = fleet_rows(states, MISSION, NOW_S)
    console = Console(record=True, width=200)
    console.print(render(rows, settled, None, 0))
    text = console.export_text()
    assert "follows" in text and "r9" in text


def test_a_rotating_formations_phase_error_is_judged_at_each_states_own_stamp():
    rate_rad_s = 0.1
    turning = MISSION.model_copy(update={
        "formation": MISSION.formation.model_copy(update={"rotation_rad_s": rate_rad_s})
    })  # fmt: skip
    stamp_s = NOW_S - 0.5  # heard half a second ago, when its slot was half a step back
    states = {r: on_slot(r, stamp_s, phase_offset_rad=rate_rad_s * stamp_s) for r in MISSION.ring}
    rows, _ = fleet_rows(states, turning, NOW_S)
    assert all(abs(row.phase_err_rad) < 1e-9 for row in rows)  # on its slot when it reported


def test_a_robot_id_two_agents_publish_as_is_a_red_row_and_no_settled_formation():
    from fleet.agents_seen import AgentsSeen

    agents = AgentsSeen()
    for robot_id in MISSION.ring:
        agents.add(on_slot(robot_id))
    agents.add(on_slot("r3").model_copy(update={"session_id": "00000000000000d3"}))
    duplicates = agents.duplicates(NOW_S, MISSION.state_timeout_s)
    assert list(duplicates) == ["r3"] and len(duplicates["r3"]) == 2
    states = {r: on_slot(r) for r in MISSION.ring}
    rows, settled = fleet_rows(states, MISSION, NOW_S, duplicates=duplicates)
    assert not settled
    row = next(r for r in rows if r.robot_id == "r3")
    assert row.agents == 2 and row.reason == "duplicate robot id: 2 agents publish as r3"
    table = render(rows, settled, None, 0)
    styles = {r.robot_id: table.rows[k].style for k, r in enumerate(rows)}
    assert styles["r3"] == "bold red" and styles["r1"] is None
    assert "duplicate robot id: r3 (2 agents)" in str(table.caption)
    # that agent no longer heard: one agent again
    assert agents.duplicates(NOW_S + 1.0, MISSION.state_timeout_s) == {}


def test_the_title_never_says_running_while_a_robot_stands_estopped():
    from fleet.messages import FleetStatus

    states = {r: on_slot(r) for r in MISSION.ring}
    states["r2"] = states["r2"].model_copy(update={"mode": "estop"})
    states["r4"] = states["r4"].model_copy(update={"mode": "estop"})
    rows, settled = fleet_rows(states, MISSION, NOW_S)
    running = FleetStatus(seq=3, stamp_s=NOW_S, state="running")
    title = str(render(rows, settled, running, 0).title)
    assert title.startswith("fleet: e-stop latched on r2, r4 (told running)")
    assert "fleet: running" not in title
    calm = {r: on_slot(r) for r in MISSION.ring}
    assert str(render(*fleet_rows(calm, MISSION, NOW_S), running, 0).title).startswith(
        "fleet: running"
    )


def test_settled_is_the_run_metrics_settled_the_first_robots_phase_error_included():
    """Every robot on its circle, the spacings right, but the whole ring turned 5° off
    its slots: the run metrics say not settled (robot 1's phase error), so does the table."""
    turned = {r: on_slot(r, phase_offset_rad=math.radians(5.0)) for r in MISSION.ring}
    rows, settled = fleet_rows(turned, MISSION, NOW_S)
    assert all(abs(row.spacing_err_rad) < 1e-9 for row in rows)
    assert not settled
    slightly = {r: on_slot(r, phase_offset_rad=math.radians(1.0)) for r in MISSION.ring}
    assert fleet_rows(slightly, MISSION, NOW_S)[1]  # within the 2° threshold
