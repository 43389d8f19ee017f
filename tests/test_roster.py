"""The roster (`fleet.roster`) and how an agent's core goes by it: who is listed, how fast
robots can close, whom an agent hears at full rate, and who is alive."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.diff_drive import DiffDriveGeometry
from fleet.messages import FleetRoster, RobotState, RosterEntry
from fleet.mission import load_mission
from fleet.roster import (
    KEEP_FACTOR,
    ROSTER_ROBOTS_MAX,
    bias_speed_max_m_s,
    build_roster,
    full_rate_ids,
    newest_entries,
    roster_every_ticks,
    roster_timeout_s,
    watch_radius_m,
)
from robot_agent.core import AgentCore

MISSION = load_mission("paper-case-1", t0_s=1000.0)


def state(robot_id, stamp_s, bias=(0.0, 0.0), session="0" * 16, theta_rad=0.0, v_m_s=0.0,
          w_rad_s=0.0, sim_tick=None):  # fmt: skip
    return RobotState(
        robot_id=robot_id, session_id=session, seq=0, stamp_s=stamp_s, x_m=bias[0],
        y_m=bias[1], theta_rad=theta_rad, bias_x_m=bias[0], bias_y_m=bias[1], phase_rad=None,
        radius_m=None, v_m_s=v_m_s, w_rad_s=w_rad_s, mode="running", reason="",
        front_id=None, target_age_s=None, link="connected", rejected=0, deadline_misses=0,
        sim_tick=sim_tick,
    )  # fmt: skip


def entries_of(*states):
    return {s.robot_id: RosterEntry.of(s) for s in states}


def test_the_roster_lists_each_agent_once_in_a_fixed_order_and_forgets_the_long_gone():
    a = state("r2", 100.0, session="a" * 16)
    b = state("r2", 99.9, session="b" * 16)  # a second agent with r2's id: a second robot
    c = state("r1", 100.0)
    gone = state("r3", 90.0)
    roster = build_roster([a, gone, b, c], now_s=100.0, seq=7, sim_tick=12, memory_s=5.0)
    assert [(e.robot_id, e.session_id) for e in roster.robots] == [
        ("r1", "0" * 16), ("r2", "a" * 16), ("r2", "b" * 16),
    ]  # fmt: skip
    assert roster.seq == 7 and roster.sim_tick == 12 and roster.stamp_s == 100.0
    assert roster.robots[1].bias_x_m == a.bias_x_m and roster.robots[1].stamp_s == a.stamp_s
    assert build_roster([c, a, b], 100.0, 7, 12) == build_roster([b, c, a], 100.0, 7, 12)
    by_id, further = newest_entries(roster, "r1")
    assert set(by_id) == {"r2"} and by_id["r2"].session_id == "a" * 16
    assert [e.session_id for e in further] == ["b" * 16]


def test_a_roster_of_more_agents_than_fit_a_message_lists_the_freshest():
    many = [state(f"r{k}", 100.0 - k * 1e-3) for k in range(ROSTER_ROBOTS_MAX + 20)]
    roster = build_roster(many, 100.0, 0)
    assert len(roster.robots) == ROSTER_ROBOTS_MAX
    assert "r0" in {e.robot_id for e in roster.robots}
    assert f"r{ROSTER_ROBOTS_MAX + 19}" not in {e.robot_id for e in roster.robots}
    assert len(roster.model_dump_json()) < 64 * 1024  # what every receiver accepts


def test_in_lockstep_a_roster_goes_out_every_period_in_ticks():
    assert roster_every_ticks(50.0, 10.0) == 5
    assert roster_every_ticks(50.0, 100.0) == 1
    assert roster_every_ticks(30.0, 4.0) == 8


def test_the_fastest_bias_point_is_at_a_corner_of_the_wheel_speed_square():
    geometry = DiffDriveGeometry(wheel_radius_m=0.033, wheel_separation_m=0.16)
    # d = 0.1 m ahead of a 0.16 m axle: turning on the spot moves it fastest, 2dr W / L
    assert math.isclose(bias_speed_max_m_s(geometry, 20.0, 0.1), 0.033 * 20 * 1.25)
    # a bias point close to the axle moves fastest driving straight, r W
    assert math.isclose(bias_speed_max_m_s(geometry, 20.0, 0.02), 0.033 * 20)
    # and nothing a wheel-speed pair gives is faster
    for left in (-20.0, -7.0, 0.0, 13.0, 20.0):
        for right in (-20.0, 5.0, 20.0):
            v = 0.033 * (left + right) / 2
            w = 0.033 * (right - left) / 0.16
            assert math.hypot(v, 0.1 * w) <= bias_speed_max_m_s(geometry, 20.0, 0.1) + 1e-12


@settings(max_examples=200, deadline=None)
@given(speed=st.floats(0.05, 3.0), roster_hz=st.floats(4.0, 50.0), rho0=st.floats(0.1, 2.0))
def test_two_robots_closing_head_on_from_the_watch_radius_reach_rho0_no_sooner_than_news(
    speed, roster_hz, rho0
):
    """Two robots of top speed heading straight at each other from just outside the watch
    radius: by the time the roster that listed them far apart is too old to drive by,
    they are still outside ρ₀."""
    radius = watch_radius_m(rho0, speed, roster_hz)
    news_late_s = roster_timeout_s(roster_hz, 0.5)  # the oldest roster an agent drives by
    assert news_late_s == min(0.5, 2.0 / roster_hz + 0.2)
    assert radius - 2.0 * speed * news_late_s >= rho0 - 1e-9


def test_an_agent_hears_its_predecessor_and_the_robots_within_the_watch_radius():
    near = state("r3", 100.0, bias=(1.0, 0.0))
    far = state("r4", 100.0, bias=(5.0, 0.0))
    coming = state("r5", 99.9, bias=(2.5, 0.0), theta_rad=math.pi, v_m_s=1.0)  # at 2.4 now
    lost = state("r6", 100.0, bias=(0.5, 0.0)).model_copy(update={"bias_x_m": None})
    entries = entries_of(near, far, coming, lost)
    wanted = full_rate_ids((0.0, 0.0), entries, 100.0, 0.1, 0.5, 1.5, front_id="r1")
    assert wanted == {"r1", "r3"}
    # moved on by its command it is within 2.45 m: heard once the radius covers that
    assert "r5" in full_rate_ids((0.0, 0.0), entries, 100.0, 0.1, 0.5, 2.45, None)
    assert "r5" not in full_rate_ids((0.0, 0.0), entries, 100.0, 0.1, 0.0, 2.45, None)
    # a robot heard already is kept a little beyond the radius, not dropped at its edge
    edge = entries_of(state("r3", 100.0, bias=(1.6, 0.0)))
    assert full_rate_ids((0.0, 0.0), edge, 100.0, 0.1, 0.5, 1.5, None) == set()
    assert full_rate_ids((0.0, 0.0), edge, 100.0, 0.1, 0.5, 1.5, None, {"r3"}) == {"r3"}
    beyond = entries_of(state("r3", 100.0, bias=(1.5 * KEEP_FACTOR + 0.01, 0.0)))
    assert full_rate_ids((0.0, 0.0), beyond, 100.0, 0.1, 0.5, 1.5, None, {"r3"}) == set()
    # an agent that does not know where it is does not drive: its predecessor alone
    assert full_rate_ids((math.nan, math.nan), entries, 100.0, 0.1, 0.5, 9.0, "r1") == {"r1"}


def running_core(robot_id="r2"):
    from fleet.messages import Command

    core = AgentCore(robot_id, DiffDriveGeometry())
    core.set_mission(MISSION)
    core.apply_command(Command(seq=0, stamp_s=0.0, action="start"))
    return core


def core_tick(core, neighbours, roster, present=None, now_s=1010.0, roster_stamp_s=1009.96,
              **more):  # fmt: skip
    from fleet.messages import TargetState

    target = TargetState(seq=0, stamp_s=now_s - 0.01, x_m=1.5, y_m=-1.5, vx_m_s=0.0,
                         vy_m_s=0.0, source="model")  # fmt: skip
    return core.tick(now_s, (4.0, -2.0, math.pi), True, "connected", target, neighbours, 20.0,
                     present=present, roster=roster,
                     roster_stamp_s=roster_stamp_s, **more)  # fmt: skip


def test_with_a_roster_the_ring_member_is_alive_by_its_entry_not_by_its_full_rate_state():
    core = running_core("r2")
    fresh_state = state("r1", 1009.99, bias=(3.6, -2.9))
    # r1's full-rate state is fresh, but the roster has not listed it for longer than the
    # state timeout: every agent goes by the same roster, so r1 has left the ring for all
    stale_entry = entries_of(state("r1", 1009.0, bias=(3.6, -2.9)))
    result = core_tick(core, {"r1": fresh_state}, stale_entry)
    assert result.front_id != "r1"
    fresh_entry = entries_of(state("r1", 1009.95, bias=(3.6, -2.9)))
    assert core_tick(core, {"r1": fresh_state}, fresh_entry).front_id == "r1"
    assert core_tick(core, {}, fresh_entry).front_id == "r1"  # not heard at full rate yet
    # and its liveliness token must be there too, in real time
    assert core_tick(core, {"r1": fresh_state}, fresh_entry, present=frozenset()).front_id != "r1"


def test_an_entry_is_judged_as_of_its_roster_and_a_stale_roster_means_waiting():
    """A ground station that stops (killed, cut off) stops its rosters: who is alive is
    then not known, and the robot waits, rather than fly a ring of itself alone."""
    core = running_core("r2")
    entry = entries_of(state("r1", 1009.2, bias=(3.6, -2.9)))  # 0.8 s old now
    # listed 0.1 s after its last state, in a roster 0.7 s old: stale, and so is r1
    result = core_tick(core, {}, entry, roster_stamp_s=1009.3)
    assert result.mode == "waiting" and result.reason == "roster stale (0.70 s old)"
    assert result.wheels_rad_s is None and result.front_id == "r1"  # as that roster said
    # in a fresh roster, an entry as old as that means r1 is gone
    assert core_tick(core, {}, entry, roster_stamp_s=1009.96).front_id != "r1"
    # and before the first roster, nobody is known
    none_yet = core_tick(core, {}, {}, roster_stamp_s=None)
    assert none_yet.mode == "waiting" and none_yet.reason == "no roster yet"


class CountedEntries(dict):
    """A roster's entries that count how often a tick read them all."""

    reads = 0

    def items(self):
        self.reads += 1
        return super().items()


def test_who_is_alive_is_judged_once_a_roster_and_again_when_the_tokens_change():
    core = running_core("r2")
    entries = CountedEntries(entries_of(state("r1", 1009.95, bias=(3.6, -2.9))))
    first = core_tick(core, {}, entries)
    # the same roster, ticks later (the robot moved on): the judgement of the roster stands
    later = core_tick(core, {}, entries, now_s=1010.04)
    assert first.front_id == later.front_id == "r1"
    assert entries.reads == 1
    # the tokens changed: judged again, and r1, without one, has left the ring
    assert core_tick(core, {}, entries, present=frozenset()).front_id != "r1"
    assert entries.reads == 2
    # a new roster (another mapping) with r1 listed: judged by it
    assert core_tick(core, {}, CountedEntries(entries)).front_id == "r1"


def test_a_robot_listed_in_the_roster_but_not_heard_at_full_rate_still_repels():
    """Its entry, moved on by its command, stands in until its full-rate state comes."""
    core = running_core("r2")
    close = entries_of(state("r9", 1009.95, bias=(3.75, -2.0)))  # a stranger, close ahead
    with_it = core_tick(core, {}, close)
    without = core_tick(core, {}, {})
    assert with_it.mode == without.mode == "running"
    assert with_it.wheels_rad_s != without.wheels_rad_s
    # the full-rate state, where heard and newer, is what counts: not where its older
    # roster entry puts it
    heard = {"r9": state("r9", 1009.99, bias=(3.75, -2.0))}
    elsewhere = entries_of(state("r9", 1009.95, bias=(9.0, 9.0)))
    assert core_tick(core, heard, elsewhere).wheels_rad_s == with_it.wheels_rad_s


def test_a_roster_message_round_trips_and_bounds_its_entries():
    from fleet.messages import decode, encode

    roster = build_roster([state("r1", 5.0, sim_tick=3)], 5.0, 1, 4)
    assert decode(FleetRoster, encode(roster)) == roster
    assert roster.robots[0].sim_tick == 3


def test_a_ring_member_that_left_repels_from_where_it_was_last_known_if_near():
    """Not heard at full rate and stale: still a repeller, when its last news is near."""
    core = running_core("r2")
    left = entries_of(state("r3", 1000.0, bias=(3.75, -2.0)))  # 10 s old: gone
    near = core_tick(core, {}, left, repel_ids=set(), near_m=1.5)
    alone = core_tick(core, {}, {}, repel_ids=set(), near_m=1.5)
    assert near.mode == alone.mode == "running" and near.wheels_rad_s != alone.wheels_rad_s
    # last known far away, it is passed over
    far = entries_of(state("r3", 1000.0, bias=(9.0, 9.0)))
    assert core_tick(core, {}, far, repel_ids=set(), near_m=1.5).wheels_rad_s == alone.wheels_rad_s


def test_two_agents_on_one_id_both_repel_whichever_the_full_rate_state_came_from():
    core = running_core("r2")
    a, b = "a" * 16, "b" * 16
    listed_b = entries_of(state("r9", 1009.95, bias=(3.75, -2.0), session=b))
    heard_a = {"r9": state("r9", 1009.99, bias=(3.95, -1.75), session=a)}
    both = core_tick(core, heard_a, listed_b)
    only_b = core_tick(core, {}, listed_b)
    only_a = core_tick(core, heard_a, {"r9": RosterEntry.of(heard_a["r9"])})
    assert both.wheels_rad_s not in (only_a.wheels_rad_s, only_b.wheels_rad_s)


def test_a_roster_slower_than_half_the_age_an_agent_drives_by_is_refused():
    from fleet.roster import roster_rate_problem

    assert roster_rate_problem(10.0, 0.5) is None  # the default: 0.1 s within 0.4 s
    assert roster_rate_problem(4.0, 0.5) is None  # 0.25 s, half of 0.5 s
    assert "at least every 0.25 s" in roster_rate_problem(3.0, 0.5)
    assert roster_rate_problem(10.0, 0.15) is not None  # a tight state timeout wants more


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(st.none(), st.tuples(st.floats(-20, 20), st.floats(-20, 20))),
        max_size=40,
    ),
    st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    st.floats(0.0, 10.0),
)
def test_the_near_index_never_leaves_out_an_entry_within_the_radius(places, origin, step, r_m):
    from fleet.roster import NearIndex

    entries = {}
    for k, place in enumerate(places):
        entry = RosterEntry.of(state(f"r{k}", 1.0, bias=place or (0.0, 0.0)))
        entries[f"r{k}"] = entry if place else entry.model_copy(update={"bias_x_m": None})
    index = NearIndex(entries, origin)
    point = (origin[0] + step[0], origin[1] + step[1])
    candidates = index.candidates(point, r_m)
    assert len(set(candidates)) == len(candidates)
    for robot_id, entry in entries.items():
        if (
            entry.bias_x_m is None
            or math.hypot(entry.bias_x_m - point[0], entry.bias_y_m - point[1]) <= r_m
        ):
            assert robot_id in candidates
    assert index.rank == {robot_id: k for k, robot_id in enumerate(entries)}
    assert sorted(index.candidates(point, math.inf)) == sorted(entries)


def test_scoped_a_tick_looks_at_the_near_entries_alone_and_decides_as_by_every_entry():
    """Thirty strangers in the roster: a robot moving on between rosters, going by the
    entries' distances from where it first was, decides as one given only the entries
    within `near_m` of where it is now (those beyond are passed over anyway)."""
    import random

    from fleet.messages import TargetState

    rng = random.Random(7)
    strangers = [
        state(f"s{k}", 1009.95, bias=(4.0 + rng.uniform(-3, 3), -2.0 + rng.uniform(-3, 3)))
        for k in range(30)
    ]
    entries = entries_of(*strangers)
    target = TargetState(seq=0, stamp_s=1009.99, x_m=1.5, y_m=-1.5, vx_m_s=0.0, vy_m_s=0.0,
                         source="model")  # fmt: skip
    moving = running_core("r2")
    differs = 0
    for k in range(8):
        pose = (4.0 + 0.3 * k, -2.0 - 0.2 * k, math.pi)
        near_m = 1.2
        bias = (pose[0] - moving.context.gains.bias_m, pose[1])
        near = {
            robot_id: entry for robot_id, entry in entries.items()
            if math.hypot(entry.bias_x_m - bias[0], entry.bias_y_m - bias[1]) <= near_m
        }  # fmt: skip
        results = [
            core.tick(1010.0, pose, True, "connected", target, {}, 20.0, roster=roster,
                      roster_stamp_s=1009.96, repel_ids=set(), near_m=near_m)
            for core, roster in ((moving, entries), (running_core("r2"), near))
        ]  # fmt: skip
        assert results[0] == results[1] and results[0].mode == "running"
        alone = running_core("r2").tick(1010.0, pose, True, "connected", target, {}, 20.0,
                                        roster={}, roster_stamp_s=1009.96, repel_ids=set(),
                                        near_m=near_m)  # fmt: skip
        differs += near != {} and alone.wheels_rad_s != results[0].wheels_rad_s
    assert differs >= 3  # the near strangers did repel
