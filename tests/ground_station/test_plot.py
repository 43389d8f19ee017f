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
    assert "wrote 7 plots to" in capsys.readouterr().out  # one mission: into --out itself
    assert len(list((tmp_path / "plots").glob("*.png"))) == 7


def test_a_recording_of_several_missions_plots_each_or_the_one_named(tmp_path, capsys):
    """A lab pushes a second mission mid-session: each is drawn, in a folder of its own,
    from the states that name it; --mission draws one."""
    path = tmp_path / "two.mcap"
    first = mission_from_scenario(load_scenario("paper-case-1"), 0.0)
    second = first.model_copy(update={"mission_id": "case1-again", "t0_s": 10.0})
    keys = FleetKeys("lab")
    recorder = McapRecorder(path, keys)
    for mission, t0 in ((first, 0.0), (second, 10.0)):
        recorder.record(keys.mission, encode(mission), mission.encoding(), round(t0 * 1e9))
        for k in range(round(2.0 * HZ)):
            t = t0 + k / HZ
            for i, robot_id in enumerate(mission.ring):
                x = i + (0.1 * t if mission is first else -0.1 * t)
                state = robot_state(
                    robot_id, seq=round(t * HZ), stamp_s=t, x_m=x, y_m=0.0, theta_rad=0.0,
                    bias_x_m=x, bias_y_m=0.0, radius_m=abs(x), phase_rad=0.0,
                ).model_copy(update={"mission_id": mission.mission_id})  # fmt: skip
                recorder.record(keys.robot_state(robot_id), encode(state), state.encoding(),
                                round(t * 1e9))  # fmt: skip
    recorder.close()
    out = tmp_path / "plots"
    assert main(["plot", str(path), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"mission {first.mission_id}: wrote 7 plots to {out / first.mission_id}" in said
    assert f"mission case1-again: wrote 7 plots to {out / 'case1-again'}" in said
    for folder in (out / first.mission_id, out / "case1-again"):
        assert len(list(folder.glob("*.png"))) == 7
    # each from its own states: the first moved right, the second left
    runs = [load_fleet_run(path, mission_id=m.mission_id) for m in (first, second)]
    assert [run.mission.mission_id for run in runs] == [first.mission_id, "case1-again"]
    moves = [run.position_m[-1, 0].real - run.position_m[0, 0].real for run in runs]
    assert moves[0] > 0.1 and moves[1] < -0.1
    only = tmp_path / "one"
    assert main(["plot", str(path), "--out", str(only), "--mission", "case1-again"]) == 0
    assert f"mission case1-again: wrote 7 plots to {only}" in capsys.readouterr().out
    assert main(["plot", str(path), "--mission", "nope"]) == 2
    assert "no mission 'nope' (it holds" in capsys.readouterr().err


def test_a_mission_replaced_before_its_start_is_named_not_drawn(tmp_path, capsys):
    """A lab pushes a mission to start in 5 s, then another 1 s later: the first never
    began (its robots' states, waiting for its start, all came before it). Plotting the
    recording draws the second and says why the first is not drawn; asked for the first
    alone, or for a recording of it alone, it says so and exits with an error."""
    first = mission_from_scenario(load_scenario("paper-exp-1"), 5.0)
    second = mission_from_scenario(load_scenario("paper-case-1"), 1.0)
    keys = FleetKeys("lab")

    def record(path, missions):
        recorder = McapRecorder(path, keys)
        for mission, (start_s, end_s) in missions:
            recorder.record(keys.mission, encode(mission), mission.encoding(),
                            round(start_s * 1e9))  # fmt: skip
            for k in range(round(start_s * HZ), round(end_s * HZ)):
                t = k / HZ
                for i, robot_id in enumerate(mission.ring):
                    state = robot_state(
                        robot_id, seq=k, stamp_s=t, x_m=float(i), y_m=0.0, theta_rad=0.0,
                        bias_x_m=float(i), bias_y_m=0.0, radius_m=float(i), phase_rad=0.0,
                    ).model_copy(update={"mission_id": mission.mission_id})  # fmt: skip
                    recorder.record(keys.robot_state(robot_id), encode(state),
                                    state.encoding(), round(t * 1e9))  # fmt: skip
        recorder.close()

    path = tmp_path / "replaced.mcap"
    record(path, [(first, (0.0, 1.0)), (second, (1.0, 3.0))])
    out = tmp_path / "plots"
    assert main(["plot", str(path), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert (
        f"mission {first.mission_id}: not drawn: it never began (its robots' last state "
        "came 4.0 s before its start time)"
    ) in said
    assert f"mission {second.mission_id}: wrote 7 plots to {out / second.mission_id}" in said
    assert len(list((out / second.mission_id).glob("*.png"))) == 7
    assert not (out / first.mission_id).exists()
    assert main(["plot", str(path), "--mission", first.mission_id]) == 2
    err = capsys.readouterr().err
    assert f"mission {first.mission_id} never began: its robots' last state came 4.0 s" in err
    assert "Traceback" not in err
    alone = tmp_path / "alone.mcap"
    record(alone, [(first, (0.0, 1.0))])
    assert main(["plot", str(alone)]) == 2
    assert f"mission {first.mission_id} never began" in capsys.readouterr().err
