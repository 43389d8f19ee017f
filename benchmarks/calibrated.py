"""Drift per distance driven, before and after `robot-agent calibrate`, on miscalibrated
simulated robots: `fleet bench ekf`'s calibrated rows.

Each robot's true wheels, wheelbase and gyro differ from its config. It is calibrated as
`robot-agent calibrate` does it (UMBmark squares of 4 m and gyro turns in place, in
simulated time, measured as a tape measure would: 1 cm, 1°), then driven round a circle
(0.2 m/s at 0.2 rad/s, a minute: the case in which a 1 % gyro scale error drifts the
heading 0.12 rad) twice: with the config's geometry and gyro scale, and with the
calibrated ones. The figure is the final position error over the distance driven, of
the encoders' dead reckoning and of the EKF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.motor import open_motor_controller
from fleet.diff_drive import DiffDriveGeometry, wheel_speeds
from robot_agent.bringup.calibrate import Calibration, CalibrationPlan, Calibrator
from robot_agent.bringup.operator import SimulatedOperator, SimulatedTape
from robot_agent.bringup.session import DriveSession, SteppedClock
from robot_agent.bringup.umbmark import corrected_geometry
from robot_agent.estimator import TelemetryEstimator
from robot_agent.odometry import DeadReckoning, TickOdometry, WheelGeometry


@dataclass(frozen=True)
class MiscalibratedRobot:
    name: str
    seed: int
    wheel_radius_mismatch: float  # left r·(1 + m/2), right r·(1 − m/2)
    wheel_separation_error: float
    gyro_scale_error: float
    options: str = ""  # more of the simulated firmware's URL options, "&name=value…"

    @property
    def url(self) -> str:
        """Its motor controller: the simulated firmware with these errors, the mean wheel
        radius right (a square does not see it)."""
        return (
            f"loopback://seed={self.seed}&wheel_radius_mismatch={self.wheel_radius_mismatch}"
            f"&wheel_separation_error={self.wheel_separation_error}"
            f"&gyro_scale_error={self.gyro_scale_error}&wheel_radius_error=0{self.options}"
        )


ROBOTS = (
    MiscalibratedRobot("left wheel +1.5 %, wheelbase +3 %, gyro +1 %", 7, 0.015, 0.03, 0.01),
    MiscalibratedRobot("right wheel +1 %, wheelbase −2 %, gyro −0.8 %", 11, -0.01, -0.02, -0.008),
)
CIRCLE_V_M_S = 0.2
CIRCLE_W_RAD_S = 0.2
CIRCLE_S = 60.0


# faster than a first calibration would drive (the wheels at 15 of their 20 rad/s)
BRISK = {"speed_m_s": 0.5, "turn_rate_rad_s": 2.0, "corner_pause_s": 0.2}


def calibrate_simulated(
    robot: MiscalibratedRobot, plan: CalibrationPlan, tape_seed: int = 1
) -> Calibration:
    """`robot-agent calibrate` on a simulated robot in simulated time, measured by a
    simulated tape measure (1 cm, 1°)."""
    clock = SteppedClock()
    motor = open_motor_controller(robot.url, clock=clock.now_s)
    # commands at 20 Hz rather than 50: simulated time, and well inside the watchdog
    session = DriveSession(motor, clock, DiffDriveGeometry(), command_period_s=0.05)
    try:
        tape = SimulatedTape(motor.truth, seed=tape_seed)
        return Calibrator(session, SimulatedOperator(), tape, plan).run()
    finally:
        session.close()


def calibrate(robot: MiscalibratedRobot, side_m: float = 4.0, runs: int = 5) -> Calibration:
    plan = CalibrationPlan(side_m=side_m, runs=runs, verify=False, **BRISK)
    return calibrate_simulated(robot, plan)


def circle_drift(
    robot: MiscalibratedRobot, geometry: DiffDriveGeometry, gyro_scale: float,
    seconds: float = CIRCLE_S,
) -> dict[str, float]:  # fmt: skip
    """Drive the circle believing `geometry` and `gyro_scale`: the dead reckoning's and the
    EKF's final position error over the distance truly driven."""
    clock = SteppedClock()
    motor = open_motor_controller(robot.url, clock=clock.now_s)
    session = DriveSession(motor, clock, geometry)
    try:
        firmware = session.open()
        wheels = WheelGeometry.of(geometry, firmware.counts_per_rev)
        estimator = TelemetryEstimator(
            wheels, firmware.telemetry_hz, max_wheel_speed_rad_s=firmware.max_wheel_speed_rad_s,
            gyro_z_gain=1.0 / gyro_scale,
        )  # fmt: skip
        odometry = TickOdometry(wheels, firmware.telemetry_hz, firmware.max_wheel_speed_rad_s)
        dead_reckoning = DeadReckoning()
        session.stand_still(2.0)  # the EKF learns the gyro's bias
        left, right = wheel_speeds(CIRCLE_V_M_S, CIRCLE_W_RAD_S, geometry)
        session.hold(seconds, left, right)
        session.stand_still(0.5)
        for frame in session.frames:
            estimator.update(frame.telemetry)
            t = frame.telemetry
            sample = odometry.update(t.mcu_time_us, t.ticks_left, t.ticks_right)
            if sample is not None:
                dead_reckoning.update(sample)
        truth = motor.truth()
        assert truth is not None
        # the distance driven: these robots' mean wheel radius is the nominal one, so their
        # true speed is the one commanded (to a tenth of a per cent after calibration)
        path_m = CIRCLE_V_M_S * seconds
        ekf_x, ekf_y, _ = estimator.pose
        return {
            "odom_drift_percent": 100 * math.hypot(dead_reckoning.x_m - truth.x_m,
                                                   dead_reckoning.y_m - truth.y_m) / path_m,
            "ekf_drift_percent": 100 * math.hypot(ekf_x - truth.x_m, ekf_y - truth.y_m) / path_m,
        }  # fmt: skip
    finally:
        session.close()


def calibrated_rows(
    side_m: float = 4.0, runs: int = 5, circle_s: float = CIRCLE_S
) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for robot in ROBOTS:
        calibration = calibrate(robot, side_m, runs)
        c = calibration.corrections
        corrected = corrected_geometry(c, calibration.geometry).drive
        before = circle_drift(robot, DiffDriveGeometry(), 1.0, circle_s)
        after = circle_drift(robot, corrected, calibration.gyro_scale, circle_s)
        rows.append({
            "robot": robot.name,
            "ed": round(c.ed, 5),
            "eb": round(c.eb, 5),
            "gyro_scale": round(calibration.gyro_scale, 5),
            "umbmark_e_max_syst_m": round(calibration.before.e_max_syst_m, 3),
            "before": {k: round(v, 3) for k, v in before.items()},
            "after": {k: round(v, 3) for k, v in after.items()},
        })  # fmt: skip
    return rows
