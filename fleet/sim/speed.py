"""Simulator speed: robot-steps per second, vectorised against a per-robot Python loop.

The measurements behind `fleet bench sim` (see fleet/sim/bench.py for the command).

The baseline is the straightforward way to write a simulator: a Python loop over the
robots that calls `fleet.formation.robot_command` (the same law) with the neighbours
found by checking every other robot, then integrates that robot. Both run in this
process on the same formations, so the ratio is what the vectorisation buys; every
figure is the best of `ROUNDS` runs, the two sides alternating.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from fleet import defaults
from fleet.formation import robot_command
from fleet.kinematics import unicycle_step
from fleet.scenario import Scenario
from fleet.sim.allocator import retain_freed_memory
from fleet.sim.run import random_initial_poses
from fleet.sim.simulator import NullSink, simulate, step_times
from fleet.target import target_trajectory

ARC_SPACING_M = 1.0  # between neighbours on one circle, so density stays constant with n
RING_GAP_M = 0.8


def bench_scenario(robots: int, seed: int = 1) -> tuple[Scenario, np.ndarray]:
    """n robots on concentric circles about 1 m apart, starting at random in a disc."""
    radii, spacings = [], []
    ring = 0
    while len(radii) < robots:
        radius_m = 1.0 + RING_GAP_M * ring
        on_ring = min(max(1, int(2 * math.pi * radius_m / ARC_SPACING_M)), robots - len(radii))
        radii += [radius_m] * on_ring
        spacings += [2 * math.pi / on_ring] * on_ring
        ring += 1
    rng = np.random.default_rng(seed)
    disc_m = radii[-1] + 2.0

    def draw(count: int) -> np.ndarray:
        r_m = disc_m * np.sqrt(rng.uniform(0.0, 1.0, count))
        bearing = rng.uniform(-math.pi, math.pi, count)
        heading = rng.uniform(-math.pi, math.pi, count)
        return np.stack((r_m * np.cos(bearing), r_m * np.sin(bearing), heading), -1)

    poses = draw(robots)
    # a start the scenario rule refuses (fleet.starts): draw the later robot of each pair
    # that is too close again, from the same stream
    for _ in range(defaults.MONTE_CARLO_REDRAWS_MAX):
        z = poses[:, 0] + 1j * poses[:, 1]
        close = np.abs(z[:, None] - z[None, :]) < 2.0 * defaults.BIAS_M
        np.fill_diagonal(close, False)
        later = np.flatnonzero(np.triu(close).any(axis=0))
        if not len(later):
            break
        poses[later] = draw(len(later))
    scenario = Scenario.model_validate(
        {
            "name": f"bench-{robots}",
            "duration_s": 60.0,
            "dt_s": 0.01,
            "formation": {"radii_m": radii, "spacings_rad": spacings, "phase1_rad": 0.0},
            "target": {"position_m": [0.0, 0.0]},
            "robots": [{"pose": list(p)} for p in poses],
            "obstacles": [
                {"position_m": [disc_m * 0.5, 0.3]},
                {"position_m": [-disc_m * 0.4, -0.6]},
            ],
        }
    )
    return scenario, poses


def vectorised_rate(scenario: Scenario, poses: np.ndarray, steps: int) -> float:
    """Robot-steps per second of `simulate` from `poses` (..., n, 3), nothing recorded."""
    wall_s = simulate(scenario, poses, NullSink(), steps=steps)
    return poses[..., 0].size * (steps + 1) / wall_s


def baseline_run(scenario: Scenario, poses: np.ndarray, steps: int) -> tuple[np.ndarray, float]:
    """The per-robot Python loop over one formation `poses` (n, 3), stepped like
    `simulate`: commands at steps 0..steps, integration after all but the last.
    Returns the final poses and the loop's wall time, s."""
    spec, gains = scenario.formation_spec(), scenario.gains()
    obstacles = [(o.position_m, o.radius_m) for o in scenario.obstacles]
    t_s = step_times(scenario, steps)
    target, target_velocity = target_trajectory(scenario.target, t_s)
    x, y, theta = (list(column) for column in poses.T)
    robots, d_m, rho0_m = len(x), gains.bias_m, gains.rho0_m
    start = time.perf_counter()
    for k in range(steps + 1):
        bias = [
            (x[i] + d_m * math.cos(theta[i]), y[i] + d_m * math.sin(theta[i]))
            for i in range(robots)
        ]
        commands = []
        for i in range(robots):
            repellers = [p for (p, r) in obstacles]
            radii = [r for (p, r) in obstacles]
            for j, other in enumerate(bias):
                if j != i and math.dist(bias[i], other) <= rho0_m:
                    repellers.append(other)
                    radii.append(0.0)
            commands.append(
                robot_command(
                    i, (x[i], y[i], theta[i]), (target[k].real, target[k].imag),
                    (target_velocity[k].real, target_velocity[k].imag), t_s[k], spec, gains,
                    front_bias_m=bias[i - 1], repellers_m=repellers, repeller_radii_m=radii,
                )
            )  # fmt: skip
        if k == steps:
            break
        for i, command in enumerate(commands):
            position, theta[i] = unicycle_step(
                complex(x[i], y[i]), theta[i], command.v_m_s, command.w_rad_s, scenario.dt_s
            )
            x[i], y[i] = position.real, position.imag
    wall_s = time.perf_counter() - start
    return np.array([x, y, theta]).T, wall_s


def baseline_rate(scenario: Scenario, poses: np.ndarray, steps: int) -> float:
    """Robot-steps per second of the per-robot loop from `poses` (n, 3)."""
    _, wall_s = baseline_run(scenario, poses, steps)
    return len(poses) * (steps + 1) / wall_s


# (robots, vectorised steps, baseline steps): a few baseline steps are enough at large n
CASES = ((5, 3000, 300), (50, 1000, 20), (500, 200, 2))
BATCH_RUNS, BATCH_STEPS, BATCH_BASELINE_RUNS, BATCH_BASELINE_STEPS = 1000, 300, 3, 100
ROUNDS = 3  # the machine is shared: each figure is the best of this many, interleaved


def _best_of_rounds(
    vectorised: Callable[[], float], baseline: Callable[[], float]
) -> dict[str, float]:
    rates: list[float] = []
    baselines: list[float] = []
    for _ in range(ROUNDS):
        rates.append(vectorised())
        baselines.append(baseline())
    return {"robot_steps_per_s": max(rates), "baseline_robot_steps_per_s": max(baselines)}


def measure() -> dict[str, Any]:
    """Every figure of `fleet bench sim --json`."""
    retain_freed_memory()  # as `fleet sim` does before stepping
    results: dict[str, Any] = {}
    for robots, steps, baseline_steps in CASES:
        scenario, poses = bench_scenario(robots)
        results[f"robots_{robots}"] = _best_of_rounds(
            lambda: vectorised_rate(scenario, poses, steps),  # noqa: B023 (called at once)
            lambda: baseline_rate(scenario, poses, baseline_steps),  # noqa: B023
        )
    from fleet.scenario_files import load_scenario

    case = load_scenario("paper-case-1")
    poses = random_initial_poses(case, BATCH_RUNS, seed=7)

    def batch_baseline() -> float:  # the median over a few runs' starts
        return float(np.median([
            baseline_rate(case, poses[r], BATCH_BASELINE_STEPS)
            for r in range(BATCH_BASELINE_RUNS)
        ]))  # fmt: skip

    results[f"batch_{BATCH_RUNS}x5"] = _best_of_rounds(
        lambda: vectorised_rate(case, poses, BATCH_STEPS), batch_baseline
    )
    one_run_s = min(simulate(case, case.initial_poses(), NullSink()) for _ in range(ROUNDS))
    results["paper_case_1_realtime_factor"] = case.duration_s / one_run_s
    return results
