"""Target motion models (Eq. 2): position and velocity of the target at given times.

All three are evaluated in closed form, so the simulated target carries no integration
error: `static`, `segments` (a unicycle path of straight runs and arcs at one speed,
holding still after the last), and `sinusoid` (v₀(t) = velocity + amplitude·cos ωt).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fleet.kinematics import arc_displacement
from fleet.law import ComplexArray
from fleet.scenario import SegmentsTarget, SinusoidTarget, StaticTarget, TargetConfig


def target_trajectory(target: TargetConfig, t_s: ArrayLike) -> tuple[ComplexArray, ComplexArray]:
    """Position and velocity (complex, m and m/s) at each time in `t_s`."""
    t_s = np.asarray(t_s, dtype=np.float64)
    start = complex(*target.position_m)
    if isinstance(target, StaticTarget):
        return np.full(t_s.shape, start), np.zeros(t_s.shape, dtype=np.complex128)
    if isinstance(target, SinusoidTarget):
        return _sinusoid(target, start, t_s)
    if isinstance(target, SegmentsTarget):
        return _segments(target, start, t_s)
    raise TypeError(f"unknown target motion {target!r}")


def _sinusoid(
    target: SinusoidTarget, start: complex, t_s: np.ndarray
) -> tuple[ComplexArray, ComplexArray]:
    velocity = complex(*target.velocity_m_s)
    amplitude = np.array(target.amplitude_m_s)
    w = target.omega_rad_s
    # ∫₀ᵗ a·cos(wτ) dτ = a·t·sinc(wt/π) in numpy's sinc, which is a·sin(wt)/w for w ≠ 0
    swing = t_s * np.sinc(w * t_s / np.pi)
    position = start + velocity * t_s + (amplitude[0] + 1j * amplitude[1]) * swing
    cos_wt = np.cos(w * t_s)
    return position, velocity + (amplitude[0] * cos_wt + 1j * amplitude[1] * cos_wt)


def _segments(
    target: SegmentsTarget, start: complex, t_s: np.ndarray
) -> tuple[ComplexArray, ComplexArray]:
    durations = np.array([duration for duration, _ in target.segments])
    turn_rates = np.array([turn for _, turn in target.segments])
    begin_s = np.concatenate(([0.0], np.cumsum(durations)))
    begin_heading = target.heading_rad + np.concatenate(([0.0], np.cumsum(durations * turn_rates)))
    steps = arc_displacement(target.speed_m_s, begin_heading[:-1], turn_rates, durations)
    begin_position = start + np.concatenate(([0.0], np.cumsum(steps)))

    segment = np.clip(np.searchsorted(begin_s, t_s, side="right") - 1, 0, len(durations) - 1)
    elapsed_s = np.minimum(t_s - begin_s[segment], durations[segment])
    position = begin_position[segment] + arc_displacement(
        target.speed_m_s, begin_heading[segment], turn_rates[segment], elapsed_s
    )
    heading = begin_heading[segment] + turn_rates[segment] * elapsed_s
    moving = t_s < begin_s[-1]
    velocity = np.where(moving, target.speed_m_s * np.exp(1j * heading), 0.0)
    return position, velocity
