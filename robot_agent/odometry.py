"""Wheel odometry from cumulative encoder ticks: wrap-safe deltas → wheel and body velocities.

Uses the MCU's own timestamps for dt. A frame with zero dt (a duplicate) yields nothing. A
clock running backwards, or a tick delta larger than the wheels can turn in dt (an MCU reset
whose clock happens to read later, a corrupted counter), yields nothing and re-baselines.
Dropped frames simply make one longer interval, since the tick counts are cumulative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fleet import defaults
from fleet.diff_drive import DiffDriveGeometry, body_velocity
from fleet.kinematics import arc_step

_U32 = 1 << 32
_I32_HALF = 1 << 31


def wrap_delta_i32(new: int, old: int) -> int:
    """new − old for counters that wrap modulo 2³² (valid while |delta| < 2³¹)."""
    return ((new - old + _I32_HALF) % _U32) - _I32_HALF


@dataclass(frozen=True, slots=True)
class WheelGeometry:
    """The robot as the host believes it to be: its wheels (each wheel's radius
    multiplier included, as calibrated) and their encoders."""

    wheel_radius_m: float = defaults.WHEEL_RADIUS_M
    wheel_separation_m: float = defaults.WHEEL_SEPARATION_M
    counts_per_rev: int = defaults.ENCODER_COUNTS_PER_REV
    left_wheel_radius_multiplier: float = 1.0
    right_wheel_radius_multiplier: float = 1.0
    # The same wheels for `fleet.diff_drive`, built once rather than for every frame.
    drive: DiffDriveGeometry = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        drive = DiffDriveGeometry(
            self.wheel_radius_m, self.wheel_separation_m, self.left_wheel_radius_multiplier,
            self.right_wheel_radius_multiplier,
        )  # fmt: skip
        object.__setattr__(self, "drive", drive)

    @classmethod
    def of(cls, drive: DiffDriveGeometry, counts_per_rev: int) -> WheelGeometry:
        """The wheels the controller drives (one geometry for the commands, the odometry
        and the EKF: a calibration corrects all three), with their encoders."""
        return cls(
            drive.wheel_radius_m, drive.wheel_separation_m, counts_per_rev,
            drive.left_wheel_radius_multiplier, drive.right_wheel_radius_multiplier,
        )  # fmt: skip

    @property
    def rad_per_count(self) -> float:
        return math.tau / self.counts_per_rev


@dataclass(frozen=True, slots=True)
class OdometrySample:
    """Mean velocities over one telemetry interval."""

    dt_s: float
    delta_ticks_left: int
    delta_ticks_right: int
    left_rad_s: float
    right_rad_s: float
    v_m_s: float
    omega_rad_s: float
    dropped_frames: int  # frames missing before this one, judged from the expected period


class TickOdometry:
    """Turns successive (mcu_time_us, ticks_left, ticks_right) into `OdometrySample`s."""

    def __init__(
        self,
        geometry: WheelGeometry | None = None,
        telemetry_hz: float = defaults.TELEMETRY_HZ,
        max_wheel_speed_rad_s: float = defaults.MAX_WHEEL_SPEED_RAD_S,
    ) -> None:
        self.geometry = geometry or WheelGeometry()
        self.period_us = 1e6 / telemetry_hz
        # The largest |Δticks| per µs a wheel can produce (with margin), see `update`.
        self.max_counts_per_us = (
            max_wheel_speed_rad_s
            * 1e-6
            / self.geometry.rad_per_count
            * defaults.ODOM_TICK_JUMP_MARGIN
        )
        self._last: tuple[int, int, int] | None = None
        self.zero_dt_frames = 0
        self.backwards_frames = 0
        self.implausible_frames = 0  # tick jumps no wheel can make: reset or corruption
        self.dropped_frames = 0
        self.resets = 0

    def reset(self) -> None:
        """Forget the previous frame: the next one only sets the baseline.

        Call it when the frames before and after may come from different MCU sessions
        (the link reconnected), so no interval is formed across the two.
        """
        self._last = None
        self.resets += 1

    def update(self, mcu_time_us: int, ticks_left: int, ticks_right: int) -> OdometrySample | None:
        last = self._last
        if last is None:
            self._last = (mcu_time_us, ticks_left, ticks_right)
            return None
        dt_us = (mcu_time_us - last[0]) % _U32
        if dt_us == 0:
            self.zero_dt_frames += 1
            return None
        if dt_us >= _I32_HALF:  # "negative" dt: the MCU clock went back (reset)
            self.backwards_frames += 1
            self._last = (mcu_time_us, ticks_left, ticks_right)
            return None
        self._last = (mcu_time_us, ticks_left, ticks_right)
        dl = wrap_delta_i32(ticks_left, last[1])
        dr = wrap_delta_i32(ticks_right, last[2])
        max_counts = self.max_counts_per_us * dt_us + defaults.ODOM_TICK_JUMP_SLACK_COUNTS
        if abs(dl) > max_counts or abs(dr) > max_counts:
            # No wheel turns that fast: the counters restarted (an MCU reset whose clock
            # reads later than before) or are corrupt. Re-baseline on this frame.
            self.implausible_frames += 1
            return None
        dt_s = dt_us * 1e-6
        g = self.geometry
        left_rad_s = dl * g.rad_per_count / dt_s
        right_rad_s = dr * g.rad_per_count / dt_s
        v_m_s, omega_rad_s = body_velocity(left_rad_s, right_rad_s, g.drive)
        dropped = max(0, round(dt_us / self.period_us) - 1)
        self.dropped_frames += dropped
        return OdometrySample(
            dt_s=dt_s,
            delta_ticks_left=dl,
            delta_ticks_right=dr,
            left_rad_s=left_rad_s,
            right_rad_s=right_rad_s,
            v_m_s=v_m_s,
            omega_rad_s=omega_rad_s,
            dropped_frames=dropped,
        )


class DeadReckoning:
    """Encoder-only pose: what a robot without a gyro or EKF would believe."""

    def __init__(self, x_m: float = 0.0, y_m: float = 0.0, theta_rad: float = 0.0) -> None:
        self.x_m, self.y_m, self.theta_rad = x_m, y_m, theta_rad

    def update(self, sample: OdometrySample) -> None:
        x, y, th = arc_step(
            self.x_m, self.y_m, self.theta_rad, sample.v_m_s, sample.omega_rad_s, sample.dt_s
        )
        self.x_m, self.y_m, self.theta_rad = x, y, math.remainder(th, math.tau)
