import math
import threading
import time

import pytest
from tests_fleet_helpers import robot_state
from waiting import eventually

from fleet.errors import FleetError
from fleet.messages import FleetStatus, Mission, PoseFix, RobotState, TargetState, encode
from fleet.mission import load_mission
from robot_agent.bringup.pose_fix import PoseFixMeasure


def test_valid_messages_arrive_typed_and_malformed_ones_are_counted(bus_factory):
    sender, receiver = bus_factory(), bus_factory()
    got, rejected = [], []
    receiver.subscribe(
        receiver.keys.robot_states, RobotState, lambda key, m: got.append((key, m)),
        lambda key, kind, text: rejected.append(kind),
    )  # fmt: skip
    keys = sender.keys
    assert eventually(
        lambda: sender.publish(keys.robot_state("r1"), robot_state("r1")) or bool(got)
    )
    key, message = got[-1]
    assert key == keys.robot_state("r1") and message.robot_id == "r1"
    # held until queued: a put dropped by a loaded machine's full queue would not be counted
    bad = encode(robot_state("r1"))
    sender.put_raw(keys.robot_state("r1"), b"{not json", block=True)
    sender.put_raw(keys.robot_state("r1"), bad.replace(b"1.0", b"NaN", 1), block=True)
    sender.put_raw(keys.robot_state("r2"), bad, block=True)  # id disagrees with key
    sender.put_raw(keys.robot_state("r1"), b"x" * (70 * 1024), block=True)
    assert eventually(lambda: len(rejected) >= 4)
    assert sorted(rejected) == ["invalid", "json", "key_mismatch", "oversize"]
    assert receiver.rejected_total == 4


def test_queryables_answer_late_joiners(bus_factory):
    server, client = bus_factory(), bus_factory()
    mission = load_mission("paper-case-1", 0.0)
    server.serve(server.keys.mission, lambda payload: mission)
    server.serve(server.keys.status, lambda payload: "no status yet")
    answers = []
    assert eventually(
        lambda: answers.extend(client.query(client.keys.mission, Mission)[0]) or answers
    )
    assert answers[0] == mission
    replies, errors = client.query(client.keys.status, FleetStatus)
    assert replies == [] and errors == ["no status yet"]


def test_liveliness_shows_who_is_there_and_who_left(bus_factory):
    watcher, robot = bus_factory(), bus_factory()
    seen: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def on_change(key, alive):
        with lock:
            seen.append((key, alive))

    watcher.watch_liveliness(watcher.keys.alive_all, on_change)
    token = robot.declare_token(robot.keys.alive_robot("r3"))
    assert eventually(lambda: (robot.keys.alive_robot("r3"), True) in seen)
    assert watcher.liveliness_present(watcher.keys.alive_robots) == [robot.keys.alive_robot("r3")]
    token.undeclare()
    assert eventually(lambda: (robot.keys.alive_robot("r3"), False) in seen)


def test_fleets_do_not_hear_each_other(bus_factory):
    ours, theirs = bus_factory("ours"), bus_factory("theirs")
    got = []
    ours.subscribe(ours.keys.target, TargetState, lambda key, m: got.append(m))
    target = TargetState(seq=0, stamp_s=0.0, x_m=0, y_m=0, vx_m_s=0, vy_m_s=0, source="model")
    probe = bus_factory("ours")
    assert eventually(lambda: probe.publish(probe.keys.target, target) or bool(got))
    count = len(got)
    foreign = target.model_copy(update={"x_m": 99.0})
    for _ in range(20):
        theirs.publish(theirs.keys.target, foreign)
    probe.publish(probe.keys.target, target)  # published after theirs: a barrier
    assert eventually(lambda: len(got) > count)
    assert all(m.x_m == 0.0 for m in got)


def test_a_command_for_one_robot_is_not_taken_for_a_key_mismatch(bus_factory):
    from fleet.messages import Command

    sender, receiver = bus_factory(), bus_factory()
    got = []
    receiver.subscribe(receiver.keys.cmd, Command, lambda key, m: got.append(m))
    command = Command(seq=1, stamp_s=1.0, action="estop", robot_id="r2")
    assert eventually(lambda: sender.publish(sender.keys.cmd, command) or bool(got))
    assert got[-1].robot_id == "r2" and receiver.rejected_total == 0


def test_a_guarded_bus_drops_replays_and_stale_stamps_and_counts_them(bus_factory):
    import itertools
    import time

    from fleet.freshness import Freshness

    sender, receiver = bus_factory(), bus_factory()
    receiver.guard(Freshness(5.0, time.time))
    got = []
    receiver.subscribe(receiver.keys.target, TargetState, lambda key, m: got.append(m.seq))
    seqs = itertools.count()

    def target(seq, stamp_s=None):
        return TargetState(seq=seq, stamp_s=time.time() if stamp_s is None else stamp_s,
                           x_m=0, y_m=0, vx_m_s=0, vy_m_s=0, source="model")  # fmt: skip

    key = sender.keys.target
    assert eventually(lambda: sender.publish(key, target(next(seqs))) or bool(got))
    newest = next(seqs) + 100  # after what is still on its way
    sender.publish(key, target(newest))
    assert eventually(lambda: got[-1] == newest)
    before = sum(receiver.rejected.values())
    sender.publish(key, target(newest))  # the same again
    sender.publish(key, target(0))  # an older one
    sender.publish(key, target(next(seqs) + 100, stamp_s=time.time() - 60.0))  # a minute old
    barrier = next(seqs) + 200
    sender.publish(key, target(barrier))
    assert eventually(lambda: got[-1] == barrier)
    assert got[-2:] == [newest, barrier]
    assert before == 0 and dict(receiver.rejected) == {"replay": 2, "stale": 1}


def test_drain_newest_parses_only_each_keys_newest_and_falls_back_past_a_malformed_one(
    bus_factory,
):
    sender, receiver = bus_factory(), bus_factory()
    keys = receiver.keys
    arrived = []
    receiver.subscribe_raw(keys.robot_states, lambda key, payload, encoding: arrived.append(key))
    queue = receiver.subscribe_queue(keys.robot_states, RobotState, 64)
    assert eventually(
        lambda: sender.publish(keys.robot_state("r1"), robot_state("r1", seq=0)) or arrived
    )
    queue.drain()  # the routes are up: start from an empty queue
    arrived.clear()
    for message in (robot_state("r1", seq=1), robot_state("r1", seq=2), robot_state("r2", seq=1)):
        sender.publish(keys.robot_state(message.robot_id), message)
    sender.put_raw(keys.robot_state("r2"), b"{not json")
    # a last sample on a third key: once the callback has it, the four before it are in the
    # queue too (one session dispatches each sample to all its subscribers in turn)
    sender.publish(keys.robot_state("r3"), robot_state("r3"))
    assert eventually(lambda: keys.robot_state("r3") in arrived)
    newest = [(key, m) for key, m in queue.drain_newest() if key != keys.robot_state("r3")]
    assert [(key, m.seq) for key, m in newest] == [
        (keys.robot_state("r1"), 2), (keys.robot_state("r2"), 1)
    ]  # fmt: skip
    assert queue.rejected == 1 and receiver.rejected_total == 1
    assert queue.drain_newest() == []  # the older ones went with the drain, unparsed


def test_a_sibling_session_hears_what_its_first_sends_through_the_router(router, tmp_path):
    """The agent's check that the router passes its state opens a second session like its
    first: also from a Zenoh file of one's own that fixes the session's `id` (a router
    refuses two sessions with one id)."""
    from fleet.bus import FleetBus
    from fleet.zenoh_config import load_config_file

    own = tmp_path / "zenoh.json5"
    own.write_text(
        '{mode: "client", id: "1f2e3d4c5b6a7988", scouting: {multicast: {enabled: false}}}'
    )
    config = load_config_file(own, [router])
    with FleetBus(config, "t") as first, first.sibling().open(timeout_s=30.0) as second:
        assert first.is_client() and first.has_router() and second.has_router()
        assert first.session.info.zid() != second.session.info.zid()
        heard = []
        second.subscribe(second.keys.robot_state("r1"), RobotState, lambda k, m: heard.append(m))
        assert eventually(lambda: first.publish(first.keys.robot_state("r1"), robot_state("r1"))
                          or heard, 30.0)  # fmt: skip


def test_a_pose_fix_measure_reads_where_a_robot_stopped_from_its_fixes(bus_factory):
    """`robot-agent check|calibrate --pose-fix`: the start and the end of a motion from the
    robot's own pose fixes (the mean of those that arrive once it stands)."""
    mocap, robot = bus_factory(), bus_factory()
    pose = [1.0, 2.0, math.pi / 2]
    stop = threading.Event()

    def publish() -> None:
        seq = 0
        while not stop.wait(0.01):
            seq += 1
            fix = PoseFix(seq=seq, stamp_s=time.time(), x_m=pose[0], y_m=pose[1],
                          theta_rad=pose[2], std_xy_m=0.001, std_theta_rad=0.001)  # fmt: skip
            mocap.publish(mocap.keys.pose_fix("r1"), fix)

    measure = PoseFixMeasure(robot, "r1", settle_s=0.1, timeout_s=5.0)
    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    try:
        measure.start()
        pose[:] = [1.0, 2.5, math.pi]  # 0.5 m along the start heading, then a left turn
        forward_m, left_m, turned_rad = measure.end()
        assert measure.end_distance() == pytest.approx(0.5, abs=1e-6)
        assert measure.end_heading() == pytest.approx(math.pi / 2, abs=1e-6)
    finally:
        stop.set()
        publisher.join()
    assert (forward_m, left_m, turned_rad) == pytest.approx((0.5, 0.0, math.pi / 2), abs=1e-6)
    silent = PoseFixMeasure(robot, "r2", settle_s=0.1, timeout_s=0.3)
    with pytest.raises(FleetError, match="is the motion capture publishing"):
        silent.start()
