"""Scenario files: every built-in reproduces the paper's convergence, and every kind of
malformed file is refused with one message naming the file and the field."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fleet.errors import FleetError
from fleet.scenario_files import builtin_names, load_scenario
from fleet.settling import formation_warnings, scenario_warnings
from fleet.sim.run import run_scenario
from fleet.sim.simulator import step_times
from fleet.target import target_trajectory

BUILTINS = builtin_names()
PAPER = [name for name in BUILTINS if name.startswith("paper-")]  # the paper's own


def test_the_builtin_set():
    assert BUILTINS == [
        "paper-case-1", "paper-case-2", "paper-case-3", "paper-exp-1", "paper-exp-2", "paper-exp-3",
        "ring-50",
    ]  # fmt: skip


def _with_law(name: str, law: str):
    scenario = load_scenario(name)
    return scenario.model_copy(
        update={"formation": scenario.formation.model_copy(update={"spacing_law": law})}
    )


@pytest.mark.parametrize(
    ("name", "law"),
    [(name, law) for name in PAPER for law in ("paper", "neighbour")] + [("ring-50", "paper")],
)
def test_every_builtin_settles_in_both_spacing_laws(tmp_path, name, law):
    """ring-50 flies the paper law alone: under the neighbour law its fifty-robot cascade
    leaves one robot a slot behind at 60 s (docs/scenarios.md)."""
    summary = run_scenario(_with_law(name, law), tmp_path, plot=False).summary
    assert summary["settle_time_s"] is not None
    assert summary["settle_time_s"] < summary["duration_s"] - 5.0
    assert summary["final"]["radius_err_max_m"] < 0.02
    assert summary["final"]["spacing_err_max_rad"] < math.radians(2)
    assert summary["final"]["phase1_err_rad"] < math.radians(2)
    clearance_m = summary["min_obstacle_clearance_m"]
    assert clearance_m > 0.0 if load_scenario(name).obstacles else clearance_m is None
    assert summary["min_robot_separation_m"] > 0.0
    assert summary["max_speed_m_s"] <= 1.5 and summary["max_turn_rate_rad_s"] <= 1.5


@pytest.mark.parametrize("name", PAPER)
def test_builtin_obstacles_are_clear_of_the_final_slots(name):
    scenario = load_scenario(name)
    spec = scenario.formation_spec()
    final_target, _ = target_trajectory(scenario.target, step_times(scenario)[-1:])
    slots = final_target[0] + spec.rho_desired_m * np.exp(1j * spec.desired_phase_rad)
    assert scenario.obstacles, "the paper's scenarios all have obstacles"
    for obstacle in scenario.obstacles:
        clearance = np.abs(slots - complex(*obstacle.position_m)) - obstacle.radius_m
        assert clearance.min() >= scenario.control.rho0_m + 0.1


VALID = """
duration_s = 10.0
dt_s = 0.01
[formation]
radii_m = [1.0, 1.0]
spacings_rad = [3.141592653589793, 3.141592653589793]
phase1_rad = 0.0
[target]
position_m = [0.0, 0.0]
[[robots]]
pose = [2.0, 0.0, 0.0]
[[robots]]
pose = [-2.0, 0.0, 0.0]
"""


def test_a_minimal_file_loads_with_defaults(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(VALID)
    scenario = load_scenario(path)
    assert scenario.name == "two"  # the file's stem
    assert scenario.control.kp == 0.3 and scenario.formation.spacing_law == "paper"
    assert scenario.target.motion == "static" and scenario.obstacles == []


BAD_FILES = [
    ("missing field", VALID.replace("dt_s = 0.01\n", ""), "dt_s: missing"),
    ("unknown field", VALID.replace("[target]", "[target]\ncolour = 'red'"), "target.colour: unknown field"),
    ("unknown top-level table", VALID + "[extras]\nx = 1\n", "extras: unknown field"),
    ("lengths disagree", VALID.replace("radii_m = [1.0, 1.0]", "radii_m = [1.0, 1.0, 1.0]"), "formation: spacings_rad has 2"),
    ("robots vs radii", VALID + "[[robots]]\npose = [0.0, 3.0, 0.0]\n", "3 [[robots]] but formation.radii_m has 2"),
    ("spacing sum", VALID.replace("3.141592653589793, 3.141592653589793", "1.0, 1.0"), "sum to 2.000000 rad"),
    ("nan", VALID.replace("phase1_rad = 0.0", "phase1_rad = nan"), "formation.phase1_rad: expected a finite number, got nan"),
    ("inf", VALID.replace("pose = [2.0, 0.0, 0.0]", "pose = [inf, 0.0, 0.0]"), "robots.0.pose.0: expected a finite number, got inf"),
    ("non-positive radius", VALID.replace("radii_m = [1.0, 1.0]", "radii_m = [1.0, 0.0]"), "formation.radii_m.1: must be greater than 0, got 0.0"),
    ("non-positive dt", VALID.replace("dt_s = 0.01", "dt_s = 0.0"), "dt_s: must be greater than 0, got 0.0"),
    ("negative duration", VALID.replace("duration_s = 10.0", "duration_s = -1.0"), "duration_s: must be greater than 0, got -1.0"),
    ("bad motion", VALID.replace("[target]", "[target]\nmotion = 'teleport'"), "target.motion: must be one of 'static', 'segments', 'sinusoid', got 'teleport'"),
    ("segments without segments", VALID.replace("[target]", "[target]\nmotion = 'segments'\nspeed_m_s = 0.2\nheading_rad = 0.0"), "target.segments: missing"),
    ("static with a sinusoid field", VALID.replace("[target]", "[target]\nomega_rad_s = 0.2"), "target.omega_rad_s: unknown field"),
    ("wrong type", VALID.replace("dt_s = 0.01", "dt_s = 'fast'"), "dt_s: expected a number, got 'fast'"),
    ("pose too short", VALID.replace("pose = [2.0, 0.0, 0.0]", "pose = [2.0, 0.0]"), "robots.0.pose"),
    ("bad law", VALID.replace("phase1_rad = 0.0", "phase1_rad = 0.0\nspacing_law = 'ring'"), "formation.spacing_law: must be 'paper' or 'neighbour', got 'ring'"),
    ("negative obstacle radius", VALID + "[[obstacles]]\nposition_m = [1.0, 1.0]\nradius_m = -0.1\n", "obstacles.0.radius_m: must be greater than or equal to 0, got -0.1"),
    ("not toml", "duration_s = = 3", "not valid TOML"),
    ("boolean for a number", VALID.replace("dt_s = 0.01", "dt_s = true"), "dt_s: expected a number, got True"),
    ("string for a number", VALID.replace("phase1_rad = 0.0", "phase1_rad = '0.0'"), "formation.phase1_rad: expected a number, got '0.0'"),
    ("boolean in a pose", VALID.replace("pose = [2.0, 0.0, 0.0]", "pose = [2.0, false, 0.0]"), "robots.0.pose.1: expected a number, got False"),
    ("duration not whole steps", VALID.replace("dt_s = 0.01", "dt_s = 0.3"), "not a whole number of dt_s (0.3) steps"),
    ("too many steps", VALID.replace("dt_s = 0.01", "dt_s = 1e-9"), "at most 10,000,000 are allowed"),
    ("steps past any float", VALID.replace("dt_s = 0.01", "dt_s = 5e-324"), "inf steps (duration_s / dt_s); at most 10,000,000"),
    ("a duration past any float's steps", VALID.replace("duration_s = 10.0", "duration_s = 1e308"), "inf steps (duration_s / dt_s); at most 10,000,000"),
    ("name with a path", 'name = "../../etc"\n' + VALID, "name: String should match pattern"),
    ("a description the size of a book", 'description = "' + "x" * 10_001 + '"\n' + VALID, "description: String should have at most 10000 characters"),
    ("a pose out of any fleet", VALID.replace("pose = [2.0, 0.0, 0.0]", "pose = [1e300, 0.0, 0.0]"), "robots.0.pose.0: must be less than or equal to 1000000, got 1e+300"),
    ("robots too close", VALID.replace("pose = [-2.0, 0.0, 0.0]", "pose = [2.0, 0.15, 0.0]"), "robot 1 and robot 2 start 0.15 m apart, closer than twice the bias distance (0.2 m)"),
    ("start inside an obstacle", VALID + "[[obstacles]]\nposition_m = [-2.3, 0.0]\nradius_m = 0.7\n", "robot 2 starts inside obstacle 1 (0.4 m within its radius of 0.7 m)"),
    ("two robots on one slot", VALID.replace("3.141592653589793, 3.141592653589793", "0.0, 6.283185307179586"), "robots 1 and 2 (ring order) are given one slot: radius 1 m"),
    ("two cross-field problems", VALID.replace("dt_s = 0.01", "dt_s = 0.3") + "[[robots]]\npose = [0.0, 3.0, 0.0]\n", "3 [[robots]] but formation.radii_m has 2 entries: one radius per robot; duration_s (10.0) is not a whole number"),
]  # fmt: skip


@pytest.mark.parametrize(("case", "text", "expected"), BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_malformed_files_give_one_clear_error(tmp_path, case, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(FleetError) as caught:
        load_scenario(path)
    message = str(caught.value)
    assert message.startswith(str(path)), message
    assert expected in message, message


def test_integer_values_are_numbers(tmp_path):
    path = tmp_path / "ints.toml"
    path.write_text(
        VALID.replace("duration_s = 10.0", "duration_s = 10").replace(
            "phase1_rad = 0.0", "phase1_rad = 0"
        )
    )
    assert load_scenario(path).duration_s == 10.0


def test_a_trace_too_large_for_memory_is_refused_before_running(tmp_path):
    from fleet.scenario import Scenario

    scenario = Scenario.model_validate(
        {
            "duration_s": 100_000.0, "dt_s": 0.01,
            "formation": {"radii_m": [1.0] * 40, "spacings_rad": [2 * math.pi / 40] * 40, "phase1_rad": 0.0},
            "target": {"position_m": [0.0, 0.0]},
            "robots": [{"pose": [float(i), 5.0, 0.0]} for i in range(40)],
        }
    )  # fmt: skip
    with pytest.raises(FleetError, match="GiB for its trace"):
        run_scenario(scenario, tmp_path / "never", plot=False)
    assert not (tmp_path / "never").exists()


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(FleetError, match="cannot read scenario file"):
        load_scenario(tmp_path / "absent.toml")
    with pytest.raises(FleetError, match="not a file, and not a built-in"):
        load_scenario("paper-case-9")


def test_binary_file_is_refused(tmp_path):
    path = tmp_path / "noise.toml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(FleetError, match=r"noise\.toml"):
        load_scenario(Path(path))


def test_the_documented_reference_file_is_valid(tmp_path):
    """docs/scenarios.md's reference TOML is a scenario a user can copy and run."""
    doc = (Path(__file__).parent.parent / "docs" / "scenarios.md").read_text()
    block = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "from-the-docs.toml"
    path.write_text(block)
    scenario = load_scenario(path)
    assert len(scenario.robots) == 5 and scenario.obstacles


def test_a_formation_whose_places_repel_each_other_is_run_but_said_not_to_settle(tmp_path, capsys):
    """Places closer than ρ₀: valid (the repulsion may be what is studied), said at once,
    and the run shows why: it never settles."""
    from fleet.cli import main

    for name in builtin_names():  # every built-in can settle
        assert scenario_warnings(load_scenario(name)) == [], name
    case1 = load_scenario("paper-case-1")
    crowded = case1.control.model_copy(update={"rho0_m": 0.9})
    warnings = formation_warnings(case1.formation, crowded)
    assert warnings == [
        "robots 2 and 5 (ring order) have places 0.794 m apart, inside the repulsion "
        "distance rho0_m = 0.9 m: they repel each other there, so the formation may not "
        "settle"
    ]
    assert formation_warnings(case1.formation, crowded.model_copy(update={"krep": 0.0})) == []
    everyone = case1.control.model_copy(update={"rho0_m": 100.0})
    many = formation_warnings(case1.formation, everyone)
    assert len(many) == 4 and many[-1] == "and 7 more pairs of places closer than rho0_m"
    text = Path(__file__).parents[1].joinpath("fleet/scenarios/paper-case-1.toml").read_text()
    path = tmp_path / "crowded.toml"
    path.write_text(text.replace("rho0_m = 0.5", "rho0_m = 0.9"))
    assert main(["sim", str(path), "--no-plot", "--duration-s", "40", "--out",
                 str(tmp_path / "out")]) == 0  # fmt: skip
    assert "fleet sim: warning: robots 2 and 5 (ring order)" in capsys.readouterr().err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["settle_time_s"] is None


def test_the_crowding_check_takes_formations_larger_than_its_row_chunk():
    from fleet.scenario import ControlConfig, FormationConfig

    n = 600  # more robots than the check takes in one chunk of rows
    formation = FormationConfig(radii_m=[10.0] * n, spacings_rad=[2 * math.pi / n] * n,
                                phase1_rad=0.0)  # fmt: skip
    gap_m = 2 * 10.0 * math.sin(math.pi / n)  # neighbours on the circle, about 0.105 m
    warnings = formation_warnings(formation, ControlConfig(rho0_m=1.5 * gap_m))
    assert (
        len(warnings) == 4
        and warnings[-1] == f"and {n - 3} more pairs of places closer than rho0_m"
    )
    assert formation_warnings(formation, ControlConfig(rho0_m=0.5 * gap_m)) == []


def test_an_obstacle_at_a_place_and_steps_too_long_are_said_too():
    case1 = load_scenario("paper-case-1")
    x, y = case1.target.position_m
    # robot 2's place, where the formation stands still about the static target
    place = case1.formation_spec().places_m()[1]
    at = (x + place.real + 0.2, y + place.imag)
    moved = [case1.obstacles[0].model_copy(update={"position_m": at}), *case1.obstacles[1:]]
    warnings = formation_warnings(case1.formation, case1.control, case1.target, moved)
    assert warnings == [
        "obstacle 1 is 0.2 m from robot 2's place, inside rho0_m = 0.5 m: it repels the "
        "robot there, so the formation may not settle"
    ]
    # a formation that rotates, or no repulsion: the places are not judged against it
    turning = case1.formation.model_copy(update={"rotation_rad_s": 0.1})
    assert formation_warnings(turning, case1.control, case1.target, moved) == []
    # steps: 0.3 s keeps paper-case-1 settling, 0.5 s does not (both limits passed)
    assert scenario_warnings(case1.model_copy(update={"dt_s": 0.3})) == []
    long_steps = scenario_warnings(case1.model_copy(update={"dt_s": 0.5}))
    assert len(long_steps) == 2
    assert "a step moves a robot up to 0.75 m, more than rho0_m = 0.5 m" in long_steps[0]
    assert "a step turns a robot up to 0.75 rad, more than 0.5" in long_steps[1]


def test_the_ground_station_warns_of_a_mission_that_cannot_settle_before_it_sends_it(
    tmp_path, capsys
):
    from fleet.sim.processes import nowhere_endpoint
    from ground_station.cli import main

    text = Path(__file__).parents[1].joinpath("fleet/scenarios/paper-case-1.toml").read_text()
    path = tmp_path / "crowded.toml"
    path.write_text(text.replace("rho0_m = 0.5", "rho0_m = 0.9"))
    nowhere = nowhere_endpoint()  # no router: the push itself fails
    assert main(["mission", "push", str(path), "--connect", nowhere, "--wait-s", "0.3"]) == 2
    err = capsys.readouterr().err
    assert "ground-station: warning: robots 2 and 5 (ring order)" in err
    assert "NOT pushed" in err


def test_a_scenario_gives_robots_emulated_links_and_changes_them_over_time(tmp_path):
    text = (Path(__file__).parents[1] / "fleet/scenarios/paper-case-1.toml").read_text()
    base = load_scenario("paper-case-1")
    assert not base.emulates_links
    path = tmp_path / "lossy.toml"
    path.write_text(
        text.replace("[[robots]]", '[[robots]]\nlink_profile = "wlan-busy"', 1)
        + '\n[[link_events]]\nat_s = 5.0\nrobot_id = "r2"\ncut = true\n'
        + '\n[[link_events]]\nat_s = 6.0\nrobot_id = "r2"\nheal = true\n'
        + '\n[[link_events]]\nat_s = 9.0\nrobot_id = "r1"\nprofile = "wlan-poor"\n'
    )
    scenario = load_scenario(path)
    assert scenario.emulates_links and scenario.robots[0].link_profile == "wlan-busy"
    assert [e.change for e in scenario.link_events] == [
        {"robot_id": "r2", "cut": True},
        {"robot_id": "r2", "heal": True},
        {"robot_id": "r1", "profile": "wlan-poor"},
    ]
    for bad, why in (
        ('robot_id = "r9"\ncut = true', "no such robot 'r9'"),
        ('robot_id = "r1"\ncut = true\nheal = true', "not cut and heal"),
        ('robot_id = "r1"\nprofile = "wlan-bad"', "'wlan-bad' is not one of perfect"),
    ):
        path.write_text(text + f"\n[[link_events]]\nat_s = 1.0\n{bad}\n")
        with pytest.raises(FleetError, match=why):
            load_scenario(path)


def test_a_scenario_spreads_its_robots_over_two_cells_and_moves_one(tmp_path):
    text = (Path(__file__).parents[1] / "fleet/scenarios/paper-exp-1.toml").read_text()
    base = load_scenario("paper-exp-1")
    assert not base.cells and base.handovers() == set()
    path = tmp_path / "cells.toml"
    last = text.rindex("[[robots]]")
    in_b = text[:last] + '[[robots]]\ncell = "b"' + text[last + len("[[robots]]") :]
    path.write_text(in_b)
    scenario = load_scenario(path)
    assert scenario.cells and scenario.emulates_links and scenario.handovers() == set()
    assert [r.cell for r in scenario.robots] == ["a", "a", "b"]
    path.write_text(in_b + '\n[[link_events]]\nat_s = 5.0\nrobot_id = "r2"\nhandover = "b"\n'
                    + '\n[[link_events]]\nat_s = 8.0\nrobot_id = "r2"\nhandover = "a"\n')  # fmt: skip
    assert load_scenario(path).handovers() == {"r2"}
    for bad, why in (
        ('robot_id = "r3"\nhandover = "b"', "r3 is in cell b already"),
        ('robot_id = "r1"\nhandover = "c"', "handover"),
        ('robot_id = "r1"\nhandover = "b"\ncut = true', "not cut and handover"),
    ):
        path.write_text(in_b + f"\n[[link_events]]\nat_s = 1.0\n{bad}\n")
        with pytest.raises(FleetError, match=why):
            load_scenario(path)
