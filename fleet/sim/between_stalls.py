"""Whether a formation settled again between its links' stalls (pure; `fleet bench links`).

A stall longer than the lease (wlan-poor's 1 s) is a dropout and a rejoin for every robot
it holds, and the robots wait through it as the fault rules say, so the formation may
leave its tolerance there. What a bad link must still allow is that it settles between
the stalls: from a stall's end to the next stall's start (or the run's end), it comes
within the settle thresholds and stays there until that interval ends. The interval
before the first stall holds the approach from the start positions; once the formation
has settled in one interval, every later interval is due to settle again.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Interval:
    """From a stall's end (or 0) to the next stall's start (or the run's end), s after t0;
    `settled_at_s`: from when the formation stayed settled to the interval's end (None:
    it was not settled at its end)."""

    from_s: float
    to_s: float
    settled_at_s: float | None


def merged(
    stalls: Iterable[Sequence[float]], until_s: float = math.inf
) -> list[tuple[float, float]]:
    """The times in [0, until_s) any of them covers, as disjoint (begin, end) in order."""
    out: list[tuple[float, float]] = []
    clipped = ((max(float(b), 0.0), min(float(e), until_s)) for b, e in stalls)
    for begin_s, end_s in sorted((b, e) for b, e in clipped if b < e):
        if out and begin_s <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], end_s))
        else:
            out.append((begin_s, end_s))
    return out


def intervals(
    t_s: NDArray[np.float64], settled: NDArray[np.bool_], stalls: Iterable[Sequence[float]],
    end_s: float,
) -> list[Interval]:  # fmt: skip
    """The intervals between `stalls` (any robot's: merged) up to `end_s`, judged on the
    steps at `t_s` (`settled[k]`: the formation within its thresholds at step k)."""
    found = []
    held = merged(stalls, end_s)
    starts = [0.0, *(e for _, e in held)]
    ends = [*(b for b, _ in held), end_s]
    for from_s, to_s in zip(starts, ends, strict=True):
        steps = np.flatnonzero((t_s >= from_s) & (t_s < to_s))
        if to_s <= from_s or steps.size == 0:
            continue
        good = settled[steps]
        settled_at_s = None
        if good[-1]:
            bad = np.flatnonzero(~good)
            at_s = t_s[steps[bad[-1] + 1]] if bad.size else t_s[steps[0]]
            settled_at_s = round(float(at_s), 6)  # 34.52, not 34.519999999999996
        found.append(Interval(from_s, to_s, settled_at_s))
    return found


@dataclass(frozen=True)
class Resettling:
    """Of the intervals after the first one the formation settled in: how many there
    were (`due`), how many it settled in again, and the longest it took from a stall's
    end (None: none due, or one not settled)."""

    due: int
    settled: int
    longest_s: float | None


def resettling(found: Sequence[Interval]) -> Resettling:
    first = next((k for k, i in enumerate(found) if i.settled_at_s is not None), None)
    due = [] if first is None else list(found[first + 1 :])
    took = [i.settled_at_s - i.from_s for i in due if i.settled_at_s is not None]
    ok = len(took) == len(due) and took
    return Resettling(len(due), len(took), round(max(took), 6) if ok else None)
