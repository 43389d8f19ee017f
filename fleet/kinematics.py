"""Exact integration of constant-speed, constant-turn-rate motion (Eq. 1 over one step).

Used for the robots (unicycle model, Eq. 1) and for targets that follow a path made of
straight segments and arcs.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from fleet.law import ComplexArray, FloatArray


def arc_displacement(
    speed_m_s: ArrayLike, heading_rad: ArrayLike, turn_rate_rad_s: ArrayLike, duration_s: ArrayLike
) -> ComplexArray:
    """Displacement (complex) after `duration_s` at constant speed and turn rate.

    ∫₀ᵀ v·e^{i(θ+ωτ)} dτ = v·T·e^{i(θ+ωT/2)}·sinc(ωT/2), exact for every ω including 0
    (sinc x = sin x / x, and 1 at 0).
    """
    half_turn_rad = np.asarray(0.5 * duration_s * turn_rate_rad_s, dtype=np.float64)
    sinc = np.divide(
        np.sin(half_turn_rad), half_turn_rad, out=np.ones_like(half_turn_rad),
        where=half_turn_rad != 0.0,
    )  # fmt: skip
    return (speed_m_s * duration_s * sinc) * np.exp(1j * (heading_rad + half_turn_rad))


def unicycle_step(
    position_m: ComplexArray,
    heading_rad: FloatArray,
    v_m_s: FloatArray,
    w_rad_s: FloatArray,
    dt_s: float,
) -> tuple[ComplexArray, FloatArray]:
    """Eq. 1 integrated exactly over one step with (v, ω) held constant."""
    return position_m + arc_displacement(
        v_m_s, heading_rad, w_rad_s, dt_s
    ), heading_rad + w_rad_s * dt_s


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Wrap to (−π, π]."""
    angle_rad = np.asarray(angle_rad, dtype=np.float64)
    wrapped = np.remainder(angle_rad + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


# Below this |half turn| (rad) sinc and its derivative come from their series: the
# truncation error is below x⁴/120 < 1e-18, far under double rounding, while the
# derivative's closed form (cos x − sinc x)/x would lose digits to cancellation.
ARC_SERIES_HALF_TURN_RAD = 1e-4


def sinc_and_derivative(x: float) -> tuple[float, float]:
    """sinc x = sin x / x and its derivative (cos x − sinc x)/x, accurate for every x."""
    if abs(x) < ARC_SERIES_HALF_TURN_RAD:
        x2 = x * x
        return 1.0 - x2 / 6.0, x * (x2 / 30.0 - 1.0 / 3.0)
    sinc = math.sin(x) / x
    return sinc, (math.cos(x) - sinc) / x


def arc_step(
    x_m: float, y_m: float, theta_rad: float, v_m_s: float, w_rad_s: float, dt_s: float
) -> tuple[float, float, float]:
    """Eq. 1 integrated exactly over dt_s at constant (v, ω), in scalars (math, no numpy).

    The chord is v·dt·sinc(ω·dt/2) along θ + ω·dt/2, the same exact form as
    `arc_displacement`, for every ω including 0. The heading is returned unwrapped
    (θ + ω·dt); wrap it where that matters.
    """
    half_turn_rad = 0.5 * w_rad_s * dt_s
    sinc, _ = sinc_and_derivative(half_turn_rad)
    chord_m = v_m_s * dt_s * sinc
    mid_rad = theta_rad + half_turn_rad
    return (
        x_m + chord_m * math.cos(mid_rad),
        y_m + chord_m * math.sin(mid_rad),
        theta_rad + w_rad_s * dt_s,
    )
