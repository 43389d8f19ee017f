"""The fleet's Zenoh key layout and its identifiers: the one place that spells a key.

Every publisher, subscriber, queryable and liveliness token in the project takes its key
or pattern from here. Ids (fleet and robot) match `[a-z0-9_-]{1,32}`; a few words are
reserved for the infrastructure and refused as robot ids.

    fleet/<fleet>/robot/<robot>/state       RobotState, each agent tick
    fleet/<fleet>/robot/<robot>/pose_fix    PoseFix (motion capture, UWB)
    fleet/<fleet>/ground/target             TargetState at the mission's target_hz
    fleet/<fleet>/ground/target_fix         PositionFix, a tracker's target positions
    fleet/<fleet>/ground/mission            Mission: published on change, and a queryable
    fleet/<fleet>/ground/mission_push       queryable: hand a new mission to the ground station
    fleet/<fleet>/ground/status             FleetStatus: published on change, and a queryable
    fleet/<fleet>/ground/roster             FleetRoster at the status's roster_hz
    fleet/<fleet>/ground/cmd                Command (start, stop, estop, clear)
    fleet/<fleet>/sim/truth/<robot>         SimTruth (simulation only)
    fleet/<fleet>/sim/clock                 SimClock, the lockstep clock's ticks
    fleet/<fleet>/alive/robot/<robot>       liveliness token of each agent
    fleet/<fleet>/alive/ground              liveliness token of the ground station
"""

from __future__ import annotations

import re

from fleet.errors import FleetError

ID_PATTERN = r"[a-z0-9_-]{1,32}"
# the fleet's own identities, and the frames of the live view's scene (a robot's frame is
# named by its id: one called `world` or `target` would be drawn as something else)
RESERVED_IDS = frozenset({"ground", "router", "monitor", "ca", "world", "target"})
_ID = re.compile(rf"^{ID_PATTERN}$")


def check_id(value: str, what: str = "robot id", allow_reserved: bool = False) -> str:
    """Return `value` if it is a valid id, else raise FleetError saying why."""
    if not isinstance(value, str) or not _ID.match(value):
        raise FleetError(
            f"{what} {value!r} must match {ID_PATTERN} (lower-case letters, digits, _ -)"
        )
    if not allow_reserved and value in RESERVED_IDS:
        raise FleetError(f"{what} {value!r} is reserved ({', '.join(sorted(RESERVED_IDS))})")
    return value


_KEY_CHUNK = re.compile(r"^[^*$?#/]+$")


def check_feed_key(key: str) -> str:
    """Return `key` if it names one key (an outside feed's, e.g. `mocap/target`), else
    raise FleetError saying why: no wildcard, no empty chunk or leading or trailing
    slash, none of the characters Zenoh reserves (`* $ ? #`)."""
    if not key or not all(_KEY_CHUNK.match(chunk) for chunk in key.split("/")):
        raise FleetError(
            f"key {key!r} must be one key: chunks separated by single slashes, "
            "without wildcards or the characters * $ ? #"
        )
    return key


class FleetKeys:
    """Keys and patterns of one fleet."""

    def __init__(self, fleet_id: str) -> None:
        self.fleet_id = check_id(fleet_id, "fleet id")
        self.root = f"fleet/{fleet_id}"

    # --- robots -----------------------------------------------------------------------------
    def robot_state(self, robot_id: str) -> str:
        return f"{self.root}/robot/{robot_id}/state"

    @property
    def robot_states(self) -> str:
        return f"{self.root}/robot/*/state"

    def pose_fix(self, robot_id: str) -> str:
        return f"{self.root}/robot/{robot_id}/pose_fix"

    @property
    def pose_fixes(self) -> str:
        return f"{self.root}/robot/*/pose_fix"

    # --- ground station ---------------------------------------------------------------------
    @property
    def target(self) -> str:
        return f"{self.root}/ground/target"

    @property
    def target_fix(self) -> str:
        return f"{self.root}/ground/target_fix"

    @property
    def mission(self) -> str:
        return f"{self.root}/ground/mission"

    @property
    def mission_push(self) -> str:
        return f"{self.root}/ground/mission_push"

    @property
    def status(self) -> str:
        return f"{self.root}/ground/status"

    @property
    def roster(self) -> str:
        return f"{self.root}/ground/roster"

    @property
    def cmd(self) -> str:
        return f"{self.root}/ground/cmd"

    # --- simulation ---------------------------------------------------------------------------
    def truth(self, robot_id: str) -> str:
        return f"{self.root}/sim/truth/{robot_id}"

    @property
    def truths(self) -> str:
        return f"{self.root}/sim/truth/*"

    @property
    def clock(self) -> str:
        return f"{self.root}/sim/clock"

    # --- liveliness -----------------------------------------------------------------------------
    def alive_robot(self, robot_id: str) -> str:
        return f"{self.root}/alive/robot/{robot_id}"

    @property
    def alive_robots(self) -> str:
        return f"{self.root}/alive/robot/*"

    @property
    def alive_ground(self) -> str:
        return f"{self.root}/alive/ground"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"

    # --- parsing -------------------------------------------------------------------------------
    def robot_of(self, key: str) -> str | None:
        """The robot id in a robot, truth or liveliness key of this fleet, else None."""
        parts = str(key).split("/")
        root = self.root.split("/")
        if parts[: len(root)] != root:
            return None
        rest = parts[len(root) :]
        if len(rest) == 3 and rest[0] == "robot":
            robot = rest[1]
        elif len(rest) == 3 and rest[:2] in (["sim", "truth"], ["alive", "robot"]):
            robot = rest[2]
        else:
            return None
        return robot if _ID.match(robot) else None

    def recorded_patterns(self) -> list[str]:
        """Every pattern a recorder subscribes to: each data key, none wider than needed."""
        return [
            self.robot_states,
            self.pose_fixes,
            self.target,
            self.target_fix,
            self.mission,
            self.status,
            self.roster,
            self.cmd,
            self.truths,
            self.clock,
        ]
