"""An e-stop that is not fire-and-forget (`ground-station estop`, the monitor's `e`, the
view's button, the benches' operator e-stops): sent, repeated until every live robot's
state shows `estop`, and the robots that never showed it named.

A lossy link loses commands as it loses everything else. The e-stop goes out at once (the
first send waits for nothing), then again every `repeat_s` (each with the next seq: an
e-stop is never dropped as a replay, docs/security.md) while the robots it is for are
heard. A robot counts as live while its liveliness token is present, or once a state of
it is heard; it is confirmed by a state of it in mode `estop`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from fleet import defaults
from fleet.bus import FleetBus
from fleet.messages import Command, RobotState


@dataclass
class EstopDelivery:
    robot_id: str | None  # the robot it was for (None: every robot)
    confirmed_s: dict[str, float] = field(default_factory=dict)  # robot → first send → estop
    missing: list[str] = field(default_factory=list)  # live robots never seen in estop
    sends: int = 0

    @property
    def delivered(self) -> bool:
        return not self.missing

    def report(self, timeout_s: float) -> str:
        who = self.robot_id or "every robot"
        lines = [f"estop sent to {who} ({self.sends} times)"]
        if self.confirmed_s:
            each = ", ".join(f"{r} {s:.2f} s" for r, s in sorted(self.confirmed_s.items()))
            lines.append(f"in estop: {each}")
        if self.missing:
            lines.append(f"NOT in estop after {timeout_s:g} s: {', '.join(self.missing)}")
        if not self.confirmed_s and not self.missing:
            lines.append("no live robot heard")
        return "\n".join(lines)


def _send(bus: FleetBus, robot_id: str | None, seq: int) -> None:
    bus.publish(
        bus.keys.cmd, Command(seq=seq, stamp_s=time.time(), action="estop", robot_id=robot_id)
    )


def deliver_estop(
    bus: FleetBus, robot_id: str | None = None, timeout_s: float = defaults.ESTOP_CONFIRM_S,
    repeat_s: float = defaults.ESTOP_REPEAT_S, clock: Callable[[], float] = time.monotonic,
    cancelled: Callable[[], bool] = lambda: False, expected: Iterable[str] = (),
) -> EstopDelivery:  # fmt: skip
    """Send the e-stop and repeat it until every live robot shows it, `timeout_s` passes
    or `cancelled()` (the operator cleared it meanwhile: a repeat must not latch the
    fleet again). `expected`: robots the caller knows are live, waited for even before
    this session hears them (its liveliness query can come back empty over a slow link)."""
    keys = bus.keys
    states = bus.subscribe_queue(keys.robot_states, RobotState, 4096, fresh=False)
    delivery = EstopDelivery(robot_id)
    started_s = clock()
    _send(bus, robot_id, 0)
    delivery.sends = 1
    tokens = bus.liveliness_present(keys.alive_robots, timeout_s=min(1.0, timeout_s))
    live = {r for key in tokens if (r := keys.robot_of(key)) is not None} | set(expected)
    if robot_id is not None:
        live &= {robot_id}
    next_send_s = started_s + repeat_s
    while True:
        now_s = clock()
        for _key, state in states.drain():
            if robot_id is not None and state.robot_id != robot_id:
                continue
            live.add(state.robot_id)
            if state.mode == "estop" and state.robot_id not in delivery.confirmed_s:
                delivery.confirmed_s[state.robot_id] = now_s - started_s
        waiting = live - set(delivery.confirmed_s)
        if not waiting or now_s - started_s >= timeout_s or cancelled():
            delivery.missing = sorted(waiting)
            return delivery
        if now_s >= next_send_s:
            _send(bus, robot_id, delivery.sends)
            delivery.sends += 1
            next_send_s = now_s + repeat_s
        time.sleep(min(0.005, max(0.0, next_send_s - now_s)))
