"""The benchmark commands run and report their documented JSON keys (speed is not asserted)."""

from __future__ import annotations

import argparse
import json
import math

from benchmarks import ekf as ekf_bench
from benchmarks.umbmark import drive_square
from firmware_bridge import bench
from fleet import defaults

FIGURES = {
    "odom_final_pos_err_m",
    "ekf_final_pos_err_m",
    "odom_heading_rmse_rad",
    "ekf_heading_rmse_rad",
}


def _args(module, argv):
    parser = argparse.ArgumentParser()
    parser.add_argument("--json", action="store_true")
    module.add_arguments(parser)
    return parser.parse_args(argv)


def test_serial_bench_json(capsys):
    assert bench.run(_args(bench, ["--json", "--frames", "500", "--repeat", "1"])) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {
        "encode_mb_s",
        "decode_mb_s",
        "command_frame_bytes",
        "telemetry_frame_bytes",
        "decode_vs_1mbaud",
        "decode_vs_1mbaud_frame_chunks",
        "decode_vs_1mbaud_byte_chunks",
    }
    assert result["command_frame_bytes"] == 14 and result["telemetry_frame_bytes"] == 44
    # decode_vs_1mbaud is the decode byte rate over 100,000 B/s (both are rounded).
    assert abs(result["decode_vs_1mbaud"] - result["decode_mb_s"] * 10) < 0.06
    assert result["decode_vs_1mbaud_byte_chunks"] > 0
    assert result["decode_vs_1mbaud_frame_chunks"] > 0


def test_ekf_bench_json(capsys):
    # short squares and a short circle: fast
    argv = ["--json", "--repeat", "1", "--side-m", "0.5", "--calibration-side-m", "1"]
    calibrated = ["--calibration-runs", "1", "--circle-s", "10"]
    assert ekf_bench.run(_args(ekf_bench, [*argv, *calibrated])) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"step_us", "filterpy_step_us", "square_cw", "square_ccw", "calibrated"}
    for row in result["calibrated"]:
        before, after = row["before"], row["after"]
        assert set(before) == set(after) == {"odom_drift_percent", "ekf_drift_percent"}
        # calibrated, both drift less: the encoders' alone by far
        assert after["odom_drift_percent"] < before["odom_drift_percent"] / 5
        assert after["ekf_drift_percent"] < before["ekf_drift_percent"]
    # The figures are those of the UMBmark runs the benchmark drives (seeds 0 and 1).
    for name, clockwise, seed in (("square_cw", True, 0), ("square_ccw", False, 1)):
        assert set(result[name]) == FIGURES
        run = drive_square(clockwise, seed=defaults.SIM_SEED + seed, side_m=0.5)
        assert result[name] == {k: round(v, 5) for k, v in run.figures().items()}
        assert all(math.isfinite(v) and v > 0 for v in result[name].values())
    assert result["step_us"] > 0 and result["filterpy_step_us"] > 0


def test_benches_print_tables(capsys):
    assert bench.run(_args(bench, ["--frames", "200", "--repeat", "1"])) == 0
    assert "decode (MB/s)" in capsys.readouterr().out
