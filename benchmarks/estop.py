"""How fast the operator stops the fleet: from the monitor's `e` to the last robot's
zero, and `ground-station estop` (a new process each time) from its start to the
command on the wire, cold and warm.

`uv run python -m benchmarks.estop [--robots 5] [--rounds 5] [--drop-caches]`.

A router, a ground station and N agents (loopback motor controllers, real time) run as
their own processes. The monitor runs on a pseudo-terminal with `--operator`, as an
operator runs it; the benchmark types `e` and waits until every robot's state says
`estop` (that state is published by the tick that took the e-stop in, which zeroed the
wheels), then `clear` and `start` bring the fleet back for the next round. For the
command, the time is from just before the process is spawned to the command's arrival
at a subscriber of the benchmark's own; the first run is the cold one (with
`--drop-caches`, as root, after the page cache was dropped: a start after boot), the
others warm. Prints the best and the median of the rounds.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchmarks.pty_child import PtyChild
from fleet.bus import FleetBus
from fleet.messages import Command, RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command
from fleet.zenoh_config import client_config_dict

FLEET_ID = "estop"
START_S = 60.0


class Watch:
    """Every robot's newest mode, and the commands heard, with their arrival times."""

    def __init__(self, bus: FleetBus) -> None:
        self.modes: dict[str, str] = {}
        self.commands: list[tuple[float, Command]] = []
        self.cv = threading.Condition()
        bus.subscribe(bus.keys.robot_states, RobotState, self._on_state)
        bus.subscribe(bus.keys.cmd, Command, self._on_command)

    def _on_state(self, key: str, state: RobotState) -> None:
        with self.cv:
            self.modes[state.robot_id] = state.mode
            self.cv.notify_all()

    def _on_command(self, key: str, cmd: Command) -> None:
        with self.cv:
            self.commands.append((time.monotonic(), cmd))
            self.cv.notify_all()

    def wait(self, condition: object, timeout_s: float, what: str) -> None:
        with self.cv:
            if not self.cv.wait_for(condition, timeout_s):  # type: ignore[arg-type]
                raise RuntimeError(f"timed out waiting for {what}")


def _cli(router: str, *words: str) -> list[str]:
    return command("ground_station.cli", *words, "--connect", router, "--fleet-id", FLEET_ID)


def run(robots: int, rounds: int, drop_caches: bool) -> None:
    scenario = load_scenario("paper-case-1")
    mission = mission_from_scenario(scenario, time.time())
    ring = mission.ring[:robots] if robots <= len(mission.ring) else mission.ring
    with tempfile.TemporaryDirectory() as folder, ChildGroup(Path(folder) / "logs") as children:
        out = Path(folder)
        router = children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TCP)
        ).wait_for_router(START_S)
        ground = children.start("ground", _cli(router, "run", "paper-case-1", "--no-router"))
        ground.wait_for_line("ground-station: ready", START_S)
        for k, robot_id in enumerate(ring):
            pose = scenario.robots[k].pose
            config = out / f"{robot_id}.toml"
            url = motor_url("loopback", k + 1, pose, out / f"{robot_id}.jsonl")
            config.write_text(robot_config_toml(robot_id, FLEET_ID, url, pose, router))
            children.start(robot_id, command("robot_agent.cli", "--config", str(config)))
        for child in children.children[2:]:
            child.wait_for_line(f"robot-agent {child.name}: connected", START_S)
        monitor = PtyChild(_cli(router, "monitor", "--operator"))
        with FleetBus(client_config_dict("local", [router]), FLEET_ID) as bus:
            watch = Watch(bus)
            key_ms = []
            try:
                for _ in range(rounds):
                    subprocess.run(_cli(router, "clear"), check=True, capture_output=True)
                    subprocess.run(_cli(router, "start"), check=True, capture_output=True)
                    watch.wait(lambda: all(watch.modes.get(r) == "running" for r in ring),
                               START_S, "every robot running")  # fmt: skip
                    deadline_s = time.monotonic() + START_S
                    while not monitor.shows("keys: e e-stop") and time.monotonic() < deadline_s:
                        time.sleep(0.01)
                    pressed_s = time.monotonic()
                    monitor.press("e")
                    watch.wait(lambda: all(watch.modes.get(r) == "estop" for r in ring),
                               START_S, "every robot e-stopped")  # fmt: skip
                    key_ms.append((time.monotonic() - pressed_s) * 1e3)
            finally:
                monitor.close()
            cold_and_warm_ms = []
            for k in range(rounds + 1):
                if k == 0 and drop_caches:
                    subprocess.run(["sync"], check=True)
                    Path("/proc/sys/vm/drop_caches").write_text("3\n")
                heard = len(watch.commands)
                spawned_s = time.monotonic()
                subprocess.run(_cli(router, "estop"), check=True, capture_output=True)
                watch.wait(lambda n=heard: len(watch.commands) > n, START_S, "the estop")
                cold_and_warm_ms.append((watch.commands[-1][0] - spawned_s) * 1e3)
    warm = cold_and_warm_ms[1:]
    print(f"{len(ring)} agents on this machine, {rounds} rounds each (best, median):")
    print(f"  monitor's e → the last robot's zero: {min(key_ms):.1f} ms, "
          f"{statistics.median(key_ms):.1f} ms")  # fmt: skip
    cold = "cold (page cache dropped)" if drop_caches else "first run"
    print(f"  ground-station estop, start → command published: {cold} "
          f"{cold_and_warm_ms[0]:.0f} ms; warm {min(warm):.0f} ms, "
          f"{statistics.median(warm):.0f} ms")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--robots", type=int, default=5, help="agents (at most 5, paper-case-1)")
    parser.add_argument("--rounds", type=int, default=5, help="e-stops of each kind")
    parser.add_argument(
        "--drop-caches", action="store_true",
        help="drop the page cache before the first estop (root): a cold start",
    )  # fmt: skip
    args = parser.parse_args()
    run(args.robots, args.rounds, args.drop_caches)


if __name__ == "__main__":
    sys.exit(main())
