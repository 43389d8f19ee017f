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
    xy = array[:, :2]
    labels = list(names) if names is not None else [f"robot {k + 1}" for k in range(len(xy))]
    problems = []
    min_gap_m = 2.0 * bias_m
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            gap_m = float(np.hypot(*(xy[i] - xy[j])))
            if gap_m < min_gap_m:
                problems.append(
                    f"{labels[i]} and {labels[j]} start {gap_m:.3g} m apart, closer than "
                    f"twice the bias distance ({min_gap_m:.3g} m)"
                )
    centres = np.column_stack((obstacles.position_m.real, obstacles.position_m.imag))
    for i in range(len(xy)):
        for k in range(obstacles.count):
            depth_m = float(obstacles.radius_m[k] - np.hypot(*(xy[i] - centres[k])))
            if depth_m > 0.0:
                problems.append(
                    f"{labels[i]} starts inside obstacle {k + 1} ({depth_m:.3g} m within "
                    f"its radius of {float(obstacles.radius_m[k]):.3g} m)"
                )
    if len(problems) > _PROBLEMS_SHOWN:
        more = len(problems) - _PROBLEMS_SHOWN
        problems = [*problems[:_PROBLEMS_SHOWN], f"and {more} more such problems"]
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
