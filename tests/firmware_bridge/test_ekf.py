"""EKF and odometry: exact on noiseless motion, wrap-around, dropped frames, consistency (NEES)."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.ekf_filterpy import FilterpyPlanarEkf
from benchmarks.umbmark import drive_square
from firmware_bridge.messages import Hello, StatusFlag, Telemetry
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.model import FirmwareModel
from fleet import defaults
from fleet.kinematics import arc_step
from robot_agent.ekf import H_VELOCITY, PlanarEkf, ProcessNoise
from robot_agent.estimator import TelemetryEstimator
from robot_agent.odometry import TickOdometry, WheelGeometry, wrap_delta_i32

GEOMETRY = WheelGeometry()
PERIOD_US = 10_000
Q = GEOMETRY.rad_per_count


def _frames(dl: int, dr: int, n: int, t0_us: int = 0, ticks0=(0, 0), still: int = 0):
    """Noiseless telemetry: `still` braked frames, then n frames of constant tick deltas.

    Returns the frames and the true final pose (exact arc at the constant velocities).
    """
    frames = []
    tl, tr = ticks0
    for k in range(still + n + 1):
        moving = k > still
        if moving:
            tl, tr = tl + dl, tr + dr
        t_us = (t0_us + k * PERIOD_US) % 2**32
        wrap = lambda c: ((c + 2**31) % 2**32) - 2**31  # noqa: E731
        v, w = _velocities(dl, dr) if moving else (0.0, 0.0)
        status = 0 if moving else int(StatusFlag.WATCHDOG_TRIPPED)
        frames.append(Telemetry(t_us, wrap(tl), wrap(tr), 0, 0, w, 0, 0, 9.81, status, 0))
    v, w = _velocities(dl, dr)
    pose = arc_step(0.0, 0.0, 0.0, v, w, n * PERIOD_US * 1e-6)
    return frames, pose


def _velocities(dl: int, dr: int) -> tuple[float, float]:
    dt = PERIOD_US * 1e-6
    wl, wr = dl * Q / dt, dr * Q / dt
    r, sep = GEOMETRY.wheel_radius_m, GEOMETRY.wheel_separation_m
    return r * (wl + wr) / 2, r * (wr - wl) / sep


def _run(frames, x0=None) -> TelemetryEstimator:
    ekf = PlanarEkf(x0=x0)
    est = TelemetryEstimator(GEOMETRY, ekf=ekf)
    for f in frames:
        est.update(f)
    return est


def _pose_err(est: TelemetryEstimator, pose) -> tuple[float, float]:
    x, y, th = est.pose
    return math.hypot(x - pose[0], y - pose[1]), abs(math.remainder(th - pose[2], math.tau))


MOTIONS = {"straight": (12, 12), "spin": (-12, 12), "arc": (8, 12), "reverse_arc": (-9, -4)}


@pytest.mark.parametrize("name", MOTIONS)
def test_exact_on_noiseless_motion_when_velocity_is_known(name):
    dl, dr = MOTIONS[name]
    frames, pose = _frames(dl, dr, n=400)
    v, w = _velocities(dl, dr)
    est = _run(frames, x0=[0, 0, 0, v, w, 0])
    pos_err, heading_err = _pose_err(est, pose)
    assert pos_err < 1e-9 and heading_err < 1e-9
    assert est.ekf.x[3] == pytest.approx(v, abs=1e-12)
    assert est.ekf.x[4] == pytest.approx(w, abs=1e-12)


@pytest.mark.parametrize("name", MOTIONS)
def test_near_exact_from_a_standing_start(name):
    dl, dr = MOTIONS[name]
    frames, pose = _frames(dl, dr, n=400, still=100)
    est = _run(frames)
    pos_err, heading_err = _pose_err(est, pose)
    assert est.zero_velocity_updates >= 90
    # Only the first moving frame's Kalman gain (just below 1) leaves a trace.
    assert pos_err < 1e-5 and heading_err < 1e-6


def test_tick_and_clock_wrap_around_change_nothing():
    plain, pose = _frames(12, 9, n=300)
    wrapped, _ = _frames(12, 9, n=300, t0_us=2**32 - 1_234_567, ticks0=(2**31 - 500, -(2**31) + 7))
    a, b = _run(plain, x0=[0, 0, 0, *_velocities(12, 9), 0]), None
    b = _run(wrapped, x0=[0, 0, 0, *_velocities(12, 9), 0])
    assert np.allclose(a.ekf.x, b.ekf.x, atol=1e-12)
    assert _pose_err(b, pose)[0] < 1e-9


@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**30), 2**30))
@settings(max_examples=200, derandomize=True, deadline=None)
def test_wrap_delta_recovers_any_delta(start, delta):
    new = ((start + delta + 2**31) % 2**32) - 2**31
    assert wrap_delta_i32(new, start) == delta


def test_dropped_frames_are_bridged_by_cumulative_ticks():
    frames, pose = _frames(10, 14, n=300)
    kept = [f for k, f in enumerate(frames) if k % 3 != 1]
    est = _run(kept, x0=[0, 0, 0, *_velocities(10, 14), 0])
    assert est.odometry.dropped_frames == 100
    assert _pose_err(est, pose)[0] < 1e-9


def test_duplicate_and_backwards_frames_are_skipped():
    frames, _ = _frames(12, 12, n=50)
    odo = TickOdometry(GEOMETRY)
    assert odo.update(0, 0, 0) is None
    assert odo.update(0, 5, 5) is None and odo.zero_dt_frames == 1
    assert odo.update(10_000, 12, 12) is not None
    assert odo.update(5_000, 12, 12) is None and odo.backwards_frames == 1
    sample = odo.update(15_000, 24, 24)
    assert sample is not None and sample.delta_ticks_left == 12
    ekf = PlanarEkf()
    before = (ekf.x.copy(), ekf.P.copy())
    for dt in (0.0, -0.01, math.nan):
        assert ekf.step(dt, (1.0, 1.0, 1.0), (1e-4, 1e-4, 1e-6)) is False
    assert np.array_equal(ekf.x, before[0]) and np.array_equal(ekf.P, before[1])
    est = _run([*frames[:10], frames[9], *frames[10:]])
    assert est.odometry.zero_dt_frames == 1


def test_covariance_is_exposed_grows_without_fixes_and_shrinks_with_a_pose_fix():
    frames, _ = _frames(12, 10, n=500)
    est = _run(frames)
    P = est.ekf.covariance
    assert P.shape == (6, 6) and np.allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    pos_var = P[0, 0] + P[1, 1]
    x_before = est.ekf.x.copy()
    est.update_pose(x_before[0] + 0.05, x_before[1], x_before[2], np.diag([1e-4, 1e-4, 1e-4]))
    P2 = est.ekf.covariance
    assert P2[0, 0] + P2[1, 1] < pos_var
    assert x_before[0] < est.ekf.x[0] <= x_before[0] + 0.05
    assert np.all(np.linalg.eigvalsh(P2) > 0)


def test_pose_fix_wraps_the_heading_innovation():
    ekf = PlanarEkf(x0=[0, 0, math.pi - 0.01, 0, 0, 0])
    # Prior and fix equally certain (both 1e-6 rad²): the estimate moves half way, across ±π.
    ekf.update_pose(0.0, 0.0, -math.pi + 0.01, np.diag([1e-2, 1e-2, 1e-6]))
    assert abs(math.remainder(ekf.x[2] - math.pi, math.tau)) < 1e-9
    assert -math.pi <= ekf.x[2] <= math.pi


def test_filterpy_version_is_the_same_filter():
    rng = np.random.default_rng(3)
    a, b = PlanarEkf(), FilterpyPlanarEkf()
    for k in range(300):
        w = 0.5 * math.sin(k / 40)
        z = (0.2 + 0.01 * rng.standard_normal(), w, w + 0.02 + 1e-3 * rng.standard_normal())
        r = (1e-4, 2e-3, 1e-6)
        a.step(0.01, z, r)
        b.step(0.01, z, r)
    assert np.allclose(a.x, b.x, atol=1e-10) and np.allclose(a.P, b.P, atol=1e-12)


# --- consistency: normalised estimation error squared --------------------------------------
def chi2_quantile(p: float, dof: int) -> float:
    """Wilson–Hilferty approximation of the chi-square quantile (scipy is not a dependency).

    Relative error below 1e-3 for dof ≥ 50, which is where it is used here.
    """
    z = NormalDist().inv_cdf(p)
    return dof * (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3


def _chi2_cdf(x: float, dof: int) -> float:
    """Exact chi-square CDF by the series of the regularised lower incomplete gamma."""
    a, half_x = dof / 2.0, x / 2.0
    term = total = 1.0 / a
    n = 0
    while term > 1e-17 * total:
        n += 1
        term *= half_x / (a + n)
        total += term
    return math.exp(a * math.log(half_x) - half_x - math.lgamma(a)) * total


@pytest.mark.parametrize("dof", [30, 180, 900])
@pytest.mark.parametrize("p", [0.025, 0.975])
def test_wilson_hilferty_quantiles_are_accurate(p, dof):
    assert _chi2_cdf(chi2_quantile(p, dof), dof) == pytest.approx(p, abs=1e-3)


# The truth below has no systematic errors, so neither has the filter's model here.
NOISE = ProcessNoise(0.5, 1.0, 1e-3, gyro_scale_std=0.0, odom_scale_std=0.0)
R_DIAG = (4e-5, 4e-3, 1e-5)
P0 = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-4])


def _mean_nees(runs: int, steps: int, filter_r_scale: float) -> np.ndarray:
    """Monte-Carlo NEES per time step; truth drawn from the filter's own stochastic model."""
    rng = np.random.default_rng(7)
    dt = 0.02
    q = np.array(
        [
            NOISE.accel_m_s2_sqrt_s,
            NOISE.angular_accel_rad_s2_sqrt_s,
            NOISE.gyro_bias_walk_rad_s_sqrt_s,
        ]
    )
    nees = np.zeros((runs, steps))
    for run in range(runs):
        truth = np.array([0, 0, 0, 0.3, 0.2, 0.01]) + rng.multivariate_normal(np.zeros(6), P0)
        ekf = PlanarEkf(x0=[0, 0, 0, 0.3, 0.2, 0.01], P0=P0, noise=NOISE)
        r = tuple(v * filter_r_scale for v in R_DIAG)
        for k in range(steps):
            truth[3:] += q * math.sqrt(dt) * rng.standard_normal(3)
            x, y, th = arc_step(*truth[:3], truth[3], truth[4], dt)
            truth[:3] = (x, y, math.remainder(th, math.tau))
            z = H_VELOCITY @ truth + np.sqrt(R_DIAG) * rng.standard_normal(3)
            ekf.step(dt, z, r)
            err = ekf.x - truth
            err[2] = math.remainder(err[2], math.tau)
            nees[run, k] = err @ np.linalg.solve(ekf.P, err)
    return nees.mean(axis=0)


def _fraction_inside_95(mean_nees: np.ndarray, runs: int) -> float:
    dof = 6 * runs
    lo, hi = chi2_quantile(0.025, dof) / runs, chi2_quantile(0.975, dof) / runs
    return float(np.mean((mean_nees >= lo) & (mean_nees <= hi)))


def test_nees_lies_within_chi_square_bounds():
    runs = 30
    mean_nees = _mean_nees(runs, steps=150, filter_r_scale=1.0)
    # 95 % bounds per step; a consistent filter is inside about 95 % of the time.
    assert _fraction_inside_95(mean_nees, runs) >= 0.85
    assert 6 * 0.85 < mean_nees.mean() < 6 * 1.15


def test_nees_check_catches_an_overconfident_filter():
    runs = 30
    mean_nees = _mean_nees(runs, steps=150, filter_r_scale=0.05)
    assert _fraction_inside_95(mean_nees, runs) < 0.5


# --- with the simulated firmware ---------------------------------------------------------
def test_stationary_start_learns_the_gyro_bias():
    model = FirmwareModel(FirmwareConfig(), seed=11)
    est = TelemetryEstimator(GEOMETRY)
    for telemetry in model.advance_to(2_000_000):
        est.update(telemetry)
    bias_std = math.sqrt(est.ekf.P[5, 5])
    assert abs(model.gyro_bias_rad_s) > 0.003  # an uncalibrated offset worth learning
    assert abs(est.ekf.x[5] - model.gyro_bias_rad_s) < max(4 * bias_std, 2e-4)
    assert bias_std < 2e-4


@pytest.mark.parametrize("clockwise", [True, False], ids=["cw", "ccw"])
def test_umbmark_square_ekf_beats_dead_reckoning(clockwise):
    figures = drive_square(clockwise).figures()
    assert figures["ekf_heading_rmse_rad"] <= figures["odom_heading_rmse_rad"] / 3
    assert figures["ekf_final_pos_err_m"] <= figures["odom_final_pos_err_m"] / 2


def test_a_non_finite_gyro_sample_keeps_the_wheel_motion():
    import dataclasses

    frames, pose = _frames(12, 9, n=300)
    frames[100] = dataclasses.replace(frames[100], gyro_z_rad_s=math.nan)
    est = _run(frames, x0=[0, 0, 0, *_velocities(12, 9), 0])
    assert est.bad_gyro_frames == 1
    pos_err, heading_err = _pose_err(est, pose)
    assert pos_err < 1e-6 and heading_err < 1e-6
    assert np.all(np.isfinite(est.ekf.x)) and np.all(np.isfinite(est.ekf.P))


# --- robustness: refused input, long gaps, resets ------------------------------------------
GOOD_Z = (0.3, 0.2, 0.21)
GOOD_R = (4e-5, 4e-3, 1e-5)


@pytest.mark.parametrize(
    ("z", "r"),
    [
        ((math.nan, 0.0, 0.0), GOOD_R),
        ((0.0, math.inf, 0.0), GOOD_R),
        ((0.0, 0.0, -math.inf), GOOD_R),
        (GOOD_Z, (math.nan, 1e-3, 1e-5)),
        (GOOD_Z, (1e-3, math.inf, 1e-5)),
        (GOOD_Z, (1e-3, 1e-3, 0.0)),
        (GOOD_Z, (1e-3, -1e-3, 1e-5)),
    ],
)
def test_a_step_with_unusable_input_is_refused_and_changes_nothing(z, r):
    ekf = PlanarEkf(x0=[1.0, 2.0, 0.5, 0.3, 0.2, 0.01])
    assert ekf.step(0.01, GOOD_Z, GOOD_R)
    before = (ekf.x.copy(), ekf.P.copy(), ekf.steps)
    assert ekf.step(0.01, z, r) is False
    assert np.array_equal(ekf.x, before[0]) and np.array_equal(ekf.P, before[1])
    assert ekf.steps == before[2] and ekf.refused_steps == 1
    assert ekf.step(0.01, GOOD_Z, GOOD_R) and np.all(np.isfinite(ekf.x))


@pytest.mark.parametrize(
    ("pose", "cov"),
    [
        ((math.nan, 0.0, 0.0), np.eye(3) * 1e-4),
        ((0.0, 0.0, math.inf), np.eye(3) * 1e-4),
        ((0.0, 0.0, 0.0), np.diag([1e-4, math.nan, 1e-4])),
        ((0.0, 0.0, 0.0), np.diag([1e-4, -1e-4, 1e-4])),
        ((0.0, 0.0, 0.0), np.eye(2) * 1e-4),
    ],
)
def test_a_bad_pose_fix_raises_and_changes_nothing(pose, cov):
    ekf = PlanarEkf(x0=[1.0, 2.0, 0.5, 0.3, 0.2, 0.01])
    before = (ekf.x.copy(), ekf.P.copy())
    with pytest.raises(ValueError, match="pose fix"):
        ekf.update_pose(*pose, cov)
    assert np.array_equal(ekf.x, before[0]) and np.array_equal(ekf.P, before[1])


@pytest.mark.parametrize("gap_s", [100.0, 2147.0])
def test_covariance_stays_positive_definite_across_a_long_gap(gap_s):
    # Before the Joseph form, P went indefinite here (min eigenvalue < 0 after 2147 s).
    ekf = PlanarEkf(x0=[0, 0, 0, 0.3, 0.2, 0.01])
    for k in range(70):
        assert ekf.step(gap_s if k == 50 else 0.01, GOOD_Z, GOOD_R)
        assert np.allclose(ekf.P, ekf.P.T)
        assert np.linalg.eigvalsh(ekf.P).min() > 0.0, k


def test_arc_motion_jacobian_matches_finite_differences():
    from robot_agent.ekf import arc_motion

    def moved(state):
        dx, dy, theta, _ = arc_motion(state[2], state[3], state[4], 0.05)
        return np.array([state[0] + dx, state[1] + dy, theta])

    for w in (0.0, 1e-7, 0.3, -2.0, 40.0):
        s0 = np.array([0.1, -0.2, 0.7, 0.4, w, 0.0])
        F = np.eye(6)
        F[0, 2], F[1, 2], F[0, 3], F[1, 3], F[0, 4], F[1, 4], F[2, 4] = arc_motion(
            0.7, 0.4, w, 0.05
        )[3]
        eps = 1e-7
        for j in range(5):
            d = np.zeros(6)
            d[j] = eps
            numeric = (moved(s0 + d) - moved(s0 - d)) / (2 * eps)
            numeric[2] = d[j] / eps if j == 2 else numeric[2]  # heading wrap is linear here
            assert np.allclose(F[:3, j], numeric[:3], atol=1e-6), (w, j)


def test_arc_step_is_exact_and_continuous_through_the_series_threshold():
    from fleet.kinematics import ARC_SERIES_HALF_TURN_RAD, arc_displacement

    for w in (
        0.0,
        1e-12,
        0.99 * 2 * ARC_SERIES_HALF_TURN_RAD,
        2.01 * ARC_SERIES_HALF_TURN_RAD,
        3.0,
    ):
        x, y, th = arc_step(0.5, -0.5, 1.0, 0.7, w, 1.0)
        exact = complex(0.5, -0.5) + complex(arc_displacement(0.7, 1.0, w, 1.0))
        assert abs(complex(x, y) - exact) < 1e-15 and th == 1.0 + w


def test_an_mcu_reset_with_a_later_clock_is_rejected_and_rebaselines():
    frames, _ = _frames(12, 12, n=100, ticks0=(500_000, 500_000))
    est = _run(frames)
    pose_before = est.pose
    # The MCU restarted: counters back at zero, but its clock happens to read later.
    t_us = frames[-1].mcu_time_us + PERIOD_US
    restarted = [
        Telemetry(t_us + k * PERIOD_US, 12 * k, 12 * k, 0, 0, 0, 0, 0, 9.81, 0, 0) for k in range(3)
    ]
    for f in restarted:
        est.update(f)
    assert est.odometry.implausible_frames == 1
    x, y, _ = est.pose
    # Two normal intervals after the new baseline, no −70 m jump.
    assert 0.0 < x - pose_before[0] < 0.02 and abs(y - pose_before[1]) < 1e-3


def test_the_fastest_real_wheel_motion_and_long_dropped_gaps_are_not_rejected():
    per_frame = math.floor(defaults.MAX_WHEEL_SPEED_RAD_S * PERIOD_US * 1e-6 / Q)
    odo = TickOdometry(GEOMETRY)
    odo.update(0, 0, 0)
    assert odo.update(PERIOD_US, per_frame, -per_frame) is not None
    # 50 frames lost while turning at full speed: one long, plausible interval.
    sample = odo.update(51 * PERIOD_US, 51 * per_frame, -51 * per_frame)
    assert sample is not None and sample.dropped_frames == 49
    assert odo.implausible_frames == 0
    assert odo.update(52 * PERIOD_US, 51 * per_frame + 3 * per_frame, 0) is None
    assert odo.implausible_frames == 1


def test_estimator_rebaseline_keeps_the_pose_and_forms_no_interval_across_it():
    frames, _ = _frames(12, 12, n=50)
    est = _run(frames)
    pose = est.pose
    est.rebaseline()
    assert est.update(frames[-1]) is False  # only a new baseline
    assert est.pose == pose and est.odometry.resets == 1


SIM_MOTIONS = {"arc": (6.0, 8.0), "spin": (-5.0, 5.0), "straight": (8.0, 8.0)}


def _sim_mean_pose_nees(wheels_rad_s: tuple[float, float], noise: ProcessNoise) -> float:
    """Monte-Carlo mean pose NEES against the truth the simulated firmware keeps, with its
    default systematic errors (wheel radii, separation, gyro scale) and sensor noise."""
    from firmware_bridge.codec import Decoded
    from firmware_bridge.messages import SetWheelSpeeds
    from robot_agent.ekf import default_initial_covariance

    nees = []
    for seed in range(SIM_NEES_RUNS):
        model = FirmwareModel(FirmwareConfig(), seed=100 + seed)
        model.handle(Decoded(0, Hello(model.config.protocol_version)))  # as a host does
        p0 = default_initial_covariance(position_std_m=1e-6, heading_std_rad=1e-6)
        est = TelemetryEstimator(GEOMETRY, ekf=PlanarEkf(P0=p0, noise=noise))
        for telemetry in model.advance_to(1_500_000):  # stand still: learn the bias
            est.update(telemetry)
        for k in range(200):  # then 2 s of motion
            model.handle(Decoded(1 + k % 200, SetWheelSpeeds(*wheels_rad_s)))
            for telemetry in model.advance_to(model.time_us + PERIOD_US):
                est.update(telemetry)
        truth = model.truth_at_telemetry[telemetry.mcu_time_us]
        err = np.array(est.pose) - truth
        err[2] = math.remainder(err[2], math.tau)
        nees.append(err @ np.linalg.solve(est.ekf.P[:3, :3], err))
    return float(np.mean(nees))


SIM_NEES_RUNS = 8
SIM_NEES_UPPER = chi2_quantile(0.975, 3 * SIM_NEES_RUNS) / SIM_NEES_RUNS


@pytest.mark.parametrize("motion", SIM_MOTIONS)
def test_nees_against_the_simulators_true_pose_is_not_overconfident(motion):
    mean_nees = _sim_mean_pose_nees(SIM_MOTIONS[motion], ProcessNoise())
    assert mean_nees <= SIM_NEES_UPPER
    assert mean_nees > 0.05  # the errors are real, not all covered by a huge covariance


@pytest.mark.parametrize("motion", SIM_MOTIONS)
def test_sim_nees_check_catches_a_filter_blind_to_systematic_errors(motion):
    blind = ProcessNoise(gyro_scale_std=0.0, odom_scale_std=0.0)
    assert _sim_mean_pose_nees(SIM_MOTIONS[motion], blind) > SIM_NEES_UPPER


def test_a_pose_set_after_steps_with_an_unknown_pose_starts_clean():
    """A robot that waits for its first pose fix steps the filter with a NaN pose, which
    spreads NaN through the pose's rows of P; setting the pose starts them again from the
    fix's uncertainty, and the next steps stay finite."""
    ekf = PlanarEkf(x0=(math.nan, math.nan, math.nan, 0.0, 0.0, 0.0))
    for _ in range(20):
        ekf.step(0.01, (0.2, 0.1, 0.1), (1e-4, 1e-3, 1e-4))
    assert np.isnan(ekf.P[:3]).any()
    ekf.set_pose(1.0, 2.0, 7.0, std_xy_m=0.02, std_theta_rad=0.05)
    assert ekf.pose == (1.0, 2.0, math.remainder(7.0, math.tau))
    assert np.allclose(np.diag(ekf.P)[:3], [0.02**2, 0.02**2, 0.05**2])
    assert np.all(ekf.P[:3, 3:] == 0.0) and np.all(ekf.P[3:, :3] == 0.0)
    ekf.step(0.01, (0.2, 0.1, 0.1), (1e-4, 1e-3, 1e-4))
    assert np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))
    assert ekf.P[0, 0] >= 0.02**2
    before = ekf.pose
    for bad in ((math.nan, 0.0, 0.0), (0.0, 0.0, math.inf)):
        with pytest.raises(ValueError, match="not finite"):
            ekf.set_pose(*bad, 0.01, 0.01)
    with pytest.raises(ValueError, match="positive"):
        ekf.set_pose(0.0, 0.0, 0.0, std_xy_m=0.0, std_theta_rad=0.01)
    assert ekf.pose == before  # what was refused changed nothing


def test_a_calibrated_robot_with_unequal_wheels_keeps_its_odometry_on_the_truth():
    """Wheels 4 % apart (left larger): given as the config's radius multipliers, the one
    geometry the agent builds serves the odometry as well as the commands, and its dead
    reckoning follows the truth far better than the nominal wheels' does."""
    import dataclasses

    from firmware_bridge.codec import Decoded
    from firmware_bridge.messages import Hello, HelloReply, SetWheelSpeeds
    from firmware_bridge.sim_firmware.config import FirmwareConfig
    from firmware_bridge.sim_firmware.model import FirmwareModel
    from fleet.diff_drive import DiffDriveGeometry
    from robot_agent.estimator import TelemetryEstimator
    from robot_agent.odometry import DeadReckoning

    mismatch = 0.04
    cfg = dataclasses.replace(
        FirmwareConfig(), wheel_radius_mismatch=mismatch, wheel_slip_std=0.0,
        wheel_radius_error=0.0, wheel_separation_error=0.0,
    )  # fmt: skip
    calibrated = DiffDriveGeometry(
        cfg.wheel_radius_m, cfg.wheel_separation_m, 1.0 + mismatch / 2, 1.0 - mismatch / 2
    )
    nominal = DiffDriveGeometry(cfg.wheel_radius_m, cfg.wheel_separation_m)
    model = FirmwareModel(cfg, 7)
    model.handle(Decoded(0, Hello(cfg.protocol_version)))
    hello = HelloReply(
        protocol_version=cfg.protocol_version, firmware_name="sim", firmware_major=1,
        firmware_minor=0, counts_per_rev=cfg.counts_per_rev, telemetry_hz=cfg.telemetry_hz,
        max_wheel_speed_rad_s=cfg.max_wheel_speed_rad_s,
        max_wheel_accel_rad_s2=cfg.max_wheel_accel_rad_s2,
        watchdog_ms=round(cfg.watchdog_s * 1e3),
    )  # fmt: skip
    estimators = {
        "cal": TelemetryEstimator.for_firmware(hello, calibrated),
        "nominal": TelemetryEstimator.for_firmware(hello, nominal),
    }
    reckoning = {name: DeadReckoning() for name in estimators}
    seq = 1
    for _ in range(round(8.0 * cfg.telemetry_hz)):  # 8 s, both wheels at 5 rad/s
        model.handle(Decoded(seq, SetWheelSpeeds(5.0, 5.0)))
        seq = (seq + 1) & 0xFF
        for telemetry in model.advance_to(model.next_telemetry_us):
            for name, estimator in estimators.items():
                sample = estimator.odometry.update(
                    telemetry.mcu_time_us, telemetry.ticks_left, telemetry.ticks_right
                )
                if sample is not None:
                    reckoning[name].update(sample)
    truth = model.pose
    errors = {
        name: math.hypot(r.x_m - truth.x_m, r.y_m - truth.y_m) for name, r in reckoning.items()
    }
    assert abs(truth.theta_rad) > 0.2  # the unequal wheels really curved its path
    assert errors["cal"] < 0.1 * errors["nominal"], errors
