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
from fleet.kinematics import sinc_and_derivative

STATE_NAMES = ("x_m", "y_m", "theta_rad", "v_m_s", "omega_rad_s", "gyro_bias_rad_s")
# Rows of z = [v_odom, ω_odom, gyro_z] against the state.
H_VELOCITY = np.array([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 1, 1]], dtype=float)
_H_POSE = np.hstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True)
class ProcessNoise:
    """White-noise intensities driving the velocity and bias random walks, and the pose
    noise that stands for systematic errors (see `add_systematic_noise`)."""

    accel_m_s2_sqrt_s: float = defaults.EKF_ACCEL_NOISE_M_S2_SQRT_S
    angular_accel_rad_s2_sqrt_s: float = defaults.EKF_ANGULAR_ACCEL_NOISE_RAD_S2_SQRT_S
    gyro_bias_walk_rad_s_sqrt_s: float = defaults.EKF_GYRO_BIAS_WALK_RAD_S_SQRT_S
    gyro_scale_std: float = defaults.EKF_GYRO_SCALE_STD
    odom_scale_std: float = defaults.EKF_ODOM_SCALE_STD
    systematic_turn_rad: float = defaults.EKF_SYSTEMATIC_TURN_RAD
    systematic_distance_m: float = defaults.EKF_SYSTEMATIC_DISTANCE_M
    # What the wheels roll while turning in place counts as distance too (radius mismatch
    # turns it into forward drift): |v| + |ω|·separation/2.
    wheel_separation_m: float = defaults.WHEEL_SEPARATION_M

    @property
    def heading_var_per_rad(self) -> float:
        """rad² of heading variance added per radian turned."""
        return self.gyro_scale_std**2 * self.systematic_turn_rad

    @property
    def track_var_per_m(self) -> float:
        """m² of along-track position variance added per metre driven."""
        return self.odom_scale_std**2 * self.systematic_distance_m


def add_systematic_noise(
    P: np.ndarray,
    x: np.ndarray,
    dt_s: float,
    heading_var_per_rad: float,
    track_var_per_m: float,
    wheel_separation_m: float,
) -> None:
    """Grow the pose covariance P (in place) for one interval's turn and distance.

    A gyro scale error s turns a turn of A rad into a heading error s·A, and a distance
    scale error a distance D into an along-track error of about its size times D: errors
    that grow with the angle and the distance, which white measurement noise (averaging
    out as √N) cannot represent. The filter does not estimate them, so it adds heading
    variance per radian turned and along-track variance per metre the wheels rolled.
    """
    turn_rad = abs(float(x[4]) * dt_s)
    P[2, 2] += heading_var_per_rad * turn_rad
    distance_m = abs(float(x[3]) * dt_s) + 0.5 * wheel_separation_m * turn_rad
    if distance_m:
        q = track_var_per_m * distance_m
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        P[0, 0] += q * c * c
        P[1, 1] += q * s * s
        P[0, 1] += q * c * s
        P[1, 0] += q * c * s


def default_initial_covariance(
    position_std_m: float = 1e-3,
    heading_std_rad: float = 1e-3,
    v_std_m_s: float = 0.1,
    omega_std_rad_s: float = 0.1,
    gyro_bias_std_rad_s: float = defaults.EKF_GYRO_BIAS_STD_RAD_S,
) -> np.ndarray:
    """Diagonal start covariance from one standard deviation per state (x and y alike)."""
    stds = [position_std_m, position_std_m, heading_std_rad, v_std_m_s, omega_std_rad_s]
    return np.diag(np.square([*stds, gyro_bias_std_rad_s]))


def move_along_arc(x: np.ndarray, F: np.ndarray, dt_s: float) -> None:
    """Move the pose x[0:3] along the exact unicycle arc of (v, ω) = x[3:5] over dt_s.

    In place: the heading is wrapped to (−π, π]; F (6×6, identity elsewhere) receives the
    motion's Jacobian. The chord is v·dt·sinc(ω·dt/2) along θ + ω·dt/2 (as
    `fleet.kinematics.arc_step`), so one formula holds for every ω, 0 included.
    """
    theta, v, w = float(x[2]), float(x[3]), float(x[4])
    half_turn = 0.5 * w * dt_s
    sinc, dsinc = sinc_and_derivative(half_turn)
    mid = theta + half_turn
    c, s = math.cos(mid), math.sin(mid)
    chord_per_v = dt_s * sinc
    dx, dy = v * chord_per_v * c, v * chord_per_v * s
    dw = 0.5 * v * dt_s * dt_s  # ∂(half turn)/∂ω · v·dt
    F[0, 2], F[1, 2] = -dy, dx
    F[0, 3], F[1, 3] = chord_per_v * c, chord_per_v * s
    F[0, 4] = dw * (dsinc * c - sinc * s)
    F[1, 4] = dw * (dsinc * s + sinc * c)
    F[2, 4] = dt_s
    x[0] += dx
    x[1] += dy
    x[2] = math.remainder(theta + w * dt_s, math.tau)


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
        self._systematic = (
            noise.heading_var_per_rad,
            noise.track_var_per_m,
            noise.wheel_separation_m,
        )
        self._F = np.eye(6)
        self._eye = np.eye(6)
        self.steps = 0
        self.refused_steps = 0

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

        `r_diag` holds the variances of the three measurements. Returns False and changes
        nothing when the input cannot be used: dt not positive and finite, a non-finite
        measurement, or a variance not positive and finite (`refused_steps` counts them).
        The covariance update is in Joseph form, so P stays symmetric positive
        semi-definite even after long gaps (large dt).
        """
        z0, z1, z2 = float(z[0]), float(z[1]), float(z[2])
        r0, r1, r2 = float(r_diag[0]), float(r_diag[1]), float(r_diag[2])
        isfinite = math.isfinite
        if not (
            dt_s > 0.0
            and isfinite(dt_s)
            and isfinite(z0)
            and isfinite(z1)
            and isfinite(z2)
            and 0.0 < r0 < math.inf
            and 0.0 < r1 < math.inf
            and 0.0 < r2 < math.inf
        ):
            self.refused_steps += 1
            return False
        x = self.x
        P = self.P.copy()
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
        S[0, 0] += r0
        S[1, 1] += r1
        S[2, 2] += r2
        K = PHt @ np.linalg.inv(S)
        innovation = np.array([z0 - x[3], z1 - x[4], z2 - x[4] - x[5]])
        x_new = x + K @ innovation
        # Joseph form: (I − KH)·P·(I − KH)ᵀ + K·R·Kᵀ.
        IKH = self._eye - K @ H_VELOCITY
        P = IKH @ P @ IKH.T + (K * (r0, r1, r2)) @ K.T
        F = self._F
        move_along_arc(x_new, F, dt_s)
        P = F @ P @ F.T
        add_systematic_noise(P, x_new, dt_s, *self._systematic)
        self.x = x_new
        self.P = (P + P.T) * 0.5
        self.steps += 1
        return True

    def update_pose(self, x_m: float, y_m: float, theta_rad: float, covariance: np.ndarray) -> None:
        """Fuse an absolute pose measurement with the given 3×3 covariance.

        Raises ValueError (and changes nothing) for a non-finite pose, or a covariance that
        is not a finite, symmetric, positive-definite 3×3 matrix.
        """
        R = np.asarray(covariance, dtype=float)
        pose = (float(x_m), float(y_m), float(theta_rad))
        if not all(math.isfinite(p) for p in pose):
            raise ValueError(f"pose fix {pose} is not finite; not fused")
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R, R.T):
            raise ValueError("pose fix covariance must be a finite symmetric 3×3 matrix")
        if np.any(np.linalg.eigvalsh(R) <= 0.0):
            raise ValueError("pose fix covariance must be positive definite")
        innovation = np.array(pose) - self.x[:3]
        innovation[2] = math.remainder(innovation[2], math.tau)
        PHt = self.P[:, :3]
        S = self.P[:3, :3] + R
        K = PHt @ np.linalg.inv(S)
        x = self.x + K @ innovation
        x[2] = math.remainder(x[2], math.tau)
        IKH = self._eye - K @ _H_POSE
        P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form: stays positive definite
        self.x = x
        self.P = (P + P.T) * 0.5
