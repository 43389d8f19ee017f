"""Faults of the simulated robot around the C firmware beyond the reversed and swapped
cables: an IMU mounted upside down (`--imu-flipped`, `imu_flipped=true`), encoders that
give another count per revolution than the firmware believes (`--counts-per-rev-factor`,
`counts_per_rev_factor=F`), and a robot moved between blocks and floor while it runs
(`FirmwareProcess.place`, the process's SIGUSR2). On the hosted build, which starts at
once (the bring-up check meets them all on the AVR binary in simavr)."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Callable, Iterator

import pytest
from firmware_toolchain import built

from firmware_bridge import firmware_process as fp
from firmware_bridge.link import SerialLink
from firmware_bridge.messages import HelloReply, Telemetry
from firmware_bridge.motor import open_motor_controller
from firmware_bridge.process_motor import ProcessMotorController, parse_process_url
from fleet.errors import FleetError

GRAVITY_M_S2 = 9.80665
WHEEL_RADIUS_M = 0.033  # the model's wheels (firmware/model/robot_model.c), unknown to a host
WHEEL_RAD_S = 6.0  # well inside the firmware's 20 rad/s


def _drive(link: SerialLink, seconds: float, left: float, right: float) -> Telemetry:
    """A wheel command every 20 ms for `seconds`, as a host's control loop sends them; the
    newest telemetry then."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.set_wheel_speeds(left, right)
        time.sleep(0.02)
    latest = link.latest_telemetry()
    assert latest is not None
    return latest[0]


def _counted_rad_s(reply: HelloReply, a: Telemetry, b: Telemetry) -> tuple[float, float]:
    """The wheels' speeds between two telemetry samples, as the host converts the counts."""
    per_rad = reply.counts_per_rev / (2.0 * math.pi)
    dt_s = (b.mcu_time_us - a.mcu_time_us) * 1e-6
    return ((b.ticks_left - a.ticks_left) / per_rad / dt_s,
            (b.ticks_right - a.ticks_right) / per_rad / dt_s)  # fmt: skip


def _truth(process: fp.FirmwareProcess) -> dict[str, float]:
    pose = process.truth()
    assert pose is not None, "no truth line yet"
    return pose


@pytest.fixture
def hosted_motor() -> Iterator[Callable[[str], ProcessMotorController]]:
    """Opens `sim-hosted://` motor URLs; closes what it opened."""
    built("hosted")
    opened: list[ProcessMotorController] = []

    def open_url(options: str) -> ProcessMotorController:
        motor = open_motor_controller(f"sim-hosted://{options}")
        assert isinstance(motor, ProcessMotorController)
        opened.append(motor)
        motor.open()
        return motor

    yield open_url
    for motor in opened:
        motor.close()


def _finish(process: fp.FirmwareProcess) -> None:
    said = process.stop()
    assert "runtime error" not in said and "AddressSanitizer" not in said, said
    assert "crashed" not in said and "reset" not in said, said
    assert "placement" not in process.last_words, process.last_words


def test_a_flipped_imu_reads_minus_g_and_the_turn_rate_mirrored(hosted_motor):
    motor = hosted_motor("imu_flipped=true")
    at_rest = motor.wait_telemetry(1.0)
    assert at_rest is not None
    assert at_rest.accel_z_m_s2 == pytest.approx(-GRAVITY_M_S2, abs=0.3)
    turning = _drive(motor, 0.5, -4.0, 4.0)  # a left turn on the spot
    truth = motor.truth()
    assert truth is not None and truth.w_rad_s > 1.0, truth
    assert turning.gyro_z_rad_s == pytest.approx(-truth.w_rad_s, rel=0.1), turning
    assert turning.accel_z_m_s2 == pytest.approx(-GRAVITY_M_S2, abs=0.3)
    motor.stop()


def test_encoders_with_twice_the_counts_turn_the_wheels_at_half_the_setpoint(tmp_path):
    built("hosted")
    robot = fp.RobotOptions(counts_per_rev_factor=2.0)
    process = fp.FirmwareProcess("hosted", robot, tmp_path / "truth.jsonl")
    link = SerialLink(process.device_path)
    try:
        reply = link.open()
        a = _drive(link, 0.6, WHEEL_RAD_S, WHEEL_RAD_S)  # up to speed
        truth_a = _truth(process)
        b = _drive(link, 0.5, WHEEL_RAD_S, WHEEL_RAD_S)
        truth_b = _truth(process)
        link.stop()
    finally:
        link.close()
        _finish(process)
    counted = _counted_rad_s(reply, a, b)
    # the firmware's loop and the host see the setpoint in the counts...
    assert counted == pytest.approx((WHEEL_RAD_S, WHEEL_RAD_S), rel=0.1)
    # ...while the wheels turn at half of it, and the robot covers half the distance
    assert truth_b["v_m_s"] / WHEEL_RADIUS_M == pytest.approx(WHEEL_RAD_S / 2, rel=0.1)
    per_m = reply.counts_per_rev / (2.0 * math.pi * WHEEL_RADIUS_M)
    counted_m = 0.5 * ((b.ticks_left - a.ticks_left) + (b.ticks_right - a.ticks_right)) / per_m
    assert truth_b["x_m"] - truth_a["x_m"] == pytest.approx(counted_m / 2, rel=0.1)


def test_place_sets_a_robot_on_blocks_down_on_the_floor(hosted_motor):
    motor = hosted_motor("on_blocks=true")
    start = motor.wait_telemetry(1.0)
    assert start is not None
    on_blocks = _drive(motor, 0.5, 5.0, 5.0)
    truth = motor.truth()
    assert truth is not None
    assert on_blocks.ticks_left - start.ticks_left > 200  # the wheels turn and count...
    assert (truth.x_m, truth.y_m, truth.v_m_s) == (0.0, 0.0, 0.0)  # ...the body stays
    assert abs(on_blocks.gyro_z_rad_s) < 0.03  # its bias and noise only
    assert on_blocks.accel_z_m_s2 == pytest.approx(GRAVITY_M_S2, abs=0.3)

    motor.place(on_blocks=False)
    _drive(motor, 0.4, 5.0, 5.0)
    truth = motor.truth()
    assert truth is not None and truth.x_m > 0.03 and truth.v_m_s > 0.1, truth

    motor.place(on_blocks=True)  # lifted again while driving
    lifted = motor.truth()
    motor.place(on_blocks=True)  # already there: nothing to do
    _drive(motor, 0.2, 5.0, 5.0)
    truth = motor.truth()
    assert lifted is not None and truth is not None and truth.v_m_s == 0.0
    assert truth.x_m == pytest.approx(lifted.x_m, abs=0.003)  # a truth line is 10 ms


def test_a_bad_counts_per_rev_factor_is_refused_with_a_usage_message():
    built("hosted")
    for bad in ("0", "-1", "nan", "inf", "two", ""):
        done = subprocess.run([str(fp.HOSTED_BINARY), "--counts-per-rev-factor", bad],
                              capture_output=True, text=True, timeout=5, check=False)  # fmt: skip
        assert done.returncode == 2, (bad, done)
        assert "--counts-per-rev-factor" in done.stderr and "pty:" not in done.stdout, done
        with pytest.raises(FleetError, match="counts_per_rev_factor"):
            parse_process_url(f"sim-hosted://counts_per_rev_factor={bad}")
    with pytest.raises(FleetError, match="imu_flipped"):
        parse_process_url("sim-avr://imu_flipped=upside-down")


def test_the_avr_harness_refuses_a_bad_counts_per_rev_factor():
    # the harness's faults at work on the AVR firmware: tests/firmware/test_bringup_avr.py
    built("avr")
    done = subprocess.run(
        [str(fp.SIM_HARNESS), "--elf", str(fp.AVR_ELF), "--counts-per-rev-factor", "0"],
        capture_output=True, text=True, timeout=5, check=False,
    )  # fmt: skip
    assert done.returncode == 2 and "--counts-per-rev-factor" in done.stderr, done
