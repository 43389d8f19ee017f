"""The ground station in real time, on a session of its own: it lists the agents it hears
in a roster at `roster_hz`, and its fleet status says at what rate."""

import threading
import time

from waiting import eventually

from benchmarks.tick import ISOLATED
from fleet.bus import FleetBus
from fleet.messages import FleetRoster, FleetStatus, RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from ground_station.station import GroundStation


def a_state(robot_id, seq, session_id):
    return RobotState(
        robot_id=robot_id, session_id=session_id, seq=seq, stamp_s=time.time(), x_m=1.0,
        y_m=2.0, theta_rad=0.5, bias_x_m=1.1, bias_y_m=2.05, phase_rad=None, radius_m=None,
        v_m_s=0.2, w_rad_s=0.1, mode="running", reason="", front_id=None, target_age_s=None,
        link="connected", rejected=0, deadline_misses=0,
    )  # fmt: skip


def test_the_roster_lists_every_agent_heard_at_the_rate_the_status_names():
    mission = mission_from_scenario(load_scenario("paper-case-1"), time.time())
    with FleetBus(ISOLATED, "gs") as bus:
        statuses = bus.subscribe_queue(bus.keys.status, FleetStatus, 64, fresh=False)
        rosters = bus.subscribe_queue(bus.keys.roster, FleetRoster, 64, fresh=False)
        station = GroundStation(bus, mission, start=True, roster_hz=20.0)
        station.connect()
        stop = threading.Event()
        loop = threading.Thread(target=station.run, args=(stop,))
        loop.start()
        seen_status: list[FleetStatus] = []
        seen_roster: list[FleetRoster] = []
        try:
            seq = 0

            def heard() -> bool:
                nonlocal seq
                seq += 1
                for robot_id, session in (("r1", "a" * 16), ("r2", "b" * 16)):
                    bus.publish(bus.keys.robot_state(robot_id), a_state(robot_id, seq, session))
                seen_status.extend(s for _k, s in statuses.drain())
                seen_roster.extend(r for _k, r in rosters.drain())
                return len(seen_roster) >= 5 and any(len(r.robots) == 2 for r in seen_roster)

            assert eventually(heard, 10.0)
        finally:
            stop.set()
            loop.join()
    assert seen_status and seen_status[-1].roster_hz == 20.0
    listed = next(r for r in seen_roster if len(r.robots) == 2)
    assert [(e.robot_id, e.session_id) for e in listed.robots] == [("r1", "a" * 16),
                                                                  ("r2", "b" * 16)]  # fmt: skip
    assert listed.robots[0].bias_x_m == 1.1 and listed.robots[0].v_m_s == 0.2
    assert [r.seq for r in seen_roster] == sorted({r.seq for r in seen_roster})


def test_a_replayed_state_never_takes_the_place_of_the_newest_in_the_roster():
    """The station hears the states as an onlooker (no replay check on its session): the
    roster still lists each robot where its newest state put it, not where a state played
    back again put it long ago."""
    with FleetBus(ISOLATED, "gs") as bus:
        station = GroundStation(bus, None, start=True, roster_hz=20.0)
        station.connect()
        newest = a_state("r1", 10, "a" * 16).model_copy(update={"bias_x_m": 3.0})
        bus.publish(bus.keys.robot_state("r1"), newest)

        def listed():
            station.watch_agents()
            return {e.robot_id: e for e in station.roster_now().robots}

        assert eventually(lambda: "r1" in listed(), 10.0)
        bus.publish(bus.keys.robot_state("r1"), a_state("r1", 3, "a" * 16))  # played back
        bus.publish(bus.keys.robot_state("r2"), a_state("r2", 1, "b" * 16))  # sent after it
        assert eventually(lambda: "r2" in listed(), 10.0)
        assert listed()["r1"].seq == 10 and listed()["r1"].bias_x_m == 3.0
