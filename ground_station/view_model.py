"""What the live view shows, as plain data: the fleet's newest picture and the events
between two pictures.

`FleetPicture` keeps the newest message of each kind, the robots' recent trails and the
target's recent path (the view's Zenoh callbacks feed it and return); `picture()` freezes
it into a `Picture` at the fleet's time, with the monitor's rows (`fleet_rows`: who is out,
each robot's errors). `events` compares two pictures and says what changed. No I/O, no
Foxglove: `view_scene` turns a picture into messages.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Literal

from fleet import defaults
from fleet.agents_seen import AgentsSeen
from fleet.formation import FormationSpec
from fleet.messages import FleetStatus, Mission, RobotState, SimTruth, TargetState
from ground_station.monitor import Row, fleet_now_s, fleet_rows

# Per robot: its bias point's recent path, a point each time it moved this far (5 m of
# path). A trail is redrawn only when it gains a point: coarser points, fewer redraws.
TRAIL_POINTS = 100
TRAIL_MIN_STEP_M = 0.05
TARGET_PATH_POINTS = 150
# A robot that stopped reporting is shown greyed out this long, then left out of the
# scene (its entities' lifetime ends and it fades away rather than freezing in place).
OUT_SHOWN_S = 5.0
_ROBOTS_MAX = 1000  # robots remembered: a flood of made-up ids cannot grow memory

Level = Literal["info", "warning", "error"]


@dataclass(frozen=True, slots=True)
class RobotPicture:
    """One robot as the view draws it."""

    row: Row  # mode (`out` when not heard within the timeout), errors, age
    state: RobotState
    truth: SimTruth | None  # simulation only: where it really is
    trail_xy_m: tuple[tuple[float, float], ...]
    desired_radius_m: float | None  # its own circle about the target (Eq. 18); ring only


@dataclass(frozen=True, slots=True)
class Picture:
    """The fleet at one instant of its own time (UNIX time, or simulated time)."""

    now_s: float
    mission: Mission | None
    status: FleetStatus | None
    robots: tuple[RobotPicture, ...]  # ring order first
    target: TargetState | None
    target_xy_m: tuple[float, float] | None  # the target moved on to now (Eq. 2)
    target_path_xy_m: tuple[tuple[float, float], ...]
    settled: bool
    rejected: int  # malformed messages the view itself dropped


def finite(*values: float | None) -> bool:
    """Every value known and finite."""
    return all(v is not None and math.isfinite(v) for v in values)


class FleetPicture:
    """The newest of everything the view heard. Callbacks store and return (one lock)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.mission: Mission | None = None
        self.spec: FormationSpec | None = None  # the mission's formation, built once
        self.status: FleetStatus | None = None
        self.states: dict[str, RobotState] = {}
        self.agents = AgentsSeen(_ROBOTS_MAX)  # two agents on one id: a duplicate
        self.truths: dict[str, SimTruth] = {}
        # paths kept as tuples, rebuilt only when they gain a point (every 5 cm): a picture
        # 20 times a second takes them as they are instead of copying every point
        self.trails: dict[str, tuple[tuple[float, float], ...]] = {}
        self.target: TargetState | None = None
        self.target_path: tuple[tuple[float, float], ...] = ()

    # --- fed by the view's callbacks --------------------------------------------------------
    def on_mission(self, key: str, mission: Mission) -> None:
        spec = None if mission == self.mission else mission.formation.spec()
        with self._lock:
            if spec is not None:
                self.mission, self.spec = mission, spec

    def on_status(self, key: str, status: FleetStatus) -> None:
        with self._lock:
            self.status = status

    def on_state(self, key: str, state: RobotState) -> None:
        with self._lock:
            if state.robot_id not in self.states and len(self.states) >= _ROBOTS_MAX:
                return
            self.states[state.robot_id] = state
            self.agents.add(state)
            if finite(state.bias_x_m, state.bias_y_m):
                point = (float(state.bias_x_m), float(state.bias_y_m))  # type: ignore[arg-type]
                trail = self.trails.get(state.robot_id, ())
                if not trail or math.dist(trail[-1], point) >= TRAIL_MIN_STEP_M:
                    self.trails[state.robot_id] = (*trail[1 - TRAIL_POINTS :], point)

    def on_truth(self, key: str, truth: SimTruth) -> None:
        with self._lock:
            if truth.robot_id in self.truths or len(self.truths) < _ROBOTS_MAX:
                self.truths[truth.robot_id] = truth

    def on_target(self, key: str, target: TargetState) -> None:
        with self._lock:
            self.target = target
            point = (target.x_m, target.y_m)
            path = self.target_path
            if not path or math.dist(path[-1], point) >= TRAIL_MIN_STEP_M:
                self.target_path = (*path[1 - TARGET_PATH_POINTS :], point)

    def states_and_status(self) -> tuple[list[RobotState], FleetStatus | None]:
        """Every robot's newest state and the fleet status, as heard now."""
        with self._lock:
            return list(self.states.values()), self.status

    # --- read by the view's loop ------------------------------------------------------------
    def picture(self, wall_s: float, rejected: int = 0) -> Picture | None:
        """The picture now: at the newest stamp heard in a simulated fleet, else `wall_s`;
        None until a state or a target is heard (whose stamps say which clock it is)."""
        with self._lock:
            mission, spec, status, target = self.mission, self.spec, self.status, self.target
            states = dict(self.states)
            truths = dict(self.truths)
            trails = dict(self.trails)
            target_path = self.target_path
            stamps = [s.stamp_s for s in states.values()]
            if target is not None:
                stamps.append(target.stamp_s)
            if not stamps:
                return None
            now_s = fleet_now_s(max(stamps), wall_s)
            timeout_s = mission.state_timeout_s if mission else defaults.STATE_TIMEOUT_S
            duplicates = self.agents.duplicates(now_s, timeout_s)
        rows, settled = fleet_rows(states, mission, now_s, spec, duplicates)
        slot = mission.ring_slot if mission else {}
        robots = []
        for row in rows:
            k = slot.get(row.robot_id)
            silent = row.mode == "out" or k is None  # out, or a stranger
            if silent and row.age_s > OUT_SHOWN_S:
                continue
            radius_m = None
            if mission is not None and k is not None:
                radius_m = mission.formation.radii_m[k]
            trail = trails.get(row.robot_id, ())
            state, truth = states[row.robot_id], truths.get(row.robot_id)
            robots.append(RobotPicture(row, state, truth, trail, radius_m))
        target_xy = None if target is None else target.position_at(now_s)
        return Picture(
            now_s, mission, status, tuple(robots), target, target_xy, target_path, settled,
            rejected,
        )  # fmt: skip


def events(before: Picture | None, after: Picture) -> list[tuple[Level, str]]:
    """What changed from one picture to the next, for the operator's log."""
    said: list[tuple[Level, str]] = []
    old_state = before.status.state if before and before.status else None
    new_state = after.status.state if after.status else None
    if new_state is not None and new_state != old_state:
        level: Level = "error" if new_state == "estop" else "info"
        said.append((level, f"fleet: {old_state or 'unknown'} → {new_state}"))
    old_rows = {r.row.robot_id: r.row for r in before.robots} if before else {}
    for robot in after.robots:
        row, old = robot.row, old_rows.get(robot.row.robot_id)
        name = row.robot_id
        if row.agents > 1 and (old is None or old.agents <= 1):
            said.append(("error", f"{name}: duplicate robot id: {row.agents} agents publish "
                                  f"as {name}"))  # fmt: skip
        elif old is not None and old.agents > 1 and row.agents <= 1:
            said.append(("info", f"{name}: one agent again"))
        if old is None:
            said.append(("info", f"{name}: heard ({row.mode})"))
            continue
        if row.mode != old.mode:
            if row.mode == "out":
                said.append(("warning", f"{name}: dropped out ({row.reason})"))
            elif old.mode == "out":
                said.append(("info", f"{name}: rejoined ({row.mode})"))
            else:
                level = "error" if row.mode in ("estop", "fault") else "info"
                reason = f": {row.reason}" if row.reason else ""
                said.append((level, f"{name}: {old.mode} → {row.mode}{reason}"))
        if row.link != old.link:
            level = "info" if row.link == "connected" else "warning"
            said.append((level, f"{name}: motor controller link {old.link} → {row.link}"))
        if row.rejected > old.rejected:
            said.append(
                ("warning", f"{name}: dropped {row.rejected - old.rejected} malformed messages")
            )
    gone = set(old_rows) - {r.row.robot_id for r in after.robots}
    for name in sorted(gone):
        said.append(("warning", f"{name}: no longer shown (silent for {OUT_SHOWN_S:g} s)"))
    if before is not None and after.rejected > before.rejected:
        said.append(
            ("warning", f"view: dropped {after.rejected - before.rejected} malformed messages")
        )
    return said
