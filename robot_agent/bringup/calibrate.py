"""`robot-agent calibrate`: UMBmark squares and turns in place, driven and recorded.

The squares are driven on the encoder odometry alone (no gyro, no EKF: the gyro would
hide the wheelbase error), stopping at each corner to turn in place, as UMBmark
prescribes; each run's encoder counts are kept for `umbmark.fit_corrections`. The gyro's
scale comes from turns in place of two whole revolutions, alternately each way (a bias
left over cancels), against the measured heading. With the corrections applied the
squares are driven again (unless told not to): UMBmark's figures after.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

from fleet.errors import FleetError
from robot_agent.bringup.operator import Operator, PoseMeasure, RelativePose, TapeMeasure
from robot_agent.bringup.session import DriveSession
from robot_agent.bringup.umbmark import (
    Corrections,
    GyroTurn,
    SquareRun,
    UmbmarkFigures,
    corrected_geometry,
    fit_corrections,
    gyro_scale,
    umbmark_figures,
)
from robot_agent.odometry import WheelGeometry


@dataclass(frozen=True)
class CalibrationPlan:
    side_m: float = 4.0
    runs: int = 5  # squares each way, and turns in place
    speed_m_s: float = 0.3
    turn_rate_rad_s: float = 1.0
    corner_pause_s: float = 0.3
    turn_revolutions: int = 2
    still_s: float = 2.0  # standing before a gyro turn: its bias
    verify: bool = True


@dataclass(frozen=True)
class Calibration:
    before: UmbmarkFigures
    corrections: Corrections
    gyro_scale: float  # measured rate / true rate of the gyro as read (its sign as mounted)
    turns: tuple[GyroTurn, ...]
    after: UmbmarkFigures | None  # the squares driven again with the corrections
    geometry: WheelGeometry  # the one the runs were made with


class Calibrator:
    def __init__(
        self, session: DriveSession, operator: Operator, measure: PoseMeasure,
        plan: CalibrationPlan, gyro_sign: float = 1.0,
    ) -> None:  # fmt: skip
        self.session = session
        self.operator = operator
        self.measure = measure
        self.plan = plan
        self.gyro_sign = gyro_sign  # -1: the IMU is mounted upside down

    def run(self) -> Calibration:
        session, plan, say = self.session, self.plan, self.operator.say
        firmware = session.open()
        geometry = WheelGeometry.of(session.drive, firmware.counts_per_rev)
        say(
            f"\nUMBmark: {plan.runs} squares of {plan.side_m:g} m clockwise and {plan.runs} "
            f"counter-clockwise, on the encoders alone, at {plan.speed_m_s:g} m/s. The robot "
            f"needs {plan.side_m + 1:g} m × {plan.side_m + 1:g} m of flat, clear floor: "
            "ahead and to the left of its start for the counter-clockwise squares, ahead "
            "and to the right for the clockwise ones."
        )
        before = self._squares(geometry, "before")
        try:
            corrections = fit_corrections(before, plan.side_m, geometry)
        except ValueError as err:  # measured ends no real robot's geometry explains
            ends = "; ".join(
                f"{'cw' if run.clockwise else 'ccw'} ({run.measured_end[0]:g} m, "
                f"{run.measured_end[1]:g} m, {math.degrees(run.measured_end[2]):g}°)"
                for run in before
            )
            raise FleetError(
                f"calibration: {err}. The squares' measured ends (forward, left, heading): "
                f"{ends}; check them and run it again. Nothing written"
            ) from None
        figures = umbmark_figures(before)
        turns = self._gyro_turns()
        try:
            scale = gyro_scale(turns)
        except ValueError as err:
            raise FleetError(f"calibration: {err}; nothing written") from None
        after = None
        if plan.verify:
            corrected = corrected_geometry(corrections, geometry)
            session.drive = corrected.drive
            session.reopen_odometry()
            say("\nthe squares again, with the corrections")
            after = umbmark_figures(self._squares(corrected, "after"))
        return Calibration(figures, corrections, scale, tuple(turns), after, geometry)

    # --- the squares ---------------------------------------------------------------------
    def _squares(self, geometry: WheelGeometry, label: str) -> list[SquareRun]:
        runs = []
        for index in range(2 * self.plan.runs):
            clockwise = index % 2 == 1  # alternately: a drift of the floor or light cancels
            runs.append(self._square(clockwise, f"{label} {index // 2 + 1}/{self.plan.runs}"))
        return runs

    def _square(self, clockwise: bool, label: str) -> SquareRun:
        session, plan, operator = self.session, self.plan, self.operator
        way = "clockwise" if clockwise else "counter-clockwise"
        operator.confirm(
            f"square {label}, {way}: is the robot at its start mark, and may it drive?"
        )
        self.measure.start()
        session.stand_still(plan.corner_pause_s)
        session.reset_pose()
        start = session.mark()
        first = session.frames[start - 1].telemetry if start else None
        turn_rad = (-1.0 if clockwise else 1.0) * math.pi / 2.0
        for _ in range(4):
            session.drive_straight(plan.side_m, plan.speed_m_s)
            session.stand_still(plan.corner_pause_s)
            session.turn(turn_rad, plan.turn_rate_rad_s)
            session.stand_still(plan.corner_pause_s)
        frames = session.since(start)
        ticks = [(t.ticks_left, t.ticks_right) for t in ([first] if first else [])]
        ticks += [(f.telemetry.ticks_left, f.telemetry.ticks_right) for f in frames]
        operator.say(f"  square {label} done: measure where it stopped")
        measured = self._plausible_end(label)
        pose = session.pose
        return SquareRun(clockwise, ticks, (pose.x_m, pose.y_m, pose.theta_rad), measured)

    def _plausible_end(self, label: str) -> RelativePose:
        """Where a square ended; while it is farther from its mark than the square's
        perimeter, which no drive along it can reach (a badly calibrated robot ends more
        than a side off), the number is a slip (centimetres typed as metres): a tape
        measure's reading is asked again, three times in all; any other measure's (pose
        fixes, the simulated tape) stops the calibration at once, as asking again would
        read the same."""
        limit_m = 4.0 * self.plan.side_m
        asks = 3 if isinstance(self.measure, TapeMeasure) else 1
        for _ in range(asks):
            forward_m, left_m, turned_rad = self.measure.end()
            off_m = math.hypot(forward_m, left_m)
            if off_m <= limit_m:
                return forward_m, left_m, turned_rad
            self.operator.say(
                f"  square {label} ended {off_m:g} m from its mark: a square of "
                f"{self.plan.side_m:g} m ends within {limit_m:g} m of it (its perimeter)"
                + (". Measure again, in metres" if asks > 1 else "")
            )
        raise FleetError(
            f"square {label}: no plausible end measured (within {limit_m:g} m of its "
            "mark): stopped, nothing written"
        )

    # --- the gyro ------------------------------------------------------------------------
    def _gyro_turns(self) -> list[GyroTurn]:
        session, plan = self.session, self.plan
        self.operator.say(
            f"\ngyro scale: {plan.runs} turns in place of {plan.turn_revolutions} revolutions "
            "each, alternately each way; mark the robot's heading before each (a line on the "
            "floor along it) and measure it against the mark after"
        )
        turns = []
        for index in range(plan.runs):
            sign = 1.0 if index % 2 == 0 else -1.0
            self.operator.confirm(f"turn {index + 1}/{plan.runs}: may the robot turn in place?")
            rest = session.stand_still(plan.still_s)
            bias_rad_s = statistics.fmean(f.telemetry.gyro_z_rad_s for f in rest)
            self.measure.start()
            session.reset_pose()
            angle_rad = sign * plan.turn_revolutions * math.tau
            session.turn(angle_rad, plan.turn_rate_rad_s)
            session.stand_still(0.5)
            gyro_rad = self.gyro_sign * (session.gyro_angle_rad - bias_rad_s * session.integrated_s)
            turns.append(GyroTurn(gyro_rad, session.turned_rad, self.measure.end_heading()))
        return turns
