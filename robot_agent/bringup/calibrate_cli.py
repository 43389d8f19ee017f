"""`robot-agent calibrate`'s report and what it writes into the robot config."""

from __future__ import annotations

import argparse
import json
import math

from fleet import defaults
from fleet.errors import FleetError
from robot_agent.bringup.calibrate import Calibration, CalibrationPlan, Calibrator
from robot_agent.bringup.operator import Operator, PoseMeasure
from robot_agent.bringup.session import DriveSession
from robot_agent.bringup.umbmark import UmbmarkFigures, for_config
from robot_agent.config import RobotAgentConfig


def run_calibrate(
    args: argparse.Namespace, config: RobotAgentConfig, session: DriveSession,
    operator: Operator, measure: PoseMeasure,
) -> int:  # fmt: skip
    if not args.side_m > 0 or not math.isfinite(args.side_m):
        raise FleetError(f"--side-m {args.side_m}: must be a positive length in metres")
    if args.side_m < defaults.CALIBRATION_SIDE_MIN_M:
        raise FleetError(
            f"--side-m {args.side_m:g}: at least {defaults.CALIBRATION_SIDE_MIN_M:g} m (a "
            "smaller square's end errors are the robot's stopping, not its wheels)"
        )
    if args.runs < 1:
        raise FleetError(f"--runs {args.runs}: at least one square each way")
    plan = CalibrationPlan(side_m=args.side_m, runs=args.runs, verify=not args.no_verify)
    gyro_sign = -1.0 if config.imu.mounted_upside_down else 1.0
    calibration = Calibrator(session, operator, measure, plan, gyro_sign).run()
    changes = config_changes(calibration)
    if args.json:
        print(json.dumps(calibration_json(calibration, changes), indent=2))
    else:
        print(report(calibration))
    if args.dry_run:
        operator.say("\n--dry-run: nothing written")
        return 0
    from robot_agent.bringup.config_edit import update_robot_config

    summary = update_robot_config(args.config, changes)
    operator.say(f"\nwrote into {args.config}:\n{summary}")
    return 0


def config_changes(calibration: Calibration) -> dict[str, dict[str, object]]:
    return {
        **calibration.corrections.config_updates(),
        "imu": {"gyro_scale": for_config(calibration.gyro_scale)},
    }


def _figures(figures: UmbmarkFigures) -> dict[str, object]:
    return {
        "cw_centre_m": list(figures.cw_centre_m),
        "ccw_centre_m": list(figures.ccw_centre_m),
        "e_max_syst_m": figures.e_max_syst_m,
    }


def calibration_json(
    calibration: Calibration, changes: dict[str, dict[str, object]]
) -> dict[str, object]:
    c = calibration.corrections
    return {
        "before": _figures(calibration.before),
        "after": None if calibration.after is None else _figures(calibration.after),
        "ed": c.ed,
        "eb": c.eb,
        "alpha_rad": c.alpha_rad,
        "beta_rad": c.beta_rad,
        "gyro_scale": calibration.gyro_scale,
        "corrections": changes,
    }


def _figure_lines(label: str, figures: UmbmarkFigures) -> list[str]:
    (xc, yc), (xa, ya) = figures.cw_centre_m, figures.ccw_centre_m
    return [
        f"  {label}: clockwise centre ({xc:+.3f}, {yc:+.3f}) m, counter-clockwise "
        f"({xa:+.3f}, {ya:+.3f}) m; E_max,syst {figures.e_max_syst_m:.3f} m",
    ]


def report(calibration: Calibration) -> str:
    c, g = calibration.corrections, calibration.geometry
    lines = ["", "UMBmark (end errors: measured − odometry, in the start frame)"]
    lines += _figure_lines("before", calibration.before)
    if calibration.after is not None:
        lines += _figure_lines("after ", calibration.after)
        ratio = calibration.after.e_max_syst_m / calibration.before.e_max_syst_m
        lines.append(f"  after / before: {ratio:.4f}")
    lines += [
        "",
        f"wheel diameters: Ed = D_R/D_L = {c.ed:.5f} ({(c.ed - 1) * 100:+.2f} %), "
        f"a leg curves β = {math.degrees(c.beta_rad):+.2f}°",
        f"wheelbase: Eb = {c.eb:.5f} ({(c.eb - 1) * 100:+.2f} %), a corner turns "
        f"90° − α, α = {math.degrees(c.alpha_rad):+.2f}°",
        f"  [wheels] left_wheel_radius_multiplier {g.left_wheel_radius_multiplier:g} → "
        f"{c.left_wheel_radius_multiplier:.6g}",
        f"  [wheels] right_wheel_radius_multiplier {g.right_wheel_radius_multiplier:g} → "
        f"{c.right_wheel_radius_multiplier:.6g}",
        f"  [wheels] wheel_separation_m {g.wheel_separation_m:g} → {c.wheel_separation_m:.6g}",
        f"gyro: it reads {calibration.gyro_scale:.5f} of the true rate "
        f"({(calibration.gyro_scale - 1) * 100:+.2f} %) over {len(calibration.turns)} turns",
        f"  [imu] gyro_scale → {calibration.gyro_scale:.6g}",
    ]
    return "\n".join(lines)
