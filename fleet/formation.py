"""The control law applied to a formation: for all robots at once, or for one robot.

`formation_command` evaluates the law for every robot of one or many formations
(leading axes are Monte-Carlo runs); `robot_command` evaluates it for a single robot
from its own pose and its neighbours' data, which is how a robot agent calls it. Both
compose the same functions of `fleet.law`; there is no second copy of the law.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet import law
from fleet.law import ComplexArray, FloatArray, Gains, SpacingLaw
from fleet.neighbours import pairs_within

# Up to this many robots, robot–robot repulsion looks at all n(n − 1)/2 pairs; above it,
# a spatial index finds the pairs within ρ₀. For one run the two cost the same near 90
# robots here (set for that: large formations are simulated one run at a time); for a
# batch of 100 runs near 55.
DENSE_PAIRS_MAX_ROBOTS = 80
# Below this many robot–repeller entries (n·(n + m)·runs) one pass over them all costs
# less than computing each robot pair once in more numpy calls; the two cross between
# 2,500 and 10,000 entries with the shape. 5 robots and 3 obstacles switch at 103 runs,
# one run at 63 robots.
PAIR_PASS_MIN_ENTRIES = 4096
IntArray = NDArray[np.intp]

# What the ring does when robots drop out (the survivors' desired phases): see for_alive.
Dropout = Literal["hold", "redistribute"]
_RINGS_CACHED = 64


class RobotTerms(NamedTuple):
    """One robot's part of a `FormationSpec`, in scalars."""

    rho_desired_m: float
    desired_unit_at_0: complex  # e^{iϕᵢᵈ} at t = 0
    front_spacing_unit: complex
    is_anchor: bool
    front_index: int


@dataclass(frozen=True)
class FormationSpec:
    """The desired formation (ρᵈ, Δϕᵈ, ϕ₁ᵈ) of §2 in ring order, with the spacing law."""

    rho_desired_m: FloatArray
    spacing_rad: FloatArray  # Δϕᵢᵈ, robot i → i+1 (Eq. 8)
    phase1_rad: float  # ϕ₁ᵈ
    spacing_law: SpacingLaw = "paper"
    rotation_rad_s: float = 0.0
    desired_phase_rad: FloatArray = field(init=False)  # ϕᵢᵈ at t = 0
    _desired_unit: ComplexArray = field(init=False, repr=False)
    front_spacing_unit: ComplexArray = field(init=False, repr=False)  # e^{iΔϕ_{i−1}ᵈ}
    is_anchor: NDArray[np.bool_] = field(init=False, repr=False)  # robot 1 (first alive)
    front_index: NDArray[np.intp] = field(init=False, repr=False)  # i − 1, ring-wise
    # the rings of `for_alive`, by alive set and dropout policy, built on first use
    _rings: dict[tuple[tuple[bool, ...], str], FormationSpec] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    _robot_terms: dict[int, RobotTerms] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        rho = np.asarray(self.rho_desired_m, dtype=np.float64)
        spacing = np.asarray(self.spacing_rad, dtype=np.float64)
        if rho.ndim != 1 or rho.shape != spacing.shape or len(rho) == 0:
            raise ValueError(
                f"need one radius and one spacing per robot, got {rho.shape} and {spacing.shape}"
            )
        object.__setattr__(self, "rho_desired_m", rho)
        object.__setattr__(self, "spacing_rad", spacing)
        # ϕᵢᵈ = ϕ₁ᵈ + Σ_{j<i} Δϕⱼᵈ (Eq. 20 / Theorem 2)
        desired = self.phase1_rad + np.concatenate(([0.0], np.cumsum(spacing[:-1])))
        object.__setattr__(self, "desired_phase_rad", desired)
        object.__setattr__(self, "_desired_unit", law.unit(desired))
        # robot i follows robot i−1 at spacing Δϕ_{i−1}ᵈ; robot 1's entry is unused
        object.__setattr__(self, "front_spacing_unit", law.unit(np.roll(spacing, 1)))
        object.__setattr__(self, "is_anchor", np.arange(len(rho)) == 0)
        object.__setattr__(self, "front_index", (np.arange(len(rho)) - 1) % len(rho))

    @property
    def robots(self) -> int:
        """How many robots the formation has."""
        return len(self.rho_desired_m)

    def rotation_unit(self, t_s: float) -> complex:
        """e^{iωt}: how far the desired phases have turned by time t."""
        return complex(np.exp(1j * self.rotation_rad_s * t_s))

    def desired_unit(self, t_s: float) -> ComplexArray:
        """e^{iϕᵢᵈ(t)} for every robot, the desired phases advancing at the rotation rate."""
        return self._desired_unit * self.rotation_unit(t_s)

    def places_m(self, t_s: float = 0.0) -> ComplexArray:
        """Each robot's desired place about the target at time t (ρᵢᵈ·e^{iϕᵢᵈ(t)}, m)."""
        return self.rho_desired_m * self.desired_unit(t_s)

    def robot_terms(self, index: int) -> RobotTerms:
        """Robot `index`'s entries as Python scalars (what `robot_command` reads)."""
        terms = self._robot_terms.get(index)
        if terms is None:
            terms = self._robot_terms[index] = RobotTerms(
                float(self.rho_desired_m[index]), complex(self._desired_unit[index]),
                complex(self.front_spacing_unit[index]), bool(self.is_anchor[index]),
                int(self.front_index[index]),
            )  # fmt: skip
        return terms

    def for_alive(self, alive: ArrayLike, dropout: Dropout) -> FormationSpec:
        """The formation the robots still alive fly, the ring re-linked over the gaps.

        `alive` has one flag per robot in ring order. Each alive robot follows its nearest
        alive predecessor, and the first alive robot in ring order anchors the phase:
        - `hold`: every survivor keeps its own ϕᵢᵈ, so under the `neighbour` law it follows
          its predecessor j at ϕᵢᵈ − ϕⱼᵈ, the sum of the spacings in between (the same
          absolute slots);
        - `redistribute`: the k-th alive robot (k = 0 … m−1) takes ϕ_aᵈ + 2πk/m, where a is
          the first alive robot and ϕ_aᵈ its own desired phase.
        Radii are kept. The entries of robots not alive are left as they were (unused).
        Each ring is built once (the newest `_RINGS_CACHED` alive sets are kept).
        """
        # an agent asks every tick: the cache is looked up before numpy is touched
        key = (tuple(bool(flag) for flag in alive), dropout)
        ring = self._rings.get(key)
        if ring is not None:
            return ring
        flags = np.asarray(alive, dtype=bool)
        if flags.shape != (self.robots,):
            raise ValueError(f"need one alive flag per robot ({self.robots}), got {flags.shape}")
        if flags.all() or not flags.any():
            ring = self
        elif dropout not in ("hold", "redistribute"):
            raise ValueError(f"dropout must be 'hold' or 'redistribute', got {dropout!r}")
        else:
            ring = self._relinked(flags, dropout)
        if len(self._rings) >= _RINGS_CACHED:
            self._rings.clear()  # alive sets come and go rarely; a flood cannot grow it
        self._rings[key] = ring
        return ring

    def _relinked(self, flags: NDArray[np.bool_], dropout: Dropout) -> FormationSpec:
        members = np.flatnonzero(flags)
        fronts = np.roll(members, 1)
        desired = self.desired_phase_rad.copy()
        if dropout == "redistribute":
            share_rad = 2.0 * np.pi / len(members)
            desired[members] = desired[members[0]] + share_rad * np.arange(len(members))
        front_index = self.front_index.copy()
        front_index[members] = fronts
        front_spacing_unit = self.front_spacing_unit.copy()
        front_spacing_unit[members] = law.unit(desired[members] - desired[fronts])
        ring = replace(self)
        object.__setattr__(ring, "desired_phase_rad", desired)
        object.__setattr__(ring, "_desired_unit", law.unit(desired))
        object.__setattr__(ring, "front_spacing_unit", front_spacing_unit)
        object.__setattr__(ring, "is_anchor", np.arange(self.robots) == members[0])
        object.__setattr__(ring, "front_index", front_index)
        return ring


@dataclass(frozen=True)
class Obstacles:
    """Static obstacles: centres (complex x + iy) and radii, m."""

    position_m: ComplexArray
    radius_m: FloatArray
    # the dense passes' constants for each (robots, run axes), built on first use
    _one_pass_layouts: dict[tuple[int, int], _OnePassLayout] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    _pair_layouts: dict[tuple[int, int], _PairLayout] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @classmethod
    def none(cls) -> Obstacles:
        return cls(np.zeros(0, dtype=np.complex128), np.zeros(0))

    @property
    def count(self) -> int:
        return len(self.position_m)


@dataclass(frozen=True, slots=True)
class Proximity:
    """Per robot: bias-point clearance to the nearest obstacle surface and distance to the
    nearest other robot's bias point, m (+inf where there is none, or none within ρ₀ when
    the spatial index is in use)."""

    obstacle_clearance_m: FloatArray
    robot_separation_m: FloatArray


def repulsion_and_proximity(
    bias_m: ComplexArray, obstacles: Obstacles, gains: Gains
) -> tuple[ComplexArray, Proximity]:
    """Eq. 24 over static obstacles and the other robots' bias points (the paper counts
    neighbouring robots among the obstacles), for robots of any leading shape.

    Formations of up to `DENSE_PAIRS_MAX_ROBOTS` look at every robot and obstacle (small
    arrays in one pass, large ones each robot pair once); larger ones find robot pairs
    within ρ₀ with a spatial index. A robot whose bias point is not finite (a
    corrupted pose) repels no one; its own command comes out non-finite and is stopped
    by `law.saturate`.
    """
    robots = bias_m.shape[-1]
    if robots <= DENSE_PAIRS_MAX_ROBOTS:
        if robots * (robots + obstacles.count) * (bias_m.size // robots) < PAIR_PASS_MIN_ENTRIES:
            return _one_pass_repulsion(bias_m, obstacles, gains)
        return _pair_repulsion(bias_m, obstacles, gains)

    u_rep = np.zeros_like(bias_m)
    clearance_m = np.full(bias_m.shape, np.inf)
    if obstacles.count:
        offset = bias_m[..., None] - obstacles.position_m
        distance_m = np.abs(offset)
        u_rep += law.repulsion(offset, distance_m, obstacles.radius_m, gains)
        clearance_m = np.minimum.reduce(distance_m - obstacles.radius_m, axis=-1)
    flat = bias_m.ravel()
    group = np.repeat(np.arange(flat.size // robots), robots) if bias_m.ndim > 1 else None
    i, j, distance_m = pairs_within(flat, gains.rho0_m, group)
    terms = law.repulsion_terms(flat[i] - flat[j], distance_m, 0.0, gains)
    u_rep += (
        np.bincount(i, terms.real, flat.size) + 1j * np.bincount(i, terms.imag, flat.size)
    ).reshape(bias_m.shape)
    separation_m = np.full(flat.size, np.inf)
    np.minimum.at(separation_m, i, distance_m)
    return u_rep, Proximity(clearance_m, separation_m.reshape(bias_m.shape))


Layout = TypeVar("Layout")


def _layout(
    cache: dict[tuple[int, int], Layout], build: Callable[[int, Obstacles, int], Layout],
    bias_m: ComplexArray, obstacles: Obstacles,
) -> Layout:  # fmt: skip
    """A dense pass's constants for these robots and run axes, built on first use."""
    key = (bias_m.shape[-1], bias_m.ndim - 1)
    layout = cache.get(key)
    if layout is None:
        layout = cache[key] = build(key[0], obstacles, key[1])
    return layout


def _one_pass_repulsion(
    bias_m: ComplexArray, obstacles: Obstacles, gains: Gains
) -> tuple[ComplexArray, Proximity]:
    """Every robot against every robot and obstacle, one (n, n + m, runs…) pass: twice the
    arithmetic of `_pair_repulsion` in the fewest numpy calls, for small arrays (a
    5-robot step costs its calls, not its arithmetic)."""
    robots = bias_m.shape[-1]
    by_robot = bias_m.T  # (n, runs…)
    layout = _layout(obstacles._one_pass_layouts, _one_pass_layout, bias_m, obstacles)
    repellers = by_robot
    if obstacles.count:
        placed = layout.obstacle_position_m
        if bias_m.ndim > 1:
            placed = np.broadcast_to(placed, (obstacles.count, *by_robot.shape[1:]))
        repellers = np.concatenate((by_robot, placed), axis=0)
    offset = by_robot[:, None] - repellers[None, :]  # (n, n + m, runs…)
    distance_m = np.abs(offset) + layout.self_mask
    if not np.isfinite(bias_m).all():  # a corrupted robot repels no one
        _disarm(offset, distance_m)
    u_rep = law.repulsion(offset, distance_m, layout.radius_m, gains, axis=1)
    separation_m = np.minimum.reduce(distance_m[:, :robots], axis=1)
    if obstacles.count:
        surface_m = distance_m[:, robots:] - layout.obstacle_radius_m
        clearance_m = np.minimum.reduce(surface_m, axis=1)
    else:
        clearance_m = np.full(by_robot.shape, np.inf)
    return u_rep.T, Proximity(clearance_m.T, separation_m.T)


@dataclass(frozen=True)
class _OnePassLayout:
    """Constants of the one-pass repulsion, shaped (n, n + m, 1…) to broadcast over runs."""

    self_mask: FloatArray  # +inf where a robot meets itself: it is not its own repeller
    radius_m: FloatArray  # each column's repeller radius (0 for robots)
    obstacle_position_m: ComplexArray
    obstacle_radius_m: FloatArray


def _one_pass_layout(robots: int, obstacles: Obstacles, run_axes: int) -> _OnePassLayout:
    runs = (1,) * run_axes
    mask = np.zeros((robots, robots + obstacles.count))
    mask[:, :robots][np.eye(robots, dtype=bool)] = np.inf
    return _OnePassLayout(
        mask.reshape(*mask.shape, *runs),
        np.concatenate((np.zeros(robots), obstacles.radius_m)).reshape(-1, *runs),
        obstacles.position_m.reshape(-1, *runs),
        obstacles.radius_m.reshape(-1, *runs),
    )


def _pair_repulsion(
    bias_m: ComplexArray, obstacles: Obstacles, gains: Gains
) -> tuple[ComplexArray, Proximity]:
    """Every robot pair once and every robot–obstacle pair: half the arithmetic of
    `_one_pass_repulsion` in more numpy calls, for large arrays (a batch, a big run).

    The two terms of Eq. 24 between robots i and j are opposite (the same distance, the
    offset of the other sign, a robot's radius 0), so each pair i < j is computed once
    and given to both, signed. The arrays are laid out robots-first, (pairs, runs…) and
    (n, m, runs…) — `.T` of the usual (runs…, n) — so that sums and minima over the
    repellers run across contiguous rows of runs: several times faster for a
    Monte-Carlo batch than reducing a short last axis, and no different for one run.
    """
    by_robot = bias_m.T  # (n, runs…)
    layout = _layout(obstacles._pair_layouts, _pair_layout, bias_m, obstacles)
    corrupted = not np.isfinite(bias_m).all()
    offset = by_robot[layout.first] - by_robot[layout.second]  # (pairs, runs…)
    distance_m = np.abs(offset)
    if corrupted:  # a corrupted robot repels no one
        _disarm(offset, distance_m)
    terms = law.repulsion_terms(offset, distance_m, 0.0, gains)
    # robot i's pairs (n, n − 1, runs…), each term as seen from i, summed in j order
    u_rep = np.add.reduce(terms[layout.pairs_of] * layout.sign, axis=1)
    separation_m = np.minimum.reduce(distance_m[layout.pairs_of], axis=1, initial=np.inf)
    if obstacles.count:
        offset = by_robot[:, None] - layout.obstacle_position_m  # (n, m, runs…)
        distance_m = np.abs(offset)
        if corrupted:
            _disarm(offset, distance_m)
        u_rep += law.repulsion(offset, distance_m, layout.obstacle_radius_m, gains, axis=1)
        clearance_m = np.minimum.reduce(distance_m - layout.obstacle_radius_m, axis=1)
    else:
        clearance_m = np.full(by_robot.shape, np.inf)
    return u_rep.T, Proximity(clearance_m.T, separation_m.T)


def _disarm(offset: ComplexArray, distance_m: FloatArray) -> None:
    """Entries with a non-finite end: no push (offset 0) and never the nearest (+inf)."""
    broken = ~np.isfinite(offset)
    offset[broken], distance_m[broken] = 0.0, np.inf


@dataclass(frozen=True)
class _PairLayout:
    """Index arrays and constants of the pair repulsion, shaped to broadcast over runs."""

    first: IntArray  # each robot pair (i, j), i < j
    second: IntArray
    pairs_of: IntArray  # (n, n − 1): robot i's pairs, in the order of the other robot
    sign: FloatArray  # (n, n − 1, 1…): +1 where i is the pair's first, −1 where second
    obstacle_position_m: ComplexArray  # (m, 1…)
    obstacle_radius_m: FloatArray


def _pair_layout(robots: int, obstacles: Obstacles, run_axes: int) -> _PairLayout:
    runs = (1,) * run_axes
    first, second = np.triu_indices(robots, 1)
    pair_index = np.zeros((robots, robots), dtype=np.intp)
    pair_index[first, second] = pair_index[second, first] = np.arange(len(first))
    others = ~np.eye(robots, dtype=bool)
    pairs_of = pair_index[others].reshape(robots, robots - 1)
    is_first = (np.arange(robots)[:, None] < np.arange(robots)[None, :])[others]
    sign = np.where(is_first, 1.0, -1.0).reshape(robots, robots - 1, *runs)
    return _PairLayout(
        first, second, pairs_of, sign,
        obstacles.position_m.reshape(-1, *runs), obstacles.radius_m.reshape(-1, *runs),
    )  # fmt: skip


def formation_command(
    position_m: ComplexArray,
    heading_rad: FloatArray,
    target_m: complex | ComplexArray,
    target_velocity_m_s: complex | ComplexArray,
    t_s: float,
    spec: FormationSpec,
    gains: Gains,
    obstacles: Obstacles,
) -> tuple[law.Command, Proximity]:
    """The law for every robot: arrays (..., n) of positions (complex) and headings.

    The target arguments broadcast against the robot axis (a scalar for one target).
    """
    heading = np.exp(1j * heading_rad)
    bias_m = law.bias_point(position_m, heading, gains.bias_m)
    rho_m, radial = law.polar_at_bias(bias_m, target_m, heading)
    reference = law.reference_direction(
        spec.spacing_law,
        spec.desired_unit(t_s),
        radial[..., spec.front_index] if spec.spacing_law == "neighbour" else None,
        spec.front_spacing_unit,
        spec.is_anchor,
    )
    u_rep, proximity = repulsion_and_proximity(bias_m, obstacles, gains)
    result = law.command(
        heading, bias_m, rho_m, radial, target_velocity_m_s, spec.rho_desired_m,
        reference, u_rep, gains, spec.rotation_rad_s,
    )  # fmt: skip
    return result, proximity


def robot_command(
    index: int,
    pose: Sequence[float],
    target_position_m: Sequence[float],
    target_velocity_m_s: Sequence[float],
    t_s: float,
    spec: FormationSpec,
    gains: Gains,
    front_bias_m: Sequence[float] | None = None,
    repellers_m: ArrayLike = (),
    repeller_radii_m: ArrayLike | None = None,
) -> law.Command:
    """The law for robot `index` (0-based ring position) alone, from what it can know.

    - `pose`: its own (x m, y m, θ rad);
    - `front_bias_m`: the bias point (x, y) of its front neighbour (`spec.front_index`:
      robot index−1, or with robots gone the nearest alive predecessor, `for_alive`),
      used by the `neighbour` spacing law; None or non-finite if unknown;
    - `repellers_m`: (k, 2) positions of everything that repels it (static obstacles
      and the other robots' bias points), with `repeller_radii_m` (default 0). Entries
      that are not finite are ignored.
    Returns scalars in a `law.Command`.
    """
    if not 0 <= index < spec.robots:
        raise ValueError(f"robot index {index} is outside the formation's 0..{spec.robots - 1}")
    # In Python scalars throughout (the law's functions take them as they take arrays):
    # for one robot, numpy's per-call overhead would be most of the cost. Corrupted inputs
    # (NaN, ±inf) are expected here and end in a stop command.
    terms = spec.robot_terms(index)
    x_m, y_m, theta_rad = (float(value) for value in pose)
    heading = law.unit(theta_rad)
    bias_m = law.bias_point(complex(x_m, y_m), heading, gains.bias_m)
    target_m = complex(float(target_position_m[0]), float(target_position_m[1]))
    rho_m, radial = law.polar_at_bias(bias_m, target_m, heading)
    front_radial = complex(math.nan, math.nan)
    if front_bias_m is not None:
        front_m = complex(float(front_bias_m[0]), float(front_bias_m[1]))
        if cmath.isfinite(front_m):
            _, front_radial = law.polar_at_bias(front_m, target_m)
    reference = law.reference_direction(
        spec.spacing_law,
        terms.desired_unit_at_0 * spec.rotation_unit(t_s),
        front_radial,
        terms.front_spacing_unit,
        terms.is_anchor,
    )
    repellers = [(float(px), float(py)) for px, py in repellers_m]
    radii_m = (
        [0.0] * len(repellers)
        if repeller_radii_m is None
        else [float(r) for r in np.asarray(repeller_radii_m).reshape(-1)]
    )
    if len(radii_m) != len(repellers):
        raise ValueError(f"{len(repellers)} repellers but {len(radii_m)} radii")
    u_rep = 0j
    reach_m = gains.rho0_m  # Eq. 24 is 0 beyond ρ₀ from the surface: those terms add nothing
    if cmath.isfinite(bias_m):
        for (px, py), radius_m in zip(repellers, radii_m, strict=True):
            if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(radius_m)):
                continue  # unknown: no push
            offset = bias_m - complex(px, py)
            distance_m = law.magnitude(offset)
            if distance_m - radius_m < reach_m:
                u_rep += law.repulsion_terms(offset, distance_m, radius_m, gains)
    else:
        u_rep = complex(math.nan, math.nan)
    velocity_m_s = complex(float(target_velocity_m_s[0]), float(target_velocity_m_s[1]))
    return law.command(
        heading, bias_m, rho_m, radial, velocity_m_s, terms.rho_desired_m,
        reference, u_rep, gains, spec.rotation_rad_s,
    )  # fmt: skip
