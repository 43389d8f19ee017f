"""UMBmark (Borenstein and Feng, 1996): the odometry calibration's arithmetic, and the gyro's.

The robot drives a square of side L under encoder-odometry control, n times clockwise and
n times counter-clockwise: it believes it drove a perfect square and came back. After each
run its true end pose is measured (tape measure, motion capture) in the start frame: x
forward along the start heading, y to the left, θ counter-clockwise. A run's error is the
measured end − the odometry's end (the controller stops only approximately at the start).

Two systematic errors bend the square. The wheelbase: when the odometry says a corner
turned 90°, the robot turned 90° − α, with Eb = b_true/b = (π/2)/(π/2 − α). Unequal
wheels: on a leg the odometry calls straight the robot curves by β (left, β > 0, when the
right wheel is the larger), on a circle of radius R = (L/2)/sin(β/2), and
Ed = D_R/D_L = (R + b/2)/(R − b/2). The counter-clockwise run turns left at every corner,
the clockwise one right; to first order the end-position errors are

    CCW: (x, y) = 2L(β − α)·(1, −1)        CW: (x, y) = −2L(α + β)·(1, 1)

so the centres of gravity of the two clusters give β − α = (x_ccw − y_ccw)/(4L) and
α + β = −(x_cw + y_cw)/(4L) (`closed_form`). Borenstein's corrections: the separation
b' = Eb·b, the wheels' radius multipliers times c_L = 2/(Ed + 1) and c_R = 2/(1/Ed + 1),
which keep the mean wheel diameter.

At the errors of a real robot (β is 20° a leg for wheels 1.5 % apart on a 4 m square with
a 16 cm track) the first-order formulas are biased. `fit_corrections` refines them: each
run's encoder counts, replayed with a candidate geometry (dead reckoning in arc steps, as
`robot_agent.odometry` integrates them), say where that geometry puts the run's end; the
(Ed, Eb) under which the mean replayed ends of the clockwise and of the counter-clockwise
runs are the measured centres (four equations, two unknowns) are found by Gauss–Newton,
starting from the closed form.

A square does not see the mean wheel radius: a radius too small by a factor s shortens
every leg and every turn alike, and what the turns measure is the separation relative to
the radius. Eb is therefore (b_true/b)/(r_true/r); setting the separation to Eb·b makes
the turns right, and the distances stay off by s (calibrate them on a measured straight).

The gyro's scale (`gyro_scale`, measured rate / true rate, as the robot config stores it)
comes from turns in place against an absolute heading, never against the encoders, whose
angle is confounded with the wheelbase: they only say how many whole turns were made.

Pure arithmetic: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from robot_agent.odometry import WheelGeometry, wrap_delta_i32

Pose = tuple[float, float, float]  # x m, y m, θ rad, in the run's start frame

QUARTER_TURN_RAD = math.pi / 2.0
# Replaying a run's counts with the geometry it was made with must give its odometry's
# end: farther off than this, the counts or the geometry are not the run's.
ODOMETRY_MISMATCH_M = 0.01
FIT_MAX_ITERATIONS = 30
FIT_STEP_TOLERANCE = 1e-12  # in Ed and Eb: far below what any measurement resolves
_JACOBIAN_STEP = 1e-6  # central differences in Ed and Eb
# The encoders must agree with the measured heading within a quarter turn for the whole
# turns they count to be trusted; farther off, a turn might be miscounted.
WHOLE_TURN_MARGIN_RAD = math.pi / 2.0
# Turns adding up to less than this cannot tell a scale error from the measurement noise.
MIN_TOTAL_TURN_RAD = math.pi / 2.0
# The corrections are good to about 1e-4; six significant digits keep a hundred times more.
CONFIG_SIGNIFICANT_DIGITS = 6


def _check_pose(pose: Sequence[float], what: str) -> None:
    if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
        raise ValueError(f"{what} must be three finite numbers (x m, y m, θ rad), got {pose}")


@dataclass(frozen=True)
class SquareRun:
    """One run around the square, its counts as the MCU reported them."""

    clockwise: bool
    # cumulative (left, right) encoder counts from the run's start (the first entry is the
    # start), as reported: 32-bit counters that may wrap
    ticks: Sequence[tuple[int, int]]
    odometry_end: Pose  # where the odometry (the geometry the run was made with) ended
    measured_end: Pose  # where the robot truly ended, as measured

    def __post_init__(self) -> None:
        if len(self.ticks) == 0:
            raise ValueError("a square run needs its encoder counts: ticks is empty")
        _check_pose(self.odometry_end, "odometry_end")
        _check_pose(self.measured_end, "measured_end")


@dataclass(frozen=True)
class UmbmarkFigures:
    """Borenstein's figures of one set of runs: the centres of gravity of the clockwise and
    the counter-clockwise end errors, their distances from the origin, and the larger one,
    UMBmark's measure of systematic odometry error."""

    cw_centre_m: tuple[float, float]
    ccw_centre_m: tuple[float, float]
    r_cw_m: float
    r_ccw_m: float
    e_max_syst_m: float


@dataclass(frozen=True)
class Corrections:
    """What the runs say of the robot, relative to the geometry they were made with, and
    the new robot-config values (`[wheels]`) that correct it."""

    alpha_rad: float  # orientation error of a 90° turn (the robot turns 90° − α)
    beta_rad: float  # heading change of a straight leg (to the left when positive)
    ed: float  # D_R/D_L (each relative to what the geometry believed)
    eb: float  # b_true/b (relative to the mean wheel radius: see the module's docstring)
    left_wheel_radius_multiplier: float
    right_wheel_radius_multiplier: float
    wheel_separation_m: float

    def config_updates(self) -> dict[str, dict[str, object]]:
        """The corrections as `config_edit.update_robot_config` takes them, rounded to
        `CONFIG_SIGNIFICANT_DIGITS` (what the calibration resolves, without float noise)."""

        rounded = for_config
        return {
            "wheels": {
                "wheel_separation_m": rounded(self.wheel_separation_m),
                "left_wheel_radius_multiplier": rounded(self.left_wheel_radius_multiplier),
                "right_wheel_radius_multiplier": rounded(self.right_wheel_radius_multiplier),
            }
        }


def for_config(value: float) -> float:
    """`value` rounded to `CONFIG_SIGNIFICANT_DIGITS`, as a calibration writes it."""
    return float(f"{value:.{CONFIG_SIGNIFICANT_DIGITS}g}")


def corrected_geometry(corrections: Corrections, geometry: WheelGeometry) -> WheelGeometry:
    """`geometry` with the corrections applied: the wheels the robot has."""
    return WheelGeometry(
        geometry.wheel_radius_m, corrections.wheel_separation_m, geometry.counts_per_rev,
        corrections.left_wheel_radius_multiplier, corrections.right_wheel_radius_multiplier,
    )  # fmt: skip


def _wheel_turns_rad(ticks: Sequence[tuple[int, int]], counts_per_rev: int) -> NDArray[np.float64]:
    """Each interval's (left, right) wheel rotation in radians, counter wraps undone."""
    if len(ticks) == 0:
        raise ValueError("no encoder counts to replay: ticks is empty")
    deltas = [
        (wrap_delta_i32(left, old_left), wrap_delta_i32(right, old_right))
        for (old_left, old_right), (left, right) in pairwise(ticks)
    ]
    return np.array(deltas, dtype=np.float64).reshape(-1, 2) * (math.tau / counts_per_rev)


def _replay_turns(
    turns_rad: NDArray[np.float64], left_radius_m: float, right_radius_m: float,
    separation_m: float,
) -> Pose:  # fmt: skip
    """Dead reckoning from the start pose over the wheel rotations, one exact arc per
    interval (`fleet.kinematics.arc_step`'s chord, for all intervals at once)."""
    if len(turns_rad) == 0:
        return 0.0, 0.0, 0.0
    left_m = turns_rad[:, 0] * left_radius_m
    right_m = turns_rad[:, 1] * right_radius_m
    distance_m = 0.5 * (left_m + right_m)
    turn_rad = (right_m - left_m) / separation_m
    heading_after_rad = np.cumsum(turn_rad)
    mid_heading_rad = heading_after_rad - 0.5 * turn_rad
    chord_m = distance_m * np.sinc(turn_rad / math.tau)  # np.sinc(x) = sin(πx)/(πx)
    return (
        float(np.sum(chord_m * np.cos(mid_heading_rad))),
        float(np.sum(chord_m * np.sin(mid_heading_rad))),
        math.remainder(float(heading_after_rad[-1]), math.tau),
    )


def replay(ticks: Sequence[tuple[int, int]], geometry: WheelGeometry) -> Pose:
    """Where `geometry` says a run that reported these counts ended, in its start frame
    (heading wrapped to [−π, π]): the arithmetic of `TickOdometry` and `DeadReckoning`."""
    drive = geometry.drive
    return _replay_turns(
        _wheel_turns_rad(ticks, geometry.counts_per_rev), drive.left_radius_m,
        drive.right_radius_m, drive.wheel_separation_m,
    )  # fmt: skip


def _split(runs: Sequence[SquareRun]) -> tuple[list[SquareRun], list[SquareRun]]:
    """The clockwise and the counter-clockwise runs; ValueError unless there are both."""
    cw = [run for run in runs if run.clockwise]
    ccw = [run for run in runs if not run.clockwise]
    if not cw or not ccw:
        missing = "clockwise" if not cw else "counter-clockwise"
        raise ValueError(
            f"UMBmark needs runs in both directions: no {missing} run among the {len(runs)}"
        )
    return cw, ccw


def _check_side(side_m: float) -> None:
    if not (math.isfinite(side_m) and side_m > 0.0):
        raise ValueError(f"the square's side must be a positive length in metres, got {side_m}")


def _centre(points: Sequence[tuple[float, float]]) -> tuple[float, float]:
    x, y = np.mean(np.asarray(points, dtype=np.float64), axis=0)
    return float(x), float(y)


def umbmark_figures(
    runs: Sequence[SquareRun], geometry: WheelGeometry | None = None
) -> UmbmarkFigures:
    """UMBmark's figures of the runs' end errors (measured − odometry). With `geometry`, the
    odometry's ends are the runs' counts replayed with it: the figures the same runs would
    have given had the robot believed that geometry."""
    cw, ccw = _split(runs)

    def errors(group: list[SquareRun]) -> list[tuple[float, float]]:
        ends = [
            run.odometry_end if geometry is None else replay(run.ticks, geometry) for run in group
        ]
        return [
            (run.measured_end[0] - end[0], run.measured_end[1] - end[1])
            for run, end in zip(group, ends, strict=True)
        ]

    cw_centre = _centre(errors(cw))
    ccw_centre = _centre(errors(ccw))
    r_cw, r_ccw = math.hypot(*cw_centre), math.hypot(*ccw_centre)
    return UmbmarkFigures(cw_centre, ccw_centre, r_cw, r_ccw, max(r_cw, r_ccw))


def _corrections(ed: float, eb: float, side_m: float, geometry: WheelGeometry) -> Corrections:
    """The corrections for a robot whose wheels are Ed and whose separation Eb off
    `geometry`, with α and β as a square of side `side_m` shows them."""
    if not (math.isfinite(ed) and ed > 0.0 and math.isfinite(eb) and eb > 0.0):
        raise ValueError(f"the runs give no plausible geometry (Ed {ed}, Eb {eb})")
    separation_m = eb * geometry.wheel_separation_m
    sin_half_beta = side_m * (ed - 1.0) / (separation_m * (ed + 1.0))
    if abs(sin_half_beta) >= 1.0:
        raise ValueError(f"the runs give no plausible geometry: Ed {ed} turns a leg a half turn")
    return Corrections(
        alpha_rad=QUARTER_TURN_RAD * (1.0 - 1.0 / eb),
        beta_rad=2.0 * math.asin(sin_half_beta),
        ed=ed,
        eb=eb,
        left_wheel_radius_multiplier=geometry.left_wheel_radius_multiplier * 2.0 / (ed + 1.0),
        right_wheel_radius_multiplier=(
            geometry.right_wheel_radius_multiplier * 2.0 / (1.0 / ed + 1.0)
        ),
        wheel_separation_m=separation_m,
    )


def closed_form(figures: UmbmarkFigures, side_m: float, geometry: WheelGeometry) -> Corrections:
    """Borenstein's first-order corrections from the clusters' centres of gravity."""
    _check_side(side_m)
    x_cw, y_cw = figures.cw_centre_m
    x_ccw, y_ccw = figures.ccw_centre_m
    beta_minus_alpha = (x_ccw - y_ccw) / (4.0 * side_m)
    alpha_plus_beta = -(x_cw + y_cw) / (4.0 * side_m)
    alpha = 0.5 * (alpha_plus_beta - beta_minus_alpha)
    beta = 0.5 * (alpha_plus_beta + beta_minus_alpha)
    if alpha >= QUARTER_TURN_RAD:
        raise ValueError(f"the runs give no plausible wheelbase: a corner turns 90° − {alpha} rad")
    eb = QUARTER_TURN_RAD / (QUARTER_TURN_RAD - alpha)
    # (R + b/2)/(R − b/2) with R = (L/2)/sin(β/2), written to hold at β = 0 too
    bend_m = eb * geometry.wheel_separation_m * math.sin(0.5 * beta)
    if abs(bend_m) >= side_m:
        raise ValueError(f"the runs give no plausible wheel diameters: a leg curves {beta} rad")
    ed = (side_m + bend_m) / (side_m - bend_m)
    return _corrections(ed, eb, side_m, geometry)


def _mean_end(
    turns: Sequence[NDArray[np.float64]], ed: float, eb: float, geometry: WheelGeometry
) -> NDArray[np.float64]:
    """The mean (x, y) end of these runs' replays with the wheels Ed and Eb off `geometry`
    (the mean wheel radius kept, as Borenstein's correction keeps it)."""
    drive = geometry.drive
    left_m = drive.left_radius_m * 2.0 / (ed + 1.0)
    right_m = drive.right_radius_m * 2.0 * ed / (ed + 1.0)
    separation_m = drive.wheel_separation_m * eb
    ends = [_replay_turns(t, left_m, right_m, separation_m)[:2] for t in turns]
    return np.mean(np.asarray(ends), axis=0)


def _gauss_newton(
    residual: Callable[[NDArray[np.float64]], NDArray[np.float64]], start: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The positive parameters that minimise |residual|², from `start`: Gauss–Newton with
    a central-difference Jacobian, each step halved until it lowers the residual."""
    p, r = start, residual(start)
    cost = float(r @ r)
    for _ in range(FIT_MAX_ITERATIONS):
        jacobian = np.column_stack([
            (residual(p + h) - residual(p - h)) / (2.0 * _JACOBIAN_STEP)
            for h in np.eye(len(p)) * _JACOBIAN_STEP
        ])  # fmt: skip
        step, _, rank, _ = np.linalg.lstsq(jacobian, -r, rcond=None)
        if rank < len(p):
            raise ValueError("the runs do not tell the wheel diameters from the wheelbase")
        scale = 1.0
        while True:
            trial = p + scale * step
            if np.all(trial > 0.0):
                r_trial = residual(trial)
                if float(r_trial @ r_trial) <= cost:
                    break
            scale *= 0.5
            if scale < 1e-6:
                return p  # no step lowers it: at the minimum, as far as floats tell
        p, r, cost = trial, r_trial, float(r_trial @ r_trial)
        if np.max(np.abs(scale * step)) < FIT_STEP_TOLERANCE:
            break
    return p


def fit_corrections(
    runs: Sequence[SquareRun], side_m: float, geometry: WheelGeometry
) -> Corrections:
    """The closed form refined by replay: the (Ed, Eb) under which the runs' counts end,
    on average per direction, where the robot was measured to end (least squares)."""
    _check_side(side_m)
    _split(runs)
    drive = geometry.drive
    turns = [_wheel_turns_rad(run.ticks, geometry.counts_per_rev) for run in runs]
    for index, (run, run_turns) in enumerate(zip(runs, turns, strict=True)):
        end = _replay_turns(
            run_turns, drive.left_radius_m, drive.right_radius_m, drive.wheel_separation_m
        )
        off_m = math.dist(end[:2], run.odometry_end[:2])
        if off_m > ODOMETRY_MISMATCH_M:
            raise ValueError(
                f"run {index}: its counts replayed with the geometry end {off_m:.3f} m from "
                "its odometry's end: were the runs made with another geometry, or are "
                "counts missing?"
            )
    groups = [
        [t for run, t in zip(runs, turns, strict=True) if run.clockwise == clockwise]
        for clockwise in (True, False)
    ]
    measured = np.concatenate([
        _centre([run.measured_end[:2] for run in runs if run.clockwise == clockwise])
        for clockwise in (True, False)
    ])  # fmt: skip

    def residual(p: NDArray[np.float64]) -> NDArray[np.float64]:
        ed, eb = p
        return np.concatenate([_mean_end(g, ed, eb, geometry) for g in groups]) - measured

    start = closed_form(umbmark_figures(runs), side_m, geometry)
    ed, eb = _gauss_newton(residual, np.array([start.ed, start.eb]))
    return _corrections(float(ed), float(eb), side_m, geometry)


@dataclass(frozen=True)
class GyroTurn:
    """One turn in place, seen by the gyro, by the encoders and by an absolute measure."""

    gyro_angle_rad: float  # ∫ gyro_z dt over the turn, its bias (learned standing) removed
    encoder_angle_rad: float  # what the encoders say (a few % off): only counts whole turns
    measured_heading_change_rad: float  # the true heading change as measured, (−π, π]

    def __post_init__(self) -> None:
        values = (self.gyro_angle_rad, self.encoder_angle_rad, self.measured_heading_change_rad)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"a gyro turn's angles must be finite, got {values}")


def true_turn_rad(turn: GyroTurn) -> float:
    """The measured heading change plus the whole turns nearest the encoders' angle."""
    measured_rad = math.remainder(turn.measured_heading_change_rad, math.tau)
    whole_turns = round((turn.encoder_angle_rad - measured_rad) / math.tau)
    true_rad = measured_rad + whole_turns * math.tau
    if abs(true_rad - turn.encoder_angle_rad) > WHOLE_TURN_MARGIN_RAD:
        raise ValueError(
            f"the encoders' {turn.encoder_angle_rad:.3f} rad is more than a quarter turn from "
            f"every whole-turn reading of the measured {measured_rad:.3f} rad: the turns "
            "cannot be counted (turn fewer times, or calibrate the wheelbase first)"
        )
    return true_rad


def gyro_scale(turns: Sequence[GyroTurn]) -> float:
    """The gyro's scale factor, measured rate / true rate (1.0 is perfect): the least-squares
    line through the origin, gyro angle = scale · true angle."""
    if not turns:
        raise ValueError("no turns to calibrate the gyro with")
    true_rad = np.array([true_turn_rad(turn) for turn in turns])
    gyro_rad = np.array([turn.gyro_angle_rad for turn in turns])
    if float(np.sum(np.abs(true_rad))) < MIN_TOTAL_TURN_RAD:
        raise ValueError(
            f"the turns add up to {float(np.sum(np.abs(true_rad))):.3f} rad: too little to "
            "tell the gyro's scale from the measurement noise (turn in place whole turns)"
        )
    return float(gyro_rad @ true_rad / (true_rad @ true_rad))
