"""`fleet bench scale`'s own arithmetic, on made-up states: the close pairs it counts as
unheard, its arguments, how it keeps the best of several runs, and which agents a
baseline Python runs."""

import argparse
import sys

import pytest

from fleet.errors import FleetError
from fleet.messages import RobotState
from fleet.sim.distributed import DistributedOptions, agent_command
from fleet.sim.scale_bench import (
    _best,
    _sizes,
    add_arguments,
    baseline_half,
    cpu_figures,
    run,
    unheard_close_ticks,
)


def state(robot_id, tick, x_m, heard):
    return RobotState(
        robot_id=robot_id, seq=tick, stamp_s=tick * 0.02, x_m=x_m, y_m=0.0, theta_rad=0.0,
        bias_x_m=x_m, bias_y_m=0.0, phase_rad=None, radius_m=None, v_m_s=0.0, w_rad_s=0.0,
        mode="running", reason="", front_id=None, target_age_s=None, link="connected",
        rejected=0, deadline_misses=0, sim_tick=tick, full_rate_ids=heard,
    )  # fmt: skip


def test_a_pair_within_rho0_counts_unless_each_heard_the_other_two_ticks_before():
    states = [
        state("r1", 0, 0.0, []), state("r2", 0, 2.0, []),  # far apart, hearing nobody
        state("r1", 1, 0.0, ["r2"]), state("r2", 1, 1.0, []),
        state("r1", 2, 0.0, ["r2"]), state("r2", 2, 0.8, []),
        state("r1", 3, 0.0, ["r2"]), state("r2", 3, 0.4, ["r1"]),  # within 0.5 m
        state("r1", 4, 0.0, ["r2"]), state("r2", 4, 0.3, ["r1"]),
    ]  # fmt: skip
    unheard, closest_m = unheard_close_ticks(states, 0.5)
    # tick 3: r1 (at tick 1) heard r2, r2 (at tick 1) did not hear r1; tick 4: r2 had
    # not at tick 2 either; so two agent ticks
    assert unheard == 2 and closest_m == pytest.approx(0.3)
    # without a roster an agent hears everyone: nothing is unheard
    everyone = [s.model_copy(update={"full_rate_ids": None}) for s in states]
    assert unheard_close_ticks(everyone, 0.5) == (0, pytest.approx(0.3))


def test_its_arguments_are_checked_before_any_fleet_starts():
    assert _sizes("5,10, 50") == [5, 10, 50]
    for bad in ("", "five", "1", "5,500"):
        with pytest.raises(FleetError, match="--sizes"):
            _sizes(bad)


def test_the_best_of_several_runs_is_the_least_cost_and_the_most_speed_and_the_worst_miss():
    one = {"cpu_ms_per_agent_tick": 1.2, "tick_p50_ms": 0.8, "tick_p99_ms": 1.5,
           "router_cpu_percent": 10.0, "agent_rss_mb": 50.0, "lockstep_realtime_factor": 2.0,
           "unheard_close_ticks": 0, "min_separation_m": 0.7,
           "min_true_separation_m": 0.5}  # fmt: skip
    two = dict(one, cpu_ms_per_agent_tick=1.0, lockstep_realtime_factor=2.5,
               unheard_close_ticks=3, min_separation_m=0.6, agent_rss_mb=55.0)  # fmt: skip
    best = _best([one, two])
    assert best["cpu_ms_per_agent_tick"] == 1.0 and best["agent_rss_mb"] == 50.0
    assert best["lockstep_realtime_factor"] == 2.5
    assert best["unheard_close_ticks"] == 3 and best["min_separation_m"] == 0.6
    assert best["runs"] == 2


def test_a_baseline_python_runs_every_second_agent_and_the_other_half_the_next_run():
    assert baseline_half(5, 0) == {"r1", "r3", "r5"}
    assert baseline_half(5, 1) == {"r2", "r4"}
    assert baseline_half(5, 2) == baseline_half(5, 0)
    options = DistributedOptions(baseline_python="/other/.venv/bin/python",
                                 baseline_robots=frozenset({"r1"}))  # fmt: skip
    assert agent_command("r1", ["--config", "r1.toml"], options) == [
        "/other/.venv/bin/python", "-P", "-m", "robot_agent.cli", "--config", "r1.toml",
    ]  # fmt: skip
    # beside a baseline this build's agents run the same way, -P too
    assert agent_command("r2", ["--config", "r2.toml"], options) == [
        sys.executable, "-P", "-m", "robot_agent.cli", "--config", "r2.toml",
    ]  # fmt: skip
    assert agent_command("r2", ["--config", "r2.toml"], DistributedOptions()) == [
        sys.executable, "-m", "robot_agent.cli", "--config", "r2.toml",
    ]  # fmt: skip


def test_the_runs_against_a_baseline_keep_every_ratio_and_their_geometric_mean():
    one = {"cpu_ms_per_agent_tick": 1.2, "tick_p50_ms": 0.8, "tick_p99_ms": 1.5,
           "router_cpu_percent": 10.0, "agent_rss_mb": 50.0, "lockstep_realtime_factor": 2.0,
           "unheard_close_ticks": 0, "min_separation_m": 0.7, "min_true_separation_m": 0.5,
           "baseline_cpu_ms_per_agent_tick": 1.25, "cpu_ratios_to_baseline": [0.96],
           "cpu_ratio_to_baseline": 0.96}  # fmt: skip
    # a half of the ring that costs 4 % more, on either build in turn: the geometric
    # mean of the two runs cancels it
    two = dict(one, baseline_cpu_ms_per_agent_tick=1.1, cpu_ratios_to_baseline=[0.96 / 1.04**2])
    best = _best([one, two])
    assert best["cpu_ratios_to_baseline"] == [0.96, 0.96 / 1.04**2]
    assert best["cpu_ratio_to_baseline"] == pytest.approx(0.96 / 1.04)
    assert best["baseline_cpu_ms_per_agent_tick"] == 1.1
    assert one["cpu_ratios_to_baseline"] == [0.96]  # the runs' own figures stay theirs


def test_a_baseline_python_that_is_not_there_is_refused_before_any_fleet_starts(tmp_path):
    parser = argparse.ArgumentParser()
    parser.add_argument("--json", action="store_true")
    add_arguments(parser)
    missing = str(tmp_path / "no-python")
    with pytest.raises(FleetError, match="no such Python"):
        run(parser.parse_args(["--sizes", "5", "--baseline-python", missing, "--repeats", "2"]))
    with pytest.raises(FleetError, match="one process per robot"):
        run(parser.parse_args(["--sizes", "5", "--baseline-python", sys.executable,
                               "--agents-per-process", "5", "--repeats", "2"]))  # fmt: skip
    # one run (or three) would leave the two halves' own difference in the ratio
    with pytest.raises(FleetError, match="even --repeats"):
        run(parser.parse_args(["--sizes", "5", "--baseline-python", sys.executable]))


def test_against_a_baseline_each_half_has_its_own_cpu_per_tick_and_the_ratio(tmp_path):
    def agent(cpu_s, ticks):
        return {"ticks": ticks, "loop": {"cpu_s": cpu_s}}

    by_robot = {"r1": agent(1.0, 500), "r2": agent(1.2, 500), "r3": agent(1.1, 500),
                "r4": agent(1.6, 500)}  # fmt: skip
    alone = cpu_figures(by_robot, set(), tmp_path)
    assert alone == {"cpu_ms_per_agent_tick": pytest.approx(4.9 / 2000 * 1e3)}
    halves = cpu_figures(by_robot, {"r2", "r4"}, tmp_path)
    assert halves["cpu_ms_per_agent_tick"] == pytest.approx(2.1 / 1000 * 1e3)
    assert halves["baseline_cpu_ms_per_agent_tick"] == pytest.approx(2.8 / 1000 * 1e3)
    assert halves["cpu_ratios_to_baseline"] == [pytest.approx(0.75)]
    with pytest.raises(FleetError, match="never ticked"):
        cpu_figures({**by_robot, "r2": agent(0.0, 0), "r4": agent(0.0, 0)}, {"r2", "r4"},
                    tmp_path)  # fmt: skip
