"""The same filter as `robot_agent.ekf.PlanarEkf`, written with filterpy: the benchmark baseline.

filterpy is a dev dependency only; import this module only where it is installed.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from robot_agent.ekf import (
    H_VELOCITY,
    ProcessNoise,
    arc_motion,
    default_initial_covariance,
    systematic_noise,
)


def _h_jacobian(x: np.ndarray) -> np.ndarray:
    return H_VELOCITY


def _hx(x: np.ndarray) -> np.ndarray:
    return H_VELOCITY @ x


class FilterpyPlanarEkf:
    """filterpy's ExtendedKalmanFilter for predict/update, plus the same arc motion of the pose."""

    def __init__(
        self,
        x0: np.ndarray | None = None,
        P0: np.ndarray | None = None,
        noise: ProcessNoise | None = None,
    ) -> None:
        self.kf = ExtendedKalmanFilter(dim_x=6, dim_z=3)
        self.kf.x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
        self.kf.P = default_initial_covariance() if P0 is None else np.array(P0, dtype=float)
        self.kf.F = np.eye(6)
        noise = noise or ProcessNoise()
        self._systematic = (
            noise.heading_var_per_rad,
            noise.track_var_per_m,
            noise.wheel_separation_m,
        )
        self._q = np.array(
            [
                0.0,
                0.0,
                0.0,
                noise.accel_m_s2_sqrt_s**2,
                noise.angular_accel_rad_s2_sqrt_s**2,
                noise.gyro_bias_walk_rad_s_sqrt_s**2,
            ]
        )

    @property
    def x(self) -> np.ndarray:
        return self.kf.x

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (the usual Kalman-filter name)
        return self.kf.P

    def step(
        self, dt_s: float, z: tuple[float, float, float], r_diag: tuple[float, float, float]
    ) -> bool:
        if not dt_s > 0.0 or not math.isfinite(dt_s):
            return False
        kf = self.kf
        kf.Q = np.diag(self._q * dt_s)
        kf.predict()
        kf.update(np.asarray(z, dtype=float), _h_jacobian, _hx, R=np.diag(r_diag))
        x = kf.x
        dx, dy, theta, jacobian = arc_motion(float(x[2]), float(x[3]), float(x[4]), dt_s)
        x[0] += dx
        x[1] += dy
        x[2] = theta
        F = np.eye(6)
        F[0, 2], F[1, 2], F[0, 3], F[1, 3], F[0, 4], F[1, 4], F[2, 4] = jacobian
        kf.P = F @ kf.P @ F.T
        xx, yy, xy, tt = systematic_noise(theta, float(x[3]), float(x[4]), dt_s, *self._systematic)
        kf.P[0, 0] += xx
        kf.P[1, 1] += yy
        kf.P[0, 1] += xy
        kf.P[1, 0] += xy
        kf.P[2, 2] += tt
        return True
