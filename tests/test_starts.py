"""Starts that cannot be meant are refused, naming the robots, in scenarios and missions;
Monte-Carlo draws them again until they are usable."""

import numpy as np
import pytest
from pydantic import ValidationError

from fleet.errors import FleetError
from fleet.formation import Obstacles
from fleet.messages import Mission
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.run import random_initial_poses
from fleet.starts import start_problems, starts_usable

ONE_OBSTACLE = Obstacles(np.array([1.0 + 1.0j]), np.array([0.5]))


def test_a_usable_start_has_no_problems():
    poses = [(0.0, 0.0, 0.0), (0.2, 0.0, 1.0), (3.0, 3.0, 0.0)]
    assert start_problems(poses, 0.1, ONE_OBSTACLE) == []
    assert starts_usable(np.array(poses)[None], 0.1, ONE_OBSTACLE).tolist() == [True]


def test_each_problem_names_its_robots():
    poses = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (1.2, 1.0, 0.0), (5.0, 5.0, 0.0)]
    problems = start_problems(poses, 0.1, ONE_OBSTACLE, names=["r1", "r2", "r3", "r4"])
    assert problems == [
        "r1 and r2 start 0.1 m apart, closer than twice the bias distance (0.2 m)",
        "r3 starts inside obstacle 1 (0.3 m within its radius of 0.5 m)",
    ]
    assert starts_usable(np.array(poses)[None], 0.1, ONE_OBSTACLE).tolist() == [False]


def test_the_batch_rule_agrees_with_the_one_that_names_problems():
    rng = np.random.default_rng(3)
    poses = np.concatenate(
        (rng.uniform(-1.5, 3.0, (400, 4, 2)), rng.uniform(-3, 3, (400, 4, 1))), axis=-1
    )
    batch = starts_usable(poses, 0.3, ONE_OBSTACLE)
    single = [not start_problems(p, 0.3, ONE_OBSTACLE) for p in poses]
    assert batch.tolist() == single
    assert 0 < batch.sum() < len(batch)  # both kinds occur


def test_a_mission_with_an_unusable_start_is_refused():
    mission = mission_from_scenario(load_scenario("paper-case-1"), 0.0)
    assert mission.initial_poses is not None
    poses = dict(mission.initial_poses)
    x_m, y_m, _ = poses["r1"]
    poses["r3"] = (x_m + 0.05, y_m, 0.0)
    data = mission.model_dump()
    data["initial_poses"] = poses
    with pytest.raises(ValidationError, match=r"initial_poses: r1 and r3 start 0\.05 m apart"):
        Mission.model_validate(data)


def test_monte_carlo_redraws_unusable_starts_and_keeps_the_usable_ones():
    scenario = load_scenario("paper-case-1")
    bias_m, obstacles = scenario.control.bias_m, scenario.obstacle_set()
    poses = random_initial_poses(scenario, 200, 7)
    assert starts_usable(poses, bias_m, obstacles).all()
    # the same stream with a rule that never refuses: the first draw as it was
    loose = scenario.model_copy(
        update={"control": scenario.control.model_copy(update={"bias_m": 1e-9}),
                "obstacles": []}
    )  # fmt: skip
    first = random_initial_poses(loose, 200, 7)
    usable_at_first = starts_usable(first, bias_m, obstacles)
    assert 0 < (~usable_at_first).sum() < 20  # seed 7 draws a few unusable starts
    assert np.array_equal(poses[usable_at_first], first[usable_at_first])
    assert not np.array_equal(poses[~usable_at_first], first[~usable_at_first])


def test_monte_carlo_that_cannot_fit_the_robots_says_so():
    scenario = load_scenario("paper-case-1")
    crowded = scenario.model_copy(
        update={"control": scenario.control.model_copy(update={"bias_m": 5.0})}
    )
    with pytest.raises(FleetError, match=r"no usable start for .* Monte-Carlo runs"):
        random_initial_poses(crowded, 3, 0)


def test_a_crowded_start_names_the_first_few_problems_and_counts_the_rest():
    problems = start_problems([(0.0, 0.0, 0.0)] * 20, 0.1, Obstacles.none())
    assert len(problems) == 6
    assert (
        problems[0]
        == "robot 1 and robot 2 start 0 m apart, closer than twice the bias distance (0.2 m)"
    )
    assert problems[-1] == "and 185 more such problems"


def test_a_pile_of_robots_is_counted_whole_but_written_out_in_a_few_lines():
    n = 400
    obstacles = Obstacles(np.array([0.0 + 0.0j]), np.array([1.0]))
    problems = start_problems(np.zeros((n, 3)), 0.1, obstacles)
    assert len(problems) == 6 and problems[0].startswith("robot 1 and robot 2 start 0 m apart")
    pairs, inside = n * (n - 1) // 2, n
    assert problems[-1] == f"and {pairs + inside - 5} more such problems"
    # obstacles are reported after the pairs, as many as the five lines leave room for
    few = start_problems(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]), 0.1, obstacles)
    assert few == ["robot 1 starts inside obstacle 1 (1 m within its radius of 1 m)"]
