"""A robot's wiring corrections: the robot config's [wiring] section, sent by its motor
controller after every handshake (protocol version 3's SET_WIRING), so that a robot wired
backwards drives right without rewiring or reflashing."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from firmware_bridge.messages import WiringFlag
from firmware_bridge.motor import open_motor_controller
from fleet.errors import FleetError
from robot_agent.config import parse_robot_config

BASE = 'robot_id = "r1"\nmotor_controller = "loopback://"\n'


def test_the_wiring_section_gives_the_flags_it_names_and_refuses_anything_but_booleans():
    config = parse_robot_config(
        BASE + "[wiring]\nleft_motor_reversed = true\nright_encoder_reversed = true\n", "r.toml"
    )
    assert (
        config.wiring.flags() == WiringFlag.LEFT_MOTOR_REVERSED | WiringFlag.RIGHT_ENCODER_REVERSED
    )
    assert parse_robot_config(BASE, "r.toml").wiring.flags() == 0
    with pytest.raises(FleetError, match=r"wiring\.swapped"):
        parse_robot_config(BASE + '[wiring]\nswapped = "yes"\n', "r.toml")
    with pytest.raises(FleetError, match=r"wiring\.left_reversed"):
        parse_robot_config(BASE + "[wiring]\nleft_reversed = true\n", "r.toml")


def _drive(url: str, wiring: int) -> tuple[float, float]:
    """Command 3 rad/s on both wheels for 2 s of the model's time; the true forward speed
    and turn rate it ends with."""
    now = [0.0]
    motor = open_motor_controller(url, clock=lambda: now[0], wiring=wiring)
    try:
        motor.open()
        for _ in range(100):
            now[0] += 0.02
            motor.set_wheel_speeds(3.0, 3.0)
            motor.poll()
        truth = motor.truth()
        assert truth is not None
        return truth.v_m_s, truth.w_rad_s
    finally:
        motor.close()


def test_a_mis_wired_robot_drives_straight_only_with_its_corrections():
    url = "loopback://seed=2&motor_reversed=L&encoder_reversed=R"
    flags = int(WiringFlag.LEFT_MOTOR_REVERSED | WiringFlag.RIGHT_ENCODER_REVERSED)
    v_m_s, w_rad_s = _drive(url, flags)
    assert v_m_s == pytest.approx(3.0 * 0.033, rel=0.05) and abs(w_rad_s) < 0.05
    v_m_s, w_rad_s = _drive(url, 0)  # uncorrected: the loops run away, the robot turns
    assert abs(w_rad_s) > 1.0 or abs(v_m_s - 3.0 * 0.033) > 0.05


def test_the_agent_sends_its_configs_wiring_and_an_old_firmware_that_cannot_is_refused(tmp_path):
    config = tmp_path / "r1.toml"
    config.write_text(
        'robot_id = "r1"\nmotor_controller = "loopback://protocol_version=2&motor_reversed=L"\n'
        "[wiring]\nleft_motor_reversed = true\n"
        '[zenoh]\nconnect = ["tcp/127.0.0.1:9"]\n'
    )
    done = subprocess.run(
        [sys.executable, "-m", "robot_agent.cli", "--config", str(config)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "protocol version 2" in done.stderr and "LEFT_MOTOR_REVERSED" in done.stderr
    assert "Traceback" not in done.stderr


def _run(url: str, seconds: float, left: float, right: float, place=None):
    """Drive a loopback robot for `seconds` of its time; its last telemetry and truth."""
    now = [0.0]
    frames = []
    motor = open_motor_controller(url, clock=lambda: now[0])
    motor.on_telemetry = lambda telemetry, _at: frames.append(telemetry)
    try:
        motor.open()
        if place is not None:
            motor.place(place)
        for _ in range(round(seconds / 0.02)):
            now[0] += 0.02
            motor.set_wheel_speeds(left, right)
            motor.poll()
        return motor.firmware, frames, motor.truth()
    finally:
        motor.close()


def test_an_imu_mounted_upside_down_reads_z_negated():
    _, frames, truth = _run("loopback://seed=3&imu_flipped=true", 2.0, -2.0, 2.0)
    assert truth.w_rad_s > 0.5  # turning left, counter-clockwise
    assert frames[-1].accel_z_m_s2 < -9.0 and frames[-1].gyro_z_rad_s < -0.5
    _, frames, _ = _run("loopback://seed=3", 2.0, -2.0, 2.0)
    assert frames[-1].accel_z_m_s2 > 9.0 and frames[-1].gyro_z_rad_s > 0.5


def test_encoders_of_twice_the_counts_per_rev_show_the_setpoint_while_the_wheel_turns_half():
    firmware, frames, truth = _run("loopback://seed=3&counts_per_rev_factor=2", 2.0, 4.0, 4.0)
    first, last = frames[-26], frames[-1]
    turned_rad = (last.ticks_left - first.ticks_left) / firmware.counts_per_rev * math.tau
    shown_rad_s = turned_rad / ((last.mcu_time_us - first.mcu_time_us) * 1e-6)
    assert shown_rad_s == pytest.approx(4.0, rel=0.03)
    assert truth.v_m_s == pytest.approx(2.0 * 0.033, rel=0.03)


def test_on_blocks_the_wheels_count_and_the_body_stays_until_placed_on_the_floor():
    _, frames, truth = _run("loopback://seed=3&on_blocks=true", 1.0, 4.0, 4.0)
    assert frames[-1].ticks_left > 500 and (truth.x_m, truth.y_m) == (0.0, 0.0)
    assert abs(frames[-1].gyro_z_rad_s) < 0.05
    _, _, truth = _run("loopback://seed=3&on_blocks=true", 1.0, 4.0, 4.0, place=False)
    assert truth.x_m > 0.05
