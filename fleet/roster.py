"""The roster: who is in the fleet, in brief, so an agent hears at full rate only the
robots that matter to it now. No I/O.

Every agent's full state at 50 Hz to every other agent costs each one n − 1 messages a
tick: the fleet's traffic grows with n². The ground station already hears every state;
at `roster_hz` it publishes one `FleetRoster` listing each agent's newest (bias point,
heading, command, mode, stamp). From it every agent

- judges the ring's members alive (the roster entry fresher than the state timeout and,
  in real time, the liveliness token present), so every agent derives the same ring
  from the same news;
- hears at full rate only its ring predecessor and the robots whose entry puts them
  within the *watch radius*: ρ₀ plus what two robots can close while a roster is as old
  as an agent still drives by (`roster_timeout_s`), so a robot that reaches ρ₀ (Eq. 24)
  is heard at full rate before it gets there. Until its full-rate state arrives, its
  roster entry, moved on by its command, stands in.

A received roster or state counts as one message, so an agent's messages per second do
not grow with the fleet (only the roster's size does).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Mapping

from fleet import defaults
from fleet.diff_drive import DiffDriveGeometry
from fleet.messages import FleetRoster, RobotState, RosterEntry

# A roster longer than this would not fit `MESSAGE_MAX_BYTES`: the freshest are listed.
ROSTER_ROBOTS_MAX = 200
# A full-rate subscription is dropped only beyond this many times the watch radius, so
# a robot on the radius does not make one a tick.
KEEP_FACTOR = 1.25


def roster_every_ticks(loop_hz: float, roster_hz: float) -> int:
    """In lockstep, a roster goes out every this many ticks (at ticks k ≡ 0)."""
    return max(1, round(loop_hz / roster_hz))


def build_roster(
    newest: Iterable[RobotState], now_s: float, seq: int, sim_tick: int | None = None,
    memory_s: float = defaults.ROSTER_MEMORY_S,
) -> FleetRoster:  # fmt: skip
    """The roster of these agents' newest states (one per agent: a duplicate robot id
    has two entries), leaving out those not heard for `memory_s`; in a fixed order, so a
    lockstep run's rosters are the same each time."""
    heard = [s for s in newest if abs(now_s - s.stamp_s) <= memory_s]
    heard.sort(key=lambda s: -s.stamp_s)
    listed = sorted(heard[:ROSTER_ROBOTS_MAX], key=lambda s: (s.robot_id, s.session_id))
    return FleetRoster(
        seq=seq, stamp_s=now_s, robots=[RosterEntry.of(s) for s in listed], sim_tick=sim_tick
    )


def bias_speed_max_m_s(
    geometry: DiffDriveGeometry, max_wheel_speed_rad_s: float, bias_m: float
) -> float:
    """The fastest a bias point (Eq. 3) moves: |ḃ|² = v² + d²ω², greatest at a corner of
    the wheel-speed square, both wheels forward (v = rW) or opposed (ω = 2rW/L)."""
    radius_m = geometry.wheel_radius_m * max(
        geometry.left_wheel_radius_multiplier, geometry.right_wheel_radius_multiplier
    )
    rim_m_s = radius_m * max_wheel_speed_rad_s
    return rim_m_s * max(1.0, 2.0 * bias_m / geometry.wheel_separation_m)


def roster_timeout_s(roster_hz: float, state_timeout_s: float) -> float:
    """How old a roster an agent still drives by: two periods (it may be a period old
    already, and the next is a period away) and `ROSTER_SLACK_S`, at most the state
    timeout. The watch radius covers what robots close in this time, so an agent never
    drives on news older than its radius allows for."""
    return min(state_timeout_s, 2.0 / roster_hz + defaults.ROSTER_SLACK_S)


def roster_rate_problem(roster_hz: float, state_timeout_s: float) -> str | None:
    """Why a roster this slow would not do (None: it would): an agent must get a fresh
    roster well inside the age it drives by, or it waits every period."""
    timeout_s = roster_timeout_s(roster_hz, state_timeout_s)
    if 1.0 / roster_hz > timeout_s / 2.0:
        return (
            f"a roster every {1.0 / roster_hz:g} s is too slow: agents drive by one at most "
            f"{timeout_s:g} s old (two periods and {defaults.ROSTER_SLACK_S:g} s, at most "
            f"state_timeout_s {state_timeout_s:g}), so it must come at least every "
            f"{timeout_s / 2.0:g} s"
        )
    return None


def watch_radius_m(
    rho0_m: float, bias_speed_max_m_s: float, roster_hz: float,
    state_timeout_s: float = defaults.STATE_TIMEOUT_S,
) -> float:  # fmt: skip
    """Robots closer than this are heard at full rate: ρ₀, plus what two robots of this
    top speed close head-on while a roster's news ages (`roster_timeout_s`). A fleet of
    like robots is assumed: a faster robot than this one could close more."""
    return rho0_m + 2.0 * bias_speed_max_m_s * roster_timeout_s(roster_hz, state_timeout_s)


def full_rate_ids(
    own_bias: tuple[float, float], entries: Mapping[str, RosterEntry], now_s: float,
    bias_m: float, state_timeout_s: float, radius_m: float, front_id: str | None,
    already: Iterable[str] = (), heard: Mapping[str, RobotState] | None = None,
) -> set[str]:  # fmt: skip
    """The robots to hear at full rate: the ring predecessor, and every robot whose
    entry (moved on by its command) lies within `radius_m` of this robot's bias point,
    or within KEEP_FACTOR · `radius_m` for those heard at full rate already (by their
    newer full-rate state, in `heard`, where the roster has none: a robot one roster
    left out is not dropped while it is near). A robot that does not know where it is
    (it does not drive) hears its predecessor alone."""
    wanted = {front_id} if front_id is not None else set()
    if not all(math.isfinite(c) for c in own_bias):
        return wanted
    keep = set(already)
    news: dict[str, RosterEntry | RobotState] = dict(entries)
    for robot_id, state in (heard or {}).items():
        listed = news.get(robot_id)
        if robot_id in keep and (listed is None or state.stamp_s > listed.stamp_s):
            news[robot_id] = state
    for robot_id, entry in news.items():
        other = entry.bias_at(now_s, bias_m, state_timeout_s)
        if other is None:
            continue
        limit_m = radius_m * (KEEP_FACTOR if robot_id in keep else 1.0)
        if math.hypot(other[0] - own_bias[0], other[1] - own_bias[1]) <= limit_m:
            wanted.add(robot_id)
    return wanted


class NearIndex:
    """A roster's entries by their bias points' distance from one point, `origin`: to find
    the entries that may lie within a radius of a point near it without a look at each
    of them, tick after tick. By the triangle inequality an entry farther than r + |p −
    origin| from the origin is farther than r from p, so only the nearer ones are
    candidates. `rank` is each entry's place in the roster's order."""

    # what a computed distance may be off by: a candidate too many, never one too few
    MARGIN_M = 1e-9

    def __init__(self, entries: Mapping[str, RosterEntry], origin: tuple[float, float]) -> None:
        if not all(math.isfinite(c) for c in origin):
            raise ValueError(f"the origin {origin} is not finite")
        self.origin = origin
        self.rank = {robot_id: k for k, robot_id in enumerate(entries)}
        by_distance: list[tuple[float, str]] = []
        self._unplaced: list[str] = []  # no bias point known: always a candidate
        ox, oy = origin
        for robot_id, entry in entries.items():
            if entry.bias_x_m is None or entry.bias_y_m is None:
                self._unplaced.append(robot_id)
            else:
                by_distance.append((math.hypot(entry.bias_x_m - ox, entry.bias_y_m - oy), robot_id))
        by_distance.sort()
        self._distances_m = [d for d, _ in by_distance]
        self._ids = [robot_id for _, robot_id in by_distance]

    def candidates(self, point: tuple[float, float], radius_m: float) -> list[str]:
        """The entries that may lie within `radius_m` of `point` (some may not), and those
        with no bias point; every entry if the point or the radius is not finite."""
        shift_m = math.hypot(point[0] - self.origin[0], point[1] - self.origin[1])
        reach_m = radius_m + shift_m + self.MARGIN_M
        if not math.isfinite(reach_m):
            return list(self.rank)
        count = bisect.bisect_right(self._distances_m, reach_m)
        return self._unplaced + self._ids[:count]


def newest_entries(
    roster: FleetRoster, own_id: str
) -> tuple[dict[str, RosterEntry], list[RosterEntry]]:
    """The roster by robot id (the newest entry of each, this robot's own left out) and
    the further entries of duplicate ids (each is another robot)."""
    by_id: dict[str, RosterEntry] = {}
    further: list[RosterEntry] = []
    for entry in roster.robots:
        if entry.robot_id == own_id:
            continue
        held = by_id.get(entry.robot_id)
        if held is None:
            by_id[entry.robot_id] = entry
        elif entry.stamp_s > held.stamp_s:
            by_id[entry.robot_id] = entry
            further.append(held)
        else:
            further.append(entry)
    return by_id, further
