"""Which robots an e-stop holds, and the check every sender of `start` makes first.

An agent latches an e-stop until `clear`, so `start` does nothing for a latched robot;
sent anyway, the fleet status would say `running` while robots stand e-stopped. Every
sender of `start` (the `ground-station start` command, the live view's service, the
monitor's key) refuses it instead, with the same words. What holds a robot is judged on
the fresher of its own newest state and the fleet status: a state from before the
operator's `clear` does not count once the status that took the clear in is newer.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from fleet.errors import FleetError
from fleet.messages import FleetStatus, RobotState

CLEAR_HINT = "clear it first (`ground-station clear`)"


def _natural(robot_id: str) -> list[object]:
    """r2 before r10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", robot_id)]


def latched_robots(
    states: Iterable[RobotState], status: FleetStatus | None, robot_id: str | None = None
) -> list[str]:
    """The robots (only `robot_id`, if given) an e-stop holds now, in natural order; the
    whole fleet's e-stop with no robot heard is `the fleet`."""
    newest = {s.robot_id: s for s in states}
    ids = {robot_id} if robot_id else set(newest) | set(status.robots if status else {})
    held = []
    for rid in ids:
        state = newest.get(rid)
        if state is not None and (status is None or state.stamp_s >= status.stamp_s):
            latched = state.mode == "estop"
        else:
            latched = status is not None and status.state_of(rid) == "estop"
        if latched:
            held.append(rid)
    fleet_stopped = robot_id is None and status is not None and status.state == "estop"
    if (
        not held
        and fleet_stopped
        and not any(
            s.stamp_s >= status.stamp_s  # type: ignore[union-attr]
            for s in newest.values()
        )
    ):
        return ["the fleet"]  # told so, and no robot heard since
    return sorted(held, key=_natural)


def refuse_start_if_latched(
    states: Iterable[RobotState], status: FleetStatus | None, robot_id: str | None = None
) -> None:
    """FleetError (nothing sent) if an e-stop holds a robot `start` is for."""
    held = latched_robots(states, status, robot_id)
    if held:
        raise FleetError(f"e-stop latched on {', '.join(held)}: {CLEAR_HINT}")
