"""E-stop, a ground station that dies, a late joiner: a lockstep fleet of real processes,
judged on the fleet clock from the recording and the simulated firmwares' records."""

import json
import re
import signal
from pathlib import Path

import pytest
from fleet_harness import LockstepFleet
from tests_fleet_helpers import documented_view_topics
from waiting import eventually

from benchmarks.foxglove_client import ViewClient
from fleet.messages import Command, RobotState, SimClock, TargetState
from fleet.recording import read_recording

PERIOD_S = 0.02
VIEW_HZ = 10.0
ROOT = Path(__file__).resolve().parents[2]
EARLY = ["r1", "r2", "r3", "r4"]
ALL = [*EARLY, "r5"]


def zero(line):
    return line["type"] == "Stop" or (line["left_rad_s"] == 0.0 and line["right_rad_s"] == 0.0)


def tick_of(stamp_s):
    return round(stamp_s / PERIOD_S)


@pytest.fixture(scope="module")
def scripted_fleet(tmp_path_factory):
    """Run the script once; the tests below read what it left."""
    fleet = LockstepFleet(tmp_path_factory.mktemp("control"), "paper-case-1", "ctl", 600.0)
    events = {}
    client = None
    try:
        view_args = ("--view", "--view-listen", "127.0.0.1:0", "--view-hz", str(VIEW_HZ))
        fleet.start(EARLY, ground_args=view_args)
        ground = next(c for c in fleet.children.children if c.name == "ground")
        client = ViewClient(ground.wait_for_line("view: ws://", 30).split()[1])
        assert eventually(lambda: fleet.all_in_mode(EARLY, "running"), 120)
        # the operator's e-stop from the Foxglove view's service, as the layout's button
        assert client.call("estop", {})[0] == "ok"
        assert eventually(lambda: fleet.all_in_mode(EARLY, "estop"), 60)
        late = fleet.add_agent("r5")  # joins an e-stopped fleet
        assert eventually(lambda: fleet.all_in_mode(["r5"], "estop"), 60)
        events["r5_joined_s"] = fleet.fleet_time_s()
        t = fleet.fleet_time_s()
        assert eventually(lambda: fleet.fleet_time_s() > t + 1.5, 60)  # it stays put
        monitor = fleet.cli("monitor", "--once", "1.0")
        events["monitor"] = monitor
        assert fleet.cli("clear").returncode == 0
        assert fleet.cli("start").returncode == 0
        assert eventually(lambda: fleet.all_in_mode(ALL, "running"), 60)
        t = fleet.fleet_time_s()
        assert eventually(lambda: fleet.fleet_time_s() > t + 2.0, 60)
        events["view"] = view_seen(client)
        client.close()
        client = None
        for child in fleet.children.children:
            if child.name == "ground":
                child.signal(signal.SIGKILL)
        assert eventually(lambda: fleet.all_in_mode(ALL, "waiting"), 60)
        t = fleet.fleet_time_s()
        assert eventually(lambda: fleet.fleet_time_s() > t + 0.5, 60)
        assert late.alive()
        # a ground station comes back: no agent restarted, the fleet runs again
        fleet.start_ground("ground-again")
        assert eventually(lambda: fleet.all_in_mode(ALL, "running"), 60)
        t = fleet.fleet_time_s()
        assert eventually(lambda: fleet.fleet_time_s() > t + 0.5, 60)
        assert all(child.alive() for child in fleet.children.children if child.name in ALL)
    finally:
        if client is not None:
            client.close()
        events["codes"] = fleet.stop()
        events["lines"] = {child.name: child.lines for child in fleet.children.children}
    events["recording"] = read_recording(fleet.out / "run.mcap")
    return fleet, events


def view_seen(client):
    """What the headless viewer got from the fleet's view, for the tests below."""
    scene = client.messages("/fleet/scene")
    errors = client.messages("/fleet/robot/r1/errors")  # one a frame
    return {
        "rate_hz": (len(errors) - 1) / (errors[-1].received_s - errors[0].received_s),
        "topics": client.topics(),
        "services": set(client.services),
        "entities": {e.id for m in scene for e in m.decoded.entities},
        "log_times": {t: [m.log_time_ns for m in client.messages(t)] for t in client.topics()},
        "errors_rows": [
            m.payload for t in client.topics() if t.endswith("/errors") for m in client.messages(t)
        ],
        "log": [m.decoded.message for m in client.messages("/fleet/log")],
    }


def states_of(events, robot_id):
    """One robot's tick states (not its connecting state, sent before its first tick)."""
    states = [
        r.message for r in events["recording"]["RobotState"] if r.message.sim_tick is not None
    ]
    return sorted((s for s in states if s.robot_id == robot_id), key=lambda s: s.stamp_s)


def sim_time_of_record(events, robot_id, fleet):
    """(fleet time, record line) for each firmware record line of one robot."""
    first = states_of(events, robot_id)[0].stamp_s  # the loopback firmware opened then
    return [(first + line["mcu_time_us"] * 1e-6, line) for line in fleet.record(robot_id)]


def test_estop_zeroes_every_firmware_from_the_first_tick_after_delivery(scripted_fleet):
    fleet, events = scripted_fleet
    recorded = events["recording"]
    # The ground station took the e-stop into the fleet status as it arrived, stamped with
    # the fleet clock: the agents got it through the same router at about the same tick.
    status = next(r.message for r in recorded["FleetStatus"] if r.message.state == "estop")
    sent_tick = tick_of(status.stamp_s)
    for robot_id in EARLY:
        states = states_of(events, robot_id)
        first_estop = next(s for s in states if s.mode == "estop")
        resumed = next(s for s in states if s.stamp_s > first_estop.stamp_s and s.mode != "estop")
        assert sent_tick - 1 <= tick_of(first_estop.stamp_s) <= sent_tick + 2
        # the agent heard it after tick N had taken its inputs: tick N + 1 took it in and
        # was the first in mode estop (the loop held nothing up)
        said = next(line for line in events["lines"][robot_id] if "e-stop heard" in line)
        heard_after, took_in, mode = re.search(
            r"e-stop heard after tick (\d+) took its inputs; tick (\d+) took it in: (\w+)",
            said,
        ).groups()  # fmt: skip
        assert int(took_in) == int(heard_after) + 1 == first_estop.sim_tick, said
        assert mode == "estop"
        held = [
            line for t, line in sim_time_of_record(events, robot_id, fleet)
            if first_estop.stamp_s - 1e-6 <= t < resumed.stamp_s - 1e-6
        ]  # fmt: skip
        assert held and all(zero(line) for line in held), robot_id
        before = [
            line for t, line in sim_time_of_record(events, robot_id, fleet)
            if t < first_estop.stamp_s - 1e-6 and line["type"] == "SetWheelSpeeds"
        ]  # fmt: skip
        assert any(not zero(line) for line in before), f"{robot_id} never drove"


def test_clear_and_start_resume_the_formation(scripted_fleet):
    fleet, events = scripted_fleet
    for robot_id in ALL:
        states = states_of(events, robot_id)
        last_estop = max(s.stamp_s for s in states if s.mode == "estop")
        after = [line for t, line in sim_time_of_record(events, robot_id, fleet) if t > last_estop]
        assert any(line["type"] == "SetWheelSpeeds" and not zero(line) for line in after)


def test_a_late_joiner_into_an_estopped_fleet_does_not_move_then_takes_its_place(scripted_fleet):
    fleet, events = scripted_fleet
    states = states_of(events, "r5")
    assert states[0].mode == "estop"
    said = next(line for line in events["lines"]["r5"] if "e-stop heard" in line)
    assert f"e-stop heard before its first tick; tick {states[0].sim_tick} took it in" in said
    released = next(s.stamp_s for s in states if s.mode != "estop")
    held = [line for t, line in sim_time_of_record(events, "r5", fleet) if t < released]
    # held: the handshake (and its wiring, none here) and Stops, never a wheel speed
    assert held and all(line["type"] in ("Hello", "SetWiring", "GetStats", "Stop") for line in held)
    running = [s for s in states if s.mode == "running"]
    assert running
    behind_another = [(s.sim_tick, s.front_id) for s in running if s.front_id != "r4"]
    assert not behind_another, f"r5 ran behind another front at (tick, front) {behind_another}"
    first, last = running[0], running[-1]
    ring_radius_m = fleet.mission.formation.radii_m[4]
    assert abs(last.radius_m - ring_radius_m) < abs(first.radius_m - ring_radius_m)


def test_agents_wait_with_zero_wheels_when_the_ground_station_dies(scripted_fleet):
    fleet, events = scripted_fleet
    assert events["codes"]["ground"] == -signal.SIGKILL
    first, again = ground_sessions(events)
    last_target_s = max(t.stamp_s for t in first)
    back_s = min(t.stamp_s for t in again)  # the ground station that came back
    timeout_s = fleet.mission.target_timeout_s
    deadline_s = last_target_s + timeout_s + PERIOD_S + 1e-6
    for robot_id in ALL:
        states = states_of(events, robot_id)
        late = [s for s in states if deadline_s <= s.stamp_s < back_s]
        assert late and all(s.mode == "waiting" for s in late), robot_id
        assert late[0].reason.startswith("target stale")
        records = [
            line
            for t, line in sim_time_of_record(events, robot_id, fleet)
            if deadline_s <= t < back_s
        ]
        assert records and all(zero(line) for line in records)


def ground_sessions(events):
    """The targets of the ground station that was killed, and of the one that came back."""
    targets = sorted(
        (r.message for r in events["recording"]["TargetState"]), key=lambda t: t.stamp_s
    )
    first = [t for t in targets if t.session_id == targets[0].session_id]
    again = [t for t in targets if t.session_id != targets[0].session_id]
    return first, again


def test_a_ground_station_that_comes_back_gets_the_fleet_running_again(scripted_fleet):
    """No agent restarts: they take the new ground station's status, target and mission."""
    fleet, events = scripted_fleet
    _, again = ground_sessions(events)
    assert again, "the second ground station published no target"
    back_s = again[0].stamp_s
    for robot_id in ALL:
        after = [s for s in states_of(events, robot_id) if s.stamp_s > back_s + 0.1]
        assert after and after[-1].mode == "running", robot_id
        assert after[-1].seq > after[0].seq  # the same agent, still counting
        driving = [line for t, line in sim_time_of_record(events, robot_id, fleet) if t > back_s]
        assert any(not zero(line) for line in driving), robot_id
    assert events["codes"]["ground-again"] == 0


def test_every_process_but_the_killed_one_exits_cleanly_and_the_monitor_shows_the_fleet(
    scripted_fleet,
):
    _, events = scripted_fleet
    assert {name: code for name, code in events["codes"].items() if name != "ground"} == {
        name: 0 for name in events["codes"] if name != "ground"
    }
    monitor = events["monitor"]
    assert monitor.returncode == 0
    for robot_id in ALL:
        assert robot_id in monitor.stdout
    assert "estop" in monitor.stdout


def test_recording_holds_the_clock_and_each_message_kind(scripted_fleet):
    _, events = scripted_fleet
    recorded = events["recording"]
    assert isinstance(recorded["SimClock"][0].message, SimClock)
    assert isinstance(recorded["RobotState"][0].message, RobotState)
    assert isinstance(recorded["TargetState"][0].message, TargetState)
    assert {r.message.action for r in recorded["Command"]} >= {"estop", "clear", "start"}
    assert all(isinstance(r.message, Command) for r in recorded["Command"])


# --- the live view of this fleet ---------------------------------------------------------------
def refuse_non_finite(name):
    raise AssertionError(f"{name} in a JSON row")


def test_the_view_shows_every_robot_and_the_target_in_documented_channels(scripted_fleet):
    _, events = scripted_fleet
    seen = events["view"]
    patterns = documented_view_topics()
    assert len(patterns) == 4
    assert seen["topics"] and all(any(p.match(t) for p in patterns) for t in seen["topics"])
    assert {f"/fleet/robot/{r}/errors" for r in ALL} <= seen["topics"]  # r5 joined later
    for robot_id in ALL:
        assert {f"robot/{robot_id}", f"bias/{robot_id}", f"circle/{robot_id}"} <= seen["entities"]
    assert {"target", "ring"} <= seen["entities"]
    for topic, times in seen["log_times"].items():
        assert times and times == sorted(times), topic
    assert seen["errors_rows"]
    for payload in seen["errors_rows"]:
        json.loads(payload, parse_constant=refuse_non_finite)
    assert "fleet: running → estop" in seen["log"]
    # the late joiner is heard e-stopped: at once, or first as it connects (its connecting
    # state, mode waiting, may be the newest of a frame), and e-stopped from its first tick
    r5 = [line for line in seen["log"] if line.startswith("r5: ")]
    assert r5[0] in ("r5: heard (estop)", "r5: heard (waiting)"), r5
    if r5[0] == "r5: heard (waiting)":
        assert r5[1].startswith("r5: waiting → estop"), r5
    assert seen["services"] == {"estop", "clear", "start", "stop"}


def test_the_view_draws_at_the_configured_rate(scripted_fleet):
    _, events = scripted_fleet
    assert 0.3 * VIEW_HZ <= events["view"]["rate_hz"] <= 1.1 * VIEW_HZ


def test_the_shipped_layout_names_only_topics_the_view_advertises(scripted_fleet):
    _, events = scripted_fleet
    layout = json.loads((ROOT / "docs" / "foxglove" / "zenoh-fleet-layout.json").read_text())
    named = set()

    def walk(node):
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("topicToRender", "value") and isinstance(value, str):
                    named.add(value.split(".")[0])
                elif key == "topics" and isinstance(value, dict):
                    named.update(value)
                else:
                    walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(layout["configById"])
    assert {"/fleet/scene", "/tf", "/fleet/log", "/fleet/robot/r1/errors"} <= named
    assert named <= events["view"]["topics"], named - events["view"]["topics"]
    services = {c["serviceName"] for k, c in layout["configById"].items() if k.startswith("Call")}
    assert services and services <= events["view"]["services"]
