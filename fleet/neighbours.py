"""Which points lie within a radius of each other: a uniform-grid spatial index in numpy.

Robots repel each other only within ρ₀ (Eq. 24), so the simulator needs the pairs of
bias points closer than ρ₀, not all n² pairs. Points are hashed into square cells of
side just over ρ₀; a point's neighbours can only be in its own cell or the 8 around
it. Cost is O(N log N) for the sort plus the candidate pairs, instead of O(N²).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_CELL_OFFSETS = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)


def pairs_within(
    points: NDArray[np.complex128], radius_m: float, group: NDArray[np.int64] | None = None
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
    """All ordered pairs (i, j), i ≠ j, of the same group with |pᵢ − pⱼ| ≤ radius_m.

    `points` is flat (complex x + iy); `group` (e.g. the Monte-Carlo run of each point)
    keeps separate simulations apart. Returns (i, j, distance); every unordered pair
    appears twice, once from each side. Non-finite points have no neighbours.
    """
    points = np.asarray(points)
    count = points.shape[0]
    finite = np.isfinite(points)
    if not finite.all():
        index = np.flatnonzero(finite)
        sub_group = None if group is None else np.asarray(group)[index]
        i, j, dist = pairs_within(points[index], radius_m, sub_group)
        return index[i], index[j], dist
    if count < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, np.zeros(0)

    # cells a little wider than the radius, so that two points exactly radius_m apart
    # are never two cells apart through rounding at a cell boundary
    cell_m = radius_m * (1.0 + 1e-6)
    cell_x = np.floor(points.real / cell_m).astype(np.int64)
    cell_y = np.floor(points.imag / cell_m).astype(np.int64)
    # Shift so the smallest cell is 1: a neighbour offset of ±1 then never leaves the
    # [0, width) range, so keys of different columns or groups cannot collide.
    cell_x += 1 - cell_x.min()
    cell_y += 1 - cell_y.min()
    width = int(cell_x.max()) + 2
    height = int(cell_y.max()) + 2
    group_key = 0 if group is None else np.asarray(group, dtype=np.int64)
    key = (group_key * width + cell_x) * height + cell_y

    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    query = (key[:, None] + (_CELL_OFFSETS[:, 0] * height + _CELL_OFFSETS[:, 1])).ravel()
    start = np.searchsorted(sorted_key, query, side="left")
    found = np.searchsorted(sorted_key, query, side="right") - start

    total = int(found.sum())
    first = np.repeat(np.repeat(np.arange(count), len(_CELL_OFFSETS)), found)
    run_start = np.repeat(np.cumsum(found) - found, found)
    second = order[np.repeat(start, found) + (np.arange(total) - run_start)]

    dist = np.abs(points[first] - points[second])
    keep = (dist <= radius_m) & (first != second)
    return first[keep], second[keep], dist[keep]
