"""`robot-agent check` against robots wired wrong on purpose: the simulated firmware, whose
wheel loops follow the counts as the firmware's do (a loop whose drive and count disagree
runs away), in simulated time. It must name each fault, and each pair that looks alike in
one phase, and nothing else; the corrections it finds must make the check pass."""

from __future__ import annotations

import io
import json

import pytest

from firmware_bridge.motor import open_motor_controller, url_options
from firmware_bridge.sim_firmware.config import firmware_config_from_options
from fleet.diff_drive import DiffDriveGeometry
from robot_agent import cli
from robot_agent.bringup.check import BringUpCheck, usb_serial_of
from robot_agent.bringup.diagnosis import (
    BlocksFacts,
    Diagnosis,
    LinkFacts,
    WheelTest,
    judge_blocks,
    judge_link,
)
from robot_agent.bringup.operator import SimulatedOperator, SimulatedTape
from robot_agent.bringup.session import DriveSession, SteppedClock
from robot_agent.config import ImuConfig, load_robot_config

# the physics in 5 ms steps and telemetry at 50 Hz: the check's verdicts need no finer
ROBOT = "loopback://seed=4&on_blocks=true&physics_step_s=0.005&telemetry_hz=50"


def _check(
    faults: str, wiring: int = 0, upside_down: bool = False, phases=("blocks", "floor")
) -> Diagnosis:
    clock = SteppedClock()
    url = ROBOT + faults
    motor = open_motor_controller(url, clock=clock.now_s, wiring=wiring)
    session = DriveSession(motor, clock, DiffDriveGeometry())
    imu = ImuConfig(mounted_upside_down=upside_down)
    try:
        check = BringUpCheck(
            session, SimulatedOperator(), SimulatedTape(motor.truth, seed=1), url, wiring, imu
        )
        return check.run(phases)
    finally:
        session.close()


def _true_correction(faults: str) -> int:
    """The SET_WIRING flags that correct the simulated robot as it is wired."""
    return firmware_config_from_options(url_options("loopback://" + faults[1:])).wiring_correction


# (the left wheel's reversed motor and encoder: in the look-alike test below)
CORRECTABLE = [
    ("&motor_reversed=R", ["right_motor_reversed"]),
    ("&encoder_reversed=R", ["right_encoder_reversed"]),
    ("&swapped=true", ["swapped"]),
    ("&imu_flipped=true", ["imu_flipped"]),
    ("&motor_reversed=L&encoder_reversed=L", ["left_motor_and_encoder_reversed"]),
    ("&imu_flipped=true&swapped=true", ["imu_flipped", "swapped"]),
    ("&encoder_reversed=L&swapped=true", ["left_encoder_reversed", "swapped"]),
]


def test_a_robot_wired_right_passes_and_names_nothing():
    diagnosis = _check("")
    assert diagnosis.passed, [f for f in diagnosis.findings if not f.passed]
    assert diagnosis.faults == [] and diagnosis.wiring == 0 and not diagnosis.upside_down
    names = [f.name for f in diagnosis.findings]
    assert {"telemetry rate", "PING round trip", "watchdog", "turn direction"} <= set(names)


@pytest.mark.parametrize(("faults", "named"), CORRECTABLE, ids=[c[0][1:] for c in CORRECTABLE])
def test_each_wiring_fault_is_named_and_its_correction_makes_the_check_pass(faults, named):
    diagnosis = _check(faults)
    assert not diagnosis.passed
    assert sorted(diagnosis.faults) == sorted(named)
    assert diagnosis.wiring == _true_correction(faults)
    assert diagnosis.upside_down == ("imu_flipped" in faults)
    for finding in diagnosis.findings:
        if not finding.passed:
            assert finding.meaning and finding.fix
    corrected = _check(faults, diagnosis.wiring, diagnosis.upside_down)
    assert corrected.passed and corrected.faults == []


@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_encoders_of_another_counts_per_rev_look_right_on_blocks_and_show_on_the_floor(factor):
    faults = f"&counts_per_rev_factor={factor}"
    assert _check(faults, phases=("blocks",)).passed
    diagnosis = _check(faults)
    assert diagnosis.faults == ["counts_per_rev"]
    (turn,) = [f for f in diagnosis.findings if f.name == "turn size"]
    assert f"{factor:g} times" in turn.meaning and "ENCODER_COUNTS_PER_REV" in turn.fix
    assert diagnosis.wiring == 0  # nothing the protocol can correct


def test_a_reversed_motor_and_a_reversed_encoder_look_alike_on_blocks_and_the_floor_tells():
    motor, encoder = "&motor_reversed=L", "&encoder_reversed=L"
    on_blocks = [_check(f, phases=("blocks",)).faults for f in (motor, encoder)]
    assert on_blocks == [["left_motor_or_encoder_reversed"]] * 2
    assert _check(motor).faults == ["left_motor_reversed"]
    assert _check(encoder).faults == ["left_encoder_reversed"]


def test_a_swap_and_an_upside_down_imu_both_turn_the_gyro_and_gravity_tells_them_apart():
    swapped, flipped = _check("&swapped=true"), _check("&imu_flipped=true")
    # on blocks the swap looks right, the IMU does not: its z reads −g
    assert [f.name for f in swapped.findings if not f.passed] == ["turn direction"]
    assert [f.name for f in flipped.findings if not f.passed] == ["IMU level and upright"]
    assert swapped.faults == ["swapped"] and flipped.faults == ["imu_flipped"]
    # a wheel reversed both ways and a swap look right on blocks too
    assert _check("&swapped=true", phases=("blocks",)).passed
    assert _check("&motor_reversed=R&encoder_reversed=R", phases=("blocks",)).passed


def _link(**overrides: object) -> LinkFacts:
    facts = {
        "url": "/dev/ttyUSB0", "protocol_version": 3, "firmware": "zf-uno 1.0",
        "counts_per_rev": 1440, "telemetry_hz": 100.0, "telemetry_hz_achieved": 99.0,
        "ping_p50_s": 0.002, "ping_p99_s": 0.003, "frames": 500, "lost_frames": 0,
        "rejected_frames": 0,
    }  # fmt: skip
    return LinkFacts(**(facts | overrides))


def test_a_slow_usb_adapter_is_named_with_its_latency_timer_and_how_to_set_it():
    diagnosis = Diagnosis()
    judge_link(_link(ping_p99_s=0.017, usb_serial="ttyUSB0", latency_timer_ms=16), diagnosis)
    (ping,) = [f for f in diagnosis.findings if f.name == "PING round trip"]
    assert not ping.passed and "ttyUSB0" in ping.meaning
    assert "latency timer to 1 ms (it reads 16 ms)" in ping.fix
    assert "/sys/bus/usb-serial/devices/ttyUSB0/latency_timer" in ping.fix
    diagnosis = Diagnosis()
    judge_link(_link(ping_p99_s=0.017, url="/dev/ttyAMA0"), diagnosis)
    (ping,) = [f for f in diagnosis.findings if f.name == "PING round trip"]
    assert not ping.passed and "latency" not in ping.fix
    diagnosis = Diagnosis()
    judge_link(_link(telemetry_hz_achieved=80.0, lost_frames=20), diagnosis)
    failed = {f.name for f in diagnosis.findings if not f.passed}
    assert failed == {"telemetry rate", "lost frames"}


def test_a_by_id_link_to_a_usb_adapter_is_known_as_one(tmp_path):
    device = tmp_path / "ttyUSB7"
    device.touch()
    link = tmp_path / "usb-FTDI_FT232R-if00-port0"
    link.symlink_to(device)
    assert usb_serial_of(str(link)) == ("ttyUSB7", None)  # no sysfs entry for it here
    assert usb_serial_of("/dev/pts/3") == (None, None)
    assert usb_serial_of("loopback://") == (None, None)


def _blocks(alone, stopped_after_s=0.21, accel_z=9.8) -> BlocksFacts:
    return BlocksFacts(accel_z, alone, None, 0.2, stopped_after_s, 0.34)


def test_blocks_faults_the_floor_must_not_drive_with_stop_the_check_there():
    good = (WheelTest((3.0, 0.0), (3.0, 0.0)), WheelTest((0.0, 3.0), (0.0, 3.0)))
    dead = (WheelTest((3.0, 0.0), (0.0, 0.0)), good[1])
    crossed = (WheelTest((3.0, 0.0), (0.0, 3.0)), good[1])
    for alone, fault in ((dead, "left_no_counts"), (crossed, "left_encoder_on_right_wheel")):
        diagnosis = Diagnosis()
        judge_blocks(_blocks(alone), 0, diagnosis)
        assert diagnosis.faults == [fault] and not diagnosis.floor_possible
    diagnosis = Diagnosis()
    judge_blocks(_blocks(good, stopped_after_s=None), 0, diagnosis)
    (watchdog,) = [f for f in diagnosis.findings if f.name == "watchdog"]
    assert not watchdog.passed and not diagnosis.floor_possible
    assert "never stopped" in watchdog.measured


CONFIG = """# r1: the lab's first robot
robot_id = "r1"
motor_controller = "{url}"

[wheels]
wheel_radius_m = 0.033   # measured with calipers
"""


def test_check_apply_writes_the_corrections_into_the_config_and_the_check_then_passes(
    tmp_path, capsys
):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG.format(url=ROBOT + "&motor_reversed=L&swapped=true&imu_flipped=true"))
    argv = ["check", "--config", str(path), "--yes", "--sim-tape"]
    assert cli.main([*argv, "--apply", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert sorted(report["faults"]) == ["imu_flipped", "left_motor_reversed", "swapped"]
    assert report["passed"] is False and any(not f["passed"] for f in report["findings"])
    text = path.read_text()
    assert "# r1: the lab's first robot" in text and "# measured with calipers" in text
    config = load_robot_config(path)
    assert config.wiring.swapped and config.wiring.right_motor_reversed
    assert config.imu.mounted_upside_down
    assert cli.main(argv) == 0
    assert "all passed" in capsys.readouterr().out


def test_nothing_moves_unless_the_operator_confirms(tmp_path, capsys, monkeypatch):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG.format(url=ROBOT))
    monkeypatch.setattr("sys.stdin", io.StringIO("n\n"))
    assert cli.main(["check", "--config", str(path)]) == 1
    err = capsys.readouterr().err
    assert "not confirmed" in err


def test_the_operator_measures_the_straight_drive_with_a_tape(tmp_path, capsys, monkeypatch):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG.format(url=ROBOT + "&counts_per_rev_factor=2"))
    # on blocks? yes; on the floor? yes; it stopped 0.26 m ahead of the mark
    monkeypatch.setattr("sys.stdin", io.StringIO("y\ny\n0.26\n"))
    assert cli.main(["check", "--config", str(path)]) == 1
    out = capsys.readouterr().out
    assert "how far forward of the mark" in out and "faults: counts_per_rev" in out


def test_a_motion_that_cannot_finish_stops_the_wheels_and_says_why():
    from fleet.errors import FleetError

    clock = SteppedClock()
    # asked for a speed its wheels cannot reach, it is not there in ten times the time
    motor = open_motor_controller(ROBOT.replace("on_blocks=true", "on_blocks=false"),
                                  clock=clock.now_s)  # fmt: skip
    session = DriveSession(motor, clock, DiffDriveGeometry())
    try:
        session.open()
        with pytest.raises(FleetError, match=r"did not finish in 1\.1 s \(the wheels stopped\)"):
            session.drive_straight(1.0, 100.0)  # 100 m/s: far beyond its wheels
        assert motor.model.setpoints_rad_s == (0.0, 0.0)
    finally:
        session.close()
