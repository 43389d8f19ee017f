"""The ground station on a session of its own: it lists the agents it hears in a roster at
`roster_hz` (in real time, and in lockstep when it joins a running fleet), and its fleet
status says at what rate."""

import threading
import time

from waiting import eventually

from benchmarks.tick import ISOLATED
from fleet.bus import FleetBus
from fleet.messages import FleetRoster, FleetStatus, RobotState, SimClock, TargetState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from ground_station.station import GroundStation


def a_state(robot_id, seq, session_id, stamp_s=None, sim_tick=None):
    return RobotState(
        robot_id=robot_id, session_id=session_id, seq=seq,
        stamp_s=time.time() if stamp_s is None else stamp_s, sim_tick=sim_tick, x_m=1.0,
        y_m=2.0, theta_rad=0.5, bias_x_m=1.1, bias_y_m=2.05, phase_rad=None, radius_m=None,
        v_m_s=0.2, w_rad_s=0.1, mode="running", reason="", front_id=None, target_age_s=None,
        link="connected", rejected=0, deadline_misses=0,
    )  # fmt: skip


def test_the_roster_lists_every_agent_heard_from_the_first_at_the_rate_the_status_names():
    mission = mission_from_scenario(load_scenario("paper-case-1"), time.time())
    mission = mission.model_copy(update={"state_timeout_s": 1.0})
    with FleetBus(ISOLATED, "gs") as bus:
        statuses = bus.subscribe_queue(bus.keys.status, FleetStatus, 64, fresh=False)
        rosters = bus.subscribe_queue(bus.keys.roster, FleetRoster, 64, fresh=False)
        station = GroundStation(bus, mission, start=True, roster_hz=20.0)
        station.connect()
        started_s = time.monotonic()
        stop = threading.Event()
        loop = threading.Thread(target=station.run, args=(stop,))
        loop.start()
        seen_status: list[FleetStatus] = []
        seen_roster: list[FleetRoster] = []
        try:
            seq = 0

            def heard() -> bool:
                nonlocal seq
                seen_status.extend(s for _k, s in statuses.drain())
                seen_roster.extend(r for _k, r in rosters.drain())
                if time.monotonic() - started_s < 0.1:
                    return False  # the robots first heard a while after the station starts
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
    # its first roster came after it had listened a state timeout: a robot left out of a
    # roster is dead to the agents, and by then both had been heard
    assert len(seen_roster[0].robots) == 2
    listed = seen_roster[0]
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


def test_a_station_joining_a_running_lockstep_fleet_lists_every_robot_in_each_roster():
    """Its first tick j (here 14, the tick before a roster tick) it may have got from the
    clock sent again: the agents' tick j states went out before it listened, and only
    those of tick j + 1 on (sent after its target j) are sure to come. So no roster goes
    out until one built from states it is sure of: each lists every robot counted."""
    mission = mission_from_scenario(load_scenario("paper-case-1"), 0.0)
    period_s, robots = 1.0 / mission.loop_hz, ["r1", "r2", "r3"]
    with FleetBus(ISOLATED, "gs") as bus:
        keys = bus.keys
        targets = bus.subscribe_queue(keys.target, TargetState, 64, fresh=False)
        rosters = bus.subscribe_queue(keys.roster, FleetRoster, 64, fresh=False)
        station = GroundStation(bus, mission, start=True, sim_time=True, roster_hz=10.0)
        station.connect()
        stop = threading.Event()
        loop = threading.Thread(target=station.run, args=(stop,))
        loop.start()
        seen: list[FleetRoster] = []
        try:
            for tick in range(14, 26):
                reported = [*robots, "ground"] if tick > 14 else robots
                bus.publish(
                    keys.clock,
                    SimClock(tick=tick, t_s=tick * period_s, period_s=period_s, reported=reported),
                )
                if tick > 14:  # the agents' tick, after the station's target of the last
                    for n, robot_id in enumerate(robots):
                        bus.publish(
                            keys.robot_state(robot_id),
                            a_state(robot_id, tick, f"{n:016x}", tick * period_s, tick),
                        )
                assert eventually(
                    lambda t=tick: any(x.sim_tick == t for _k, x in targets.drain()), 10.0
                ), tick
                seen.extend(r for _k, r in rosters.drain())
        finally:
            stop.set()
            loop.join()
    assert [r.sim_tick for r in seen] == [20, 25]
    for roster in seen:
        assert sorted(e.robot_id for e in roster.robots) == robots, roster.sim_tick
        assert all(e.stamp_s == (roster.sim_tick - 1) * period_s for e in roster.robots)
