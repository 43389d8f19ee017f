"""Closed-loop behaviour: passing an obstacle on the straight path, and rotating formations."""

import math

import numpy as np
import pytest

from fleet.scenario import Scenario
from fleet.sim.run import run_scenario


def _scenario(**overrides) -> Scenario:
    data = {
        "name": "test",
        "duration_s": 40.0,
        "dt_s": 0.01,
        "formation": {"radii_m": [1.0], "spacings_rad": [2 * math.pi], "phase1_rad": math.pi},
        "target": {"position_m": [0.0, 0.0]},
        "robots": [{"pose": [-5.0, 0.0, 0.0]}],
    }
    data.update(overrides)
    return Scenario.model_validate(data)


@pytest.mark.parametrize("repulsion", ["paper", "gradient"])
def test_robot_passes_an_obstacle_across_its_straight_path(tmp_path, repulsion):
    # The robot starts at its desired phase, so without the obstacle it would drive straight
    # along y = 0 to (-1, 0), through this 0.3 m obstacle centred 0.1 m off its line.
    obstacle = {"position_m": [-3.0, 0.1], "radius_m": 0.3}
    control = {"repulsion": repulsion}
    free = run_scenario(_scenario(control=control), tmp_path / "free", plot=False)
    straight = free.trace.bias_m[:, 0]
    assert np.abs(straight - (-3.0 + 0.1j)).min() < 0.3  # the free path would hit it

    result = run_scenario(
        _scenario(obstacles=[obstacle], control=control), tmp_path / "obst", plot=False
    )
    summary = result.summary
    assert 0.0 < summary["min_obstacle_clearance_m"] < 0.5  # it came close, and did not touch
    assert summary["settle_time_s"] is not None
    assert result.trace.bias_m[-1, 0] == pytest.approx(-1.0 + 0j, abs=0.02)


@pytest.mark.parametrize("law", ["paper", "neighbour"])
def test_rotating_formation_tracks_its_rotating_phases(tmp_path, law):
    rotation = 0.2
    scenario = _scenario(
        duration_s=60.0,
        formation={
            "radii_m": [1.0, 1.5, 1.0], "spacings_rad": [2 * math.pi / 3] * 3,
            "phase1_rad": 0.5, "spacing_law": law, "rotation_rad_s": rotation,
        },
        robots=[{"pose": [3.0, 0.0, 0.0]}, {"pose": [-2.0, 2.0, 1.0]}, {"pose": [0.0, -3.0, 2.0]}],
    )  # fmt: skip
    result = run_scenario(scenario, tmp_path, plot=False)
    assert result.summary["settle_time_s"] is not None
    final_phase = np.angle(result.trace.bias_m[-1, 0])
    desired = 0.5 + rotation * scenario.duration_s
    assert abs(math.remainder(final_phase - desired, 2 * math.pi)) < math.radians(2)
    # on their circles the robots move at omega * rho
    assert result.trace.v_m_s[-1] == pytest.approx(rotation * np.array([1.0, 1.5, 1.0]), rel=0.02)
