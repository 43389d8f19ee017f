"""A run's operator e-stops, measured (`fleet sim --distributed --estop-rounds N`).

After the formation run, N rounds: the operator's e-stop as `ground-station estop` sends
it (a session of its own each round, repeated until every live robot shows `estop`,
`fleet.estop_delivery`), then `clear`, and the next round once no robot shows `estop`.
Each round's figure is the time from the first send until the last robot showed
`estop`, in ms; a round where some robot never showed it names them instead.

A round begins once every robot of the fleet is live again (its liveliness token
present), for at most LIVE_WAIT_S: on a link whose stalls drop every session, a round
sent while the whole fleet is reconnecting would reach no one and measure nothing. The
robots still away then are named in `absent` for that round (the e-stop is not waited
on for them: `deliver_estop` waits for live robots only).
"""

from __future__ import annotations

import statistics
import threading
import time
from typing import Any

from fleet import defaults
from fleet.bus import FleetBus
from fleet.estop_delivery import deliver_estop
from fleet.messages import Command, RobotState
from fleet.sim.quantile import nearest_rank

CLEAR_WAIT_S = 10.0  # a cleared robot shows it within a few ticks, over a lossy link too
LIVE_WAIT_S = 10.0  # several reconnects of a session over a poor link


def estop_rounds(
    session: dict[str, Any], fleet_id: str, rounds: int, robots: list[str]
) -> dict[str, Any]:
    """`rounds` e-stops and clears of the fleet of `robots`; their figures: `estop_ms`
    (one per delivered round), `missing` (per undelivered round, the robots never in
    estop), `absent` (per round, the robots not live when it began), p50, p99 and max."""
    delivered_ms: list[float] = []
    missing: list[list[str]] = []
    absent: list[list[str]] = []
    for _ in range(rounds):
        with FleetBus(session, fleet_id) as bus:
            live = _live_within(bus, robots, LIVE_WAIT_S)
            absent.append(sorted(set(robots) - live))
            # the live ones waited for even if the delivery's own query misses them
            delivery = deliver_estop(bus, timeout_s=defaults.ESTOP_CONFIRM_S, expected=live)
            if delivery.missing or not delivery.confirmed_s:
                missing.append(delivery.missing)
            else:
                delivered_ms.append(1000.0 * max(delivery.confirmed_s.values()))
            _clear(bus, delivery.sends, set(delivery.confirmed_s) | set(delivery.missing))
    return {
        "rounds": rounds,
        "estop_ms": delivered_ms,
        "missing": missing,
        "absent": absent,
        "estop_p50_ms": statistics.median(delivered_ms) if delivered_ms else None,
        "estop_p99_ms": nearest_rank(delivered_ms, 0.99),
        "estop_max_ms": max(delivered_ms) if delivered_ms else None,
    }


def _live_within(bus: FleetBus, robots: list[str], timeout_s: float) -> set[str]:
    """The robots whose tokens are present once all of them are, or `timeout_s` passed."""
    live: set[str] = set()
    changed = threading.Condition()

    def on_token(key: str, present: bool) -> None:
        robot_id = bus.keys.robot_of(key)
        if robot_id is not None:
            with changed:
                (live.add if present else live.discard)(robot_id)
                changed.notify_all()

    bus.watch_liveliness(bus.keys.alive_robots, on_token)
    with changed:
        changed.wait_for(lambda: set(robots) <= live, timeout_s)
        return set(live)


def _clear(bus: FleetBus, seq: int, robots: set[str]) -> None:
    """Clear the e-stop (repeated, as the e-stop was) until no robot shows it."""
    states = bus.subscribe_queue(bus.keys.robot_states, RobotState, 4096, fresh=False)
    in_estop = set(robots)
    deadline_s = time.monotonic() + CLEAR_WAIT_S
    next_send_s = 0.0
    while in_estop and time.monotonic() < deadline_s:
        if time.monotonic() >= next_send_s:
            bus.publish(bus.keys.cmd, Command(seq=seq, stamp_s=time.time(), action="clear"))
            seq += 1
            next_send_s = time.monotonic() + defaults.ESTOP_REPEAT_S
        for _key, state in states.drain():
            if state.mode != "estop":
                in_estop.discard(state.robot_id)
        time.sleep(0.01)
