"""`robot-agent check` against the real AVR firmware in simavr, its robot wired wrong in
four ways at once: the check must name each, and the corrections it finds must be the
ones that make this robot right. In real time, with a brisk plan (the loopback tests run
every fault alone, and the pairs, in simulated time)."""

from __future__ import annotations

import math

from firmware_toolchain import built

from firmware_bridge.messages import WiringFlag
from firmware_bridge.motor import open_motor_controller
from fleet.diff_drive import DiffDriveGeometry
from robot_agent.bringup.check import BringUpCheck, CheckPlan
from robot_agent.bringup.operator import SimulatedOperator, SimulatedTape
from robot_agent.bringup.session import DriveSession, WallClock
from robot_agent.config import ImuConfig

BRISK = CheckPlan(
    hold_s=0.4, pings=10, rate_window_s=0.4, straight_m=0.25, speed_m_s=0.3,
    turn_rad=math.pi / 2, turn_rate_rad_s=2.0, still_s=0.25, settle_s=0.15,
)  # fmt: skip


def test_the_check_names_four_wiring_faults_of_a_robot_around_the_avr_firmware():
    built("avr")
    url = (
        "sim-avr://seed=5&on_blocks=true&motor_reversed=L&swapped=true&imu_flipped=true"
        "&counts_per_rev_factor=2"
    )
    clock = WallClock()
    motor = open_motor_controller(url, clock=clock.now_s)
    session = DriveSession(motor, clock, DiffDriveGeometry())
    try:
        tape = SimulatedTape(motor.truth, seed=3)
        check = BringUpCheck(session, SimulatedOperator(), tape, url, 0, ImuConfig(), BRISK)
        diagnosis = check.run()
    finally:
        session.close()
    # the round trip through simavr's UART and pty is the simulator's, not a board's
    failed = {f.name for f in diagnosis.findings if not f.passed} - {"PING round trip"}
    assert failed == {
        "IMU level and upright", "left wheel alone", "straight drive", "turn direction",
        "turn size",
    }  # fmt: skip
    assert sorted(diagnosis.faults) == [
        "counts_per_rev", "imu_flipped", "left_motor_reversed", "swapped",
    ]  # fmt: skip
    # channel L's motor is the right wheel's once the swap is corrected
    assert diagnosis.wiring == WiringFlag.SWAPPED | WiringFlag.RIGHT_MOTOR_REVERSED
    assert diagnosis.upside_down
    link = {f.name: f.passed for f in diagnosis.findings if f.phase == "link"}
    assert link | {"PING round trip": True} == dict.fromkeys(
        ("handshake", "telemetry rate", "PING round trip", "lost frames"), True
    )
