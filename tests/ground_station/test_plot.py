"""`ground-station plot` on a real fleet's recording: a mission without initial poses, no
simulated truth, robots set down by hand wherever they were."""

import math

from tests_fleet_helpers import robot_state

from fleet.keys import FleetKeys
from fleet.messages import encode
from fleet.mission import mission_from_scenario
from fleet.recording import McapRecorder
from fleet.scenario_files import load_scenario
from fleet.sim.fleet_run import load_fleet_run
from ground_station.cli import main

HZ = 50.0


def real_fleet_recording(path, seconds=2.0):
    """paper-case-1's mission as a lab pushes it (no initial poses), its five robots
    starting 5 cm apart, which no scenario may ask for, then driving off."""
    mission = mission_from_scenario(load_scenario("paper-case-1"), 0.0).model_copy(
        update={"initial_poses": None}
    )
    keys = FleetKeys("lab")
    recorder = McapRecorder(path, keys)
    recorder.record(keys.mission, encode(mission), mission.encoding(), 0)
    for k in range(round(seconds * HZ)):
        t = k / HZ
        for i, robot_id in enumerate(mission.ring):
            x, y = 0.05 * i + 0.1 * t, 0.0
            state = robot_state(
                robot_id, seq=k, stamp_s=t, x_m=x, y_m=y, theta_rad=0.0, bias_x_m=x + 0.1,
                bias_y_m=y, radius_m=math.hypot(x + 0.1, y), phase_rad=0.0,
            )  # fmt: skip
            recorder.record(keys.robot_state(robot_id), encode(state), state.encoding(),
                            round(t * 1e9))  # fmt: skip
    recorder.close()
    return mission


def test_a_real_fleets_recording_plots_from_where_the_robots_first_were(tmp_path, capsys):
    path = tmp_path / "lab.mcap"
    real_fleet_recording(path)
    starts = [robot.pose for robot in load_fleet_run(path).scenario().robots]
    assert starts == [(0.05 * i, 0.0, 0.0) for i in range(5)]  # not all at the origin
    assert main(["plot", str(path), "--out", str(tmp_path / "plots")]) == 0
    assert "wrote 7 plots to" in capsys.readouterr().out
    assert len(list((tmp_path / "plots").glob("*.png"))) == 7
