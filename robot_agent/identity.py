"""An agent's start-up checks that its robot id is its own, through Zenoh alone (a robot
has no X.509 library): no other agent holds the id, and the router passes what this one
publishes as it.

- **Taken**: another session's liveliness token on `alive/robot/<id>` (a copied config
  started twice). The agent refuses to start, saying when that agent's last state was
  heard. The id frees when that agent's token goes: at once when its process ends, within
  one lease when it freezes or drops off the network.
- **Not passed**: a robot holding another robot's certificate (r2 with r1's) opens its
  session and hears the fleet, but the router's policy drops everything it publishes as
  r2, so no one ever sees it. A second session of the agent's, like its own, listens to
  the agent's state key; the agent publishes a `connecting` state until that session
  hears it, and fails with the likely causes if it has not within `timeout_s` (counted
  while both sessions have their router: one that goes meanwhile is waited for).

Two agents started close together (within the time these checks take, from about a
tenth of a second) both find the id free; they are told apart later, by the session ids
on the robot's state key (the agent, the ground station, the monitor and the view each
notice).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from fleet.bus import FleetBus
from fleet.errors import FleetError, StoppedEarly
from fleet.messages import PROCESS_SESSION_ID, RobotState

_RESEND_S = 0.05  # the connecting state goes out again this often until it comes back


def check_id_free(
    bus: FleetBus, robot_id: str, heard_as_self: Callable[[], RobotState | None],
    wait_s: float, wall_clock: bool,
) -> None:  # fmt: skip
    """FleetError if another agent holds `robot_id`'s liveliness token. `heard_as_self()`
    is the newest state another agent published as `robot_id` (None: none yet), waited
    for up to `wait_s` to say when that agent was last heard."""
    if not bus.liveliness_present(bus.keys.alive_robot(robot_id)):
        return
    deadline_s = time.monotonic() + wait_s
    last = heard_as_self()
    while last is None and time.monotonic() < deadline_s:
        time.sleep(0.02)
        last = heard_as_self()
    if last is None:
        heard = f"and no state of it was heard within {wait_s:g} s (starting, or frozen?)"
    elif wall_clock:
        stamp = time.strftime("%H:%M:%S", time.gmtime(last.stamp_s))
        heard = (
            f"its last state was heard {max(time.time() - last.stamp_s, 0.0):.1f} s ago "
            f"(stamped {stamp} UTC, mode {last.mode}, session {last.session_id})"
        )
    else:
        heard = f"its last state is stamped t = {last.stamp_s:g} s (session {last.session_id})"
    raise FleetError(
        f"robot id {robot_id} is taken: another agent holds its liveliness token, {heard}. "
        f"Stop that agent, or give this robot an id of its own (robot_id in its config)"
    )


def confirm_state_passes(
    bus: FleetBus, robot_id: str, send: Callable[[], None], stop: threading.Event,
    timeout_s: float,
) -> None:  # fmt: skip
    """Publish (`send`) until a second session hears this process's state on the robot's
    key through the router; FleetError naming the likely causes after `timeout_s`."""
    key = bus.keys.robot_state(robot_id)
    came_back = threading.Event()

    def on_state(_key: str, state: RobotState) -> None:
        if state.session_id == PROCESS_SESSION_ID:
            came_back.set()

    # the second session waits for the router as the first did (a router that went in the
    # meantime is waited for, not blamed)
    with bus.sibling().open(stop, who=f"robot-agent {robot_id}: checking its state") as probe:
        probe.subscribe(key, RobotState, on_state)
        deadline_s = time.monotonic() + timeout_s
        while True:
            send()
            if came_back.wait(_RESEND_S):
                return
            if stop.is_set():
                raise StoppedEarly(f"stopped while checking that the router passes {key}")
            if not (bus.has_router() and probe.has_router()):
                deadline_s = time.monotonic() + timeout_s  # counted while both are linked
            elif time.monotonic() >= deadline_s:
                raise FleetError(_not_passed(robot_id, bus.certificate(), timeout_s))


def _not_passed(robot_id: str, certificate: str | None, timeout_s: float) -> str:
    said = (
        f"robot {robot_id}'s own state did not come back through the router within "
        f"{timeout_s:g} s of connecting: the router drops what this agent publishes as "
        f"{robot_id}, so no one would see it. "
    )
    if certificate is None:
        return said + "Does the router enforce an access policy of your own?"
    return said + (
        f"Likely causes: its certificate {certificate} was made for another robot (copy "
        f"the {robot_id}.pem and {robot_id}.key that ground-station certs init made), or "
        f"the router's policy does not list {robot_id} (ground-station router --robots, or "
        "the ring of the mission a hosting ground station runs)"
    )
