"""The Foxglove view on a real Zenoh session (no links: its own puts come back to it) and
a real WebSocket server, read by a headless client that speaks the protocol."""

import contextlib
import json
import math
import ssl
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from tests_fleet_helpers import documented_view_topics
from waiting import eventually

from benchmarks.foxglove_client import ViewClient
from fleet.bus import FleetBus
from fleet.messages import Command, FleetStatus, RobotState, SimTruth, TargetState
from fleet.mission import mission_from_scenario
from fleet.recording import FLUSH_PERIOD_S, McapRecorder
from fleet.scenario_files import load_scenario
from ground_station.operator_secret import PLACEHOLDER, make_secret
from ground_station.view import FleetView, ViewTls, parse_listen, services_allowed
from ground_station.view_frames import STATIC_PERIOD_S
from ground_station.view_model import (
    OUT_SHOWN_S,
    TARGET_PATH_POINTS,
    TRAIL_POINTS,
    FleetPicture,
    events,
)

ROOT = Path(__file__).resolve().parents[2]
ISOLATED = {
    "mode": "peer",
    "scouting": {"multicast": {"enabled": False}},
    "listen": {"endpoints": []},
    "connect": {"endpoints": []},
}


def strict_json(payload):
    def refuse(name):
        raise ValueError(f"{name} in JSON")

    return json.loads(payload, parse_constant=refuse)


def mission_with_obstacles():
    scenario = load_scenario("paper-case-2")
    mission = mission_from_scenario(scenario, 0.0)
    assert mission.obstacles, "paper-case-2 has obstacles"
    return mission


def state(robot_id, t_s, x_m=1.0, y_m=0.0, mode="running", seq=0, **extra):
    known = x_m is not None
    fields = dict(
        robot_id=robot_id, seq=seq, stamp_s=t_s, x_m=x_m, y_m=y_m,
        theta_rad=0.5 if known else None, bias_x_m=x_m + 0.05 if known else None,
        bias_y_m=y_m, phase_rad=0.1 if known else None, radius_m=1.0 if known else None,
        v_m_s=0.1, w_rad_s=0.0, mode=mode, reason="" if mode == "running" else "x",
        front_id=None, target_age_s=0.0, link="connected", rejected=0, deadline_misses=0,
    )  # fmt: skip
    fields.update(extra)
    return RobotState(**fields)


def target(t_s, x_m=0.0, seq=0):
    return TargetState(seq=seq, stamp_s=t_s, x_m=x_m, y_m=0.0, vx_m_s=0.1, vy_m_s=0.0,
                       source="model")  # fmt: skip


# --- the picture and its events (pure) -------------------------------------------------------
def test_a_silent_robot_goes_out_then_leaves_the_picture():
    mission = mission_with_obstacles()
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    r1, r2 = mission.ring[:2]
    fleet.on_state("k", state(r1, 10.0))
    fleet.on_state("k", state(r2, 10.0))
    first = fleet.picture(10.0)
    assert [r.row.mode for r in first.robots] == ["running", "running"]
    fleet.on_state("k", state(r1, 11.0, seq=1))
    second = fleet.picture(11.0)
    modes = {r.row.robot_id: r.row.mode for r in second.robots}
    assert modes == {r1: "running", r2: "out"}
    said = events(first, second)
    assert ("warning", f"{r2}: dropped out (no state for 1.0 s (was running))") in said
    fleet.on_state("k", state(r1, 10.0 + OUT_SHOWN_S + 0.5, seq=2))
    third = fleet.picture(0.0)
    assert [r.row.robot_id for r in third.robots] == [r1]
    assert any("no longer shown" in text for _, text in events(second, third))
    fleet.on_state("k", state(r2, 16.0, seq=3))
    back = fleet.picture(0.0)
    assert any(text.startswith(f"{r2}: heard") for _, text in events(third, back))


def test_events_name_mode_link_and_rejection_changes_and_the_fleet_status():
    mission = mission_with_obstacles()
    r1 = mission.ring[0]
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    fleet.on_status("s", FleetStatus(seq=1, stamp_s=1.0, state="running"))
    fleet.on_state("k", state(r1, 1.0))
    before = fleet.picture(1.0)
    fleet.on_status("s", FleetStatus(seq=2, stamp_s=1.1, state="estop"))
    fleet.on_state("k", state(r1, 1.1, mode="estop", link="reconnecting", rejected=3, seq=1))
    said = events(before, fleet.picture(1.1))
    assert ("error", "fleet: running → estop") in said
    assert ("error", f"{r1}: running → estop: x") in said
    assert ("warning", f"{r1}: motor controller link connected → reconnecting") in said
    assert ("warning", f"{r1}: dropped 3 malformed messages") in said
    assert events(fleet.picture(1.1), fleet.picture(1.1)) == []


def test_the_target_is_drawn_where_it_is_now_and_trails_keep_only_real_moves():
    fleet = FleetPicture()
    fleet.on_target("t", target(2.0))
    assert fleet.picture(0.0).target_xy_m == pytest.approx((0.0, 0.0))
    fleet.on_state("k", state("r1", 3.0))
    assert fleet.picture(0.0).target_xy_m == pytest.approx((0.1, 0.0))  # moved on 1 s (Eq. 2)
    for k in range(5):
        fleet.on_state("k", state("r1", 3.0 + k * 0.02, x_m=1.0 + k * 0.001, seq=k))
    assert len(fleet.picture(0.0).robots[0].trail_xy_m) == 1  # 4 mm of jitter is no trail
    fleet.on_state("k", state("r1", 4.0, x_m=1.5, seq=9))
    assert len(fleet.picture(0.0).robots[0].trail_xy_m) == 2


def test_trails_and_the_target_path_keep_their_newest_points_only():
    fleet = FleetPicture()
    for k in range(TRAIL_POINTS + 30):  # each 10 cm on: a point each time
        fleet.on_state("k", state("r1", 3.0 + k, x_m=1.0 + 0.1 * k, seq=k))
    for k in range(TARGET_PATH_POINTS + 30):
        fleet.on_target("t", target(0.5 * k, x_m=0.1 * k, seq=k))  # older than the states
    picture = fleet.picture(0.0)
    trail = picture.robots[0].trail_xy_m
    assert len(trail) == TRAIL_POINTS
    assert trail[-1] == pytest.approx((1.05 + 0.1 * (TRAIL_POINTS + 29), 0.0))  # bias point
    assert trail[0] == pytest.approx((1.05 + 0.1 * 30, 0.0))
    path = picture.target_path_xy_m
    assert len(path) == TARGET_PATH_POINTS
    assert path[0] == pytest.approx((3.0, 0.0)) and path[-1][0] == pytest.approx(
        0.1 * (TARGET_PATH_POINTS + 29)
    )


def scene_class():
    """The protobuf class of foxglove.SceneUpdate, from the SDK's own descriptor."""
    from foxglove.messages import SceneUpdate
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for proto in descriptor_pb2.FileDescriptorSet.FromString(SceneUpdate.get_schema().data).file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))


def test_obstacles_fade_unless_republished_and_a_new_mission_sends_its_own_at_once(monkeypatch):
    from foxglove import Context

    from ground_station import view_frames, view_scene

    statics = []
    real = view_scene.static_update
    monkeypatch.setattr(view_scene, "static_update",
                        lambda m, t: statics.append(m) or real(m, t))  # fmt: skip
    mission = mission_with_obstacles()
    fewer = mission.model_copy(update={"obstacles": mission.obstacles[:1]})
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    frames = view_frames.ViewFrames(Context())
    for t_s in (1.0, 1.1, 1.2):
        fleet.on_state("k", state(mission.ring[0], t_s, seq=int(t_s * 10)))
        frames.log(fleet.picture(0.0))
    assert statics == [mission]  # once, not every frame
    fleet.on_mission("m", fewer)
    fleet.on_state("k", state(mission.ring[0], 1.3, seq=13))
    frames.log(fleet.picture(0.0))
    assert statics == [mission, fewer]  # the new mission's obstacles at once
    decoded = scene_class().FromString(real(mission, 1.0).encode())
    assert len(decoded.entities) == len(mission.obstacles)
    assert all(e.lifetime.seconds == 3 for e in decoded.entities)  # the old ones fade


def test_services_are_offered_on_loopback_or_over_tls_only():
    assert services_allowed("127.0.0.1", tls=False)
    assert services_allowed("::1", tls=False)
    assert services_allowed("localhost", tls=False)
    assert not services_allowed("0.0.0.0", tls=False)
    assert not services_allowed("192.168.1.20", tls=False)
    assert services_allowed("192.168.1.20", tls=True)
    assert parse_listen("[::1]:0") == ("::1", 0)
    for bad in ("8765", "host:port", "127.0.0.1:70000", ":8765"):
        with pytest.raises(Exception, match="view-listen"):
            parse_listen(bad)


def test_a_port_it_cannot_serve_on_is_one_clear_error():
    import socket

    from fleet.errors import FleetError

    with socket.socket() as taken, FleetBus(ISOLATED, "v") as bus:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(FleetError, match=f"cannot serve the view on 127.0.0.1:{port}"):
            FleetView(bus, host="127.0.0.1", port=port, view_hz=50.0)


# --- the live view, read by a protocol client ------------------------------------------------
@pytest.fixture
def live_view(tmp_path):
    """A view served and recorded (`view.recorder.path`), its bus, mission, commands seen."""
    mission = mission_with_obstacles()
    recorder = McapRecorder(tmp_path / "view.mcap")
    secret = make_secret(tmp_path / "operator.secret")
    with FleetBus(ISOLATED, "v") as bus:
        commands = []
        bus.subscribe(bus.keys.cmd, Command, lambda key, c: commands.append(c))
        view = FleetView(bus, port=0, view_hz=50.0, recorder=recorder, operator_secret=secret)
        view.picture.on_mission("m", mission)
        try:
            yield view, bus, mission, commands
        finally:
            view.close()
            recorder.close()


def feed(bus, mission, t_s, seq, first_mode="running"):
    """One tick of a fleet: every ring robot's state and truth, and the target; the first
    robot in `first_mode`."""
    bus.publish(bus.keys.target, target(t_s, seq=seq))
    for k, robot_id in enumerate(mission.ring):
        angle = 2 * math.pi * k / len(mission.ring)
        x, y = 0.1 * t_s + math.cos(angle), math.sin(angle)
        if k == 1:  # one robot does not know where it is: nulls, no NaN anywhere
            x = y = None
        mode = first_mode if k == 0 else "running"
        bus.publish(bus.keys.robot_state(robot_id), state(robot_id, t_s, x, y, mode, seq))
        bus.publish(
            bus.keys.truth(robot_id),
            SimTruth(robot_id=robot_id, stamp_s=t_s, x_m=math.cos(angle), y_m=math.sin(angle),
                     theta_rad=0.0, v_m_s=0.1, w_rad_s=0.0),
        )  # fmt: skip


def run_frames(view, bus, mission, client, condition, start_seq=0, events=False):
    """Frames until the client has what `condition` wants; with `events`, the first robot
    changes its mode every frame, so every frame logs an event on /fleet/log."""
    seq = start_seq
    while not condition(client):
        seq += 1
        mode = ("waiting" if seq % 2 else "running") if events else "running"
        feed(bus, mission, 100.0 + 0.02 * seq, seq, mode)
        view.frame()
        with contextlib.suppress(TimeoutError):
            client.wait_for(condition, 0.02)
        if seq >= start_seq + 2000:
            got = {topic: len(client.messages(topic)) for topic in sorted(client.topics())}
            raise AssertionError(f"the client never got what it waited for: {got}, "
                                 f"resubscribed {client.resubscribed}")  # fmt: skip
    return seq


def test_a_viewer_gets_every_robot_circle_obstacle_and_the_target_decoded(live_view):
    view, bus, mission, _ = live_view
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
        client.wait_for(lambda c: {"/fleet/scene", "/tf", "/fleet/log"} <= c.topics())
        obstacles = {f"obstacle/{k}" for k in range(len(mission.obstacles))}

        def enough(c):
            scenes = c.messages("/fleet/scene")
            return len(scenes) >= 30 and obstacles <= {
                e.id for m in scenes for e in m.decoded.entities
            }

        run_frames(view, bus, mission, client, enough)
        patterns = documented_view_topics()
        assert len(patterns) == 4
        for topic in client.topics():
            assert any(p.match(topic) for p in patterns), f"{topic} is not in docs/foxglove.md"
        ids = {e.id for m in client.messages("/fleet/scene") for e in m.decoded.entities}
        unknown = mission.ring[1]
        for robot_id in mission.ring:
            assert f"circle/{robot_id}" in ids
            if robot_id != unknown:
                assert {f"robot/{robot_id}", f"bias/{robot_id}", f"trail/{robot_id}"} <= ids
        assert f"robot/{unknown}" not in ids  # no pose, no body drawn
        assert {"target", "ring"} <= ids
        frames = [f.child_frame_id for m in client.messages("/tf") for f in m.decoded.transforms]
        assert f"{mission.ring[0]}" in frames and f"{mission.ring[0]}/truth" in frames
        assert f"{unknown}/truth" in frames and unknown not in frames
        for topic in client.topics():
            times = [m.log_time_ns for m in client.messages(topic)]
            assert times == sorted(times), topic
            if topic == "/tf" or topic.endswith("/errors"):  # one a frame: each a later time
                assert len(set(times)) == len(times), topic
        rows = client.messages(f"/fleet/robot/{unknown}/errors")
        assert rows
        for message in rows:
            row = strict_json(message.payload)
            assert row["robot_id"] == unknown and row["radius_err_m"] is None
        json_channels = [c for c in client.channels.values() if c.encoding == "json"]
        assert {c.topic for c in json_channels} == {
            f"/fleet/robot/{r}/errors" for r in mission.ring
        }
        for channel in json_channels:  # each row valid against the schema it advertised
            assert channel.schema_encoding == "jsonschema"
            validator = jsonschema.Draft202012Validator(json.loads(channel.schema))
            rows = client.messages(channel.topic)
            assert rows
            for message in rows:
                validator.validate(strict_json(message.payload))  # and no NaN, no Infinity
        # every entity drawn in a frame of its own has that frame in /tf at the same time
        transforms = {m.log_time_ns: {f.child_frame_id for f in m.decoded.transforms}
                      for m in client.messages("/tf")}  # fmt: skip
        for message in client.messages("/fleet/scene"):
            for entity in message.decoded.entities:
                if entity.frame_id != "world":
                    assert entity.frame_locked, entity.id
                    assert entity.frame_id in transforms[message.log_time_ns], entity.id
    # a late viewer, subscribing after the obstacles went out, has them within a second
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as late:
        sent_before_s = view.frames._static_wall_s
        late.wait_for(lambda c: "/fleet/scene" in c.topics())
        subscribed_s = time.monotonic()
        assert sent_before_s < subscribed_s

        def has_obstacles(c):
            return any(e.id.startswith("obstacle/") for m in c.messages("/fleet/scene")
                       for e in m.decoded.entities)  # fmt: skip

        run_frames(view, bus, mission, late, has_obstacles, 5000)
        assert time.monotonic() - subscribed_s <= STATIC_PERIOD_S + 0.5


def test_every_ring_robots_plot_channel_is_advertised_before_its_first_state(live_view):
    view, bus, mission, _ = live_view
    bus.publish(bus.keys.target, target(100.0))  # a clock for the picture, no robot yet
    assert eventually(lambda: view.frame() is not None, 10.0)
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
        wanted = {f"/fleet/robot/{robot_id}/errors" for robot_id in mission.ring}
        client.wait_for(lambda c: wanted <= c.topics())
        assert all(not client.messages(topic) for topic in wanted)  # no row yet: none sent


def test_the_recording_holds_every_message_the_viewer_got_byte_for_byte(live_view):
    view, bus, mission, _ = live_view
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
        client.wait_for(lambda c: {"/fleet/scene", "/tf", "/fleet/log"} <= c.topics())
        # the robots first heard are logged once, perhaps before the client's subscriptions
        # are in (on a slow machine they were): events every frame from its first scene on
        seq = run_frames(view, bus, mission, client, lambda c: c.messages("/fleet/scene"))
        run_frames(view, bus, mission, client, lambda c: len(c.messages("/fleet/log")) >= 3
                   and len(c.messages("/fleet/scene")) >= 20, seq, events=True)  # fmt: skip
        got = [(m.topic, m.log_time_ns, m.payload) for m in client.received]
    view.recorder.close()
    with view.recorder.path.open("rb") as stream:
        reader = make_reader(stream)
        recorded = {(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()}
        encodings = {c.topic: (s.name, c.message_encoding) for s, c, _ in reader.iter_messages()}
    missing = [g[:2] for g in got if g not in recorded]
    assert not missing
    assert {t for t, _, _ in got} >= {"/fleet/scene", "/tf", "/fleet/log"}
    assert encodings["/fleet/scene"] == ("foxglove.SceneUpdate", "protobuf")
    assert encodings[f"/fleet/robot/{mission.ring[0]}/errors"] == ("RobotErrors", "json")


def test_a_stuck_viewer_holds_up_nothing_and_gets_current_frames_when_it_reads_again(live_view):
    view, bus, mission, _ = live_view
    client = ViewClient(f"ws://127.0.0.1:{view.server.port}")

    def frames_unread(first, count):
        """`count` frames while the viewer reads nothing, in a thread: False if they hang."""

        def frames():
            for k in range(first, first + count):
                if k % 10 == 0:  # the fleet moves on now and then; every frame is logged
                    feed(bus, mission, 100.0 + 0.02 * k, k)
                view.frame()

        worker = threading.Thread(target=frames, daemon=True)
        worker.start()
        worker.join(120)
        return not worker.is_alive()

    try:
        run_frames(view, bus, mission, client, lambda c: c.messages("/fleet/scene"))
        client.paused.set()
        assert frames_unread(10_000, 600), "a viewer that does not read held the view up"
        newest_ns = view.frames.last_log_ns
        client.paused.clear()
        client.wait_for(lambda c: any(m.log_time_ns == newest_ns for m in c.received), 30)
        # stuck again, until far more than the socket and the server's backlog hold:
        # closing must not wait for it
        client.paused.set()
        assert frames_unread(20_000, 2000)
        closer = threading.Thread(target=view.close, daemon=True)
        closer.start()
        closer.join(30)
        assert not closer.is_alive(), "closing waited for the stuck viewer"
    finally:
        client.close()


def test_a_recording_replays_into_a_live_view_as_it_was_recorded(live_view, tmp_path):
    from ground_station.view_replay import Replay

    view, bus, mission, _ = live_view
    for k in range(1, 120):
        feed(bus, mission, 100.0 + 0.02 * k, k)
        view.frame()
    view.recorder.close()
    with view.recorder.path.open("rb") as stream:
        recorded = [
            (c.topic, m.log_time, m.data)
            for _, c, m in make_reader(stream).iter_messages(log_time_order=True)
            if not c.topic.startswith("fleet/")  # the raw keys are not replayed
        ]
    assert len(recorded) > 500
    replay = Replay(view.recorder.path, port=0, speed=10.0)
    assert replay.messages == len(recorded)  # counted from the file's summary
    stop = threading.Event()
    try:
        with ViewClient(f"ws://127.0.0.1:{replay.server.port}") as client:
            player = threading.Thread(target=replay.play, args=(stop, 30.0), daemon=True)
            player.start()
            player.join(60)
            assert replay.played == len(recorded)
            client.wait_for(lambda c: len(c.received) >= len(recorded), 30)
            got = [(m.topic, m.log_time_ns, m.payload) for m in client.received]
        assert sorted(got) == sorted(recorded)
    finally:
        stop.set()
        replay.close()


def test_a_recording_without_its_summary_is_read_through_for_its_channels(tmp_path):
    from ground_station.view_replay import view_channels, view_messages

    mission = mission_with_obstacles()
    path = tmp_path / "frames.mcap"
    view_frames_recording(path, ticks=60, flush_period_s=0.0)  # a chunk per message
    whole = view_channels(path)
    assert whole.from_summary
    topics = {"/fleet/scene", "/tf", "/fleet/log"} | {
        f"/fleet/robot/{robot_id}/errors" for robot_id in mission.ring
    }
    assert set(whole.channels) == topics
    assert whole.messages == sum(1 for _ in view_messages(path)) > 60 * len(topics) - 60
    # a recorder killed mid-run leaves its chunks but no summary: the channels are found
    # by reading the file through, up to where it ends, and its frames still play
    data = path.read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: len(data) // 2])
    partial = view_channels(cut)
    assert not partial.from_summary
    assert set(partial.channels) == topics  # all of them in the first frame
    assert whole.messages // 3 < partial.messages < whole.messages
    times = [frame.log_time_ns for frame in view_messages(cut)]
    assert len(times) == partial.messages and times == sorted(times)


def test_a_recording_without_view_channels_is_refused_clearly(tmp_path):
    from fleet.errors import FleetError
    from ground_station.view_replay import Replay

    raw = McapRecorder(tmp_path / "raw.mcap")
    message = target(1.0)
    raw.record("fleet/v/ground/target", message.model_dump_json().encode(), message.encoding())
    raw.close()
    with pytest.raises(FleetError, match="holds no view channels"):
        Replay(tmp_path / "raw.mcap", port=0)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(FleetError, match="is not an MCAP file"):
        Replay(tmp_path / "junk.mcap", port=0)
    (tmp_path / "mission.toml").write_text('mission_id = "m"\n')  # the wrong file given
    with pytest.raises(FleetError, match="is not an MCAP file"):
        Replay(tmp_path / "mission.toml", port=0)
    with pytest.raises(FleetError, match="cannot read recording"):
        Replay(tmp_path / "missing.mcap", port=0)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(FleetError, match="is empty"):
        Replay(tmp_path / "empty.mcap", port=0)
    # a recorder killed before its first chunk: the header alone
    (tmp_path / "header.mcap").write_bytes((tmp_path / "raw.mcap").read_bytes()[:40])
    with pytest.raises(FleetError, match="no summary and no view frames before it ends"):
        Replay(tmp_path / "header.mcap", port=0)


def test_the_services_publish_commands_and_refuse_bad_requests(live_view):
    view, _, mission, commands = live_view
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
        assert set(client.wait_for(lambda c: len(c.services) == 4 and c.services)) == {
            "estop", "clear", "start", "stop",
        }  # fmt: skip
        assert client.call("estop", {}) == ("ok", b'{"action": "estop", "robot_id": null}')
        secret = view.operator_secret.value
        status, _ = client.call("stop", {"robot_id": mission.ring[2], "secret": secret})
        assert status == "ok"
        for bad in ({"robot_id": "R1!"}, {"robot": "r1"}, {"robot_id": 3}):
            status, why = client.call("start", {**bad, "secret": secret})
            assert status == "failure" and b"robot" in why, (bad, why)
        client.wait_for(lambda c: len(commands) >= 2)
    assert [(c.action, c.robot_id) for c in commands] == [
        ("estop", None), ("stop", mission.ring[2]),
    ]  # fmt: skip
    assert commands[0].seq < commands[1].seq  # one session, counting: never taken for a replay


def test_the_views_estop_is_repeated_until_every_live_robot_shows_it(live_view):
    """As `ground-station estop` does: the button's e-stop goes out at once and again
    every 50 ms while a live robot is not in estop; it stops once every robot shows it,
    and a clear sent meanwhile ends the repeats (a repeat after it would latch again)."""
    view, bus, _, commands = live_view
    mode, done = ["running"], threading.Event()

    def robot():  # r1 at 50 Hz, in the mode the test sets
        for seq in range(1, 100_000):
            bus.publish(bus.keys.robot_state("r1"), state("r1", time.time(), mode=mode[0], seq=seq))
            if done.wait(0.02):
                return

    def estops():
        return sum(1 for c in list(commands) if c.action == "estop")

    def quiet_for(wait_s):  # how many e-stops, once none has come for `wait_s`
        before = estops()
        return before if estops_after(wait_s, estops) == before else None

    bus.declare_token(bus.keys.alive_robot("r1"))  # live, as its agent's token says
    ticking = threading.Thread(target=robot, daemon=True)
    ticking.start()
    try:
        with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
            client.wait_for(lambda c: len(c.services) == 4 and c.services)
            assert client.call("estop", {}) == ("ok", b'{"action": "estop", "robot_id": null}')
            assert eventually(lambda: estops() >= 3, 10.0)  # r1 runs on: sent again
            mode[0] = "estop"
            settled = eventually(lambda: quiet_for(0.2), 10.0)  # r1 shows it: no more
            # again, and the operator clears before r1 shows the e-stop
            mode[0] = "running"
            assert client.call("estop", {})[0] == "ok"
            assert eventually(lambda: estops() >= settled + 2, 10.0)
            assert client.call("clear", {"secret": view.operator_secret.value})[0] == "ok"
            assert eventually(lambda: commands and commands[-1].action == "clear", 10.0)
            last = estops()
            assert estops_after(0.3, estops) == last  # not one e-stop after the clear
    finally:
        done.set()
        ticking.join(5.0)
    assert commands[-1].action == "clear"


def estops_after(wait_s, count):
    """`count()` after `wait_s`: that nothing more came (absence has no condition)."""
    time.sleep(wait_s)
    return count()


def test_clear_start_and_stop_need_the_operator_secret_and_estop_does_not(live_view):
    """Anyone who reaches the view's port may stop the fleet; only a viewer holding the
    operator secret may release an e-stop, start it or stop it."""
    view, _, _, commands = live_view
    secret = view.operator_secret.value
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
        for action in ("clear", "start", "stop"):
            for request, complaint in (
                ({}, b"needs the operator secret: send"),
                ({"secret": PLACEHOLDER}, b"pasted over PASTE-THE-OPERATOR-SECRET"),
                ({"secret": secret[:-1] + ("x" if secret[-1] != "x" else "y")}, b"refused"),
                ({"secret": 42}, b"refused"),
            ):
                status, why = client.call(action, request)
                assert status == "failure" and complaint in why, (action, request, why)
                assert b"operator.secret" in why and secret.encode() not in why
        assert client.call("estop", {})[0] == "ok"  # nothing asked of an e-stop
        for action in ("clear", "start", "stop"):
            assert client.call(action, {"secret": secret})[0] == "ok"
        client.wait_for(lambda c: len(commands) >= 4)
    assert [c.action for c in commands] == ["estop", "clear", "start", "stop"]


def test_a_view_with_no_operator_secret_obeys_only_the_estop():
    with FleetBus(ISOLATED, "v") as bus:
        view = FleetView(bus, port=0)
        try:
            with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
                status, why = client.call("clear", {"secret": "x" * 32})
                assert status == "failure" and b"has no operator secret" in why
                assert client.call("estop", {})[0] == "ok"
        finally:
            view.close()


def test_the_shipped_layout_sends_the_secrets_placeholder_where_it_is_needed():
    layout = json.loads((ROOT / "docs" / "foxglove" / "zenoh-fleet-layout.json").read_text())
    calls = {c["serviceName"]: json.loads(c["requestPayload"])
             for k, c in layout["configById"].items() if k.startswith("CallService")}  # fmt: skip
    assert calls["estop"] == {}
    assert {name: body for name, body in calls.items() if name != "estop"} == {
        name: {"secret": PLACEHOLDER} for name in calls if name != "estop"
    }
    assert {"clear", "start"} <= set(calls)
    docs = (ROOT / "docs" / "foxglove.md").read_text()
    assert PLACEHOLDER in docs and "operator.secret" in docs


def test_the_view_command_makes_its_secret_once_and_keeps_it(tmp_path, capsys):
    import stat

    from fleet.errors import FleetError
    from ground_station.cli import build_parser
    from ground_station.cli.view_setup import view_settings as _view_settings

    path = tmp_path / "state" / "operator.secret"
    argv = ["view", "--view-listen", "127.0.0.1:0", "--operator-secret", str(path)]
    first = _view_settings(build_parser().parse_args(argv), recording=False)
    assert first.secret_is_new and path.read_text().strip() == first.operator_secret.value
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    again = _view_settings(build_parser().parse_args(argv), recording=False)
    assert not again.secret_is_new and again.operator_secret == first.operator_secret
    path.chmod(0o644)
    with pytest.raises(FleetError, match="readable by others"):
        _view_settings(build_parser().parse_args(argv), recording=False)
    # off loopback without TLS the services are off, and no secret is made
    elsewhere = tmp_path / "other.secret"
    argv = ["view", "--view-listen", "0.0.0.0:0", "--operator-secret", str(elsewhere)]
    assert _view_settings(build_parser().parse_args(argv), recording=False).operator_secret is None
    assert not elsewhere.exists()


def test_a_view_over_tls_serves_wss_with_the_fleet_certificates(tmp_path):
    from ground_station.certs import init_certs

    certs = init_certs(tmp_path / "certs", "v", ["r1"], ("127.0.0.1", "localhost"))
    tls = ViewTls.load(certs.directory / "router.pem", certs.directory / "router.key")
    with FleetBus(ISOLATED, "v") as bus:
        view = FleetView(bus, port=0, tls=tls)
        try:
            assert view.url.startswith("wss://127.0.0.1:") and view.services_offered
            context = ssl.create_default_context(cafile=str(certs.directory / "ca.pem"))
            with ViewClient(view.url, ssl=context) as client:
                assert client.wait_for(lambda c: c.server_info)["capabilities"] == ["services"]
        finally:
            view.close()


def view_frames_recording(path, ticks=20, flush_period_s=FLUSH_PERIOD_S):
    """A recording of the view's frames alone (as a fleet's view writes them): ticks at
    20 Hz of `mission_with_obstacles`, its robots moving along x."""
    from foxglove import Context

    from ground_station.view_frames import ViewFrames

    mission = mission_with_obstacles()
    recorder = McapRecorder(path, flush_period_s=flush_period_s)
    frames = ViewFrames(Context(), recorder, wall_clock=None)
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    for k in range(ticks):
        t_s = 100.0 + 0.05 * k
        fleet.on_target("t", target(t_s, seq=k))
        for robot_id in mission.ring:
            fleet.on_state("k", state(robot_id, t_s, x_m=1.0 + 0.01 * k, seq=k))
        frames.log(fleet.picture(t_s))
    recorder.close()


def test_a_replay_serves_over_tls_and_refuses_its_tls_options_as_the_live_view_does(
    tmp_path, capsys
):
    from ground_station.certs import init_certs
    from ground_station.cli import main as ground_main
    from ground_station.view_replay import Replay

    path = tmp_path / "frames.mcap"
    view_frames_recording(path)
    certs = init_certs(tmp_path / "certs", "v", ["r1"], ("127.0.0.1", "localhost"))
    cert, key = certs.directory / "router.pem", certs.directory / "router.key"
    replay = Replay(path, port=0, tls=ViewTls.load(cert, key))
    try:
        assert replay.url.startswith("wss://127.0.0.1:")
        context = ssl.create_default_context(cafile=str(certs.directory / "ca.pem"))
        with ViewClient(replay.url, ssl=context) as client:
            assert client.wait_for(lambda c: c.server_info)["name"].startswith("zenoh-fleet")
    finally:
        replay.close()
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("garbage\n")
    for options, said in (
        (["--view-tls-cert", str(cert)], "--view-tls-cert and --view-tls-key go together"),
        (["--view-tls-cert", str(tmp_path / "none.pem"), "--view-tls-key", str(key)],
         "view TLS: [Errno 2] No such file or directory"),
        (["--view-tls-cert", str(garbage), "--view-tls-key", str(garbage)],
         "cannot serve the view on 127.0.0.1:0"),
    ):  # fmt: skip
        argv = ["view", str(path), "--view-listen", "127.0.0.1:0", "--exit-at-end", *options]
        assert ground_main(argv) == 2, options
        captured = capsys.readouterr()
        assert said in captured.err and "Traceback" not in captured.err
        assert "view: ws://" not in captured.out  # never served without the TLS asked for


def raw_recording(path, mission, seconds=2.0, hz=50.0):
    """A lockstep recorder's file: mission, target, states and truths at simulated times."""
    from fleet.keys import FleetKeys
    from fleet.messages import encode

    keys = FleetKeys("v")
    recorder = McapRecorder(path, keys)
    recorder.record(keys.mission, encode(mission), mission.encoding(), 0)
    for k in range(round(seconds * hz)):
        t = k / hz
        messages = [(keys.target, target(t, seq=k))]
        for i, robot_id in enumerate(mission.ring):
            x, y = 0.01 * k + math.cos(i), math.sin(i)
            messages.append((keys.robot_state(robot_id), state(robot_id, t, x, y, seq=k)))
            truth = SimTruth(robot_id=robot_id, stamp_s=t, x_m=x, y_m=y, theta_rad=0.0,
                             v_m_s=0.1, w_rad_s=0.0)  # fmt: skip
            messages.append((keys.truth(robot_id), truth))
        for key, message in messages:
            recorder.record(key, encode(message), message.encoding(), round(t * 1e9))
    recorder.close()


def test_a_lockstep_recording_gets_its_frames_drawn_afterwards_the_same_each_time(tmp_path):
    from ground_station.view_rebuild import add_view_frames

    mission = mission_with_obstacles()
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    raw_recording(first, mission)
    raw_recording(second, mission)
    assert add_view_frames(first) == add_view_frames(second) == 40  # 2 s at 20 Hz

    def contents(path):
        with path.open("rb") as stream:
            return [(c.topic, m.log_time, m.data)
                    for _, c, m in make_reader(stream).iter_messages(log_time_order=True)]  # fmt: skip

    a, b = contents(first), contents(second)
    view_a = [x for x in a if x[0].startswith("/")]
    assert view_a == [x for x in b if x[0].startswith("/")]  # the same run, the same frames
    assert sum(1 for x in a if x[0] == "/tf") == 40
    raw = [x for x in a if not x[0].startswith("/")]
    assert len(raw) == 1 + 100 * (1 + 2 * len(mission.ring))  # every original message kept
    scene = scene_class()
    ids = {e.id for t, _, d in view_a if t == "/fleet/scene" for e in scene.FromString(d).entities}
    assert {f"robot/{r}" for r in mission.ring} | {"target", "obstacle/0"} <= ids
    assert add_view_frames(first) == 0  # frames there already: left as it is
    assert contents(first) == a


def test_a_recorder_before_the_first_tick_logs_at_the_messages_own_stamps(tmp_path):
    from fleet.messages import encode

    mission = mission_with_obstacles()
    recorder = McapRecorder(tmp_path / "r.mcap")
    early = target(3.5)
    assert recorder.record("fleet/v/ground/target", encode(early), early.encoding(),
                           at_stamp=True)  # fmt: skip
    assert recorder.record("fleet/v/ground/mission", encode(mission), mission.encoding(),
                           at_stamp=True)  # fmt: skip
    recorder.close()
    with (tmp_path / "r.mcap").open("rb") as stream:
        times = {c.topic: m.log_time for _, c, m in make_reader(stream).iter_messages()}
    # the target at its stamp; the mission, which has none, at the last time logged
    assert times == {
        "fleet/v/ground/target": 3_500_000_000,
        "fleet/v/ground/mission": 3_500_000_000,
    }


def test_an_in_process_run_draws_the_frames_its_recording_would_get_afterwards(tmp_path):
    from fleet.sim.run import run_scenario
    from ground_station.view_rebuild import add_view_frames
    from ground_station.view_replay import is_view_topic
    from ground_station.view_sim_recording import write_run_mcap

    scenario = load_scenario("paper-case-2").model_copy(update={"duration_s": 1.0})
    result = run_scenario(scenario, tmp_path / "run", plot=False)
    drawn = tmp_path / "drawn.mcap"
    recorded = write_run_mcap(drawn, scenario, result.t_s, result.trace)
    assert recorded == 2 + (scenario.steps + 1) * (1 + 2 * len(scenario.robots))
    # the same run's fleet keys alone, as a lockstep recorder writes them, then the frames
    # drawn afterwards: the very messages written while the run was recorded
    raw = McapRecorder(tmp_path / "raw.mcap")
    with drawn.open("rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=True):
            if not is_view_topic(channel.topic):
                encoding = f"application/json;{schema.name}"
                assert raw.record(channel.topic, message.data, encoding, message.log_time)
    raw.close()
    assert add_view_frames(tmp_path / "raw.mcap") > 20  # 1 s at 20 Hz, and the end

    def view_messages_of(path):
        with path.open("rb") as stream:
            return sorted(
                (c.topic, m.log_time, m.data)
                for _, c, m in make_reader(stream).iter_messages()
                if is_view_topic(c.topic)
            )

    frames = view_messages_of(drawn)
    assert len(frames) > 20 * (2 + len(scenario.robots))  # scene, /tf, a row per robot
    assert frames == view_messages_of(tmp_path / "raw.mcap")


def test_frames_drawn_afterwards_follow_the_asked_rate(tmp_path):
    from ground_station.view_rebuild import add_view_frames

    raw_recording(tmp_path / "a.mcap", mission_with_obstacles())
    assert add_view_frames(tmp_path / "a.mcap", view_hz=10.0) == 20  # 2 s at 10 Hz


def test_a_view_backlog_below_one_is_refused_by_the_parser(capsys):
    from ground_station.cli import build_parser

    for text, said in (("0", "must be from 1 to 1000000, got 0"), ("many", "not a whole number")):
        with pytest.raises(SystemExit) as exit_:
            build_parser().parse_args(["view", "--view-backlog", text])
        assert exit_.value.code == 2 and said in capsys.readouterr().err
    assert build_parser().parse_args(["view", "--view-backlog", "64"]).view_backlog == 64


def test_lines_go_out_four_times_a_second_and_at_once_for_a_robot_new_in_the_picture(
    monkeypatch,
):
    from foxglove import Context

    from ground_station import view_frames, view_scene

    drawn = []
    real = view_scene.scene_update
    monkeypatch.setattr(view_scene, "scene_update",
                        lambda p, lines, bodies: drawn.append(lines) or real(p, lines, bodies))  # fmt: skip
    mission = mission_with_obstacles()
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    frames = view_frames.ViewFrames(Context(), wall_clock=None)
    first, second = mission.ring[0], mission.ring[1]
    for k in range(11):  # 20 Hz over half a second
        t_s = 1.0 + 0.05 * k
        fleet.on_state("k", state(first, t_s, seq=k))
        if k == 2:
            fleet.on_state("k", state(second, t_s, seq=k))  # joins on the third frame
        frames.log(fleet.picture(0.0))
    # every 0.25 s of log time from the last time they went out: the join at 1.10 s is one
    lines_at = [1.0, 1.10, 1.35]
    assert drawn == [round(1.0 + 0.05 * k, 2) in lines_at for k in range(11)]


def test_bodies_go_out_with_the_lines_and_at_once_when_a_robot_would_look_different():
    from foxglove import Context

    from ground_station import view_frames

    mission = mission_with_obstacles()
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    frames = view_frames.ViewFrames(Context(), wall_clock=None)
    sent = []

    def kinds(message, log_ns):  # what each scene message of the moving things holds
        ids = {e.id.split("/")[0] for e in scene_class().FromString(message.encode()).entities}
        if ids != {"obstacle"}:
            sent.append(ids)

    frames.scene.log = kinds
    first = mission.ring[0]
    for k in range(11):  # 20 Hz over half a second
        t_s = 1.0 + 0.05 * k
        mode = "estop" if k >= 3 else "running"  # its colour changes on the fourth frame
        fleet.on_target("t", target(t_s, seq=k))
        fleet.on_state("k", state(first, t_s, x_m=1.0 + 0.1 * k, seq=k, mode=mode))
        frames.log(fleet.picture(0.0))
    bodies_at = [k for k, ids in enumerate(sent) if "robot" in ids]
    # at 1.0 s and every 0.25 s after it (lines and bodies), and at once on the change
    assert bodies_at == [0, 3, 5, 10]
    assert [k for k, ids in enumerate(sent) if "target" in ids] == bodies_at
    assert all("bias" in ids for ids in sent)  # the bias points move in the world: every frame
    assert [k for k, ids in enumerate(sent) if "trail" in ids] == [5, 10]  # two points on


def test_a_duplicate_robot_id_is_an_error_in_the_log_and_its_end_is_said():
    mission = mission_with_obstacles()
    r1 = mission.ring[0]
    fleet = FleetPicture()
    fleet.on_mission("m", mission)
    fleet.on_state("k", state(r1, 1.0))
    before = fleet.picture(1.0)
    fleet.on_state("k", state(r1, 1.05, seq=1).model_copy(update={"session_id": "0" * 15 + "d"}))
    during = fleet.picture(1.05)
    assert next(r.row for r in during.robots if r.row.robot_id == r1).agents == 2
    assert ("error", f"{r1}: duplicate robot id: 2 agents publish as {r1}") in events(
        before, during
    )
    fleet.on_state("k", state(r1, 2.0, seq=2))  # the other no longer heard
    after = fleet.picture(2.0)
    assert ("info", f"{r1}: one agent again") in events(during, after)


def test_a_ground_station_and_its_view_on_one_session_both_take_every_state(tmp_path):
    """`ground-station run --view`: the station (watching for duplicate robot ids) and the
    view share a session whose guard drops replays; each state is checked once, so
    neither takes the other's for a replay."""
    from ground_station.station import GroundStation

    mission = mission_with_obstacles()
    with FleetBus(ISOLATED, "v") as bus:
        station = GroundStation(bus, mission, stamp_window_s=1e9)
        station.connect()
        view = FleetView(bus, port=0, view_hz=50.0, serve=False)
        r1, r2 = mission.ring[:2]
        t0 = time.time()  # the station judges the agents it hears on the wall clock
        for seq in range(10):
            bus.publish(bus.keys.robot_state(r1), state(r1, t0 + seq * 0.02, seq=seq))
        other = "0" * 15 + "d"  # a second agent as r1
        bus.publish(bus.keys.robot_state(r1), state(r1, t0 + 0.2, seq=0, session_id=other))
        bus.publish(bus.keys.robot_state(r2), state(r2, t0 + 0.2))
        assert eventually(lambda: r1 in station.watch_agents() or None)
        view._drain()
        assert bus.rejected_by_kind().get("replay", 0) == 0
        assert set(view.picture.states) == {r1, r2}
        assert station.duplicates[r1] == sorted([other, state(r1, 0.0).session_id])
        view.close()


def test_the_views_start_is_refused_while_an_estop_holds_a_robot(live_view):
    view, _, mission, commands = live_view
    r1, r2 = mission.ring[:2]
    view.picture.on_state("k", state(r1, 10.0, mode="estop"))
    view.picture.on_state("k", state(r2, 10.0))
    secret = view.operator_secret.value
    with ViewClient(f"ws://127.0.0.1:{view.server.port}") as client:
        status, why = client.call("start", {"secret": secret})
        assert status == "failure"
        assert f"e-stop latched on {r1}: clear it first (`ground-station clear`)".encode() in why
        assert client.call("start", {"secret": secret, "robot_id": r2})[0] == "ok"
        client.wait_for(lambda c: len(commands) >= 1)
    assert [(c.action, c.robot_id) for c in commands] == [("start", r2)]
