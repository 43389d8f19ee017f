"""The stepping loop: the control law and exact unicycle integration at a fixed step.

The loop knows nothing of files or plots; each step it hands the state and the command
to a `StepSink` (a trace recorder, a metrics accumulator, or nothing).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fleet.formation import Proximity, formation_command
from fleet.kinematics import unicycle_step
from fleet.law import Command, ComplexArray, FloatArray
from fleet.scenario import Scenario
from fleet.target import target_trajectory


class StepSink(Protocol):
    def record(
        self, k: int, position_m: ComplexArray, heading_rad: FloatArray, command: Command,
        proximity: Proximity,
    ) -> None: ...  # fmt: skip


class NullSink:
    """Keeps nothing (for benchmarks of the stepping alone)."""

    def record(
        self, k: int, position_m: ComplexArray, heading_rad: FloatArray, command: Command,
        proximity: Proximity,
    ) -> None:  # fmt: skip
        pass


def step_times(scenario: Scenario, steps: int | None = None) -> FloatArray:
    """t_k = k·dt for k = 0..steps (the command at step k is held until t_{k+1})."""
    return np.arange((scenario.steps if steps is None else steps) + 1) * scenario.dt_s


def simulate(
    scenario: Scenario,
    poses: NDArray[np.float64],
    sink: StepSink,
    steps: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> float:
    """Run `steps` steps (default: the whole scenario) from `poses` (..., n, 3).

    Leading axes of `poses` are independent runs sharing the target and obstacles.
    The sink sees steps 0..steps, the last one with no integration after it. Returns
    the wall time of the stepping alone (the law and the integration), s.
    """
    spec, gains, obstacles = scenario.formation_spec(), scenario.gains(), scenario.obstacle_set()
    t_s = step_times(scenario, steps)
    # scheduled dropouts: a robot that has left stands still where it was (its repulsion
    # stays), the others fly the ring re-linked over it (FormationSpec.for_alive)
    alive = scenario.alive(t_s) if scenario.events else None
    target_m, target_velocity_m_s = target_trajectory(scenario.target, t_s)
    position_m = poses[..., 0] + 1j * poses[..., 1]
    heading_rad = poses[..., 2].astype(np.float64)
    dt_s = scenario.dt_s
    last = len(t_s) - 1

    stepping_s = 0.0  # the law and the integration; the sink's work is not counted
    for k in range(last + 1):
        start = time.perf_counter()
        ring = spec if alive is None else spec.for_alive(alive[k], scenario.formation.dropout)
        command, proximity = formation_command(
            position_m, heading_rad, target_m[k], target_velocity_m_s[k], t_s[k],
            ring, gains, obstacles,
        )  # fmt: skip
        if alive is not None and not alive[k].all():
            command = replace(
                command, v_m_s=np.where(alive[k], command.v_m_s, 0.0),
                w_rad_s=np.where(alive[k], command.w_rad_s, 0.0),
            )  # fmt: skip
        if k < last:
            next_position_m, next_heading_rad = unicycle_step(
                position_m, heading_rad, command.v_m_s, command.w_rad_s, dt_s
            )
        stepping_s += time.perf_counter() - start
        sink.record(k, position_m, heading_rad, command, proximity)
        if k < last:
            position_m, heading_rad = next_position_m, next_heading_rad
        if progress is not None and k % 100 == 0:
            progress(k)
    return stepping_s
