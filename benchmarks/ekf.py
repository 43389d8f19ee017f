"""EKF: time per telemetry frame against filterpy, and UMBmark squares against dead reckoning.

`fleet bench ekf [--json]`. `calibrated`: drift per distance driven before and after
`robot-agent calibrate` on miscalibrated simulated robots (`benchmarks/calibrated.py`).
step_us times one predict + update + pose motion on the inputs
recorded from a UMBmark run; filterpy_step_us runs the same filter written with filterpy on
the same inputs in the same process. The squares use the simulated firmware's default
systematic errors (1 % wheel-radius mismatch, 2 % separation error) plus sensor noise.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from fleet import defaults


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--seed", type=int, default=defaults.SIM_SEED, help="simulated firmware noise seed"
    )
    parser.add_argument("--repeat", type=int, default=5, help="timing repetitions; best kept")
    parser.add_argument(
        "--side-m", type=float, default=4.0, help="UMBmark square side (UMBmark: 4 m)"
    )
    parser.add_argument(
        "--calibration-side-m", type=float, default=4.0,
        help="the calibrated rows: the side of the squares robot-agent calibrate drives",
    )  # fmt: skip
    parser.add_argument(
        "--calibration-runs", type=int, default=5,
        help="the calibrated rows: squares each way, and gyro turns",
    )  # fmt: skip
    parser.add_argument(
        "--circle-s", type=float, default=60.0,
        help="the calibrated rows: how long the robots circle, before and after",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from benchmarks.calibrated import CIRCLE_V_M_S, CIRCLE_W_RAD_S
    from benchmarks.umbmark import drive_square
    from fleet.errors import FleetError
    from robot_agent.ekf import PlanarEkf
    from robot_agent.estimator import TelemetryEstimator

    try:
        from benchmarks.ekf_filterpy import FilterpyPlanarEkf
    except ImportError as err:
        raise FleetError(
            f"the filterpy baseline needs the dev dependencies (uv sync --group dev): {err}"
        ) from err
    if args.repeat < 1:
        raise FleetError("--repeat must be at least 1")
    if not 0.1 <= args.side_m <= 100.0:
        raise FleetError("--side-m must be in 0.1..100")
    if not 0.5 <= args.calibration_side_m <= 100.0 or not 1.0 <= args.circle_s <= 3600.0:
        raise FleetError("--calibration-side-m must be in 0.5..100, --circle-s in 1..3600")
    if not 1 <= args.calibration_runs <= 100:
        raise FleetError("--calibration-runs must be in 1..100")

    cw = drive_square(clockwise=True, seed=args.seed, side_m=args.side_m)
    ccw = drive_square(clockwise=False, seed=args.seed + 1, side_m=args.side_m)

    # Record the EKF's inputs from the clockwise run, then time both filters on them.
    calls: list[tuple[float, tuple[float, float, float], tuple[float, float, float]]] = []

    class Recording(PlanarEkf):
        def step(self, dt_s: float, z: Any, r_diag: tuple[float, float, float]) -> bool:
            calls.append((dt_s, tuple(z), tuple(r_diag)))
            return super().step(dt_s, z, r_diag)

    estimator = TelemetryEstimator(ekf=Recording())
    for telemetry in cw.telemetry:
        estimator.update(telemetry)

    def time_filter(make: type) -> float:
        f = make()
        t0 = time.perf_counter()
        for dt_s, z, r in calls:
            f.step(dt_s, z, r)
        return (time.perf_counter() - t0) / len(calls) * 1e6

    def time_estimator() -> float:
        e = TelemetryEstimator()
        t0 = time.perf_counter()
        for telemetry in cw.telemetry:
            e.update(telemetry)
        return (time.perf_counter() - t0) / len(cw.telemetry) * 1e6

    ours, theirs, whole = [], [], []
    for _ in range(args.repeat):
        ours.append(time_filter(PlanarEkf))
        theirs.append(time_filter(FilterpyPlanarEkf))
        if not args.json:
            whole.append(time_estimator())
    from benchmarks.calibrated import calibrated_rows

    result = {
        "calibrated": calibrated_rows(
            args.calibration_side_m, args.calibration_runs, args.circle_s
        ),
        "step_us": round(min(ours), 2),
        "filterpy_step_us": round(min(theirs), 2),
        "square_cw": {k: round(v, 5) for k, v in cw.figures().items()},
        "square_ccw": {k: round(v, 5) for k, v in ccw.figures().items()},
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"EKF step over {len(calls)} telemetry frames, best of {args.repeat}")
    print(f"  {'this EKF (µs/frame)':<40} {result['step_us']:>10}")
    print(f"  {'filterpy, same filter (µs/frame)':<40} {result['filterpy_step_us']:>10}")
    label = "with odometry + noise model (µs/frame)"
    print(f"  {label:<40} {round(min(whole), 2):>10}")
    square = f"UMBmark {args.side_m:g} m square"
    print(f"{square:<27} odom pos err  EKF pos err  odom θ RMSE  EKF θ RMSE")
    for name in ("square_cw", "square_ccw"):
        f = result[name]
        print(
            f"  {name:<24} {f['odom_final_pos_err_m']:>10.4f} m {f['ekf_final_pos_err_m']:>10.4f} m"
            f" {f['odom_heading_rmse_rad']:>8.4f} rad {f['ekf_heading_rmse_rad']:>8.4f} rad"
        )
    print("calibrated (robot-agent calibrate, simulated): position drift over distance driven,")
    print(f"  circling {CIRCLE_V_M_S:g} m/s at {CIRCLE_W_RAD_S:g} rad/s for {args.circle_s:g} s")
    print(f"  {'robot':<48} {'odom before → after':>20} {'EKF before → after':>20}")
    for row in result["calibrated"]:
        b, a = row["before"], row["after"]
        odom = f"{b['odom_drift_percent']:.2f} → {a['odom_drift_percent']:.2f} %"
        ekf = f"{b['ekf_drift_percent']:.2f} → {a['ekf_drift_percent']:.2f} %"
        print(f"  {row['robot']:<48} {odom:>20} {ekf:>20}")
    return 0
