"""A flood of hostile input, aimed at 10,000 messages a second, on every key a running
agent and ground station subscribe to, in real time: nothing crashes, memory stays
bounded, every rejection is counted and shows in the monitor, and the wheels only ever
get finite, in-limit commands."""

import itertools
import json
import math
import random
import threading
import time
from pathlib import Path

from waiting import eventually

from fleet import defaults
from fleet.bus import FleetBus
from fleet.keys import FleetKeys
from fleet.messages import RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim import hostile
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import ChildGroup, command
from fleet.zenoh_config import client_config_dict

FLEET = "flood"
RATE_HZ = 10_000.0
FLOOD_S = 3.0


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for {pid}")


def flood(router: str, stop: threading.Event, counts: list[int]) -> None:
    rng = random.Random(3)
    with FleetBus(client_config_dict("local", [router]), FLEET) as bus:
        start_s = time.monotonic()
        sent = hostile.flood(bus, hostile.cases(rng, FleetKeys(FLEET), ["r1", "r3"]), RATE_HZ, stop)
        counts.append(sent)
        counts.append(round(sent / (time.monotonic() - start_s)))


def test_a_flood_of_hostile_input_crashes_nothing_and_reaches_no_wheel(router, tmp_path):
    scenario = load_scenario("paper-case-1")
    mission_path = tmp_path / "mission.json"
    mission_path.write_text(mission_from_scenario(scenario, time.time()).model_dump_json())
    pose = scenario.robots[0].pose
    record = tmp_path / "r1.jsonl"
    config = tmp_path / "r1.toml"
    config.write_text(robot_config_toml("r1", FLEET, motor_url("loopback", 1, pose, record),
                                        pose, router))  # fmt: skip
    zenoh = ["--connect", router, "--fleet-id", FLEET]
    latest: list[RobotState] = []
    with ChildGroup(tmp_path / "logs") as children:
        ground = children.start(
            "ground", command("ground_station.cli", "run", str(mission_path), "--no-router",
                              *zenoh, "--start"),
        )  # fmt: skip
        ground.wait_for_line("ground-station: ready", 60.0)
        agent = children.start("r1", command("robot_agent.cli", "--config", str(config), *zenoh))
        agent.wait_for_line("robot-agent r1: connected", 60.0)
        with FleetBus(client_config_dict("local", [router]), FLEET) as bus:
            bus.subscribe(bus.keys.robot_state("r1"), RobotState, lambda k, m: latest.append(m))
            assert eventually(lambda: latest and latest[-1].mode == "running", 60.0)
            rss_before_mb = rss_mb(agent.process.pid)
            flood_from = len(latest)
            stop, counts = threading.Event(), []
            flooder = threading.Thread(target=flood, args=(router, stop, counts), daemon=True)
            flooder.start()
            peak_mb = rss_before_mb
            deadline_s = time.monotonic() + FLOOD_S
            while time.monotonic() < deadline_s:  # sample the agent's memory as it floods
                peak_mb = max(peak_mb, rss_mb(agent.process.pid))
                stop.wait(0.25)
            stop.set()
            flooder.join(30.0)
            during = latest[flood_from:]
            monitor = children.start(
                "monitor", command("ground_station.cli", "monitor", "--once", "1.0", *zenoh)
            )
            assert monitor.process.wait(60.0) == 0
            assert agent.alive() and ground.alive()
            rejected = latest[-1].rejected
        # the ground station says what it dropped of what was aimed at it, last as it stops
        assert children.stop("ground") == 0
        report = [line for line in ground.lines if line.startswith("ground-station: dropped")]
        assert report and int(report[-1].split()[2]) > 100, report
    # it kept running through the flood, never stopped nor out of its mission; its states
    # kept coming, a new tick each. Waiting is allowed for the ground station's news being
    # late alone (its target or its roster): three times slower, the flooder takes the
    # machine's CPU from everyone, and the target once arrived 0.58 s old; here none is
    # late. Most of its states are running, and the last.
    waits = [state for state in during if state.mode != "running"]
    late = ("target stale", "roster stale")
    assert all(s.mode == "waiting" and s.reason.startswith(late) for s in waits), [
        (s.mode, s.reason) for s in waits[:3]
    ]
    assert during and len(waits) < len(during) / 2 and during[-1].mode == "running", waits
    seqs = [state.seq for state in during]
    assert all(later > earlier for earlier, later in itertools.pairwise(seqs)), seqs
    sent, rate_hz = counts
    assert sent > rejected  # each bad message counted once; full rings drop the oldest unseen
    # it reaches RATE_HZ on the development machine (10,007/s measured); a quarter of it is
    # required, so that a machine three times slower still runs the test as it is meant
    assert rate_hz > 0.25 * RATE_HZ, rate_hz
    assert rejected > 1000
    assert peak_mb - rss_before_mb < 50.0, (rss_before_mb, peak_mb)  # bounded rings
    header = next(line for line in monitor.lines if "rejected" in line and "robot" in line)
    row = next(line for line in monitor.lines if line.lstrip("│ ").startswith("r1"))
    column = [c.strip() for c in header.split("┃")].index("rejected")
    assert int(row.split("│")[column]) >= rejected  # the monitor shows r1's rejections
    limit = defaults.MAX_WHEEL_SPEED_RAD_S
    commands = [json.loads(line) for line in record.read_text().splitlines()]
    speeds = [c[s] for c in commands if c["type"] == "SetWheelSpeeds"
              for s in ("left_rad_s", "right_rad_s")]  # fmt: skip
    assert speeds and all(math.isfinite(v) and abs(v) <= limit for v in speeds)
