"""The ground station's target: a model it cannot carry in a TargetState is no target
(the robots wait), never a crash of the station's loop."""

from benchmarks.tick import ISOLATED
from fleet.bus import FleetBus
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from ground_station.station import GroundStation


def test_a_target_beyond_what_a_message_carries_is_not_published():
    scenario = load_scenario("paper-case-1")
    target = scenario.target.model_copy(update={"position_m": (2e6, 0.0)})
    far = mission_from_scenario(scenario.model_copy(update={"target": target}), 0.0)
    near = mission_from_scenario(scenario, 0.0)
    with FleetBus(ISOLATED, "t") as bus:
        assert GroundStation(bus, near).target_at(1.0) is not None
        assert GroundStation(bus, far).target_at(1.0) is None
