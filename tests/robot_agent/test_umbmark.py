"""UMBmark's arithmetic against a simulated robot: squares driven under odometry control by
wheels that are not the ones the odometry believes, counted by quantised 32-bit encoders,
their ends measured as a tape measure would; and the gyro's scale from turns in place."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math

import numpy as np
import pytest

from fleet import defaults
from fleet.diff_drive import wheel_speeds
from fleet.kinematics import arc_step
from robot_agent.bringup.umbmark import (
    GyroTurn,
    SquareRun,
    closed_form,
    corrected_geometry,
    fit_corrections,
    gyro_scale,
    replay,
    true_turn_rad,
    umbmark_figures,
)
from robot_agent.odometry import DeadReckoning, TickOdometry, WheelGeometry

NOMINAL = WheelGeometry()
DT_S = 1.0 / defaults.TELEMETRY_HZ
TAPE_STD_M = 0.01
TAPE_STD_RAD = math.radians(1.0)
SLIP_STD = 0.002  # relative, per wheel and interval: runs differ as real ones do


@dataclasses.dataclass(frozen=True)
class TrueWheels:
    """The robot as it is: each wheel's radius and the separation, relative to nominal."""

    left_radius_m: float
    right_radius_m: float
    separation_m: float

    @classmethod
    def off_nominal(
        cls, left_larger: float, separation_error: float, mean_radius_error: float = 0.0
    ) -> TrueWheels:
        """The left wheel `left_larger` larger than the right (the mean radius nominal
        unless `mean_radius_error`), the separation `separation_error` off."""
        r = NOMINAL.wheel_radius_m * (1.0 + mean_radius_error)
        return cls(
            r * (1.0 + left_larger / 2.0),
            r * (1.0 - left_larger / 2.0),
            NOMINAL.wheel_separation_m * (1.0 + separation_error),
        )

    @property
    def ed(self) -> float:
        return self.right_radius_m / self.left_radius_m

    @property
    def eb(self) -> float:
        """b_true/b relative to the mean radius: what a square can see."""
        mean_radius_m = 0.5 * (self.left_radius_m + self.right_radius_m)
        return (self.separation_m / NOMINAL.wheel_separation_m) / (
            mean_radius_m / NOMINAL.wheel_radius_m
        )


def drive_square(
    wheels: TrueWheels, believed: WheelGeometry, side_m: float, clockwise: bool, seed: int
) -> SquareRun:
    """One UMBmark run: four legs and four corners by the odometry of `believed`, the robot
    moving as `wheels` make it; its end measured with a tape measure's errors."""
    rng = np.random.default_rng(seed)
    sign = -1.0 if clockwise else 1.0
    rad_per_count = believed.rad_per_count
    # the counters start just below 2³²: a wheel turning forward wraps its own in the run
    offset = [(1 << 32) - int(c) for c in rng.integers(1, 50_000, size=2)]
    odometry, reckoning = TickOdometry(believed), DeadReckoning()
    true_pose = (0.0, 0.0, 0.0)
    wheel_rad = [0.0, 0.0]
    time_us = 0
    slips = iter(1.0 + SLIP_STD * rng.standard_normal((100_000, 2)))

    def counts() -> tuple[int, int]:  # quantised, 32 bits, as the MCU reports them
        left, right = (
            (o + math.floor(w / rad_per_count)) % (1 << 32)
            for o, w in zip(offset, wheel_rad, strict=True)
        )
        return left, right

    ticks = [counts()]
    odometry.update(time_us, *ticks[0])

    def step(v_m_s: float, w_rad_s: float) -> None:
        nonlocal true_pose, time_us
        left, right = wheel_speeds(v_m_s, w_rad_s, believed.drive, defaults.MAX_WHEEL_SPEED_RAD_S)
        slip = next(slips)  # the ground under each wheel: its true radius, and some slip
        left_m = left * DT_S * wheels.left_radius_m * slip[0]
        right_m = right * DT_S * wheels.right_radius_m * slip[1]
        v, w = (left_m + right_m) / 2.0 / DT_S, (right_m - left_m) / wheels.separation_m / DT_S
        true_pose = arc_step(*true_pose, v, w, DT_S)
        wheel_rad[0] += left * DT_S
        wheel_rad[1] += right * DT_S
        time_us += round(DT_S * 1e6)
        ticks.append(counts())
        sample = odometry.update(time_us, *ticks[-1])
        assert sample is not None
        reckoning.update(sample)

    corners = [(0.0, 0.0), (side_m, 0.0), (side_m, sign * side_m), (0.0, sign * side_m)]
    for k in range(4):
        heading = sign * k * math.pi / 2.0
        cx, cy = corners[k]
        ux, uy = math.cos(heading), math.sin(heading)
        while True:  # the leg: along the odometry's line, slowing down for the corner
            x, y, th = reckoning.x_m, reckoning.y_m, reckoning.theta_rad
            remaining_m = side_m - ((x - cx) * ux + (y - cy) * uy)
            if remaining_m <= 0.0:
                break
            cross_m = -(x - cx) * uy + (y - cy) * ux
            v = min(0.5, max(0.05, 2.0 * remaining_m))
            w = 2.0 * math.remainder(heading - th, math.tau) - 4.0 * cross_m
            step(v, w)
        target = heading + sign * math.pi / 2.0
        while True:  # the corner: in place, slowing down for the heading
            error = math.remainder(target - reckoning.theta_rad, math.tau)
            if error * sign <= 0.0:
                break
            step(0.0, math.copysign(min(2.5, max(0.1, 5.0 * abs(error))), error))
    measured = (
        true_pose[0] + TAPE_STD_M * rng.standard_normal(),
        true_pose[1] + TAPE_STD_M * rng.standard_normal(),
        math.remainder(true_pose[2] + TAPE_STD_RAD * rng.standard_normal(), math.tau),
    )
    odometry_end = (reckoning.x_m, reckoning.y_m, reckoning.theta_rad)
    return SquareRun(clockwise, tuple(ticks), odometry_end, measured)


@functools.cache
def runs_of(
    wheels: TrueWheels, side_m: float, believed: WheelGeometry = NOMINAL, n: int = 5, seed: int = 0
) -> tuple[SquareRun, ...]:
    """n clockwise and n counter-clockwise runs (computed once for every test)."""
    return tuple(
        drive_square(wheels, believed, side_m, clockwise, seed + 2 * i + clockwise)
        for i in range(n)
        for clockwise in (True, False)
    )


LEFT_LARGER = TrueWheels.off_nominal(0.015, 0.03)  # left wheel 1.5 % larger, separation +3 %
RIGHT_LARGER = TrueWheels.off_nominal(-0.01, -0.02)  # right wheel 1 % larger, separation −2 %
CASES = [
    pytest.param(wheels, side_m, id=f"{name}-{side_m:g}m")
    for name, wheels in (("left-larger", LEFT_LARGER), ("right-larger", RIGHT_LARGER))
    for side_m in (4.0, 2.0)
]


def first_order(wheels: TrueWheels, side_m: float) -> tuple[float, float]:
    """α and β of these wheels under odometry control, to first order: a corner the
    odometry calls 90° turns (π/2)/Eb; a leg it calls L long and straight is L long on
    the ground, its wheels apart by L(D_R − D_L)/(D_R + D_L)."""
    alpha = math.pi / 2.0 * (1.0 - 1.0 / wheels.eb)
    beta = 2.0 * side_m * (wheels.ed - 1.0) / ((wheels.ed + 1.0) * wheels.separation_m)
    return alpha, beta


def test_replaying_a_run_with_the_geometry_it_was_made_with_gives_its_odometry():
    runs = runs_of(LEFT_LARGER, 4.0)
    for run in runs:
        assert replay(run.ticks, NOMINAL) == pytest.approx(run.odometry_end, abs=1e-9)
    # the counters wrapped during the runs (from just below 2³² to just above 0)
    assert all(
        any(new[0] < old[0] - (1 << 31) for old, new in itertools.pairwise(run.ticks))
        or any(new[1] < old[1] - (1 << 31) for old, new in itertools.pairwise(run.ticks))
        for run in runs
    )
    assert replay(runs[0].ticks[:1], NOMINAL) == (0.0, 0.0, 0.0)


def test_the_end_errors_have_the_signs_and_sizes_of_the_first_order_formulas():
    """Small errors, where first order holds: CCW (x, y) = 2L(β − α)·(1, −1) and
    CW (x, y) = −2L(α + β)·(1, 1), for each sign of each error
    and of each combination."""
    side_m = 4.0
    for left_larger, separation_error in ((0.001, 0.005), (-0.001, -0.005)):
        wheels = TrueWheels.off_nominal(left_larger, separation_error)
        alpha, beta = first_order(wheels, side_m)
        figures = umbmark_figures(runs_of(wheels, side_m))
        ccw = np.array(figures.ccw_centre_m)
        cw = np.array(figures.cw_centre_m)
        ccw_first = 2.0 * side_m * (beta - alpha) * np.array([1.0, -1.0])
        cw_first = -2.0 * side_m * (alpha + beta) * np.array([1.0, 1.0])
        # each coordinate on the predicted side (the two differ at second order) ...
        assert np.all(np.sign(ccw) == np.sign(ccw_first))
        assert np.all(np.sign(cw) == np.sign(cw_first))
        assert ccw == pytest.approx(ccw_first, rel=0.25)
        assert cw == pytest.approx(cw_first, rel=0.25)
        # ... and the combinations the closed form takes closer still (within the noise
        # of the tape and the wheels' slip on five runs)
        assert ccw[0] - ccw[1] == pytest.approx(ccw_first[0] - ccw_first[1], abs=0.03)
        assert cw[0] + cw[1] == pytest.approx(cw_first[0] + cw_first[1], abs=0.03)
        corrections = closed_form(figures, side_m, NOMINAL)
        assert corrections.alpha_rad == pytest.approx(alpha, abs=1.5e-3)
        assert corrections.beta_rad == pytest.approx(beta, abs=1.5e-3)
        assert corrections.ed == pytest.approx(wheels.ed, abs=1e-4)
        assert corrections.eb == pytest.approx(wheels.eb, rel=1e-3)


@pytest.mark.parametrize(("wheels", "side_m"), CASES)
def test_the_fit_recovers_the_wheels_that_the_closed_form_only_approaches(wheels, side_m):
    runs = runs_of(wheels, side_m)
    closed = closed_form(umbmark_figures(runs), side_m, NOMINAL)
    assert abs(closed.ed - wheels.ed) <= 0.005
    assert abs(closed.eb / wheels.eb - 1.0) <= 0.03
    assert math.copysign(1.0, closed.ed - 1.0) == math.copysign(1.0, wheels.ed - 1.0)
    fit = fit_corrections(runs, side_m, NOMINAL)
    assert abs(fit.ed - wheels.ed) <= 0.001  # 0.1 percentage points
    assert abs(fit.eb / wheels.eb - 1.0) <= 0.005
    alpha, beta = first_order(wheels, side_m)
    assert fit.alpha_rad == pytest.approx(alpha, abs=1e-3)
    assert fit.beta_rad == pytest.approx(beta, rel=0.02)
    # the new config values: the wheels' ratio Ed, their mean kept, the separation Eb·b
    ratio = fit.right_wheel_radius_multiplier / fit.left_wheel_radius_multiplier
    assert ratio == pytest.approx(fit.ed, rel=1e-12)
    mean = (fit.left_wheel_radius_multiplier + fit.right_wheel_radius_multiplier) / 2.0
    assert mean == pytest.approx(1.0, rel=1e-12)
    assert fit.wheel_separation_m == pytest.approx(fit.eb * NOMINAL.wheel_separation_m)


def test_on_a_large_error_the_first_order_wheelbase_is_wrong_even_in_sign():
    """Wheels 1 % apart bend a 4 m leg by 15°: the closed form's wheelbase comes out on the
    wrong side of nominal, which the fit by replay puts right."""
    runs = runs_of(RIGHT_LARGER, 4.0)
    assert RIGHT_LARGER.eb < 1.0 < closed_form(umbmark_figures(runs), 4.0, NOMINAL).eb
    assert fit_corrections(runs, 4.0, NOMINAL).eb < 1.0


def test_the_corrected_geometry_leaves_a_fifth_of_the_systematic_error_or_less():
    side_m = 4.0
    runs = runs_of(LEFT_LARGER, side_m)
    before = umbmark_figures(runs)
    assert before.e_max_syst_m == max(before.r_cw_m, before.r_ccw_m) > 1.0
    corrected = corrected_geometry(fit_corrections(runs, side_m, NOMINAL), NOMINAL)
    assert umbmark_figures(runs, corrected).e_max_syst_m <= before.e_max_syst_m / 5.0
    # and driven again with it, the robot comes back to where it started
    again = umbmark_figures(runs_of(LEFT_LARGER, side_m, corrected, seed=100))
    assert again.e_max_syst_m <= before.e_max_syst_m / 5.0
    assert again.e_max_syst_m < 0.05


def test_with_the_mean_radius_off_too_the_square_measures_the_separation_per_radius():
    wheels = TrueWheels.off_nominal(0.015, 0.03, mean_radius_error=defaults.SIM_WHEEL_RADIUS_ERROR)
    fit = fit_corrections(runs_of(wheels, 2.0), 2.0, NOMINAL)
    assert abs(fit.ed - wheels.ed) <= 0.001
    assert abs(fit.eb / wheels.eb - 1.0) <= 0.005
    assert abs(fit.eb / 1.03 - 1.0) > 0.004  # not the separation's own 3 %


def test_the_corrections_are_offered_as_config_updates_without_float_noise():
    fit = fit_corrections(runs_of(LEFT_LARGER, 4.0), 4.0, NOMINAL)
    wheels = fit.config_updates()["wheels"]
    assert wheels["wheel_separation_m"] == pytest.approx(fit.wheel_separation_m, rel=1e-5)
    assert all(len(repr(value)) <= 9 for value in wheels.values())


def test_runs_made_with_another_geometry_are_refused():
    runs = runs_of(RIGHT_LARGER, 2.0)
    other = WheelGeometry(wheel_separation_m=0.17)
    with pytest.raises(ValueError, match="another geometry"):
        fit_corrections(runs, 2.0, other)


def test_bad_runs_are_refused_with_a_clear_message():
    runs = runs_of(RIGHT_LARGER, 2.0)
    ccw_only = [run for run in runs if not run.clockwise]
    for call in (
        lambda: umbmark_figures(ccw_only),
        lambda: fit_corrections(ccw_only, 2.0, NOMINAL),
    ):
        with pytest.raises(ValueError, match="no clockwise run"):
            call()
    with pytest.raises(ValueError, match="no counter-clockwise run"):
        umbmark_figures([run for run in runs if run.clockwise])
    figures = umbmark_figures(runs)
    for side_m in (0.0, -2.0, math.nan):
        with pytest.raises(ValueError, match="side"):
            closed_form(figures, side_m, NOMINAL)
        with pytest.raises(ValueError, match="side"):
            fit_corrections(runs, side_m, NOMINAL)
    with pytest.raises(ValueError, match="ticks is empty"):
        SquareRun(True, (), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="ticks is empty"):
        replay((), NOMINAL)
    with pytest.raises(ValueError, match="measured_end"):
        SquareRun(True, ((0, 0),), (0.0, 0.0, 0.0), (0.0, math.inf, 0.0))


def gyro_turns(
    scale: float,
    signs: tuple[int, ...] = (1, -1, 1, -1, 1),
    encoder_error: float = 0.04,
    seed: int = 0,
) -> tuple[list[GyroTurn], list[float]]:
    """Turns in place of two revolutions each; the gyro `scale` off, integrated with some
    noise, the encoders `encoder_error` off, the heading measured to 1°."""
    rng = np.random.default_rng(seed)
    turns, true = [], []
    for sign in signs:
        true_rad = sign * (2.0 * math.tau + 0.05 * rng.standard_normal())
        turns.append(
            GyroTurn(
                gyro_angle_rad=scale * true_rad + 1e-3 * rng.standard_normal(),
                encoder_angle_rad=true_rad * (1.0 + encoder_error),
                measured_heading_change_rad=math.remainder(
                    true_rad + TAPE_STD_RAD * rng.standard_normal(), math.tau
                ),
            )
        )
        true.append(true_rad)
    return turns, true


@pytest.mark.parametrize("signs", [(1, -1, 1, -1, 1), (1,) * 5, (-1,) * 5])
@pytest.mark.parametrize("encoder_error", [0.04, -0.04])
def test_the_gyro_scale_comes_from_turns_counted_by_the_encoders(signs, encoder_error):
    for seed in range(5):
        turns, true = gyro_turns(1.01, signs, encoder_error, seed)
        for turn, true_rad in zip(turns, true, strict=True):
            assert true_turn_rad(turn) == pytest.approx(true_rad, abs=math.radians(4.0))
        assert abs(gyro_scale(turns) / 1.01 - 1.0) <= 0.002


def test_a_perfect_gyro_has_scale_one():
    turns, _ = gyro_turns(1.0, encoder_error=0.0)
    assert gyro_scale(turns) == pytest.approx(1.0, abs=0.002)


def test_bad_turns_are_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="no turns"):
        gyro_scale([])
    with pytest.raises(ValueError, match="too little"):
        gyro_scale([GyroTurn(0.0, 0.0, 0.0)] * 3)
    with pytest.raises(ValueError, match="cannot be counted"):  # half a turn from a whole
        true_turn_rad(GyroTurn(4.0 * math.pi, 4.0 * math.pi + 3.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        GyroTurn(math.nan, 0.0, 0.0)
