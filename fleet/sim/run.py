"""Run a scenario (or a Monte-Carlo batch of it) and write its results to a folder.

The edge between the pure simulator and the file system: `summary.json`, `trace.npz`
and the plots for one run; `monte-carlo.json` and `monte-carlo.npz` for a batch.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet import defaults
from fleet.errors import FleetError
from fleet.output import output_folder
from fleet.scenario import Scenario
from fleet.sim.metrics import FormationErrors, MetricsAccumulator, RunMetrics
from fleet.sim.simulator import simulate, step_times
from fleet.sim.trace import BlockMetricsSink, Trace, save_trace
from fleet.starts import starts_usable
from fleet.target import target_trajectory

Progress = Callable[[int], None]


def _number(value: Any) -> float | None:
    """JSON has no NaN or inf: never-settled and no-obstacle values become null."""
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass
class RunResult:
    summary: dict[str, Any]
    trace: Trace
    t_s: np.ndarray


def run_scenario(
    scenario: Scenario, out_dir: Path, plot: bool = True, progress: Progress | None = None
) -> RunResult:
    """One run from the scenario's initial poses: summary.json, trace.npz, plots."""
    spec, steps, robots = scenario.formation_spec(), scenario.steps, len(scenario.robots)
    trace_bytes = Trace.bytes_per_robot_step * robots * (steps + 1)
    if trace_bytes > defaults.TRACE_MAX_BYTES:
        raise FleetError(
            f"{scenario.name}: a {steps:,}-step run of {robots} robots needs "
            f"{trace_bytes / 1024**3:.1f} GiB for its trace (at most "
            f"{defaults.TRACE_MAX_BYTES / 1024**3:.0f} GiB); shorten duration_s or lengthen dt_s"
        )
    out_dir = output_folder(out_dir)
    judged = simulate_and_judge(scenario, progress)
    trace, t_s, target_m, errors = judged.trace, judged.t_s, judged.target_m, judged.errors
    summary = _summary(scenario, judged.metrics, judged.wall_s)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    save_trace(
        out_dir / "trace.npz", trace, errors, t_s, target_m, spec.rho_desired_m,
        spec.spacing_rad, scenario.obstacle_set(),
    )  # fmt: skip
    if plot:
        from fleet.sim import plots

        plots.plot_run(out_dir, scenario, t_s, target_m, trace, errors)
    return RunResult(summary, trace, t_s)


@dataclass
class Judged:
    """A simulated run and its errors and metrics (judged on the alive ring)."""

    trace: Trace
    t_s: np.ndarray
    target_m: np.ndarray
    errors: FormationErrors
    metrics: RunMetrics
    wall_s: float


def simulate_and_judge(scenario: Scenario, progress: Progress | None = None) -> Judged:
    """Run the scenario from its initial poses in memory and judge every step."""
    spec, steps = scenario.formation_spec(), scenario.steps
    trace = Trace(steps, (len(scenario.robots),))
    wall_s = simulate(scenario, scenario.initial_poses(), trace, progress=progress)
    t_s = step_times(scenario)
    target_m, _ = target_trajectory(scenario.target, t_s)
    metrics = MetricsAccumulator(spec, scenario.dt_s, steps, (), **_dropouts(scenario, t_s))
    errors = trace.fold(metrics, 0, steps + 1, target_m)
    return Judged(trace, t_s, target_m, errors, metrics.result(), wall_s)


def _dropouts(scenario: Scenario, t_s: np.ndarray) -> dict[str, Any]:
    """What the metrics need to judge each step on the ring its alive robots fly."""
    if not scenario.events:
        return {}
    return {"alive": scenario.alive(t_s), "dropout": scenario.formation.dropout}


def _summary(scenario: Scenario, result: RunMetrics, wall_s: float) -> dict[str, Any]:
    return {
        "scenario": scenario.name,
        "robots": len(scenario.robots),
        "duration_s": scenario.duration_s,
        "dt_s": scenario.dt_s,
        "spacing_law": scenario.formation.spacing_law,
        "repulsion": scenario.control.repulsion,
        "settle_time_s": _number(result.settle_time_s),
        "final": {
            "radius_err_max_m": _number(result.final_radius_err_max_m),
            "spacing_err_max_rad": _number(result.final_spacing_err_max_rad),
            "phase1_err_rad": _number(result.final_phase1_err_rad),
        },
        "min_obstacle_clearance_m": _number(result.min_obstacle_clearance_m),
        "min_robot_separation_m": _number(result.min_robot_separation_m),
        "max_speed_m_s": _number(result.max_speed_m_s),
        "max_turn_rate_rad_s": _number(result.max_turn_rate_rad_s),
        "sim_wall_time_s": wall_s,
        "realtime_factor": scenario.duration_s / wall_s,
    }


def random_initial_poses(
    scenario: Scenario,
    runs: int,
    seed: int,
    annulus_m: tuple[float, float] = defaults.MONTE_CARLO_ANNULUS_M,
) -> np.ndarray:
    """(runs, n, 3) poses uniform (by area) in the annulus around the target's start.

    A run whose start breaks the scenarios' rule (`fleet.starts`: robots closer than twice
    the bias distance, or inside an obstacle) is drawn again from the same stream, so the
    runs that were usable at the first draw keep their poses.
    """
    rng = np.random.default_rng(seed)
    n = len(scenario.robots)
    x0_m, y0_m = scenario.target.position_m
    inner_m, outer_m = annulus_m
    bias_m, obstacles = scenario.control.bias_m, scenario.obstacle_set()

    def draw(count: int) -> np.ndarray:
        radius_m = np.sqrt(rng.uniform(inner_m**2, outer_m**2, (count, n)))
        bearing_rad = rng.uniform(-np.pi, np.pi, (count, n))
        heading_rad = rng.uniform(-np.pi, np.pi, (count, n))
        return np.stack(
            (x0_m + radius_m * np.cos(bearing_rad), y0_m + radius_m * np.sin(bearing_rad),
             heading_rad),
            axis=-1,
        )  # fmt: skip

    poses = draw(runs)
    for _ in range(defaults.MONTE_CARLO_REDRAWS_MAX):
        bad = np.flatnonzero(~starts_usable(poses, bias_m, obstacles))
        if not len(bad):
            return poses
        poses[bad] = draw(len(bad))
    raise FleetError(
        f"no usable start for {len(bad)} of {runs} Monte-Carlo runs in "
        f"{defaults.MONTE_CARLO_REDRAWS_MAX} draws: {n} robots do not fit {2 * bias_m:g} m "
        f"apart and outside the obstacles in the {inner_m:g}–{outer_m:g} m annulus"
    )


def run_monte_carlo(
    scenario: Scenario, runs: int, seed: int, out_dir: Path, plot: bool = True,
    progress: Progress | None = None,
) -> dict[str, Any]:  # fmt: skip
    """`runs` runs from random initial poses, stepped together: monte-carlo.json/.npz."""
    if runs < 1:
        raise FleetError(f"--monte-carlo needs at least 1 run, got {runs}")
    out_dir = output_folder(out_dir)
    steps, t_s = scenario.steps, step_times(scenario)
    target_m, _ = target_trajectory(scenario.target, t_s)
    metrics = MetricsAccumulator(
        scenario.formation_spec(), scenario.dt_s, steps, (runs,), **_dropouts(scenario, t_s)
    )
    sink = BlockMetricsSink(metrics, target_m, (runs, len(scenario.robots)))
    poses = random_initial_poses(scenario, runs, seed)
    wall_s = simulate(scenario, poses, sink, progress=progress)
    result = metrics.result()

    settle_s = result.settle_time_s
    settled = np.isfinite(settle_s)
    percentile = (
        (lambda q: _number(np.percentile(settle_s[settled], q)))
        if settled.any()
        else (lambda q: None)
    )
    report = {
        "scenario": scenario.name,
        "robots": len(scenario.robots),
        "runs": runs,
        "seed": seed,
        "duration_s": scenario.duration_s,
        "dt_s": scenario.dt_s,
        "spacing_law": scenario.formation.spacing_law,
        "settled_fraction": float(settled.mean()),
        "settle_time_s": {"p50": percentile(50), "p90": percentile(90), "max": percentile(100)},
        "min_obstacle_clearance_m": _number(result.min_obstacle_clearance_m.min()),
        "min_robot_separation_m": _number(result.min_robot_separation_m.min()),
        "max_speed_m_s": _number(result.max_speed_m_s.max()),
        "max_turn_rate_rad_s": _number(result.max_turn_rate_rad_s.max()),
        "sim_wall_time_s": wall_s,
        "robot_steps_per_s": runs * len(scenario.robots) * (steps + 1) / wall_s,
    }
    (out_dir / "monte-carlo.json").write_text(json.dumps(report, indent=2) + "\n")
    np.savez_compressed(
        out_dir / "monte-carlo.npz",
        initial_pose=poses,
        settle_time_s=settle_s,
        final_radius_err_max_m=result.final_radius_err_max_m,
        final_spacing_err_max_rad=result.final_spacing_err_max_rad,
        final_phase1_err_rad=result.final_phase1_err_rad,
        min_obstacle_clearance_m=result.min_obstacle_clearance_m,
        min_robot_separation_m=result.min_robot_separation_m,
    )
    if plot:
        from fleet.sim import plots

        plots.plot_monte_carlo(out_dir, scenario, settle_s)
    return report
