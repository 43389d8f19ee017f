"""UMBmark (Borenstein & Feng 1996): drive a square clockwise and counter-clockwise and
compare encoder-only dead reckoning and the EKF against the simulated robot's true pose.

Pure simulation: the firmware model is stepped directly, one telemetry period at a time,
by a driver that steers on the true pose (so the square is exact and only the estimators
err). The robot stands still for a start-up period (bias calibration) and stops at every
corner before turning in place, as UMBmark prescribes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_bridge.codec import Decoded
from firmware_bridge.messages import Hello, SetWheelSpeeds, Stop, Telemetry
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.model import FirmwareModel
from fleet import defaults
from fleet.diff_drive import wheel_speeds
from robot_agent.estimator import TelemetryEstimator
from robot_agent.odometry import DeadReckoning, TickOdometry, WheelGeometry


@dataclass
class SquareRun:
    """What one run produced: per-frame telemetry and truth, and the error figures."""

    telemetry: list[Telemetry] = field(default_factory=list)
    true_poses: list[tuple[float, float, float]] = field(default_factory=list)
    odom_poses: list[tuple[float, float, float]] = field(default_factory=list)
    ekf_poses: list[tuple[float, float, float]] = field(default_factory=list)

    def _final_err(self, poses: list[tuple[float, float, float]]) -> float:
        (xt, yt, _), (xe, ye, _) = self.true_poses[-1], poses[-1]
        return math.hypot(xe - xt, ye - yt)

    def _heading_rmse(self, poses: list[tuple[float, float, float]]) -> float:
        errs = [
            math.remainder(e[2] - t[2], math.tau) ** 2
            for e, t in zip(poses, self.true_poses, strict=True)
        ]
        return math.sqrt(sum(errs) / len(errs))

    def figures(self) -> dict[str, float]:
        return {
            "odom_final_pos_err_m": self._final_err(self.odom_poses),
            "ekf_final_pos_err_m": self._final_err(self.ekf_poses),
            "odom_heading_rmse_rad": self._heading_rmse(self.odom_poses),
            "ekf_heading_rmse_rad": self._heading_rmse(self.ekf_poses),
        }


def drive_square(
    clockwise: bool,
    config: FirmwareConfig | None = None,
    seed: int = defaults.SIM_SEED,
    side_m: float = 4.0,
    speed_m_s: float = 0.3,
    startup_s: float = 2.0,
    pause_s: float = 1.0,
) -> SquareRun:
    """Drive one UMBmark square with the simulated firmware; estimate with odometry and EKF."""
    cfg = config or FirmwareConfig()
    model = FirmwareModel(cfg, seed)
    model.handle(Decoded(0, Hello(cfg.protocol_version)))  # a host handshakes first
    geometry = WheelGeometry(cfg.wheel_radius_m, cfg.wheel_separation_m, cfg.counts_per_rev)
    estimator = TelemetryEstimator(geometry, cfg.telemetry_hz)
    odometry = TickOdometry(geometry, cfg.telemetry_hz)
    dead_reckoning = DeadReckoning()
    run = SquareRun()
    turn = -math.pi / 2 if clockwise else math.pi / 2
    seq = 1

    def send(message: SetWheelSpeeds | Stop) -> None:
        nonlocal seq
        model.handle(Decoded(seq, message))
        seq = (seq + 1) & 0xFF

    def wheels(v_m_s: float, w_rad_s: float) -> SetWheelSpeeds:
        # The driver commands the nominal robot, as a real one would: it knows no errors.
        limit = cfg.max_wheel_speed_rad_s
        return SetWheelSpeeds(*wheel_speeds(v_m_s, w_rad_s, geometry.drive, limit))

    def tick() -> None:
        for telemetry in model.advance_to(model.next_telemetry_us):
            estimator.update(telemetry)
            sample = odometry.update(
                telemetry.mcu_time_us, telemetry.ticks_left, telemetry.ticks_right
            )
            if sample is not None:
                dead_reckoning.update(sample)
            pose = model.pose
            run.telemetry.append(telemetry)
            run.true_poses.append((pose.x_m, pose.y_m, pose.theta_rad))
            run.odom_poses.append(
                (dead_reckoning.x_m, dead_reckoning.y_m, dead_reckoning.theta_rad)
            )
            run.ekf_poses.append(estimator.pose)

    def wait(duration_s: float) -> None:
        end_us = model.time_us + round(duration_s * 1e6)
        while model.time_us < end_us:
            tick()

    wait(startup_s)
    heading = 0.0
    for _ in range(4):
        start = model.pose
        sx, sy = start.x_m, start.y_m
        while True:
            p = model.pose
            along = (p.x_m - sx) * math.cos(heading) + (p.y_m - sy) * math.sin(heading)
            remaining = side_m - along
            if remaining <= 0.0005:
                break
            v = min(speed_m_s, 1.5 * remaining + 0.01)
            cross = -(p.x_m - sx) * math.sin(heading) + (p.y_m - sy) * math.cos(heading)
            w = 4.0 * math.remainder(heading - p.theta_rad, math.tau) - 8.0 * cross
            send(wheels(v, w))
            tick()
        send(Stop())
        wait(pause_s)
        heading = math.remainder(heading + turn, math.tau)
        while True:
            err = math.remainder(heading - model.pose.theta_rad, math.tau)
            if abs(err) < 0.0005:
                break
            w = math.copysign(min(1.5, max(0.05, 3.0 * abs(err))), err)
            send(wheels(0.0, w))
            tick()
        send(Stop())
        wait(pause_s)
    return run
