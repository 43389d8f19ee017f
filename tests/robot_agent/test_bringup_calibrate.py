"""`robot-agent calibrate` on simulated robots whose true wheels, wheelbase and gyro differ
from their configs, in simulated time, measured as a tape measure would (1 cm, 1°): it
must recover the wheel-diameter ratio within 0.1 percentage points, the wheelbase within
0.5 % and the gyro's scale within 0.2 %, and the squares driven again with its
corrections must err at most a fifth of what they erred before."""

from __future__ import annotations

import io
import json

import pytest

from benchmarks.calibrated import BRISK, MiscalibratedRobot, calibrate_simulated
from fleet import defaults
from fleet.errors import FleetError
from robot_agent import cli
from robot_agent.bringup.calibrate import Calibration, CalibrationPlan
from robot_agent.config import load_robot_config

# Coarser physics and telemetry than the defaults: a square's errors do not depend on them,
# and ten 4 m squares are then seconds of CPU, not tens.
FAST = "&physics_step_s=0.005&telemetry_hz=50"


def _robot(seed: int, mismatch: float, separation_error: float, gyro_error: float) -> str:
    """A robot whose left wheel is r·(1 + m/2) and right r·(1 − m/2), whose wheels are
    (1 + e) further apart than nominal, and whose gyro reads (1 + g) of the rate."""
    return MiscalibratedRobot("", seed, mismatch, separation_error, gyro_error, FAST).url


def _calibrate(robot: tuple[int, float, float, float], plan: CalibrationPlan, tape_seed: int):
    return calibrate_simulated(MiscalibratedRobot("", *robot, FAST), plan, tape_seed)


def _assert_recovered(calibration: Calibration, mismatch: float, sep_err: float, gyro: float):
    c = calibration.corrections
    true_ed = (1 - mismatch / 2) / (1 + mismatch / 2)  # D_R / D_L
    assert abs(c.ed - true_ed) <= 0.001, (c.ed, true_ed)
    true_separation_m = defaults.WHEEL_SEPARATION_M * (1 + sep_err)
    assert c.wheel_separation_m == pytest.approx(true_separation_m, rel=0.005)
    assert calibration.gyro_scale == pytest.approx(1 + gyro, abs=0.002)


def test_ten_4_m_squares_recover_the_wheels_and_the_gyro():
    # the left wheel 1.5 % larger, the wheelbase 3 % off, the gyro 1 % off
    plan = CalibrationPlan(side_m=4.0, runs=5, verify=False, **BRISK)
    calibration = _calibrate((7, 0.015, 0.03, 0.01), plan, tape_seed=1)
    _assert_recovered(calibration, 0.015, 0.03, 0.01)
    assert calibration.after is None
    assert calibration.before.e_max_syst_m > 3.0  # the robot was far off: a real test


def test_in_a_smaller_room_other_errors_are_recovered_and_the_squares_again_err_a_fifth():
    # the right wheel 1 % larger, the wheelbase 2 % short, the gyro 0.8 % slow
    plan = CalibrationPlan(side_m=2.0, runs=3, **BRISK)
    calibration = _calibrate((11, -0.01, -0.02, -0.008), plan, tape_seed=2)
    _assert_recovered(calibration, -0.01, -0.02, -0.008)
    assert calibration.after is not None and calibration.before.e_max_syst_m > 0.3
    assert calibration.after.e_max_syst_m <= calibration.before.e_max_syst_m / 5


CONFIG = """# r3: the lab's third robot
robot_id = "r3"
motor_controller = "{url}"

[wheels]
wheel_radius_m = 0.033        # measured with calipers
wheel_separation_m = 0.16     # centre to centre of the tyres
"""


def test_calibrate_writes_the_corrections_into_the_config_keeping_its_comments(tmp_path, capsys):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG.format(url=_robot(5, 0.02, 0.04, 0.015)))
    argv = ["calibrate", "--config", str(path), "--yes", "--sim-tape", "--side-m", "1"]
    assert cli.main([*argv, "--runs", "1", "--no-verify", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["after"] is None and report["before"]["e_max_syst_m"] > 0.1
    text = path.read_text()
    assert "# measured with calipers" in text and "# centre to centre of the tyres" in text
    config = load_robot_config(path)
    wheels = config.wheels
    assert wheels.wheel_separation_m == pytest.approx(0.16 * 1.04, rel=0.01)
    assert wheels.left_wheel_radius_multiplier == pytest.approx(1.01, abs=0.002)
    assert wheels.right_wheel_radius_multiplier == pytest.approx(0.99, abs=0.002)
    assert config.imu.gyro_scale == pytest.approx(1.015, abs=0.003)
    assert report["corrections"]["imu"]["gyro_scale"] == config.imu.gyro_scale
    # a dry run reports and writes nothing
    before = path.read_bytes()
    assert cli.main([*argv, "--runs", "1", "--no-verify", "--dry-run"]) == 0
    assert "E_max,syst" in capsys.readouterr().out and path.read_bytes() == before


@pytest.mark.parametrize(
    ("flag", "value", "why"),
    [
        ("--side-m", "0", "positive length"),
        ("--side-m", "0.001", "at least 0.25 m"),
        ("--runs", "0", "at least"),
    ],
)
def test_a_plan_that_cannot_be_driven_is_refused_before_anything_moves(
    tmp_path, capsys, flag, value, why
):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG.format(url=_robot(5, 0.0, 0.0, 0.0)))
    assert cli.main(["calibrate", "--config", str(path), "--yes", "--sim-tape", flag, value]) == 2
    assert why in capsys.readouterr().err


def test_the_operator_enters_each_measurement_by_hand(tmp_path, capsys, monkeypatch):
    path = tmp_path / "robot.toml"
    # a robot as its config says (its gyro's own noise and bias aside)
    path.write_text(CONFIG.format(url=_robot(5, 0.0, 0.0, 0.0)))
    square = "y\n0\n0\n0\n"  # may it drive? yes; forward 0 m, left 0 m, heading 0°
    turn = "y\n0\n"  # may it turn? yes; heading 0° against the mark
    monkeypatch.setattr("sys.stdin", io.StringIO(square * 2 + turn))
    argv = ["calibrate", "--config", str(path), "--side-m", "1", "--runs", "1"]
    assert cli.main([*argv, "--no-verify", "--dry-run", "--json"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert "forward of the mark along its line" in captured.err
    assert "heading against the line" in captured.err
    assert report["ed"] == pytest.approx(1.0, abs=0.002)
    assert report["eb"] == pytest.approx(1.0, abs=0.005)
    assert report["gyro_scale"] == pytest.approx(1.0, abs=0.003)


def test_a_slip_at_the_tape_is_asked_again_and_nonsense_stops_with_the_measurements(
    tmp_path, capsys, monkeypatch
):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG.format(url=_robot(5, 0.0, 0.0, 0.0)))
    argv = ["calibrate", "--config", str(path), "--side-m", "0.5", "--runs", "1",
            "--no-verify", "--dry-run", "--json"]  # fmt: skip
    turn = "y\n0\n"
    # centimetres typed as metres, then the right numbers: asked again, then calibrated;
    # a heading read as 359° (1° clockwise) is no slip
    slip = "y\n50\n0\n0\n0\n0\n359\n"
    monkeypatch.setattr("sys.stdin", io.StringIO(slip + "y\n0\n0\n0\n" + turn))
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert (
        "ended 50 m from its mark: a square of 0.5 m ends within 2 m of it (its perimeter). Measure again, in metres"
        in (captured.err)
    )
    assert json.loads(captured.out)["ed"] == pytest.approx(1.0, abs=0.01)
    # the answers end after the first square: it stops there, and says no more than that
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n0\n0\n0\n"))
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "no answer (end of input): stopped here" in err and "nothing was moved" not in err
    # three slips in a row: stopped, nothing written
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n" + "50\n0\n0\n" * 3))
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "no plausible end measured (within 2 m of its mark)" in err
    assert "Traceback" not in err
    # within those bounds, but ends no robot's wheels explain: the fit says so, with the
    # measured ends, not lost in a traceback
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n1.4\n1.4\n0\n" * 2))
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "calibration: the runs give no plausible geometry: Ed 0.705" in err
    assert "measured ends (forward, left, heading): ccw (1.4 m, 1.4 m, 0°); cw (1.4 m" in err
    assert "Traceback" not in err and "Nothing written" in err


def test_an_implausible_end_from_a_measure_nobody_types_stops_at_once():
    """Pose fixes (or the simulated tape) would read the same again: no second asking."""
    from robot_agent.bringup.calibrate import Calibrator
    from robot_agent.bringup.operator import SimulatedOperator

    class FarOff:  # a pose-fix feed whose fixes put the robot 9 m from its mark
        reads = 0

        def start(self) -> None: ...

        def end(self):
            FarOff.reads += 1
            return (9.0, 0.0, 0.0)

    said: list[str] = []
    plan = CalibrationPlan(side_m=1.0, runs=1, verify=False)
    calibrator = Calibrator(None, SimulatedOperator(said.append), FarOff(), plan)
    with pytest.raises(FleetError, match="square before 1/1: no plausible end measured"):
        calibrator._plausible_end("before 1/1")
    assert FarOff.reads == 1
    assert said == ["  square before 1/1 ended 9 m from its mark: a square of 1 m ends within "
                    "4 m of it (its perimeter)"]  # fmt: skip
