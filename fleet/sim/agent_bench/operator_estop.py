"""How fast the operator stops a running fleet: from the monitor's `e` to the last robot's
zero, and `ground-station estop` (a new process each time) from its start to the command
on the wire, cold and warm.

The monitor runs on a pseudo-terminal with `--operator`, as an operator runs it; `e` is
typed once the monitor shows its keys, and the time runs until every robot's state says
`estop` (published by the tick that took the e-stop in and zeroed the wheels), as it
arrives here. `ground-station clear` and `start` bring the fleet back for the next round.
For the command, the time is from just before the process is spawned to the command's
arrival at a subscriber here; the first is the cold one (with `drop_caches`, as root,
after the page cache was dropped: a start after boot), the others warm.
"""

from __future__ import annotations

import statistics
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fleet.errors import FleetError
from fleet.sim.processes import command
from fleet.sim.pty_child import PtyChild

if TYPE_CHECKING:
    from fleet.bus import FleetBus
    from fleet.messages import Command, RobotState

ROUND_TIMEOUT_S = 60.0
MONITOR_KEYS_SHOWN = "keys: e e-stop"


@dataclass(frozen=True)
class OperatorEstops:
    monitor_ms: list[float]  # per round: monitor's `e` → every robot in estop
    command_ms: list[float]  # per spawn: `ground-station estop` started → command heard

    @property
    def cold_ms(self) -> float:
        return self.command_ms[0]

    @property
    def warm_median_ms(self) -> float:
        return statistics.median(self.command_ms[1:])


class _Watch:
    """Every robot's newest mode, and the commands heard, with their arrival times."""

    def __init__(self, bus: FleetBus) -> None:
        from fleet.messages import Command, RobotState

        self.modes: dict[str, str] = {}
        self.commands_heard_s: list[float] = []
        self.cv = threading.Condition()
        bus.subscribe(bus.keys.robot_states, RobotState, self._on_state)
        bus.subscribe(bus.keys.cmd, Command, self._on_command)

    def _on_state(self, key: str, state: RobotState) -> None:
        with self.cv:
            self.modes[state.robot_id] = state.mode
            self.cv.notify_all()

    def _on_command(self, key: str, cmd: Command) -> None:
        with self.cv:
            self.commands_heard_s.append(time.monotonic())
            self.cv.notify_all()

    def wait(self, condition: Callable[[], bool], what: str) -> None:
        with self.cv:
            if not self.cv.wait_for(condition, ROUND_TIMEOUT_S):
                raise FleetError(f"{what} within {ROUND_TIMEOUT_S:g} s; modes now {self.modes}")


def operator_estops(
    router: str, fleet_id: str, ring: list[str], rounds: int, drop_caches: bool = False,
) -> OperatorEstops:  # fmt: skip
    """`rounds` e-stops from the monitor's key and `rounds + 1` from the command, on the
    fleet of `ring` at `router` (in any mode: each round clears and starts it first)."""
    from fleet.bus import FleetBus
    from fleet.zenoh_config import client_config_dict

    def cli(*words: str) -> list[str]:
        return command("ground_station.cli", *words, "--connect", router, "--fleet-id", fleet_id)

    def every(mode: str) -> Callable[[], bool]:
        return lambda: all(watch.modes.get(r) == mode for r in ring)

    with FleetBus(client_config_dict("local", [router]), fleet_id) as bus:
        watch = _Watch(bus)
        monitor = PtyChild(cli("monitor", "--operator"))
        monitor_ms = []
        try:
            for _ in range(rounds):
                subprocess.run(cli("clear"), check=True, capture_output=True)
                subprocess.run(cli("start"), check=True, capture_output=True)
                watch.wait(every("running"), "not every robot running")
                deadline_s = time.monotonic() + ROUND_TIMEOUT_S
                while not monitor.shows(MONITOR_KEYS_SHOWN):
                    if time.monotonic() > deadline_s:
                        raise FleetError("the operator's monitor never showed its keys")
                    time.sleep(0.01)
                pressed_s = time.monotonic()
                monitor.press("e")
                watch.wait(every("estop"), "not every robot e-stopped by the monitor's key")
                monitor_ms.append((time.monotonic() - pressed_s) * 1e3)
        finally:
            monitor.close()
        command_ms = []
        for k in range(rounds + 1):
            if k == 0 and drop_caches:
                subprocess.run(["sync"], check=True)
                Path("/proc/sys/vm/drop_caches").write_text("3\n")
            heard = len(watch.commands_heard_s)
            spawned_s = time.monotonic()
            done = subprocess.run(cli("estop"), capture_output=True, text=True, check=False)
            if done.returncode != 0:
                raise FleetError(
                    f"ground-station estop exited {done.returncode}: "
                    f"{(done.stdout + done.stderr).strip()}"
                )
            watch.wait(lambda n=heard: len(watch.commands_heard_s) > n, "no estop command heard")
            command_ms.append((watch.commands_heard_s[heard] - spawned_s) * 1e3)
    return OperatorEstops(monitor_ms, command_ms)
