"""Feeds MCU telemetry into the EKF: odometry from ticks, measurement noise, stationary updates.

The odometry noise model: encoder quantisation (each wheel's angle is known to one count,
so a rate over dt has variance q²/(6·dt²)) plus the systematic uncertainty of the wheel
geometry (relative radius and separation errors), which makes wheel odometry a poor yaw-
rate sensor while driving; the gyro then dominates yaw. When the MCU reports the wheels
braked (watchdog tripped or STOP in force) and no tick moved for a few frames, the robot
is standing still: a zero-velocity update pins v and ω to zero, so the gyro's reading is
its bias. That is how the start-up bias is learned, and re-learned at every stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_bridge.messages import HelloReply, StatusFlag, Telemetry
from fleet import defaults
from fleet.diff_drive import DiffDriveGeometry
from robot_agent.ekf import PlanarEkf
from robot_agent.odometry import OdometrySample, TickOdometry, WheelGeometry

_BRAKED = int(StatusFlag.WATCHDOG_TRIPPED | StatusFlag.STOPPED)  # (an int: & runs in C)
_IGNORED_VARIANCE = 1e12  # a measurement with this variance carries no weight


@dataclass(frozen=True)
class SensorNoise:
    """How far the estimator trusts each measurement."""

    gyro_noise_density_rad_s_sqrt_hz: float = defaults.EKF_GYRO_NOISE_DENSITY_RAD_S_SQRT_HZ
    odom_radius_uncertainty: float = defaults.EKF_ODOM_RADIUS_UNCERTAINTY
    odom_separation_uncertainty: float = defaults.EKF_ODOM_SEPARATION_UNCERTAINTY
    stationary_frames: int = defaults.EKF_STATIONARY_FRAMES
    stationary_v_std_m_s: float = defaults.EKF_STATIONARY_V_STD_M_S
    stationary_omega_std_rad_s: float = defaults.EKF_STATIONARY_OMEGA_STD_RAD_S


def measurement_variances(
    sample: OdometrySample, geometry: WheelGeometry, noise: SensorNoise, stationary: bool
) -> tuple[float, float, float]:
    """Variances of [v_odom, ω_odom, gyro_z] for one interval."""
    gyro_var = noise.gyro_noise_density_rad_s_sqrt_hz**2 / sample.dt_s
    if stationary:
        return (noise.stationary_v_std_m_s**2, noise.stationary_omega_std_rad_s**2, gyro_var)
    r = geometry.wheel_radius_m
    sep = geometry.wheel_separation_m
    wheel_rate_var = geometry.rad_per_count**2 / (6.0 * sample.dt_s**2)
    v, w = sample.v_m_s, sample.omega_rad_s
    v_var = r * r * wheel_rate_var / 2.0 + (noise.odom_radius_uncertainty * v) ** 2
    w_var = (
        2.0 * r * r * wheel_rate_var / (sep * sep)
        + 2.0 * (noise.odom_radius_uncertainty * v / sep) ** 2
        + (noise.odom_separation_uncertainty * w) ** 2
    )
    return (v_var, w_var, gyro_var)


class TelemetryEstimator:
    """Call `update(telemetry)` for every frame; read `ekf.x`, `ekf.P`, `pose`."""

    def __init__(
        self,
        geometry: WheelGeometry | None = None,
        telemetry_hz: float = defaults.TELEMETRY_HZ,
        ekf: PlanarEkf | None = None,
        noise: SensorNoise | None = None,
        max_wheel_speed_rad_s: float = defaults.MAX_WHEEL_SPEED_RAD_S,
        gyro_z_gain: float = 1.0,
    ) -> None:
        self.geometry = geometry or WheelGeometry()
        # The gyro reads its scale times the true rate, negated if mounted upside down
        # (`ImuConfig.gyro_z_gain`): multiplied out here, so the EKF's gyro row is the
        # true rate plus a bias (the bias times the gain).
        if not (math.isfinite(gyro_z_gain) and gyro_z_gain != 0.0):
            raise ValueError(f"gyro_z_gain must be finite and non-zero, not {gyro_z_gain!r}")
        self.gyro_z_gain = gyro_z_gain
        self.odometry = TickOdometry(self.geometry, telemetry_hz, max_wheel_speed_rad_s)
        self.ekf = ekf or PlanarEkf()
        self.noise = noise or SensorNoise()
        self.still_frames = 0
        self.zero_velocity_updates = 0
        self.bad_gyro_frames = 0
        self.last_sample: OdometrySample | None = None

    @classmethod
    def for_firmware(
        cls,
        firmware: HelloReply,
        drive: DiffDriveGeometry | None = None,
        **kwargs: Any,
    ) -> TelemetryEstimator:
        """An estimator for the firmware a link handshook with (counts/rev, rate, limit)
        and the wheels the controller drives (`drive`: its radius multipliers too)."""
        geometry = WheelGeometry.of(drive or DiffDriveGeometry(), firmware.counts_per_rev)
        return cls(
            geometry,
            firmware.telemetry_hz,
            max_wheel_speed_rad_s=firmware.max_wheel_speed_rad_s,
            **kwargs,
        )

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.ekf.pose

    def rebaseline(self) -> None:
        """The next frame starts a new odometry baseline (keep the pose and its covariance).

        Call it when the link reconnected (`LinkState.CONNECTED` after a `DISCONNECTED`):
        the MCU may have restarted, so no tick delta may span the two sessions.
        """
        self.odometry.reset()
        self.still_frames = 0

    def update(self, telemetry: Telemetry) -> bool:
        """Fuse one telemetry frame; False if it carried no new interval (first, duplicate)."""
        sample = self.odometry.update(
            telemetry.mcu_time_us, telemetry.ticks_left, telemetry.ticks_right
        )
        self.last_sample = sample
        if sample is None:
            return False
        gyro_z = telemetry.gyro_z_rad_s * self.gyro_z_gain
        gyro_ok = math.isfinite(gyro_z)
        if not gyro_ok:
            # A broken gyro sample must not lose the interval's wheel motion: fuse the
            # odometry alone (the gyro row gets its own prediction and no weight).
            self.bad_gyro_frames += 1
            gyro_z = self.ekf.yaw_rate_rad_s
        moved = sample.delta_ticks_left != 0 or sample.delta_ticks_right != 0
        self.still_frames = 0 if moved else self.still_frames + 1
        stationary = (
            bool(telemetry.status & _BRAKED) and self.still_frames >= self.noise.stationary_frames
        )
        if stationary:
            self.zero_velocity_updates += 1
            z = (0.0, 0.0, gyro_z)
        else:
            z = (sample.v_m_s, sample.omega_rad_s, gyro_z)
        r_diag = measurement_variances(sample, self.geometry, self.noise, stationary)
        if not gyro_ok:
            r_diag = (r_diag[0], r_diag[1], _IGNORED_VARIANCE)
        return self.ekf.step(sample.dt_s, z, r_diag)

    def update_pose(self, x_m: float, y_m: float, theta_rad: float, covariance: np.ndarray) -> None:
        self.ekf.update_pose(x_m, y_m, theta_rad, covariance)
