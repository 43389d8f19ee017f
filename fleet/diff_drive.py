"""Differential-drive kinematics in both directions: wheel speeds ↔ body velocity (v, ω).

One module for odometry, the simulated firmware and the robot agent. The geometry is
named as ros2_control's diff_drive_controller users know it: `wheel_separation`,
`wheel_radius`, `left/right_wheel_radius_multiplier` (here with unit suffixes). The
inverse applies the wheel-speed limit by scaling both wheels by the same factor, so the
commanded path's curvature ω/v is kept while the speed drops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet import defaults


@dataclass(frozen=True, slots=True)
class DiffDriveGeometry:
    """Wheel radius and separation (m), each wheel's radius multiplier (1 = nominal)."""

    wheel_radius_m: float = defaults.WHEEL_RADIUS_M
    wheel_separation_m: float = defaults.WHEEL_SEPARATION_M
    left_wheel_radius_multiplier: float = 1.0
    right_wheel_radius_multiplier: float = 1.0

    def __post_init__(self) -> None:
        values = (
            self.wheel_radius_m,
            self.wheel_separation_m,
            self.left_wheel_radius_multiplier,
            self.right_wheel_radius_multiplier,
        )
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"wheel geometry must be finite and positive, got {values}")

    @property
    def left_radius_m(self) -> float:
        return self.wheel_radius_m * self.left_wheel_radius_multiplier

    @property
    def right_radius_m(self) -> float:
        return self.wheel_radius_m * self.right_wheel_radius_multiplier


def body_velocity(
    left_rad_s: float, right_rad_s: float, geometry: DiffDriveGeometry
) -> tuple[float, float]:
    """Forward kinematics: wheel angular speeds (rad/s) → (v m/s, ω rad/s)."""
    left_m_s = geometry.left_radius_m * left_rad_s
    right_m_s = geometry.right_radius_m * right_rad_s
    return (left_m_s + right_m_s) / 2.0, (right_m_s - left_m_s) / geometry.wheel_separation_m


def wheel_speeds(
    v_m_s: float,
    w_rad_s: float,
    geometry: DiffDriveGeometry,
    max_wheel_speed_rad_s: float = math.inf,
) -> tuple[float, float]:
    """Inverse kinematics: (v, ω) → (left, right) wheel speeds in rad/s, within the limit.

    If either wheel would exceed `max_wheel_speed_rad_s`, both are scaled down by the same
    factor, so the robot drives the same arc more slowly; the faster wheel is then at the
    limit exactly (the scaling's rounding could leave it an ulp above). A non-finite input
    gives (0, 0): a robot is never commanded a non-finite speed.
    """
    if not (math.isfinite(v_m_s) and math.isfinite(w_rad_s)):
        return 0.0, 0.0
    half_track_m = geometry.wheel_separation_m / 2.0
    left = (v_m_s - w_rad_s * half_track_m) / geometry.left_radius_m
    right = (v_m_s + w_rad_s * half_track_m) / geometry.right_radius_m
    largest = max(abs(left), abs(right))
    overflowed = not math.isfinite(largest)  # finite v, ω whose wheel speeds overflow a float
    if overflowed:
        if not math.isfinite(max_wheel_speed_rad_s):
            return 0.0, 0.0  # no limit to scale them to: not a speed a wheel can take
        k = max(abs(v_m_s), abs(w_rad_s))  # the same arc at a size floats carry, then
        left, right = wheel_speeds(v_m_s / k, w_rad_s / k, geometry)  # scaled to the limit
        largest = max(abs(left), abs(right))
    if overflowed or largest > max_wheel_speed_rad_s:
        limit = max_wheel_speed_rad_s
        scale = limit / largest
        left = min(limit, max(-limit, left * scale))
        right = min(limit, max(-limit, right * scale))
    return left, right
