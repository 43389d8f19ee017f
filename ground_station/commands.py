"""The operator's commands as the fleet takes them: one place that sends them (the CLI's
estop, clear, start and stop, the view's services, the monitor's keys) and says what
each makes of the fleet status. Light on imports, so that `ground-station estop`, a new
process each time, starts fast."""

from __future__ import annotations

import time

from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.messages import Command, FleetState

ACTION_STATE: dict[str, FleetState] = {
    "start": "running",
    "stop": "stopped",
    "estop": "estop",
    "clear": "idle",
}


def send_command(bus: FleetBus, action: str, robot_id: str | None, seq: int) -> Command:
    """Publish one operator command."""
    if action not in ACTION_STATE:
        raise FleetError(f"unknown action {action!r}")
    command = Command(seq=seq, stamp_s=time.time(), action=action, robot_id=robot_id)  # type: ignore[arg-type]
    bus.publish(bus.keys.cmd, command)
    return command
