"""The same filter as `robot_agent.ekf.PlanarEkf`, written with filterpy: the benchmark baseline.

filterpy is a dev dependency only; import this module only where it is installed.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from robot_agent.ekf import H_VELOCITY, ProcessNoise, default_initial_covariance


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
        theta, v, w = x[2], x[3], x[4]
        F = np.eye(6)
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
        kf.P = F @ kf.P @ F.T
        return True
