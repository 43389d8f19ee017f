"""Recording simulated steps: a whole-run trace, or fixed-size blocks fed to the metrics.

`Trace` keeps every step of a run (what plots and the .npz file need) and can be saved
and loaded. `BlockMetricsSink` keeps only the last block of steps and folds each full
block into a `MetricsAccumulator`, so a Monte-Carlo batch runs in bounded memory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fleet.formation import Obstacles, Proximity
from fleet.kinematics import wrap_angle
from fleet.law import Command, ComplexArray, FloatArray
from fleet.sim.metrics import FormationErrors, MetricsAccumulator


class _StepBuffer:
    """Preallocated per-step arrays, filled by `record`."""

    bytes_per_robot_step = 2 * 16 + 5 * 8  # two complex arrays, five float arrays

    def __init__(self, capacity: int, shape: tuple[int, ...]) -> None:
        self.capacity = capacity
        self.position_m = np.empty((capacity, *shape), dtype=np.complex128)
        self.bias_m = np.empty((capacity, *shape), dtype=np.complex128)
        self.heading_rad = np.empty((capacity, *shape))
        self.v_m_s = np.empty((capacity, *shape))
        self.w_rad_s = np.empty((capacity, *shape))
        self.clearance_m = np.empty((capacity, *shape))
        self.separation_m = np.empty((capacity, *shape))

    def store(
        self, row: int, position_m: ComplexArray, heading_rad: FloatArray, command: Command,
        proximity: Proximity,
    ) -> None:  # fmt: skip
        self.position_m[row] = position_m
        self.heading_rad[row] = heading_rad
        self.bias_m[row] = command.bias_m
        self.v_m_s[row] = command.v_m_s
        self.w_rad_s[row] = command.w_rad_s
        self.clearance_m[row] = proximity.obstacle_clearance_m
        self.separation_m[row] = proximity.robot_separation_m

    def fold(
        self, metrics: MetricsAccumulator, first_step: int, rows: int, target_m: ComplexArray
    ) -> FormationErrors:
        return metrics.update(
            first_step, self.bias_m[:rows], target_m, self.v_m_s[:rows], self.w_rad_s[:rows],
            self.clearance_m[:rows], self.separation_m[:rows],
        )  # fmt: skip


class Trace(_StepBuffer):
    """Every step of one run (or of a batch), in memory."""

    def __init__(self, steps: int, shape: tuple[int, ...]) -> None:
        super().__init__(steps + 1, shape)

    def record(
        self, k: int, position_m: ComplexArray, heading_rad: FloatArray, command: Command,
        proximity: Proximity,
    ) -> None:  # fmt: skip
        self.store(k, position_m, heading_rad, command, proximity)


class BlockMetricsSink(_StepBuffer):
    """Keeps `block` steps at a time and folds them into `metrics` when full."""

    def __init__(
        self,
        metrics: MetricsAccumulator,
        target_m: ComplexArray,
        shape: tuple[int, ...],
        block: int = 256,
    ) -> None:
        super().__init__(block, shape)
        self.metrics, self.target_m = metrics, target_m
        self._first_step = 0

    def record(
        self, k: int, position_m: ComplexArray, heading_rad: FloatArray, command: Command,
        proximity: Proximity,
    ) -> None:  # fmt: skip
        row = k - self._first_step
        self.store(row, position_m, heading_rad, command, proximity)
        if row + 1 == self.capacity or k == self.metrics.last_step:
            self.fold(
                self.metrics, self._first_step, row + 1, self.target_m[self._first_step : k + 1]
            )
            self._first_step = k + 1


def save_trace(
    path: Path, trace: Trace, errors: FormationErrors, t_s: FloatArray, target_m: ComplexArray,
    rho_desired_m: FloatArray, spacing_desired_rad: FloatArray, obstacles: Obstacles,
) -> None:  # fmt: skip
    """Write the run as .npz: plain float arrays, (x, y) pairs on a last axis of 2."""

    def xy(values: ComplexArray) -> FloatArray:
        return np.stack((values.real, values.imag), axis=-1)

    np.savez_compressed(
        path,
        t_s=t_s,
        target_m=xy(target_m),
        pose=np.concatenate(
            (xy(trace.position_m), wrap_angle(trace.heading_rad)[..., None]), axis=-1
        ),
        bias_m=xy(trace.bias_m),
        v_m_s=trace.v_m_s,
        w_rad_s=trace.w_rad_s,
        radius_err_m=errors.radius_err_m,
        spacing_err_rad=errors.spacing_err_rad,
        phase1_err_rad=errors.phase1_err_rad,
        obstacle_clearance_m=trace.clearance_m,
        robot_separation_m=trace.separation_m,
        rho_desired_m=rho_desired_m,
        spacing_desired_rad=spacing_desired_rad,
        obstacles_m=xy(obstacles.position_m),
        obstacle_radius_m=obstacles.radius_m,
    )
