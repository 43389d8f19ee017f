"""A lockstep fleet of real processes that a test drives step by step.

Router, ground station, recorder, agents and the lockstep clock each run through their
own command, as `fleet sim --distributed` starts them; the test can add an agent late,
kill a process, send operator commands with the real CLI, and watch the fleet over Zenoh.
"""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path

from fleet.bus import FleetBus
from fleet.messages import RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import (
    ANY_PORT_TCP,
    RECORDER_FINISH_TIMEOUT_S,
    Child,
    ChildGroup,
    command,
)
from fleet.zenoh_config import client_config_dict

START_S = 60.0


class LockstepFleet:
    def __init__(self, out: Path, scenario: str, fleet_id: str, until_s: float) -> None:
        self.out = out
        self.fleet_id = fleet_id
        self.router = ""  # the router's endpoint, once `start` has it
        self.zenoh: list[str] = []
        self.scenario = load_scenario(scenario)
        self.mission = mission_from_scenario(self.scenario, 0.0)
        self.until_s = until_s
        self.children = ChildGroup(out / "logs")
        (out / "firmware").mkdir(parents=True, exist_ok=True)
        self.mission_path = out / "mission.json"
        self.mission_path.write_text(self.mission.model_dump_json())
        self.states: dict[str, list[RobotState]] = {}
        self._lock = threading.Lock()
        self.bus: FleetBus | None = None

    def start(self, robots: list[str], ground_args: tuple[str, ...] = ()) -> None:
        c = self.children
        self.router = c.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TCP)
        ).wait_for_router(START_S)
        self.zenoh = ["--connect", self.router, "--fleet-id", self.fleet_id]
        c.start(
            "recorder",
            command("ground_station.cli", "record", str(self.out / "run.mcap"), *self.zenoh),
        )
        c.children[-1].wait_for_line("recording: ", START_S)
        self.start_ground("ground", *ground_args)
        for robot_id in robots:
            self.add_agent(robot_id)
        self.bus = FleetBus(client_config_dict("local", [self.router]), self.fleet_id).open()
        self.bus.subscribe(self.bus.keys.robot_states, RobotState, self._on_state)
        expect = ",".join([*robots, "ground"])
        c.start(
            "clock",
            command(
                "fleet.cli",
                "sim-clock",
                *self.zenoh,
                "--period-s",
                "0.02",
                "--until-s",
                repr(self.until_s),
                "--expect",
                expect,
            ),
        )
        c.children[-1].wait_for_line("sim-clock: ready", START_S)

    def start_ground(self, name: str, *extra: str) -> Child:
        """A ground station (again: after one was killed, under another name)."""
        child = self.children.start(
            name,
            command(
                "ground_station.cli", "run", str(self.mission_path), "--no-router", *self.zenoh,
                "--sim-time", "--start", "--t0-s", "0.0", *extra,
            ),
        )  # fmt: skip
        child.wait_for_line("ground-station: ready", START_S)
        return child

    def add_agent(self, robot_id: str) -> Child:
        index = self.mission.ring.index(robot_id)
        pose = self.scenario.robots[index].pose
        record = self.out / "firmware" / f"{robot_id}.jsonl"
        config = self.out / f"{robot_id}.toml"
        url = motor_url("loopback", index + 1, pose, record)
        config.write_text(robot_config_toml(robot_id, self.fleet_id, url, pose, self.router))
        child = self.children.start(
            robot_id, command("robot_agent.cli", "--config", str(config), "--sim-time", *self.zenoh)
        )
        child.wait_for_line(f"robot-agent {robot_id}: connected", START_S)
        return child

    def _on_state(self, key: str, state: RobotState) -> None:
        with self._lock:
            self.states.setdefault(state.robot_id, []).append(state)

    def latest(self) -> dict[str, RobotState]:
        with self._lock:
            return {robot_id: states[-1] for robot_id, states in self.states.items() if states}

    def all_in_mode(self, robots: list[str], mode: str) -> bool:
        latest = self.latest()
        return all(r in latest and latest[r].mode == mode for r in robots)

    def fleet_time_s(self) -> float:
        return max((s.stamp_s for s in self.latest().values()), default=0.0)

    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            command("ground_station.cli", *args, *self.zenoh),
            capture_output=True,
            text=True,
            timeout=START_S,
            check=False,
        )

    def record(self, robot_id: str) -> list[dict[str, object]]:
        """The handshakes and wheel commands a robot's firmware received (its host's
        once-a-second STATS requests left out)."""
        path = self.out / "firmware" / f"{robot_id}.jsonl"
        lines = [json.loads(line) for line in path.read_text().splitlines()]
        return [line for line in lines if line["type"] != "GetStats"]

    def stop(self) -> dict[str, int]:
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        return self.children.stop_all(last_timeout_s=RECORDER_FINISH_TIMEOUT_S)  # lockstep
