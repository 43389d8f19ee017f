"""Starts that cannot be meant: robots too close to each other, or inside an obstacle.

One rule for scenarios, missions and Monte-Carlo draws. Two robots whose axle centres
start closer than twice the bias distance can have their bias points (Eq. 1, a distance
`bias_m` ahead of each axle) anywhere up to on top of each other, where the repulsion
(Eq. 13) has no direction; a robot whose axle centre starts inside an obstacle is already
in collision (a clearance below zero from the first step).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fleet.formation import Obstacles

_PROBLEMS_SHOWN = 5  # a crowded start of hundreds of robots: the first few say enough


def start_problems(
    poses: Sequence[Sequence[float]] | np.ndarray,
    bias_m: float,
    obstacles: Obstacles,
    names: Sequence[str] | None = None,
) -> list[str]:
    """What is wrong with one start ((n, 3) poses x m, y m, θ rad), as sentences naming the
    robots (`names`, default "robot 1" … "robot n"); empty when the start is usable."""
    array = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if starts_usable(array, bias_m, obstacles):
        return []  # the common case, without a Python loop over every pair
    z = array[:, 0] + 1j * array[:, 1]
    labels = list(names) if names is not None else [f"robot {k + 1}" for k in range(len(z))]
    min_gap_m = 2.0 * bias_m
    # every problem found at once, in the order pair by pair, then robot by obstacle; only
    # the first few are written out (thousands of robots piled up: not millions of lines)
    gaps_m = np.abs(z[:, None] - z[None, :])
    close_i, close_j = np.nonzero(np.triu(gaps_m < min_gap_m, k=1))
    depth_m = obstacles.radius_m[None, :] - np.abs(z[:, None] - obstacles.position_m[None, :])
    inside_i, inside_k = np.nonzero(depth_m > 0.0)
    problems = [
        f"{labels[i]} and {labels[j]} start {gaps_m[i, j]:.3g} m apart, closer than "
        f"twice the bias distance ({min_gap_m:.3g} m)"
        for i, j in zip(close_i[:_PROBLEMS_SHOWN], close_j[:_PROBLEMS_SHOWN], strict=True)
    ]
    left = _PROBLEMS_SHOWN - len(problems)
    problems += [
        f"{labels[i]} starts inside obstacle {k + 1} ({depth_m[i, k]:.3g} m within its "
        f"radius of {float(obstacles.radius_m[k]):.3g} m)"
        for i, k in zip(inside_i[:left], inside_k[:left], strict=True)
    ]
    found = len(close_i) + len(inside_i)
    if found > len(problems):
        problems.append(f"and {found - len(problems)} more such problems")
    return problems


def starts_usable(poses: np.ndarray, bias_m: float, obstacles: Obstacles) -> np.ndarray:
    """Per run of (..., n, 3) poses: True where `start_problems` would find nothing."""
    z = poses[..., 0] + 1j * poses[..., 1]
    n = z.shape[-1]
    gaps_m = np.abs(z[..., :, None] - z[..., None, :])
    gaps_m[..., np.arange(n), np.arange(n)] = np.inf
    ok = np.all(gaps_m >= 2.0 * bias_m, axis=(-2, -1))
    if obstacles.count:
        depth_m = obstacles.radius_m - np.abs(z[..., :, None] - obstacles.position_m)
        ok &= np.all(depth_m <= 0.0, axis=(-2, -1))
    return ok
