"""`fleet scenarios` and `fleet sim`, run as a user runs them: files written, errors clean."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fleet.cli import main
from fleet.scenario_files import builtin_names
from fleet.sim_cli import speed_text

SUMMARY_KEYS = {
    "scenario", "robots", "duration_s", "dt_s", "settle_time_s", "final", "min_obstacle_clearance_m",
    "min_robot_separation_m", "max_speed_m_s", "max_turn_rate_rad_s", "sim_wall_time_s",
}  # fmt: skip
PANELS = {
    "trajectories",
    "phase_error",
    "distance_errors",
    "spacing_errors",
    "linear_speeds",
    "angular_speeds",
}


def test_scenarios_lists_every_builtin(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in builtin_names():
        assert name in out


def test_sim_writes_summary_arrays_and_the_six_panels(tmp_path, capsys):
    out_dir = tmp_path / "run"
    assert main(["sim", "paper-exp-1", "--out", str(out_dir)]) == 0
    assert "settle time" in capsys.readouterr().out
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary.keys() >= SUMMARY_KEYS
    assert set(summary["final"]) == {"radius_err_max_m", "spacing_err_max_rad", "phase1_err_rad"}
    assert summary["scenario"] == "paper-exp-1" and summary["robots"] == 3
    pngs = {p.stem for p in out_dir.glob("*.png")}
    assert pngs >= PANELS
    for png in out_dir.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    trace = np.load(out_dir / "trace.npz")
    steps = round(summary["duration_s"] / summary["dt_s"]) + 1
    assert trace["pose"].shape == (steps, 3, 3)
    assert trace["radius_err_m"].shape == (steps, 3)
    assert trace["target_m"].shape == (steps, 2)
    # the summary is computed from the same steps that were saved
    assert np.abs(trace["radius_err_m"][-1]).max() == pytest.approx(
        summary["final"]["radius_err_max_m"]
    )
    assert np.abs(trace["v_m_s"]).max() == pytest.approx(summary["max_speed_m_s"])


def test_sim_from_a_file_with_no_plot_and_law_override(tmp_path):
    source = tmp_path / "mine.toml"
    from importlib import resources

    source.write_text(resources.files("fleet.scenarios").joinpath("paper-exp-2.toml").read_text().replace(
        'name = "paper-exp-2"\n', ""
    ))  # fmt: skip
    out_dir = tmp_path / "x"
    assert (
        main(["sim", str(source), "--out", str(out_dir), "--no-plot", "--spacing-law", "neighbour"])
        == 0
    )
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["scenario"] == "mine" and summary["spacing_law"] == "neighbour"
    assert not list(out_dir.glob("*.png"))


def test_monte_carlo_report(tmp_path):
    out_dir = tmp_path / "mc"
    assert (
        main(["sim", "paper-exp-3", "--monte-carlo", "12", "--seed", "7", "--out", str(out_dir)])
        == 0
    )
    report = json.loads((out_dir / "monte-carlo.json").read_text())
    assert report["runs"] == 12
    assert 0.0 <= report["settled_fraction"] <= 1.0
    assert set(report["settle_time_s"]) == {"p50", "p90", "max"}
    assert report["sim_wall_time_s"] > 0
    for key in ("min_obstacle_clearance_m", "min_robot_separation_m"):
        assert report[key] is not None
    per_run = np.load(out_dir / "monte-carlo.npz")
    assert per_run["settle_time_s"].shape == (12,)
    settled = per_run["settle_time_s"][np.isfinite(per_run["settle_time_s"])]
    assert report["settled_fraction"] == pytest.approx(len(settled) / 12)
    assert (out_dir / "settle-times.png").exists()
    # the same seed gives the same runs
    again = tmp_path / "again"
    assert (
        main(
            [
                "sim",
                "paper-exp-3",
                "--monte-carlo",
                "12",
                "--seed",
                "7",
                "--out",
                str(again),
                "--no-plot",
            ]
        )
        == 0
    )
    assert np.array_equal(
        np.load(again / "monte-carlo.npz")["initial_pose"], per_run["initial_pose"]
    )


def test_monte_carlo_runs_match_single_runs(tmp_path):
    """Stepping runs together gives each run exactly what it gets alone."""
    from fleet.scenario_files import load_scenario
    from fleet.sim.run import random_initial_poses, run_monte_carlo, run_scenario

    scenario = load_scenario("paper-case-1")
    report = run_monte_carlo(scenario, 3, 5, tmp_path / "mc", plot=False)
    poses = random_initial_poses(scenario, 3, 5)
    batch = np.load(tmp_path / "mc" / "monte-carlo.npz")
    for run in range(3):
        data = scenario.model_dump()
        data["robots"] = [{"pose": [float(value) for value in pose]} for pose in poses[run]]
        alone = type(scenario).model_validate(data)
        summary = run_scenario(alone, tmp_path / f"r{run}", plot=False).summary
        expected = summary["settle_time_s"]
        got = batch["settle_time_s"][run]
        assert (expected is None and np.isnan(got)) or got == pytest.approx(expected)
    assert report["runs"] == 3


def test_bad_file_exits_nonzero_with_one_message_and_no_traceback(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("duration_s = 1.0\n")
    done = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "sim", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert str(path) in done.stderr and "dt_s: missing" in done.stderr


def test_bad_monte_carlo_count(tmp_path, capsys):
    assert main(["sim", "paper-exp-1", "--monte-carlo", "0", "--out", str(tmp_path)]) == 2
    assert "at least 1 run" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("duration", "complaint"),
    [("-1", "greater than 0"), ("nan", "finite"), ("0.013", "whole number")],
)
def test_a_bad_duration_override_is_one_clear_error(tmp_path, capsys, duration, complaint):
    args = ["sim", "paper-case-1", "--duration-s", duration, "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"--duration-s {duration}" in err and complaint in err and "Traceback" not in err


def test_progress_bar_only_on_a_terminal_and_only_for_long_runs(monkeypatch):
    from fleet import sim_cli

    with sim_cli._ProgressBar(100, 10**9, "x") as progress:
        assert progress is None  # pytest's stderr is not a terminal
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    with sim_cli._ProgressBar(100, 10, "x") as progress:
        assert progress is None  # a short run
    with sim_cli._ProgressBar(100, 10**9, "x") as progress:
        assert callable(progress)
        progress(50)


def test_large_formation_separation_is_exact_below_rho0(tmp_path):
    """Above DENSE_PAIRS_MAX_ROBOTS the spatial index supplies separations: exact below rho0."""
    from fleet.formation import DENSE_PAIRS_MAX_ROBOTS
    from fleet.scenario import Scenario
    from fleet.sim.run import run_scenario
    from fleet.sim.speed import bench_scenario

    scenario, _ = bench_scenario(120)
    assert len(scenario.robots) > DENSE_PAIRS_MAX_ROBOTS  # the spatial index is in use
    scenario = Scenario.model_validate({**scenario.model_dump(), "duration_s": 0.5})
    result = run_scenario(scenario, tmp_path, plot=False)
    bias = result.trace.bias_m
    brute = min(
        (np.abs(step[:, None] - step[None, :]) + np.diag(np.full(120, np.inf))).min()
        for step in bias
    )
    # The formation is dense enough that some pair comes within rho0, so the index's
    # separation is a number, and the one every pair gives.
    assert brute <= scenario.control.rho0_m
    assert result.summary["min_robot_separation_m"] == pytest.approx(brute)


def test_mcap_is_refused_where_it_would_not_record_one_run(tmp_path, capsys):
    for extra, said in (
        (["--monte-carlo", "3"], "not a Monte-Carlo batch"),
        (["--distributed"], "a distributed run records run.mcap"),
    ):
        assert main(["sim", "paper-case-1", "--mcap", "--out", str(tmp_path), *extra]) == 2
        assert said in capsys.readouterr().err
    assert not (tmp_path / "run.mcap").exists()
    assert main(["sim", "paper-case-1", "--distributed", "--view", "nowhere",
                 "--out", str(tmp_path)]) == 2  # fmt: skip
    assert "--view 'nowhere': expected HOST:PORT" in capsys.readouterr().err


def test_a_view_backlog_below_one_is_refused_before_any_process_starts(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:  # refused by the parser, as in ground-station
        main(["sim", "paper-case-1", "--distributed", "--view", "127.0.0.1:0",
              "--view-backlog", "0", "--out", str(tmp_path)])  # fmt: skip
    assert exit_.value.code == 2
    assert "argument --view-backlog: must be from 1 to 1000000, got 0" in capsys.readouterr().err
    assert not (tmp_path / "run.mcap").exists()


def test_the_speed_keeps_a_tenth_where_it_matters():
    # a lockstep fleet at 2.84× must not read as 3×, the aim it would then seem to meet
    assert speed_text(2.84) == "2.8× real time"
    assert speed_text(512.4) == "512× real time"


def test_a_run_too_big_for_memory_is_one_clear_error(tmp_path, capsys):
    argv = ["sim", "paper-exp-1", "--monte-carlo", "100000000000", "--no-plot"]
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert "not enough memory for this run" in capsys.readouterr().err


@pytest.mark.parametrize(("extra", "said"), [
    (["--backend", "sim-pty", "--speedup", "max"], "sim-pty runs in real time only"),
    (["--backend", "sim-pty", "--speedup", "3"], "sim-pty runs in real time only"),
])  # fmt: skip
def test_a_distributed_run_it_cannot_make_is_refused_before_any_process_starts(
    tmp_path, capsys, extra, said
):
    out = tmp_path / "out"
    assert main(["sim", "paper-case-1", "--distributed", "--out", str(out), *extra]) == 2
    assert said in capsys.readouterr().err
    assert not (out / "firmware").exists() and not (out / "summary.json").exists()


def test_a_clock_offset_names_a_robot_of_the_scenario_and_runs_in_real_time_only():
    from fleet.errors import FleetError
    from fleet.scenario_files import load_scenario
    from fleet.sim.distributed import DistributedOptions, _clock_offsets_of
    from fleet.sim_cli import _clock_offsets

    assert _clock_offsets(["r2=0.2", "r3=-1"]) == (("r2", 0.2), ("r3", -1.0))
    for bad in ("r2", "r2=soon", "=0.2", "r2=nan"):
        with pytest.raises(FleetError, match="--clock-offset takes ID=SECONDS"):
            _clock_offsets([bad])
    scenario = load_scenario("paper-case-1")
    assert _clock_offsets_of(scenario, DistributedOptions(clock_offsets=(("r2", 0.2),))) == {
        "r2": 0.2
    }
    with pytest.raises(FleetError, match="the scenario's robots are r1"):
        _clock_offsets_of(scenario, DistributedOptions(clock_offsets=(("r9", 0.2),)))
    with pytest.raises(FleetError, match="real time only"):
        _clock_offsets_of(scenario, DistributedOptions(clock_offsets=(("r2", 0.2),), speedup=None))


@pytest.mark.parametrize(
    "argv, complaint",
    [
        (["bench", "links", "--profiles", "wlan-good,wlan-bad"], "wlan-bad"),
        (["bench", "links", "--transports", "tcp,carrier-pigeon"], "unknown transport"),
        (["bench", "links", "--transports", ","], "each need one name at least"),
        (["bench", "links", "--duration-s", "0"], "--duration-s must be more than 0"),
        (["bench", "links", "--estop-rounds", "-1"], "--estop-rounds must be 0 or more"),
        (["bench", "links", "--handover-only", "--handover-at-s", "0"], "needs a handover"),
        (["bench", "links", "--scenario", "paper-case-9"], "paper-case-9"),
        (["sim", "paper-exp-1", "--distributed", "--estop-rounds", "-2"], "0 or more, not -2"),
        (["sim", "paper-exp-1", "--distributed", "--link-transport", "quic"], "--link-profile"),
        (["bench", "links", "--link-stream-hz", "-5"], "--link-stream-hz must be a positive"),
        (["bench", "links", "--link-tcp", "Cubic;"], "--link-tcp must name a TCP congestion"),
        (["bench", "links", "--link-rto-min-ms", "-1"], "--link-rto-min-ms must be a whole"),
        (
            [
                "sim",
                "paper-exp-1",
                "--distributed",
                "--link-profile",
                "wlan-good",
                "--link-stream-hz",
                "nan",
            ],
            "--link-stream-hz must be a positive",
        ),
    ],
)
def test_a_bad_links_run_is_refused_before_anything_starts(argv, complaint, tmp_path, capsys):
    """Each run of `fleet bench links` takes a minute: a wrong name or figure anywhere in
    its arguments is said at once, in one line, with no traceback (and so for `fleet sim`'s
    link options), whether or not this machine can emulate links."""
    if argv[0] == "sim":
        argv = [*argv, "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert complaint in err and "Traceback" not in err, err
