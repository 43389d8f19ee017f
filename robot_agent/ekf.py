"""Planar EKF for a differential-drive robot: pose, body velocities and gyro bias. Pure numpy.

State s = [x_m, y_m, theta_rad, v_m_s, omega_rad_s, gyro_bias_rad_s]. One `step` per
telemetry interval of length dt (from the MCU clock):

1. predict: v, ω and the bias follow random walks (white acceleration noise);
2. update with z = [v_odom, ω_odom, gyro_z], h(s) = [v, ω, ω + bias]: the interval's mean
   wheel-odometry velocities and the gyro's mean yaw rate (never an integrated encoder
   pose, which would count the same information twice);
3. move the pose along the exact unicycle arc with the updated (v, ω), covariance by the
   Jacobian of that motion.

So after a step the pose is at the end of the interval and (v, ω) are the interval's mean
velocities; on noiseless constant-velocity input the filter is exact. `update_pose` fuses
an optional absolute pose (motion capture, UWB).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet import defaults

STATE_NAMES = ("x_m", "y_m", "theta_rad", "v_m_s", "omega_rad_s", "gyro_bias_rad_s")
# Rows of z = [v_odom, ω_odom, gyro_z] against the state.
H_VELOCITY = np.array([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 1, 1]], dtype=float)
_H_POSE = np.hstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True)
class ProcessNoise:
    """White-noise intensities driving the velocity and bias random walks."""

    accel_m_s2_sqrt_s: float = defaults.EKF_ACCEL_NOISE_M_S2_SQRT_S
    angular_accel_rad_s2_sqrt_s: float = defaults.EKF_ANGULAR_ACCEL_NOISE_RAD_S2_SQRT_S
    gyro_bias_walk_rad_s_sqrt_s: float = defaults.EKF_GYRO_BIAS_WALK_RAD_S_SQRT_S


def default_initial_covariance(
    pose_std: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
    velocity_std: tuple[float, float] = (0.1, 0.1),
    gyro_bias_std_rad_s: float = defaults.EKF_GYRO_BIAS_STD_RAD_S,
) -> np.ndarray:
    return np.diag(np.square([*pose_std, *velocity_std, gyro_bias_std_rad_s]))


class PlanarEkf:
    """The filter. `x` and `P` are public numpy arrays (state and its covariance)."""

    def __init__(
        self,
        x0: np.ndarray | None = None,
        P0: np.ndarray | None = None,
        noise: ProcessNoise | None = None,
    ) -> None:
        self.x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
        self.P = default_initial_covariance() if P0 is None else np.array(P0, dtype=float)
        noise = noise or ProcessNoise()
        self._q = (
            noise.accel_m_s2_sqrt_s**2,
            noise.angular_accel_rad_s2_sqrt_s**2,
            noise.gyro_bias_walk_rad_s_sqrt_s**2,
        )
        self._F = np.eye(6)
        self.steps = 0

    @property
    def pose(self) -> tuple[float, float, float]:
        return (float(self.x[0]), float(self.x[1]), float(self.x[2]))

    @property
    def covariance(self) -> np.ndarray:
        return self.P.copy()

    def step(
        self,
        dt_s: float,
        z: np.ndarray | tuple[float, float, float],
        r_diag: tuple[float, float, float],
    ) -> bool:
        """One telemetry interval: predict, fuse z = [v_odom, ω_odom, gyro_z], move the pose.

        `r_diag` holds the variances of the three measurements. Returns False (and changes
        nothing) for a non-positive or non-finite dt.
        """
        if not dt_s > 0.0 or not math.isfinite(dt_s):
            return False
        x = self.x
        P = self.P
        qv, qw, qb = self._q
        P[3, 3] += qv * dt_s
        P[4, 4] += qw * dt_s
        P[5, 5] += qb * dt_s
        # Update. H picks v, ω and ω+b, so H·P·Hᵀ and P·Hᵀ are column sums of P.
        PHt = np.empty((6, 3))
        PHt[:, 0] = P[:, 3]
        PHt[:, 1] = P[:, 4]
        PHt[:, 2] = P[:, 4] + P[:, 5]
        S = H_VELOCITY @ PHt
        S[0, 0] += r_diag[0]
        S[1, 1] += r_diag[1]
        S[2, 2] += r_diag[2]
        K = PHt @ np.linalg.inv(S)
        innovation = np.array([z[0] - x[3], z[1] - x[4], z[2] - x[4] - x[5]], dtype=float)
        x += K @ innovation
        P -= K @ PHt.T
        # Move the pose along the arc.
        theta, v, w = x[2], x[3], x[4]
        F = self._F
        dtheta = w * dt_s
        if abs(dtheta) < 1e-6:
            mid = theta + dtheta / 2.0
            c, s = math.cos(mid), math.sin(mid)
            dx, dy = v * dt_s * c, v * dt_s * s
            F[0, 2], F[1, 2] = -dy, dx
            F[0, 3], F[1, 3] = dt_s * c, dt_s * s
            F[0, 4], F[1, 4] = -dy * dt_s / 2.0, dx * dt_s / 2.0
        else:
            s0, c0 = math.sin(theta), math.cos(theta)
            s1, c1 = math.sin(theta + dtheta), math.cos(theta + dtheta)
            r = v / w
            dx, dy = r * (s1 - s0), -r * (c1 - c0)
            F[0, 2], F[1, 2] = -dy, dx
            F[0, 3], F[1, 3] = (s1 - s0) / w, -(c1 - c0) / w
            F[0, 4] = -dx / w + r * c1 * dt_s
            F[1, 4] = -dy / w + r * s1 * dt_s
        F[2, 4] = dt_s
        x[0] += dx
        x[1] += dy
        x[2] = math.remainder(theta + dtheta, math.tau)
        P = F @ P @ F.T
        self.P = (P + P.T) * 0.5
        self.steps += 1
        return True

    def update_pose(self, x_m: float, y_m: float, theta_rad: float, covariance: np.ndarray) -> None:
        """Fuse an absolute pose measurement with the given 3×3 covariance."""
        R = np.asarray(covariance, dtype=float)
        innovation = np.array([x_m, y_m, theta_rad]) - self.x[:3]
        innovation[2] = math.remainder(innovation[2], math.tau)
        PHt = self.P[:, :3]
        S = self.P[:3, :3] + R
        K = PHt @ np.linalg.inv(S)
        self.x += K @ innovation
        self.x[2] = math.remainder(self.x[2], math.tau)
        IKH = np.eye(6) - K @ _H_POSE
        P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form: stays positive definite
        self.P = (P + P.T) * 0.5
