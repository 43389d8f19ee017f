"""`fleet sim --distributed`: whole fleets of real processes against the in-process simulator.

Each fixture runs the real command once; the tests judge its summary, its recording and
the simulated firmwares' records.
"""

import collections
import contextlib
import itertools
import json
import math
import random
import re
import subprocess
import threading
import time

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from tests_fleet_helpers import robot_state

from benchmarks.foxglove_client import ViewClient
from fleet.bus import FleetBus
from fleet.defaults import EXIT_STOP_FRAMES, ROSTER_HZ
from fleet.keys import FleetKeys
from fleet.messages import (
    FleetRoster,
    FleetStatus,
    MessageRejectedError,
    Mission,
    RobotState,
    SimClock,
    TargetState,
    decode,
)
from fleet.recording import read_recording, schemas_of
from fleet.scenario_files import load_scenario
from fleet.sim import netns
from fleet.sim.fleet_run import load_fleet_run, summarise
from fleet.sim.processes import command
from fleet.zenoh_config import client_config_dict


def run_fleet(out, scenario, *args, timeout_s=900, viewer=None):
    """Run the command; with `viewer`, the run serves its view and `viewer(url, done)` is
    called in a thread of its own as soon as the view is up; `done` is set when the run is
    over, and what the viewer returns is `summary["viewer"]`."""
    argv = command("fleet.cli", "sim", scenario, "--distributed", "--out", str(out), *args)
    if viewer is not None:
        argv += ["--view", "127.0.0.1:0"]
    process = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
    )
    seen = []
    threads = []
    done = threading.Event()

    def watch(line):
        if viewer is not None and line.startswith("view: ws://"):
            url = line.split()[1]
            thread = threading.Thread(target=lambda: seen.append(viewer(url, done)), daemon=True)
            thread.start()
            threads.append(thread)

    lines, errors = [], []
    readers = [
        threading.Thread(target=lambda: [(lines.append(x), watch(x)) for x in process.stdout]),
        threading.Thread(target=lambda: errors.extend(process.stderr)),
    ]
    for reader in readers:
        reader.start()
    try:
        process.wait(timeout=timeout_s)
    finally:
        done.set()
        process.kill()
        for reader in readers:
            reader.join(10)
    for thread in threads:
        thread.join(60)
    stdout, stderr = "".join(lines), "".join(errors)
    assert process.returncode == 0, stdout + stderr
    assert stdout.startswith(("router: tcp/127.0.0.1:", "router: tls/127.0.0.1:"))
    summary = json.loads((out / "summary.json").read_text())
    if viewer is not None:
        assert seen, "the view never came up, or the viewer failed: " + stdout
        summary["viewer"] = seen[0]
    return summary


def assert_settles_like_the_simulator(summary, truth=False):
    bound_s = 1.5 * summary["inprocess_settle_time_s"]
    assert summary["settle_time_s"] is not None and summary["settle_time_s"] <= bound_s
    if truth:
        assert summary["truth_settle_time_s"] is not None
        assert summary["truth_settle_time_s"] <= bound_s


def assert_truth_within_localization(summary):
    """What the robots really did is off by no more than where the EKF thought they were."""
    slack_m = summary["localization_err_final_m"] + 0.02
    truth = summary["truth_final"]
    assert truth["radius_err_max_m"] <= slack_m
    assert truth["spacing_err_max_rad"] * 0.6 <= slack_m  # 0.6 m: the smallest radius
    assert summary["min_obstacle_clearance_m"] > 0 and summary["min_robot_separation_m"] > 0


# case1's view keeps this few messages for a viewer that falls behind, so its stuck viewer
# overflows within its first seconds
STUCK_BACKLOG_MESSAGES = 16
# case1 and the flooded run: long enough for paper-case-1 to settle; case1 at most twice
# real time, so its viewer is stuck at least 14 s of wall time on any machine, and its
# firmware records are compared with the flooded run's (which has no viewer) all along
CASE1_S = 28.0
CASE1_SPEEDUP = "2"


def stuck_viewer(url, done):
    """A viewer that subscribes, reads its first frame, then never reads again while the
    run lasts (the server's buffer for it fills and it loses frames)."""
    with ViewClient(url) as client:
        client.wait_for(lambda c: c.messages("/fleet/scene"), 60)
        client.paused.set()
        stuck_from_s = time.monotonic()
        done.wait()
        stuck_s = time.monotonic() - stuck_from_s
        received = len(client.received)
    return {"received": received, "stuck_s": stuck_s}


@pytest.fixture(scope="module")
def case1(tmp_path_factory):
    """With a stuck viewer on its view all along: the runs it is compared with have none.
    Its robots spread over five hosts (network namespaces, where the machine allows) and
    two meshed routers: the runs it is compared with are on the loopback, on one."""
    out = tmp_path_factory.mktemp("case1")
    return out, run_fleet(out, "paper-case-1", "--speedup", CASE1_SPEEDUP, "--duration-s",
                          repr(CASE1_S), "--hosts", "5", "--routers", "2",
                          "--no-plot", "--view-backlog", str(STUCK_BACKLOG_MESSAGES),
                          viewer=stuck_viewer)  # fmt: skip


def test_case1_lockstep_settles_within_one_and_a_half_times_the_simulator(case1):
    _, summary = case1
    assert summary["lockstep"] and summary["backend"] == "loopback"
    assert summary["robots"] == 5 and summary["dt_s"] == 0.02
    # five hosts (or, without root, said and the loopback), two routers
    spread = summary["spread"]
    assert (spread["hosts"], spread["why_not"]) == (
        (5, None) if netns.available() else (0, netns.missing())
    )
    assert spread["routers"] == 2 and set(spread["cells"].values()) == {"a", "b"}
    assert_settles_like_the_simulator(summary)
    assert_truth_within_localization(summary)
    assert set(summary["process_exit_codes"].values()) == {0}
    # its viewer was stuck (the view served on regardless: the firmware records of this
    # run equal those of the runs without a view, below)
    assert 1 <= summary["viewer"]["received"] < 100  # subscribed, then read no more
    states = [r.message for r in read_recording(case1[0] / "run.mcap")["RobotState"]]
    for robot_id in ("r1", "r2", "r3", "r4", "r5"):
        assert_stopped_while_driving(case1[0] / "firmware" / f"{robot_id}.jsonl", states)


def assert_stopped_while_driving(record, states):
    """The run ended with SIGTERM to agents that were driving: each stopped its wheels on
    the way out (STOP sent EXIT_STOP_FRAMES times, so a frame lost on a noisy line leaves
    the others), so the last thing its firmware got was a Stop, after a moving command.
    Before the exit's Stops there may be those of its last ticks, if they did not drive
    (on a loaded machine an input can go stale at the very end): the recorded `states`
    say which did not."""
    lines = [json.loads(line) for line in record.read_text().splitlines()]
    commands = [x for x in lines if x["type"] in ("SetWheelSpeeds", "Stop")]
    trailing = 0
    while commands[-1 - trailing]["type"] == "Stop":
        trailing += 1
    robot_id = record.stem
    mine = sorted((s for s in states if s.robot_id == robot_id), key=lambda s: s.seq)
    stopped_ticks = 0
    while stopped_ticks < len(mine) and mine[-1 - stopped_ticks].mode != "running":
        stopped_ticks += 1
    assert 1 <= trailing <= EXIT_STOP_FRAMES + stopped_ticks, (record.name, trailing,
                                                              stopped_ticks)  # fmt: skip
    last_move = commands[-1 - trailing]
    assert last_move["left_rad_s"] != 0 or last_move["right_rad_s"] != 0, record.name


def test_the_recording_reads_back_with_schemas_and_every_message_valid(flooded):
    out, _ = flooded
    schemas = schemas_of(out / "run.mcap")
    keys = FleetKeys("g")
    for topic in (keys.robot_state("r1"), keys.target, keys.mission, keys.status, keys.clock,
                  keys.truth("r5")):  # fmt: skip
        assert schemas[topic][0] == "jsonschema"
    with (out / "run.mcap").open("rb") as stream:
        channels = make_reader(stream).get_summary().channels.values()
    fleet_channels = [c for c in channels if c.topic.startswith("fleet/")]
    assert len(fleet_channels) >= 5 * 2 + 4  # states, truths, target, mission, status, clock
    assert {c.message_encoding for c in fleet_channels} == {"json"}
    # and the view's frames, as a live viewer would have had them
    assert schemas["/fleet/scene"][0] == "protobuf" and schemas["/tf"][0] == "protobuf"
    assert schemas["/fleet/robot/r1/errors"][0] == "jsonschema"
    validators = {
        topic: jsonschema.Draft202012Validator(schema)
        for topic, (encoding, schema) in schemas.items() if encoding == "jsonschema"
    }  # fmt: skip
    recorded = read_recording(out / "run.mcap")
    count = 0
    for records in recorded.values():
        for record in records:
            validators[record.topic].validate(json.loads(record.message.model_dump_json()))
            count += 1
    assert count > 2 * 5 * 200  # every robot's state and truth at every tick, and more


def test_an_in_process_run_records_the_same_channels_as_a_distributed_one(flooded, tmp_path):
    """`fleet sim --mcap`: the same view channels with the same schemas, and the fleet keys
    a plot needs, so both open alike (in Foxglove, in `ground-station plot`)."""
    out, summary = flooded
    from fleet.cli import main

    assert main(["sim", "paper-case-1", "--mcap", "--duration-s", "2", "--no-plot",
                 "--out", str(tmp_path / "inproc")]) == 0  # fmt: skip
    inproc = schemas_of(tmp_path / "inproc" / "run.mcap")
    distributed = schemas_of(out / "run.mcap")
    # the distributed summary has every key of the in-process one, and its own beside them
    inproc_summary = json.loads((tmp_path / "inproc" / "summary.json").read_text())
    missing = set(inproc_summary) - set(summary)
    assert not missing, missing
    assert summary["fleet_id"] == "g" and summary["router"].startswith("tcp/127.0.0.1:")
    assert summary["realtime_factor"] > 0
    # 10 s is too short for the in-process simulator to settle paper-case-1 (23.6 s)
    assert "inprocess_settle_time_s" in summary and summary["inprocess_settle_time_s"] is None
    assert summary["localization_err_max_m"] >= summary["localization_err_final_m"] >= 0

    def view(schemas):
        return {t: s for t, s in schemas.items() if t.startswith("/")}

    assert view(inproc) == view(distributed) and len(view(inproc)) == 8
    raw = {t.replace("fleet/sim/", "fleet/g/") for t in inproc if not t.startswith("/")}
    assert raw <= set(distributed)
    # a lockstep recording logs the fleet's keys and the view's frames on one timeline:
    # the fleet's clock (simulated seconds, as the in-process run's)
    for path, duration_s in ((out / "run.mcap", FLOODED_S), (tmp_path / "inproc" / "run.mcap", 2)):
        with path.open("rb") as stream:
            times = [m.log_time for _, _, m in make_reader(stream).iter_messages()]
        assert min(times) >= 0 and max(times) <= (duration_s + 2) * 1e9, path
    recorded = read_recording(tmp_path / "inproc" / "run.mcap")
    steps = round(2 / load_scenario("paper-case-1").dt_s) + 1  # every step, every robot
    assert len(recorded["RobotState"]) == 5 * steps == len(recorded["SimTruth"])
    assert recorded["Mission"][0].message.ring == ["r1", "r2", "r3", "r4", "r5"]


def test_ground_station_plot_draws_the_recording(flooded, tmp_path):
    out, _ = flooded
    result = subprocess.run(
        command("ground_station.cli", "plot", str(out / "run.mcap"), "--out", str(tmp_path)),
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    for name in ("trajectories", "distance_errors", "spacing_errors", "overview"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000


DROPOUT = """
[[events]]
at_s = 3.0
robot_id = "r3"
action = "leave"

[[events]]
at_s = 6.0
robot_id = "r3"
action = "return"
"""


def test_case3_with_a_dropout_under_the_neighbour_law_with_motion_capture(tmp_path):
    """paper-case-3's moving target, under the law that uses the front neighbour's phase
    (the paper's own law runs in the case-1 runs), with a 30 Hz motion-capture feed, and
    r3's agent frozen from 3 s to 6 s: the others re-link the ring over it and take it
    back, and what the agents estimated and what the robots really did both settle like
    the simulator given the same events. (The paper's law on dead reckoning alone: the
    case-1 runs.) The one distributed run here that draws its plots."""
    from importlib import resources

    text = resources.files("fleet.scenarios").joinpath("paper-case-3.toml").read_text()
    scenario_path = tmp_path / "case3-dropout.toml"
    scenario_path.write_text(
        text.replace('name = "paper-case-3"', 'name = "case3-dropout"') + DROPOUT
    )
    out = tmp_path / "out"
    summary = run_fleet(out, str(scenario_path), "--spacing-law", "neighbour", "--speedup",
                        "max", "--duration-s", "31", "--absolute-pose-hz", "30",
                        "--agents-per-process", "4")  # fmt: skip
    assert summary["spacing_law"] == "neighbour"
    assert set(summary["process_exit_codes"].values()) == {0}
    # the robot that drops out in a process of its own, the others in an agent host
    agents = set(summary["process_exit_codes"]) - {"router", "recorder", "ground", "clock"}
    assert agents == {"r3", "agents-r1-r5"}, agents
    assert_settles_like_the_simulator(summary, truth=True)
    assert summary["localization_err_final_m"] < 0.02
    assert_truth_within_localization(summary)
    # the frozen agent sent nothing while it was out: frozen before the clock let tick
    # 3.0 out (the event applies from that step, as in the simulator), it did 2.98 last
    states = [r.message for r in read_recording(out / "run.mcap")["RobotState"]]
    r3_stamps = sorted(s.stamp_s for s in states if s.robot_id == "r3")
    assert not [t for t in r3_stamps if 2.98 + 1e-9 < t < 6.0 - 1e-9]
    assert max(t for t in r3_stamps if t < 6.0 - 1e-9) == pytest.approx(2.98)
    assert r3_stamps[-1] > 30.0  # and came back
    # and did no tick while out, not even one the clock sent while it was frozen (taken at
    # the thaw, its state would be lost with the session the router had dropped, or not):
    # its first state back follows its last before the freeze
    r3_states = sorted((s for s in states if s.robot_id == "r3"), key=lambda s: s.seq)
    last_out = max((s for s in r3_states if s.stamp_s < 6.0 - 1e-9), key=lambda s: s.seq)
    first_back = min((s for s in r3_states if s.stamp_s > 6.0 - 1e-9), key=lambda s: s.seq)
    assert first_back.seq == last_out.seq + 1, (last_out, first_back)
    moved_on = [line for line in (out / "logs" / "r3.log").read_text().splitlines()
                if "the clock has moved on from it" in line]  # fmt: skip
    # (such a tick, if the thaw found one in hand, was one of the freeze's)
    assert all(150 <= int(re.search(r"tick (\d+) came", x)[1]) < 300 for x in moved_on), moved_on
    # r4 followed r2 across the gap, from one state timeout after the leave (fleet time)
    fronts = {round(s.stamp_s / 0.02): s.front_id for s in states if s.robot_id == "r4"}
    assert fronts[round(2.9 / 0.02)] == "r3"
    # (as the roster judges it: a roster period later at most)
    gone_s = 3.52 + 1.0 / ROSTER_HZ
    assert {fronts[k] for k in range(round(gone_s / 0.02), round(5.98 / 0.02))} == {"r2"}
    # and r3 again once back: its first state after the thaw, listed by the next roster
    # (one roster period at most), which the agents take the tick after. That first state
    # is at 6.0 s if the thawed agent's session came back at once; its lease ran out while
    # it was frozen, so the clock runs on without it until it has (a reconnect of 0.1 s of
    # wall time is some ticks at full speed)
    returned_s = min(t for t in r3_stamps if t > 6.0 - 1e-9)
    assert returned_s < 10.0
    back_s = returned_s + 1.0 / ROSTER_HZ + 2 * 0.02
    assert {fronts[k] for k in range(round(back_s / 0.02), round(31.0 / 0.02))} == {"r3"}
    # and its first ticks back waited for nothing its new session could not have heard
    assert went_on_without(out) == []
    # the run's plots, as the in-process simulator draws them, from the run's recording
    for name in ("trajectories", "phase_error", "distance_errors", "spacing_errors",
                 "linear_speeds", "angular_speeds"):  # fmt: skip
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    # the target the agents were sent moved metres during the run
    targets = [r.message for r in read_recording(out / "run.mcap")["TargetState"]]
    first, last = min(targets, key=lambda t: t.stamp_s), max(targets, key=lambda t: t.stamp_s)
    assert math.hypot(last.x_m - first.x_m, last.y_m - first.y_m) > 3.0
    # who was in the fleet, as the agents judged it (a fresh state) and as the simulator
    # has it from the events: the same, but for the state timeout (0.5 s) after the leave
    # and the tick the thawed agent takes to report
    run = load_fleet_run(out / "run.mcap")
    t_s, judged = run.t_s, run.alive[:, 2]
    scheduled = load_scenario(str(scenario_path)).alive(t_s)[:, 2]
    late = ((t_s >= 3.0) & (t_s < 3.55)) | ((t_s >= 6.0) & (t_s < 6.05))
    assert np.array_equal(judged[~late], scheduled[~late])
    assert judged[(t_s >= 3.0) & (t_s < 3.45)].all()


def viewer_stuck_for_10_s(url, done):
    """Reads the view, stops reading for 10 s, reads again: when, and whether what it got
    next was current (log times are UNIX time in a real-time fleet)."""
    with ViewClient(url) as client:
        client.wait_for(lambda c: c.messages("/fleet/scene"), 60)
        stuck_s = time.time()
        client.paused.set()
        done.wait(10.0)
        client.paused.clear()
        resumed_s, resumed_mono_s = time.time(), time.monotonic()
        current = client.wait_for(
            lambda c: [m for m in c.messages("/fleet/scene") if m.log_time_ns >= resumed_s * 1e9],
            5.0,
        )
        # how long after reading again it had a frame drawn after it read again: the
        # stale frames the server kept for it went first, then current ones
        return {"stuck_s": stuck_s, "resumed_s": resumed_s,
                "current_after_s": current[0].received_s - resumed_mono_s}  # fmt: skip


def test_case1_in_real_time_over_the_real_serial_path_with_line_noise(tmp_path):
    """The real serial path (a pty per robot): r1 drives the reference firmware's real AVR
    binary in simavr, the others the Python model with 1 % of the frames damaged each way;
    the agents drive on the good frames and the formation settles like the simulator. The
    run lasts as long as that bound allows, so a loaded machine whose agents miss ticks
    and settle later is judged by it too (25 s here, 32 s three times slower). A viewer of
    the run's view stops reading for 10 s: no agent's loop is held up. (The AVR robot's
    record is of the commands its host sent; the robots as hosts on emulated WLAN links:
    tests/test_bench_agent.py and test_link_emulator.py.)"""
    from firmware_toolchain import built

    built("avr")
    summary = run_fleet(tmp_path, "paper-case-1", "--backend", "sim-pty", "--duration-s", "36",
                        "--robot-backend", "r1=avr",
                        "--firmware", "frame_fault_rate=0.01", "--no-plot",
                        viewer=viewer_stuck_for_10_s)  # fmt: skip
    assert summary["links"] == {"emulated": False, "why_not": None}
    assert not summary["lockstep"] and summary["backend"] == "sim-pty"
    assert summary["robot_backends"] == {"r1": "avr", "r2": "sim-pty", "r3": "sim-pty",
                                         "r4": "sim-pty", "r5": "sim-pty"}  # fmt: skip
    assert_settles_like_the_simulator(summary)
    assert_truth_within_localization(summary)
    # each tick sends one command (and one more at open, three at exit): the firmware got
    # at most that many (all of them where the noise spared every command frame), fewer
    # where it damaged some, all of them well formed (the record holds only what decoded)
    states = [r.message for r in read_recording(tmp_path / "run.mcap")["RobotState"]]
    for robot_id in ("r1", "r2", "r3", "r4", "r5"):
        ticks = max(s.seq for s in states if s.robot_id == robot_id) + 1
        lines = (tmp_path / "firmware" / f"{robot_id}.jsonl").read_text().splitlines()
        commands = [x for x in map(json.loads, lines) if x["type"] in ("SetWheelSpeeds", "Stop")]
        most = ticks + 1 + EXIT_STOP_FRAMES
        assert 0.95 * ticks < len(commands) <= most, (robot_id, len(commands), ticks)
        assert_stopped_while_driving(tmp_path / "firmware" / f"{robot_id}.jsonl", states)
    viewer = summary["viewer"]
    assert viewer["resumed_s"] - viewer["stuck_s"] >= 9.9
    missed = ticks_in = 0
    per_robot = {}  # deadline misses at the start, the end, the run's end; longest gap
    for robot_id in ("r1", "r2", "r3", "r4", "r5"):
        mine = sorted((s for s in states if s.robot_id == robot_id), key=lambda s: s.stamp_s)
        during = [s for s in mine if viewer["stuck_s"] <= s.stamp_s <= viewer["resumed_s"]]
        # it ran all along (500 ticks at 50 Hz; a loaded machine makes some late, and a
        # late tick is skipped, not made up: three times slower, up to three fifths went)
        assert len(during) > 150, robot_id
        longest_gap_s = max(b.stamp_s - a.stamp_s for a, b in itertools.pairwise(during))
        missed += during[-1].deadline_misses - during[0].deadline_misses
        ticks_in += len(during)
        per_robot[robot_id] = (during[0].deadline_misses, during[-1].deadline_misses,
                               mine[-1].deadline_misses, round(longest_gap_s, 3))  # fmt: skip
    # A viewer that held anything up would stall the agents' loops as long as it is stuck
    # (10 s): no loop went 3 s without a state. How many ticks were late is the machine's
    # load, not the view's (three times slower than this one, up to three fifths of the
    # ticks, with up to 1.06 s between two states): the fleet's aim of 0.1 % is a
    # benchmark figure.
    assert max(gap for *_, gap in per_robot.values()) < 3.0, (per_robot, missed, ticks_in)
    assert viewer["current_after_s"] < 2.0  # and the viewer got current frames at once


# --- malformed input and reproducibility ---------------------------------------------------
def garbage_payloads(rng):
    state = robot_state("r1", stamp_s=1.0)
    good = state.model_dump_json()
    yield bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))), "application/json"
    yield b"{}", "application/json;RobotState"
    yield good.replace('"x_m":1.0', '"x_m":NaN').encode(), "application/json;RobotState"
    yield good.replace('"x_m":1.0', '"x_m":1e300').encode(), "application/json;RobotState"
    yield good.replace('"x_m":1.0', '"x_m":Infinity').encode(), "application/json"
    yield (
        b'{"schema_version": 1, "action": "selfdestruct", "seq": 0, "stamp_s": 0}',
        "application/json",
    )
    yield b"[" * 5000, "application/json"
    yield b"x" * (80 * 1024), "application/json"
    yield good.encode(), "application/json;TargetState"  # right bytes, wrong schema


REPLAYED_PER_KEY = 8


def of_a_tick(model, payload, encoding):
    """Whether a payload is a valid message that a lockstep tick sent (a status is of no
    tick, and counts): the run's, or a replay of one (not this flood's garbage)."""
    try:
        message = decode(model, payload, encoding)
    except MessageRejectedError:
        return False
    return getattr(message, "sim_tick", 0) is not None


def inject_garbage(router, fleet_id, ring, stop, running_s=None):
    """Garbage on every key until `stop`, or until `running_s` after the run's first tick."""
    keys = FleetKeys(fleet_id)
    bus = FleetBus(client_config_dict("local", [router]), fleet_id).open()
    ticks = bus.subscribe_queue(keys.clock, SimClock, 16)  # only the run's clock sends valid ones
    until_s = math.inf
    rng = random.Random(7)
    state = robot_state("r1", stamp_s=1.0).model_dump_json().encode()
    targets = [keys.mission, keys.status, keys.cmd, keys.target, keys.target_fix, keys.clock,
               keys.roster]  # fmt: skip
    targets += [keys.robot_state(r) for r in ring] + [keys.pose_fix(r) for r in ring]
    sent = replayed = 0
    pushes: list[str] = []
    # real messages of the run, heard here and played back later: replays. Of each key,
    # the first REPLAYED_PER_KEY that a tick sent (a tick's input, the kind that matters)
    models = {keys.target: TargetState, keys.robot_states: RobotState, keys.status: FleetStatus,
              keys.roster: FleetRoster}  # fmt: skip
    heard = [(bus.subscribe_raw_queue(p, 256), model) for p, model in models.items()]
    captured: dict[str, list[tuple[str, bytes, str]]] = collections.defaultdict(list)
    try:
        while not stop.is_set() and time.monotonic() < until_s:
            if running_s is not None and until_s == math.inf and ticks.drain():
                until_s = time.monotonic() + running_s  # the fleet is running: from now
            for key in targets:
                for payload, encoding in garbage_payloads(rng):
                    bus.put_raw(key, payload, encoding)
                    sent += 1
            bus.put_raw(keys.robot_state("r2"), state, "application/json;RobotState")
            for queue, model in heard:
                for message in queue.drain():
                    key, payload, encoding = message
                    kept = captured[key]
                    fits = len(kept) < REPLAYED_PER_KEY and message not in kept
                    if fits and of_a_tick(model, payload, encoding):
                        kept.append(message)
            for key, payload, encoding in itertools.chain(*captured.values()):
                bus.put_raw(key, payload, encoding)
                replayed += 1
            _, refusals = bus.query(keys.mission_push, Mission, 1.0, payload=b"\x00garbage")
            pushes.extend(refusals)
            stop.wait(0.05)
    finally:
        bus.close()
    return sent, pushes, replayed


# the secure run: as long as it takes the plain one to move every robot, compared with
# case1's first seconds
SHORT_S = 4.0


# the flood goes on from before the fleet starts (its processes coming up are flooded too)
# until this long after its first tick, on any machine; the rest of the run is clean
FLOOD_RUNNING_S = 4.0
# the flooded run: long enough after the flood to show it left nothing behind, compared
# with case1's first seconds
FLOODED_S = 10.0


@pytest.fixture(scope="module")
def flooded(tmp_path_factory, router):
    """paper-case-1 for `FLOODED_S`, every subscribed key flooded with garbage from
    before the fleet starts until `FLOOD_RUNNING_S` after its first tick."""
    out = tmp_path_factory.mktemp("flooded")
    ring = ["r1", "r2", "r3", "r4", "r5"]
    stop = threading.Event()
    counts = []
    injector = threading.Thread(
        target=lambda: counts.append(inject_garbage(router, "g", ring, stop, FLOOD_RUNNING_S)),
        daemon=True,
    )
    injector.start()
    try:
        # its agents three to a process (`robot-agent host`): case1's one each
        summary = run_fleet(out, "paper-case-1", "--speedup", "max", "--duration-s",
                            repr(FLOODED_S), "--no-plot", "--router", router, "--fleet-id", "g",
                            "--agents-per-process", "3")  # fmt: skip
    finally:
        stop.set()
        injector.join(30)
    assert counts, "the injector failed"
    return out, dict(summary, sent=counts[0][0], refusals=counts[0][1], replayed=counts[0][2])


def records_until(path, until_s):
    """A firmware record's commands up to `until_s` of MCU time (the run's own end aside)."""
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    return [line for line in lines if line["mcu_time_us"] <= until_s * 1e6 - 1]


def went_on_without(out):
    """The lines in which a run's agents said a lockstep tick went on without an input."""
    return [line for log in sorted((out / "logs").glob("*.log"))
            for line in log.read_text().splitlines() if "went on without" in line]  # fmt: skip


def first_difference(one, other):
    """Where two firmware records part (for a failure's message)."""
    pairs = enumerate(zip(one, other, strict=False))
    k = next((i for i, (a, b) in pairs if a != b), min(len(one), len(other)))
    return {"index": k, "lengths": (len(one), len(other)),
            "one": one[k:k + 2], "other": other[k:k + 2]}  # fmt: skip


def test_the_stuck_viewer_was_stuck_ten_seconds_and_lost_frames_early(case1):
    """case1's firmware records are compared with the flooded run's, which had no viewer,
    over the whole run: its viewer was stuck for more than 10 s of it, and from its first
    seconds on the view had logged more than the viewer's backlog holds, so the server was
    dropping the stuck viewer's frames almost all along."""
    case1_out, summary = case1
    assert summary["viewer"]["stuck_s"] >= 10.0
    with (case1_out / "run.mcap").open("rb") as stream:
        logged = sum(
            1 for _, channel, m in make_reader(stream).iter_messages()
            if channel.topic.startswith("/") and m.log_time < 2.0 * 1e9
        )  # fmt: skip
    assert logged > 2 * (STUCK_BACKLOG_MESSAGES + summary["viewer"]["received"])


def test_malformed_payloads_change_nothing_and_the_same_seed_gives_the_same_run(flooded, case1):
    out, summary = flooded
    case1_out, _ = case1
    assert summary["sent"] > 1000
    assert summary["replayed"] > 100  # the run's own messages, played back again and again
    assert any(text.startswith("refused") for text in summary["refusals"])
    assert set(summary["process_exit_codes"].values()) == {0}
    assert {"agents-r1-r3", "agents-r4-r5"} <= set(summary["process_exit_codes"])
    assert not {f"r{k}" for k in range(1, 6)} & set(summary["process_exit_codes"])
    # every tick had all its inputs, in both runs (a flood that pushed one out of an
    # agent's ring would have made that agent go on without it, and say so)
    assert went_on_without(out) == went_on_without(case1_out) == []
    # garbage on every key in one run, a stuck viewer in the other: the same commands
    for robot_id in ("r1", "r2", "r3", "r4", "r5"):
        flooded_record = records_until(out / "firmware" / f"{robot_id}.jsonl", FLOODED_S)
        clean_record = records_until(case1_out / "firmware" / f"{robot_id}.jsonl", FLOODED_S)
        assert flooded_record == clean_record, first_difference(flooded_record, clean_record)
        assert sum(line["type"] == "SetWheelSpeeds" for line in clean_record) > 400
    # the same seed gives the same summary over the same time (their wall times aside),
    # on the loopback as over five hosts and two routers
    clean = summarise(load_fleet_run(case1_out / "run.mcap", until_s=FLOODED_S), 1.0)
    dirty = summarise(load_fleet_run(out / "run.mcap", until_s=FLOODED_S), 1.0)
    assert clean == dirty and clean["robots"] == 5
    assert clean["final"]["radius_err_max_m"] is not None and clean["max_speed_m_s"] > 0
    states = [r.message for r in read_recording(out / "run.mcap")["RobotState"]]
    for robot_id in ("r1", "r2", "r3", "r4", "r5"):
        last = max((s for s in states if s.robot_id == robot_id), key=lambda s: s.seq)
        assert last.rejected > 100, robot_id


def viewer_of_every_robot(url, done):
    """The scene's entity ids once every robot of paper-case-1 is drawn (or the run ends)."""
    wanted = {f"robot/r{k}" for k in range(1, 6)}
    with ViewClient(url) as client:

        def ids(c):
            return {e.id for m in c.messages("/fleet/scene") for e in m.decoded.entities}

        with contextlib.suppress(TimeoutError):
            client.wait_for(lambda c: wanted <= ids(c) or done.is_set(), 60)
        return ids(client)


def test_a_secure_fleet_runs_as_the_plain_one_and_a_monitor_can_watch_it(case1, tmp_path):
    """Mutual TLS and the fleet's access control, with the router outside the run and a
    monitor holding its own certificate, the agents in one agent host: the firmwares get
    what the plain run (one process per robot) gave them."""
    from fleet.sim.processes import ANY_PORT_TLS, ChildGroup
    from fleet.zenoh_config import secure_client_config_dict
    from ground_station.certs import init_certs

    ring = ["r1", "r2", "r3", "r4", "r5"]
    certs = init_certs(tmp_path / "certs", "tls5", ring)
    seen = set()
    with ChildGroup(tmp_path / "router-logs") as children:
        router = children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TLS, "--certs",
                              str(certs.directory), "--fleet-id", "tls5", "--robots", ",".join(ring)),
        ).wait_for_router(60.0)  # fmt: skip
        with FleetBus(secure_client_config_dict([router], certs, "monitor"), "tls5") as monitor:
            from fleet.messages import RobotState

            monitor.subscribe(
                monitor.keys.robot_states, RobotState, lambda k, m: seen.add(m.robot_id)
            )
            out = tmp_path / "out"
            summary = run_fleet(out, "paper-case-1", "--profile", "secure", "--certs",
                                str(certs.directory), "--router", router, "--fleet-id", "tls5",
                                "--speedup", "max", "--duration-s", repr(SHORT_S), "--no-plot",
                                "--agents-per-process", "5", viewer=viewer_of_every_robot)  # fmt: skip
    assert summary["router"] == router and set(summary["process_exit_codes"].values()) == {0}
    # the five agents in one process, each session with its own robot's certificate
    assert "agents-r1-r5" in summary["process_exit_codes"]
    assert seen == set(ring)
    # the view's session, with the ground station's certificate, may read every robot
    assert summary["viewer"] >= {f"robot/{r}" for r in ring}
    case1_out, _ = case1
    for robot_id in ring:
        secure = records_until(out / "firmware" / f"{robot_id}.jsonl", SHORT_S)
        assert secure == records_until(case1_out / "firmware" / f"{robot_id}.jsonl", SHORT_S)
        assert sum(line["type"] == "SetWheelSpeeds" for line in secure) > 50
