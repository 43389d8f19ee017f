"""The paper's formation control law (Eqs. 3–25), as pure functions of numpy arrays or scalars.

Every function works on arrays with any leading axes (robots, Monte-Carlo runs, …) and
on plain Python scalars, so the same code serves one robot computing its own command and
a simulator stepping thousands of robots at once. The equations are written once, with
operators that mean the same on both; where numpy needs a function (a mask, a clip), a
Python scalar takes the `math` equivalent, since numpy's per-call overhead on one robot is
most of the work, and several times that in an agent's loop that wakes up cold.

Planar vectors are complex numbers: a point (x, y) is x + iy, a heading θ is the unit
vector e^{iθ}, and rotating by 90° is multiplying by 1j. This keeps the equations close
to the paper's vector form and costs one numpy call where (x, y) pairs cost two.

How the paper's equations are read (docs/control-law.md gives the same reading):
- Eqs. 9–13: R(ϕᵢ(t))·p̂ᵢ(t₀) is the unit radial vector e_r of the robot's own phase, so
  the reference point of Eq. 14 is the radial projection onto the robot's circle.
- Eqs. 17–19: R*(ϕ)·p̂ᵢ(t₀) is the unit tangential vector e_t = 1j·e_r, so Eq. 18 is
  uᵢ = v₀ − k_p(ρᵢ − ρᵢᵈ)·e_r + ϕ̇ᵢ*·ρᵢᵈ·e_t.
- Eq. 20: the measured term ϕ₁ + Σ_{j<i} Δϕⱼ telescopes to ϕᵢ, so the paper's law is
  ϕ̇ᵢ* = k_ϕ·sin(ϕᵢᵈ − ϕᵢ); the `neighbour` law replaces ϕᵢᵈ by the front neighbour's
  measured phase plus the desired spacing (see `reference_direction`).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

SpacingLaw = Literal["paper", "neighbour"]
RepulsionKind = Literal["paper", "gradient"]

ComplexArray = NDArray[np.complex128]
FloatArray = NDArray[np.float64]

# Repulsion is evaluated no closer than this to an obstacle's surface: inside it the
# potential of Eq. 23 is unbounded, and the speed limits saturate long before.
MIN_SURFACE_DISTANCE_M = 1e-3


@dataclass(frozen=True, slots=True)
class Gains:
    """Controller gains and limits (Table 1 of the paper); SI units."""

    kp: float
    kphi: float
    krep: float
    rho0_m: float
    bias_m: float
    repulsion: RepulsionKind
    v_max_m_s: float
    w_max_rad_s: float


def magnitude(value: ArrayLike) -> FloatArray:
    """|z| of a complex array or scalar; +inf (as numpy gives) where Python's abs() of a
    complex scalar would raise OverflowError."""
    if isinstance(value, complex):
        try:
            return abs(value)
        except OverflowError:
            return math.inf
    return np.abs(value)


def bias_point(position_m: ArrayLike, heading: ArrayLike, bias_m: float) -> ComplexArray:
    """Eq. 3: the point at distance d ahead of the wheel axle centre.

    `heading` is the unit vector e^{iθ} (see `unit`), not the angle.
    """
    return position_m + bias_m * heading


def unit(angle_rad: ArrayLike) -> ComplexArray:
    """The unit vector e^{iθ} of an angle (NaN + NaN·i for a non-finite one)."""
    if isinstance(angle_rad, float | int):
        if not math.isfinite(angle_rad):
            return complex(math.nan, math.nan)
        return complex(math.cos(angle_rad), math.sin(angle_rad))
    return np.exp(1j * np.asarray(angle_rad, dtype=np.float64))


def polar_at_bias(
    bias_m: ArrayLike, target_m: ArrayLike, heading: ArrayLike = 1.0
) -> tuple[FloatArray, ComplexArray]:
    """Eq. 6 and §2: distance ρᵢ = ‖p'ᵢ − p₀‖ and the radial unit vector e^{iϕᵢ}.

    A bias point exactly on the target has no phase; it takes the robot's `heading` as
    e_r, so the law drives it forward and off the target instead of leaving it stuck.
    """
    relative = bias_m - target_m
    rho_m = magnitude(relative)
    if isinstance(rho_m, float):
        return (rho_m, relative / rho_m) if rho_m else (0.0, complex(heading))
    if rho_m.all():
        return rho_m, relative / rho_m
    on_target = rho_m == 0.0
    return rho_m, np.where(on_target, heading, relative / np.where(on_target, 1.0, rho_m))


def reference_direction(
    law: SpacingLaw,
    desired: ArrayLike,
    front_radial: ArrayLike | None,
    front_spacing: ArrayLike,
    is_anchor: ArrayLike,
) -> ComplexArray:
    """The phase each robot steers toward, as a unit vector e^{iϕ_ref} (Eq. 20).

    - `paper`: ϕ_ref = ϕᵢᵈ(t), the robot's absolute desired phase (Eq. 20, telescoped).
    - `neighbour`: ϕ_ref = ϕ_{i−1} + Δϕ_{i−1}ᵈ, the front neighbour's measured phase plus
      the desired spacing; the anchor robot (robot 1) keeps ϕ₁ᵈ(t). Where the front
      neighbour's phase is unknown (non-finite), the robot falls back to its absolute
      desired phase, so a lost neighbour degrades to the paper's law instead of NaN.

    `desired` is e^{iϕᵢᵈ(t)}, `front_radial` is e^{iϕ_{i−1}}, `front_spacing` is
    e^{iΔϕ_{i−1}ᵈ}; the paper's law does not read `front_radial` (it may be None).
    """
    if law == "paper" or front_radial is None:
        return desired if isinstance(desired, complex) else np.asarray(desired)
    if isinstance(front_radial, complex) and isinstance(is_anchor, bool):
        from_front_one = front_radial * front_spacing
        use_front_one = not is_anchor and cmath.isfinite(from_front_one)
        return from_front_one if use_front_one else desired
    from_front = np.asarray(front_radial) * front_spacing
    use_front = np.logical_and(np.logical_not(is_anchor), np.isfinite(from_front))
    return np.where(use_front, from_front, desired)


def phase_rate(
    radial: ArrayLike, reference: ArrayLike, kphi: float, rotation_rad_s: float
) -> FloatArray:
    """Eq. 20: ϕ̇ᵢ* = k_ϕ·sin(ϕ_ref − ϕᵢ), plus the formation's rotation rate.

    sin(a − b) = Im(e^{ia}·e^{−ib}), which avoids computing any angle. The rotation
    rate is a feed-forward term so that a rotating formation tracks its phases with no
    steady lag (with rotation_rad_s = 0 this is the paper's law exactly).
    """
    rate = kphi * (reference * radial.conjugate()).imag
    return rate + rotation_rad_s if rotation_rad_s else rate


def circular_motion(
    target_velocity_m_s: ArrayLike,
    rho_m: ArrayLike,
    radial: ArrayLike,
    rho_desired_m: ArrayLike,
    phase_rate_rad_s: ArrayLike,
    kp: float,
) -> ComplexArray:
    """Eq. 18: uᵢ = v₀ − k_p(ρᵢ − ρᵢᵈ)·e_r + ϕ̇ᵢ*·ρᵢᵈ·e_t, with e_t = 1j·e_r.

    Written as v₀ + e_r·(k_p(ρᵢᵈ − ρᵢ) + i·ϕ̇ᵢ*·ρᵢᵈ): radial and tangential parts at once.
    """
    in_polar = kp * (rho_desired_m - rho_m) + 1j * (phase_rate_rad_s * rho_desired_m)
    return target_velocity_m_s + radial * in_polar


def repulsion_gain(
    surface_m: ArrayLike, krep: float, rho0_m: float, kind: RepulsionKind
) -> FloatArray:
    """Magnitude of one repeller's term in Eq. 24 at distance `surface_m`; 0 beyond ρ₀.

    - `paper`: k_rep·(1/ρ − 1/ρ₀)·ρ⃗/ρ², as printed, i.e. magnitude k_rep·(1/ρ − 1/ρ₀)/ρ.
    - `gradient`: the true negative gradient of Eq. 23, k_rep·(1/ρ − 1/ρ₀)·ρ⃗/ρ³,
      magnitude k_rep·(1/ρ − 1/ρ₀)/ρ².
    For an obstacle of radius r, ρ is the distance to its surface (centre distance − r).
    """
    # max() keeps a NaN first argument, as np.maximum does
    maximum = max if isinstance(surface_m, float) else np.maximum
    surface_m = maximum(surface_m, MIN_SURFACE_DISTANCE_M)
    # k_rep·(1/ρ − 1/ρ₀) = (k_rep/ρ₀)·(ρ₀ − ρ)/ρ; clipping ρ₀ − ρ at 0 is the "0 beyond ρ₀"
    gain = maximum(rho0_m - surface_m, 0.0) * (krep / rho0_m)
    gain /= surface_m * surface_m
    if kind == "gradient":
        gain /= surface_m
    return gain


def repulsion_terms(
    offset: ArrayLike, centre_distance_m: ArrayLike, radius_m: ArrayLike, gains: Gains
) -> ComplexArray:
    """Eq. 24, one term per repeller at `offset` = p'ᵢ − p_k (complex), not yet summed.

    `centre_distance_m` is |offset| (passed in because callers already have it); +inf
    marks an entry that is no repeller (padding, the robot itself).
    """
    scalar = isinstance(centre_distance_m, float)
    maximum = max if scalar else np.maximum
    if not scalar:
        centre_distance_m = np.asarray(centre_distance_m)
    gain = repulsion_gain(centre_distance_m - radius_m, gains.krep, gains.rho0_m, gains.repulsion)
    # offset / |offset| is the direction; coincident points (offset 0) get no push
    return (gain / maximum(centre_distance_m, MIN_SURFACE_DISTANCE_M)) * offset


def repulsion(
    offset: ArrayLike,
    centre_distance_m: ArrayLike,
    radius_m: ArrayLike,
    gains: Gains,
    axis: int = -1,
) -> ComplexArray:
    """Eq. 24: the repulsive velocity u_rep, summed over the repellers' `axis`."""
    return np.add.reduce(repulsion_terms(offset, centre_distance_m, radius_m, gains), axis=axis)


def unicycle_command(
    u_m_s: ArrayLike, heading: ArrayLike, bias_m: float
) -> tuple[FloatArray, FloatArray]:
    """Eq. 5: v = cos θ·uₓ + sin θ·u_y, ω = (−sin θ·uₓ + cos θ·u_y)/d.

    Both are the components of u in the robot's frame: u·e^{−iθ} = v + i·d·ω.
    """
    in_body = u_m_s * heading.conjugate()
    return in_body.real, in_body.imag / bias_m


def saturate(
    v_m_s: ArrayLike, w_rad_s: ArrayLike, v_max_m_s: float, w_max_rad_s: float
) -> tuple[FloatArray, FloatArray]:
    """§2 speed limits: clip to [−v_max, v_max] and [−ω_max, ω_max].

    Any non-finite command becomes 0 (stop): a robot never receives NaN or ±inf.
    """
    if isinstance(v_m_s, float) and isinstance(w_rad_s, float):
        v_m_s = v_m_s if math.isfinite(v_m_s) else 0.0
        w_rad_s = w_rad_s if math.isfinite(w_rad_s) else 0.0
        return (
            min(max(v_m_s, -v_max_m_s), v_max_m_s),
            min(max(w_rad_s, -w_max_rad_s), w_max_rad_s),
        )
    v_m_s = np.where(np.isfinite(v_m_s), v_m_s, 0.0)
    w_rad_s = np.where(np.isfinite(w_rad_s), w_rad_s, 0.0)
    return (
        np.minimum(np.maximum(v_m_s, -v_max_m_s), v_max_m_s),
        np.minimum(np.maximum(w_rad_s, -w_max_rad_s), w_max_rad_s),
    )


@dataclass(frozen=True, slots=True)
class Command:
    """The law's output for each robot, with the intermediate values metrics reuse."""

    v_m_s: FloatArray
    w_rad_s: FloatArray
    bias_m: ComplexArray  # p'ᵢ (Eq. 3)
    rho_m: FloatArray  # ρᵢ at the bias point
    radial: ComplexArray  # e^{iϕᵢ}
    u_m_s: ComplexArray  # u_final (Eq. 25), before Eq. 5 and the limits


def command(
    heading: ArrayLike,
    bias_m: ArrayLike,
    rho_m: ArrayLike,
    radial: ArrayLike,
    target_velocity_m_s: ArrayLike,
    rho_desired_m: ArrayLike,
    reference: ArrayLike,
    u_repulsion_m_s: ArrayLike,
    gains: Gains,
    rotation_rad_s: float,
) -> Command:
    """Eqs. 18, 20, 25, 5 and the limits: from polar errors and repulsion to (v, ω)."""
    rate = phase_rate(radial, reference, gains.kphi, rotation_rad_s)
    u_final = (
        circular_motion(target_velocity_m_s, rho_m, radial, rho_desired_m, rate, gains.kp)
        + u_repulsion_m_s  # Eq. 25
    )
    v_m_s, w_rad_s = unicycle_command(u_final, heading, gains.bias_m)
    v_m_s, w_rad_s = saturate(v_m_s, w_rad_s, gains.v_max_m_s, gains.w_max_rad_s)
    if isinstance(u_final, complex):  # one robot, in scalars
        return Command(v_m_s, w_rad_s, bias_m, rho_m, radial, u_final)
    return Command(
        v_m_s, w_rad_s, np.asarray(bias_m), np.asarray(rho_m), np.asarray(radial), u_final
    )
