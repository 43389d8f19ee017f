"""The agent's tick as a pure function of what it knows: no Zenoh, no serial, no clock.

`AgentCore` holds what the fleet has told the robot (mission, fleet status, commands)
and, given the latest estimate, target and neighbours at time `now_s`, decides the mode
and the wheel speeds. The control law is `fleet.formation.robot_command`, the same one
the simulator uses. Any missing or stale input means zero wheels and mode `waiting`,
with `reason` saying which; an e-stop is latched until `clear`.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

from fleet.diff_drive import DiffDriveGeometry, body_velocity, wheel_speeds
from fleet.formation import FormationSpec, robot_command
from fleet.law import Gains, bias_point, unit
from fleet.messages import (
    MAX_COORDINATE_M,
    Command,
    FleetState,
    FleetStatus,
    Mission,
    Mode,
    RobotState,
    RosterEntry,
    TargetState,
)
from fleet.mission import obstacle_arrays
from fleet.roster import NearIndex


@dataclass(frozen=True)
class MissionContext:
    """A mission as one robot uses it."""

    mission: Mission
    index: int  # ring position, 0-based
    spec: FormationSpec
    gains: Gains
    obstacle_xy_m: list[tuple[float, float]]
    obstacle_radius_m: list[float]

    def ring_for(self, alive: list[bool]) -> tuple[FormationSpec, str | None]:
        """The formation flown with these robots alive (ring order) and whom this robot
        follows in it (None: it anchors the phase). Every agent derives it alike."""
        spec = self.spec.for_alive(alive, self.mission.formation.dropout)
        terms = spec.robot_terms(self.index)
        return spec, None if terms.is_anchor else self.mission.ring[terms.front_index]

    @classmethod
    def build(cls, mission: Mission, robot_id: str) -> MissionContext | None:
        if robot_id not in mission.ring:
            return None
        index = mission.ring.index(robot_id)
        obstacle_xy_m, obstacle_radius_m = obstacle_arrays(mission)
        return cls(
            mission, index, mission.formation.spec(), mission.control.gains(),
            [(float(x), float(y)) for x, y in obstacle_xy_m], obstacle_radius_m.tolist(),
        )  # fmt: skip


@dataclass(frozen=True, slots=True)
class TickResult:
    """What one tick decided."""

    mode: Mode
    reason: str
    wheels_rad_s: tuple[float, float] | None  # None: stop the wheels
    v_m_s: float
    w_rad_s: float
    bias_m: tuple[float, float]
    phase_rad: float | None
    radius_m: float | None
    front_id: str | None
    target_age_s: float | None


# who is alive (ring order), the formation they fly, and whom this robot follows in it
_Judgement = tuple[frozenset[str], FormationSpec, str | None]


def _same_inputs(last: tuple[object, ...], now: tuple[object, ...]) -> bool:
    """The same mission context, roster mapping (the very object: the agent makes one a
    roster and never changes it) and stamp, and equal liveliness tokens."""
    return last[0] is now[0] and last[1] is now[1] and last[2] == now[2] and last[3] == now[3]


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def within_fleet(*coordinates_m: float) -> bool:
    """Finite and inside the ±MAX_COORDINATE_M every fleet message allows: an estimate
    beyond it is a diverged one, which no state could carry."""
    return all(abs(c) <= MAX_COORDINATE_M for c in coordinates_m)  # False for NaN


class AgentCore:
    """The decisions of one robot's agent."""

    def __init__(self, robot_id: str, geometry: DiffDriveGeometry) -> None:
        self.robot_id = robot_id
        self.geometry = geometry
        self.context: MissionContext | None = None
        self.mission: Mission | None = None  # the latest mission, even one without this robot
        self.told: FleetState = "idle"  # what the fleet told this robot to do
        self.estop_latched = False
        # the last judgement by a roster, and what it was made from (see `tick`)
        self._judged: tuple[tuple[object, ...], _Judgement] | None = None
        # the last roster mapping's entries by distance (see `_looked_at`)
        self._near: tuple[Mapping[str, RosterEntry], NearIndex] | None = None

    # --- what the fleet says ----------------------------------------------------------------
    def set_mission(self, mission: Mission) -> None:
        if self.mission is not None and self.mission == mission:
            return
        self.mission = mission
        self.context = MissionContext.build(mission, self.robot_id)

    def apply_status(self, status: FleetStatus) -> None:
        state = status.state_of(self.robot_id)
        if state == "estop":
            self.estop_latched = True
        elif not self.estop_latched:
            self.told = state

    def apply_command(self, command: Command) -> bool:
        """Apply a command meant for this robot; False if it is another robot's. Replays
        never get here: the agent's bus drops them (`fleet.freshness`)."""
        if command.robot_id not in (None, self.robot_id):
            return False
        if command.action == "estop":
            self.estop_latched = True
        elif command.action == "clear":
            self.estop_latched = False
            self.told = "idle"
        elif not self.estop_latched:
            self.told = "running" if command.action == "start" else "stopped"
        return True

    def _judge(
        self, ctx: MissionContext, judged: Mapping[str, RobotState | RosterEntry],
        judged_at_s: float | None, present: frozenset[str] | None,
    ) -> _Judgement:  # fmt: skip
        """The ring members alive by this news as of `judged_at_s` (None: no roster yet,
        nobody known alive), the formation they fly and whom this robot follows in it."""
        timeout_s = ctx.mission.state_timeout_s
        fresh = frozenset(
            robot_id for robot_id, news in judged.items()
            if judged_at_s is not None and abs(judged_at_s - news.stamp_s) <= timeout_s
            and (present is None or robot_id in present)
        )  # fmt: skip
        alive = [r == self.robot_id or r in fresh for r in ctx.mission.ring]
        ring_spec, front_id = ctx.ring_for(alive)
        return fresh, ring_spec, front_id

    def _looked_at(
        self, listed: Mapping[str, RosterEntry], newer: Mapping[str, RobotState],
        bias: tuple[float, float], near_m: float, repel_ids: Collection[str] | None,
        front_id: str | None,
    ) -> list[str]:  # fmt: skip
        """The robots a tick looks at for repulsion, in the order of the roster and then of
        the full-rate states: every one known; scoped, the roster's entries that may lie
        within `near_m` (by a `NearIndex` made at a roster's first tick) and the robots
        heard at full rate or followed, not a look at every entry each tick. The same
        robots pass the tick's own test either way, in the same order."""
        if repel_ids is None or not listed or not (math.isfinite(near_m) and _finite(*bias)):
            return [*listed, *(r for r in newer if r not in listed)]
        near = self._near
        if near is None or near[0] is not listed:
            near = self._near = (listed, NearIndex(listed, bias))
        index = near[1]
        looked = set(index.candidates(bias, near_m))
        looked.update(newer)
        looked.update(r for r in repel_ids if r in listed)
        if front_id is not None and front_id in listed:
            looked.add(front_id)
        outside = len(index.rank)
        extra = {r: outside + k for k, r in enumerate(r for r in newer if r not in listed)}
        return sorted(looked, key=lambda r: index.rank.get(r, extra.get(r, outside)))

    # --- one tick ----------------------------------------------------------------------------
    def tick(
        self,
        now_s: float,
        pose: tuple[float, float, float],
        link_ok: bool,
        link_state: str,
        target: TargetState | None,
        neighbours: Mapping[str, RobotState],
        max_wheel_speed_rad_s: float,
        estimate_note: str | None = None,
        present: frozenset[str] | None = None,
        motor_fault: bool = False,
        duplicate_session: str | None = None,
        also_there: Sequence[RobotState | RosterEntry] = (),
        roster: Mapping[str, RosterEntry] | None = None,
        roster_stamp_s: float | None = None,
        repel_ids: Collection[str] | None = None,
        near_m: float = math.inf,
        roster_max_age_s: float | None = None,
    ) -> TickResult:
        """`estimate_note` says why the estimate is not ready for driving yet (standing
        still to learn the gyro bias, waiting for the first pose fix), or None.
        `motor_fault`: the motor controller's latest telemetry reports a driver fault (it
        holds the wheels at zero until the fault clears): mode `fault`, whatever the
        robot was told, until then; only a latched e-stop shows first.
        `duplicate_session`: another agent (this session id) publishes as this robot now:
        mode `waiting`, wheels stopped, whatever the robot was told, until it is no longer
        heard. `also_there`: further agents' states on robot ids already in `neighbours`
        (a duplicate id: each is a robot), which repel while they are fresh.

        `roster`: the newest roster's entries by robot id (`fleet.roster`) and the
        roster's stamp, or None where the ground station publishes none and every
        robot's state is heard. `neighbours` are then the robots heard at full rate; for
        the others, and for those whose full-rate state is not fresh, the roster entry
        stands in. A roster older than `roster_max_age_s` (default `state_timeout_s`), or
        none yet, means `waiting`: who is alive is not known. `repel_ids`: the robots
        heard at full rate, which repel wherever they are; of the others only those last
        known within `near_m` are looked at (the rest are beyond the watch radius). A
        roster mapping given is never changed afterwards (the agent makes one a roster):
        a tick given the same mapping, stamp and tokens as the last goes by the last
        one's judgement of who is alive.

        A ring member is alive when its news is fresher than `state_timeout_s`: its roster
        entry when the roster was made (without a roster: its state, now) and, if
        `present` is given (the robots whose liveliness token is there), its token is
        present; the ring is re-linked over the others (`MissionContext.ring_for`).
        Every agent judges by the same roster, so all derive the same ring."""
        ctx = self.context
        ring_spec: FormationSpec | None = None
        front_id = None
        fresh: frozenset[str] = frozenset()
        # the newest known of each other robot: its full-rate state where that is newer
        # than its roster entry (`newer`), else the entry
        listed: Mapping[str, RosterEntry] = roster or {}
        newer: dict[str, RobotState] = {}
        other_agents: list[RobotState | RosterEntry] = []  # a duplicate id's other robot
        for robot_id, state in neighbours.items():
            entry = listed.get(robot_id)
            if entry is None or (
                entry.session_id == state.session_id and state.stamp_s >= entry.stamp_s
            ):
                newer[robot_id] = state
            elif entry.session_id != state.session_id:
                other_agents.append(state)
        if ctx is not None:
            if roster is None:
                fresh, ring_spec, front_id = self._judge(ctx, neighbours, now_s, present)
            else:
                # by a roster the judgement changes with the roster (and the tokens)
                # alone: made once a roster, not once a tick over all its entries
                inputs = (ctx, roster, roster_stamp_s, present)
                last = self._judged
                if last is None or not _same_inputs(last[0], inputs):
                    last = self._judged = (
                        inputs,
                        self._judge(ctx, roster, roster_stamp_s, present),
                    )
                fresh, ring_spec, front_id = last[1]
        x_m, y_m, theta_rad = pose
        bias_d = ctx.gains.bias_m if ctx else 0.0
        bias = (math.nan, math.nan)
        if within_fleet(x_m, y_m) and math.isfinite(theta_rad):
            ahead = bias_point(complex(x_m, y_m), unit(theta_rad), bias_d)  # Eq. 3
            bias = (ahead.real, ahead.imag)
        target_age_s = None if target is None else now_s - target.stamp_s
        target_xy = target_velocity = None
        if target is not None and target_age_s is not None:
            target_velocity = (target.vx_m_s, target.vy_m_s)
            target_xy = target.position_at(now_s)  # the target as it is now
        phase_rad = radius_m = None
        if target_xy is not None and _finite(*bias):
            dx, dy = bias[0] - target_xy[0], bias[1] - target_xy[1]
            phase_rad, radius_m = math.atan2(dy, dx), math.hypot(dx, dy)

        def stopped(mode: Mode, reason: str) -> TickResult:
            return TickResult(
                mode, reason, None, 0.0, 0.0, bias, phase_rad, radius_m, front_id, target_age_s
            )

        if self.estop_latched:
            return stopped("estop", "e-stop (clear to release)")
        if motor_fault:
            return stopped("fault", "the motor controller reports a motor fault")
        if duplicate_session is not None:
            return stopped(
                "waiting",
                f"duplicate robot id: another agent (session {duplicate_session}) publishes "
                f"as {self.robot_id}",
            )
        if self.told == "idle":
            return stopped("idle", "not started")
        if self.told == "stopped":
            return stopped("stopped", "stopped by the operator")
        if ctx is None:
            reason = "no mission" if self.mission is None else "not in the mission's ring"
            return stopped("waiting", reason)
        mission = ctx.mission
        if not link_ok:
            return stopped("waiting", f"motor controller link {link_state}")
        if estimate_note is not None:
            return stopped("waiting", estimate_note)
        if not _finite(x_m, y_m, theta_rad):
            return stopped("waiting", "the pose estimate is not finite")
        if not within_fleet(x_m, y_m, *bias):
            return stopped("waiting", f"the pose estimate is beyond ±{MAX_COORDINATE_M:g} m")
        if target is None or target_xy is None or target_velocity is None:
            return stopped("waiting", "no target")
        if not abs(target_age_s or 0.0) <= mission.target_timeout_s:
            return stopped("waiting", f"target stale ({target_age_s:.2f} s old)")
        if roster is not None:
            if roster_stamp_s is None:
                return stopped("waiting", "no roster yet")
            max_age_s = mission.state_timeout_s if roster_max_age_s is None else roster_max_age_s
            if not abs(now_s - roster_stamp_s) <= max_age_s:
                return stopped("waiting", f"roster stale ({now_s - roster_stamp_s:.2f} s old)")

        front_bias = None
        repellers: list[tuple[float, float]] = []
        ring = mission.ring
        looked_at = self._looked_at(listed, newer, bias, near_m, repel_ids, front_id)
        for robot_id in looked_at:
            state = newer.get(robot_id) or listed[robot_id]
            if robot_id == self.robot_id:
                continue
            if (
                repel_ids is not None and robot_id not in repel_ids and robot_id != front_id
                and state.bias_x_m is not None and state.bias_y_m is not None
                and math.hypot(state.bias_x_m - bias[0], state.bias_y_m - bias[1]) > near_m
            ):  # fmt: skip
                continue  # not heard at full rate, and last known far: too far to repel
            if robot_id not in fresh and robot_id not in ring:
                continue  # a stale stranger: unknown (no repulsion)
            # where it is now, by the command it was executing when it was heard (a
            # late state through a stalled link); a ring member that has left repels
            # from where it was last heard of (its wheels have stopped by now)
            horizon_s = mission.state_timeout_s if robot_id in fresh else 0.0
            other = state.bias_at(now_s, bias_d, horizon_s)
            if other is None:
                continue  # it does not know where it is
            repellers.append(other)
            if robot_id == front_id and robot_id in fresh:
                front_bias = other
        for state in [*also_there, *other_agents]:  # a duplicate id's other robots
            if abs(now_s - state.stamp_s) <= mission.state_timeout_s:
                other = state.bias_at(now_s, bias_d, mission.state_timeout_s)
                if other is not None:
                    repellers.append(other)
        repeller_xy = ctx.obstacle_xy_m + repellers
        repeller_r = ctx.obstacle_radius_m + [0.0] * len(repellers)
        assert ring_spec is not None  # set with ctx
        command = robot_command(
            ctx.index, pose, target_xy, target_velocity, now_s - mission.t0_s, ring_spec,
            ctx.gains, front_bias, repeller_xy, repeller_r,
        )  # fmt: skip
        v_m_s, w_rad_s = float(command.v_m_s), float(command.w_rad_s)
        if not _finite(v_m_s, w_rad_s):
            return stopped("waiting", "the control law gave no finite command")
        wheels = wheel_speeds(v_m_s, w_rad_s, self.geometry, max_wheel_speed_rad_s)
        # what the wheels will do, after the wheel-speed limit slowed the arc down
        v_m_s, w_rad_s = body_velocity(*wheels, self.geometry)
        return TickResult(
            "running", "", wheels, v_m_s, w_rad_s, bias, phase_rad, radius_m, front_id,
            target_age_s,
        )  # fmt: skip
