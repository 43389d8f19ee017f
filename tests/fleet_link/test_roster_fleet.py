"""The roster in a fleet of real processes: two robots whose ways to their places meet
head on, from 3 m apart, each heard by the other at full rate before it reaches ρ₀; each
robot on a host of its own (a network namespace, where the machine allows) and on a
router of its own, the two routers meshed, so every subscription an agent changes on the
way is routed across the mesh."""

import math

from fleet import defaults
from fleet.diff_drive import DiffDriveGeometry
from fleet.recording import read_recording
from fleet.roster import bias_speed_max_m_s, watch_radius_m
from fleet.scenario_files import load_scenario
from fleet.sim import netns
from fleet.sim.distributed import DistributedOptions, run_distributed
from fleet.sim.scale_bench import unheard_close_ticks

# Robot 1 starts near the target heading out to its 2.5 m circle, robot 2 outside heading
# in to its 0.8 m one, on one line: in the in-process simulator their bias points close
# from 3.0 m at up to 1.4 m/s, come within ρ₀ at 2.56 s and 0.40 m at the closest.
HEAD_ON = """
name = "head-on"
description = "two robots whose ways to their places meet head on"
duration_s = 6.0
dt_s = 0.01

[formation]
radii_m = [2.5, 0.8]
spacings_rad = [0.3, 5.983185307179586]
phase1_rad = 0.0

[target]
position_m = [0.0, 0.0]
motion = "static"

[[robots]]
pose = [0.4, 0.0, 0.0]

[[robots]]
pose = [3.6, 0.05, 3.141592653589793]
"""


def test_robots_closing_head_on_from_beyond_the_watch_radius_hear_each_other_first(tmp_path):
    path = tmp_path / "head-on.toml"
    path.write_text(HEAD_ON)
    scenario = load_scenario(str(path))
    out = tmp_path / "out"
    options = DistributedOptions(speedup=None, plot=False, fleet_id="headon", hosts=2, routers=2)
    summary = run_distributed(scenario, out, options)
    assert set(summary["process_exit_codes"].values()) == {0}
    spread = summary["spread"]
    assert spread["routers"] == 2 and spread["cells"] == {"r1": "a", "r2": "b"}
    assert set(summary["router_cpu_s"]) == {"router", "router-b"}
    # on two hosts where namespaces can be made; else said, and on the loopback
    assert (spread["hosts"], spread["why_not"]) == (
        (2, None) if netns.available() else (0, netns.missing())
    )
    recorded = read_recording(out / "run.mcap")
    states = [r.message for r in recorded["RobotState"] if r.message.sim_tick is not None]
    control = scenario.control
    speed_m_s = bias_speed_max_m_s(
        DiffDriveGeometry(), defaults.MAX_WHEEL_SPEED_RAD_S, control.bias_m
    )
    radius_m = watch_radius_m(control.rho0_m, speed_m_s, defaults.ROSTER_HZ)
    by_tick = {}
    for state in states:
        by_tick.setdefault(state.sim_tick, {})[state.robot_id] = state
    ticks = sorted(k for k, both in by_tick.items() if len(both) == 2)

    def gap_m(k):
        r1, r2 = by_tick[k]["r1"], by_tick[k]["r2"]
        return math.hypot(r1.bias_x_m - r2.bias_x_m, r1.bias_y_m - r2.bias_y_m)

    # they start beyond the watch radius, robot 1 (the anchor, which follows no one)
    # hearing nobody at full rate, and come within ρ₀ of each other
    assert gap_m(ticks[0]) > radius_m + 1.0
    assert by_tick[ticks[0]]["r1"].full_rate_ids == []
    close = [k for k in ticks if gap_m(k) <= control.rho0_m]
    assert close, min(gap_m(k) for k in ticks)
    # robot 1 subscribed to robot 2 once its roster entry came within the watch radius,
    # two ticks or more before they were within ρ₀ (a tick-k subscription takes the
    # states of tick k + 1 on): at every tick within ρ₀ each heard the other at full rate
    first_heard = min(k for k in ticks if by_tick[k]["r1"].full_rate_ids == ["r2"])
    assert first_heard <= close[0] - 2
    assert gap_m(first_heard) > control.rho0_m
    unheard, closest_m = unheard_close_ticks(states, control.rho0_m)
    assert unheard == 0 and closest_m < control.rho0_m
    # and the true robots never came closer than the documented minimum, 2·bias_m
    truths = {}
    for record in recorded["SimTruth"]:
        truth = record.message
        truths.setdefault(truth.sim_tick, {})[truth.robot_id] = truth
    gaps = [
        math.hypot(both["r1"].x_m - both["r2"].x_m, both["r1"].y_m - both["r2"].y_m)
        for both in truths.values() if len(both) == 2
    ]  # fmt: skip
    assert len(gaps) > 200 and min(gaps) >= 2 * control.bias_m
