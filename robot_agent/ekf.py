"""Planar EKF for a differential-drive robot: pose, body velocities and gyro bias. Plain floats.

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
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from fleet import defaults
from fleet.kinematics import sinc_and_derivative

STATE_NAMES = ("x_m", "y_m", "theta_rad", "v_m_s", "omega_rad_s", "gyro_bias_rad_s")
# Rows of z = [v_odom, ω_odom, gyro_z] against the state.
H_VELOCITY = np.array([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 1, 1]], dtype=float)
Matrix = list[list[float]]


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


def systematic_noise(
    theta_rad: float,
    v_m_s: float,
    w_rad_s: float,
    dt_s: float,
    heading_var_per_rad: float,
    track_var_per_m: float,
    wheel_separation_m: float,
) -> tuple[float, float, float, float]:
    """What one interval's turn and distance add to P: (xx, yy, xy, θθ).

    A gyro scale error s turns a turn of A rad into a heading error s·A, and a distance
    scale error a distance D into an along-track error of about its size times D: errors
    that grow with the angle and the distance, which white measurement noise (averaging
    out as √N) cannot represent. The filter does not estimate them, so it adds heading
    variance per radian turned and along-track variance per metre the wheels rolled.
    """
    turn_rad = abs(w_rad_s * dt_s)
    distance_m = abs(v_m_s * dt_s) + 0.5 * wheel_separation_m * turn_rad
    q = track_var_per_m * distance_m
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return q * c * c, q * s * s, q * c * s, heading_var_per_rad * turn_rad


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


class ArcJacobian(NamedTuple):
    """The entries of the arc motion's Jacobian (6×6, identity elsewhere) that move."""

    x_theta: float
    y_theta: float
    x_v: float
    y_v: float
    x_w: float
    y_w: float
    theta_w: float


def arc_motion(
    theta_rad: float, v_m_s: float, w_rad_s: float, dt_s: float
) -> tuple[float, float, float, ArcJacobian]:
    """The pose's move along the exact unicycle arc of (v, ω) over dt_s: (dx, dy, θ', F).

    θ' is wrapped to (−π, π]. F holds the entries of the motion's Jacobian that differ
    from the identity: ∂x/∂θ, ∂y/∂θ, ∂x/∂v, ∂y/∂v, ∂x/∂ω, ∂y/∂ω, ∂θ/∂ω. The chord is
    v·dt·sinc(ω·dt/2) along θ + ω·dt/2 (as `fleet.kinematics.arc_step`), so one formula
    holds for every ω, 0 included.
    """
    half_turn = 0.5 * w_rad_s * dt_s
    sinc, dsinc = sinc_and_derivative(half_turn)
    mid = theta_rad + half_turn
    c, s = math.cos(mid), math.sin(mid)
    chord_per_v = dt_s * sinc
    dx, dy = v_m_s * chord_per_v * c, v_m_s * chord_per_v * s
    dw = 0.5 * v_m_s * dt_s * dt_s  # ∂(half turn)/∂ω · v·dt
    jacobian = ArcJacobian(
        -dy, dx, chord_per_v * c, chord_per_v * s,
        dw * (dsinc * c - sinc * s), dw * (dsinc * s + sinc * c), dt_s,
    )  # fmt: skip
    return dx, dy, math.remainder(theta_rad + w_rad_s * dt_s, math.tau), jacobian


def _inverse_3x3(m: Matrix) -> Matrix | None:
    """The inverse of a 3×3 matrix by its adjugate; None if it is singular or not finite."""
    (a, b, c), (d, e, f), (g, h, i) = m
    co_a, co_b, co_c = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co_a + b * co_b + c * co_c
    if not (det != 0.0 and math.isfinite(det)):
        return None
    r = 1.0 / det
    return [
        [co_a * r, (c * h - b * i) * r, (b * f - c * e) * r],
        [co_b * r, (a * i - c * g) * r, (c * d - a * f) * r],
        [co_c * r, (b * g - a * h) * r, (a * e - b * d) * r],
    ]


def _joseph_update(
    x: list[float],
    P: Matrix,
    pht: Matrix,
    hph: Matrix,
    innovation: tuple[float, float, float],
    R: Matrix,
) -> tuple[list[float], Matrix] | None:
    """A Kalman update of a 3-row linear measurement, in plain floats (a few dozen
    operations on 6×6, where numpy's per-call overhead would dominate).

    `pht` is P·Hᵀ (6×3), `hph` H·P·Hᵀ (3×3), R the measurement covariance. The covariance
    is updated in Joseph form, (I − KH)·P·(I − KH)ᵀ + K·R·Kᵀ, so it stays symmetric
    positive semi-definite even after long gaps; expanded with H·P = (P·Hᵀ)ᵀ (P is
    symmetric) and g = (I − KH)·P·Hᵀ = P·Hᵀ − K·H·P·Hᵀ, entry (i, j) is
    P_ij − K_i·(PHᵀ)_j + (K·R − g)_i·K_j. None (nothing changed) if S is singular.
    """
    S = [[hph[k][m] + R[k][m] for m in range(3)] for k in range(3)]
    s_inv = _inverse_3x3(S)
    if s_inv is None:
        return None
    (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = s_inv
    K = [
        (a * s00 + b * s10 + c * s20, a * s01 + b * s11 + c * s21, a * s02 + b * s12 + c * s22)
        for a, b, c in pht
    ]
    y0, y1, y2 = innovation
    x_new = [xi + k0 * y0 + k1 * y1 + k2 * y2 for xi, (k0, k1, k2) in zip(x, K, strict=True)]
    (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = hph
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    w = [
        (
            k0 * r00 + k1 * r10 + k2 * r20 - (a - (k0 * h00 + k1 * h10 + k2 * h20)),
            k0 * r01 + k1 * r11 + k2 * r21 - (b - (k0 * h01 + k1 * h11 + k2 * h21)),
            k0 * r02 + k1 * r12 + k2 * r22 - (c - (k0 * h02 + k1 * h12 + k2 * h22)),
        )
        for (k0, k1, k2), (a, b, c) in zip(K, pht, strict=True)
    ]
    out = [[0.0] * 6 for _ in range(6)]
    for i in range(6):
        k0, k1, k2 = K[i]
        w0, w1, w2 = w[i]
        row, out_i = P[i], out[i]
        for j in range(i, 6):
            a, b, c = pht[j]
            q0, q1, q2 = K[j]
            value = row[j] - (k0 * a + k1 * b + k2 * c) + (w0 * q0 + w1 * q1 + w2 * q2)
            out_i[j] = value
            out[j][i] = value
    return x_new, out


class PlanarEkf:
    """The filter. `x` and `P` read the state and its covariance as (read-only) numpy
    arrays; inside, they are plain floats: as fast as numpy's 6×6 calls in a tight loop,
    and twice as fast once per tick, when the agent's loop wakes up cold."""

    def __init__(
        self,
        x0: np.ndarray | Sequence[float] | None = None,
        P0: np.ndarray | None = None,
        noise: ProcessNoise | None = None,
    ) -> None:
        x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
        P = default_initial_covariance() if P0 is None else np.array(P0, dtype=float)
        if x.shape != (6,) or P.shape != (6, 6):
            raise ValueError(f"the state is 6 numbers and P 6×6, not {x.shape} and {P.shape}")
        self._x: list[float] = x.tolist()
        self._P: Matrix = P.tolist()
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
        self.steps = 0
        self.refused_steps = 0

    @property
    def x(self) -> np.ndarray:
        return _read_only(np.array(self._x))

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (the usual Kalman-filter name)
        return _read_only(np.array(self._P))

    @property
    def covariance(self) -> np.ndarray:
        return np.array(self._P)

    @property
    def pose(self) -> tuple[float, float, float]:
        x = self._x
        return (x[0], x[1], x[2])

    @property
    def yaw_rate_rad_s(self) -> float:
        """What the gyro should read: ω + bias."""
        return self._x[4] + self._x[5]

    def set_pose(
        self, x_m: float, y_m: float, theta_rad: float, std_xy_m: float, std_theta_rad: float
    ) -> None:
        """Put the pose where an outside source says it is (the first pose fix), with that
        source's uncertainty: the pose's covariance starts again from it, uncorrelated with
        the velocities. Whatever the filter held of the pose goes, NaN included: a pose not
        known until now was moved by the steps before, and its rows of P with it."""
        pose = (float(x_m), float(y_m), float(theta_rad))
        if not all(math.isfinite(p) for p in pose):
            raise ValueError(f"pose {pose} is not finite; not set")
        if not (0.0 < std_xy_m < math.inf and 0.0 < std_theta_rad < math.inf):
            raise ValueError(f"pose std ({std_xy_m}, {std_theta_rad}) must be positive and finite")
        self._x[0:3] = [pose[0], pose[1], math.remainder(pose[2], math.tau)]
        variances = (std_xy_m**2, std_xy_m**2, std_theta_rad**2)
        for i in range(6):
            for j in range(3):
                self._P[i][j] = self._P[j][i] = variances[j] if i == j else 0.0

    def step(
        self,
        dt_s: float,
        z: np.ndarray | Sequence[float],
        r_diag: Sequence[float],
    ) -> bool:
        """One telemetry interval: predict, fuse z = [v_odom, ω_odom, gyro_z], move the pose.

        `r_diag` holds the variances of the three measurements. Returns False and changes
        nothing when the input cannot be used: dt not positive and finite, a non-finite
        measurement, or a variance not positive and finite (`refused_steps` counts them).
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
        x = self._x
        P = [row[:] for row in self._P]
        qv, qw, qb = self._q
        P[3][3] += qv * dt_s
        P[4][4] += qw * dt_s
        P[5][5] += qb * dt_s
        # H picks v, ω and ω + b: P·Hᵀ and H·P·Hᵀ are sums of P's columns 3, 4, 5
        pht = [[row[3], row[4], row[4] + row[5]] for row in P]
        hph = [pht[3], pht[4], [pht[4][k] + pht[5][k] for k in range(3)]]
        innovation = (z0 - x[3], z1 - x[4], z2 - x[4] - x[5])
        R = [[r0, 0.0, 0.0], [0.0, r1, 0.0], [0.0, 0.0, r2]]
        fused = _joseph_update(x, P, pht, hph, innovation, R)
        if fused is None:  # cannot happen with R > 0 and P ⪰ 0; refuse rather than corrupt
            self.refused_steps += 1
            return False
        x, P = fused
        dx, dy, theta, F = arc_motion(x[2], x[3], x[4], dt_s)
        x[0] += dx
        x[1] += dy
        x[2] = theta
        _propagate(P, F)
        xx, yy, xy, tt = systematic_noise(theta, x[3], x[4], dt_s, *self._systematic)
        P[0][0] += xx
        P[1][1] += yy
        P[0][1] += xy
        P[1][0] += xy
        P[2][2] += tt
        self._x, self._P = x, P
        self.steps += 1
        return True

    def update_pose(self, x_m: float, y_m: float, theta_rad: float, covariance: np.ndarray) -> None:
        """Fuse an absolute pose measurement with the given 3×3 covariance.

        Raises ValueError (and changes nothing) for a non-finite pose, or a covariance that
        is not a finite, symmetric, positive-definite 3×3 matrix.
        """
        pose = (float(x_m), float(y_m), float(theta_rad))
        if not all(math.isfinite(p) for p in pose):
            raise ValueError(f"pose fix {pose} is not finite; not fused")
        R = np.asarray(covariance, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R, R.T):
            raise ValueError("pose fix covariance must be a finite symmetric 3×3 matrix")
        if np.any(np.linalg.eigvalsh(R) <= 0.0):
            raise ValueError("pose fix covariance must be positive definite")
        x, P = self._x, self._P
        innovation = (
            pose[0] - x[0], pose[1] - x[1], math.remainder(pose[2] - x[2], math.tau)
        )  # fmt: skip
        pht = [row[:3] for row in P]  # H picks the pose: P·Hᵀ is P's first three columns
        fused = _joseph_update(x, P, pht, pht[:3], innovation, R.tolist())
        if fused is None:
            raise ValueError("pose fix covariance makes the innovation covariance singular")
        x, P = fused
        x[2] = math.remainder(x[2], math.tau)
        self._x, self._P = x, P


def _propagate(P: Matrix, F: ArcJacobian) -> None:
    """P ← F·P·Fᵀ in place, F the identity but for the arc motion's seven entries."""
    p2, p3, p4 = P[2], P[3], P[4]
    x_theta, y_theta, x_v, y_v, x_w, y_w, theta_w = F
    row0 = [
        a + x_theta * b + x_v * c + x_w * d for a, b, c, d in zip(P[0], p2, p3, p4, strict=True)
    ]
    row1 = [
        a + y_theta * b + y_v * c + y_w * d for a, b, c, d in zip(P[1], p2, p3, p4, strict=True)
    ]
    row2 = [b + theta_w * d for b, d in zip(p2, p4, strict=True)]
    P[0], P[1], P[2] = row0, row1, row2
    for row in P:  # the same on the columns
        a, b, c, d = row[0], row[2], row[3], row[4]
        row[0] = a + x_theta * b + x_v * c + x_w * d
        row[1] = row[1] + y_theta * b + y_v * c + y_w * d
        row[2] = b + theta_w * d


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False  # a copy: writing to it would change nothing
    return array
