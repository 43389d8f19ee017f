"""The live fleet table (`ground-station monitor`): rows built from the latest states.

`fleet_rows` is pure (states, mission, now → rows); `run_monitor` subscribes, and
refreshes a rich table a few times a second on a terminal, prints a plain one once a
second into a pipe or a file, or prints it once with `--once`. While its own router is
gone it says so, and shows the fleet as it was last heard rather than every robot out.
"""

from __future__ import annotations

import itertools
import math
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

from fleet import defaults
from fleet.agents_seen import AgentsSeen
from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.estop_delivery import deliver_estop
from fleet.formation import FormationSpec
from fleet.messages import FleetStatus, Mission, RobotState
from fleet.router_link import RouterLink
from fleet.sim.metrics import SettleThresholds
from ground_station.commands import send_command
from ground_station.latch import refuse_start_if_latched
from ground_station.monitor_keys import KEYS_HELP, OperatorKeys, terminal_keys

_ROBOTS_MAX = 1000  # robots shown: a flood of made-up ids cannot grow memory
_PLAIN_PERIOD_S = 1.0  # into a pipe or a file, a table this often


@dataclass(frozen=True, slots=True)
class Row:
    robot_id: str
    mode: str  # the robot's own, or `out` for a ring member not heard within the timeout
    reason: str
    radius_err_m: float | None
    spacing_err_rad: float | None  # to its successor in the ring the alive robots fly
    phase_rad: float | None
    phase_err_rad: float | None  # ϕᵢ − ϕᵢᵈ(t): against its slot, turning with the formation
    age_s: float  # since its newest state: for a robot that is out, how long it has been
    front_id: str | None  # whom it follows, as it reported
    link: str
    rejected: int
    deadline_misses: int
    agents: int = 1  # agents publishing as this robot id now: two or more, a duplicate id


def _wrap(angle_rad: float) -> float:
    return math.remainder(angle_rad, math.tau)


def fleet_rows(
    states: Mapping[str, RobotState], mission: Mission | None, now_s: float,
    spec: FormationSpec | None = None, duplicates: Mapping[str, list[str]] | None = None,
) -> tuple[list[Row], bool]:  # fmt: skip
    """One row per robot (ring order first), and whether the formation is settled.
    `duplicates`: the robot ids two or more agents publish as now, and their sessions
    (`AgentsSeen.duplicates`): their rows say so, and such a formation is not settled.

    A ring member is out when its newest state is older than the mission's
    `state_timeout_s`, as the agents judge it; errors are those of the ring the others
    fly then (`FormationSpec.for_alive`, the mission's `dropout`), and the formation is
    settled when every robot still in it is, as the run metrics judge it
    (`SettleThresholds`: the first robot's phase error against its slot too). `spec` is
    the mission's formation, if the caller keeps it (built from the mission otherwise)."""
    ring = mission.ring if mission else []
    slot = mission.ring_slot if mission else {}
    timeout_s = mission.state_timeout_s if mission else defaults.STATE_TIMEOUT_S
    ids = [r for r in ring if r in states] + sorted(set(states) - slot.keys())
    fresh = {r for r, state in states.items() if now_s - state.stamp_s <= timeout_s}
    alive = [r in fresh for r in ring]
    if mission is not None:
        spec = (spec or mission.formation.spec()).for_alive(alive, mission.formation.dropout)
    else:
        spec = None
    rows = []
    settled = bool(mission) and any(alive)
    # the spec's arrays as Python lists once (numpy's scalar indexing, robot by robot,
    # was most of a frame's picture), and each ring slot's successor in the ring flown now
    desired_rad: list[float] = [] if spec is None else spec.desired_phase_rad.tolist()
    successor_of: dict[int, int] = {}
    if spec is not None:
        for k, front in enumerate(spec.front_index.tolist()):
            if alive[k]:
                successor_of.setdefault(front, k)
    alone = sum(alive) == 1  # no one to keep a spacing to
    anchor_slot = alive.index(True) if any(alive) else None
    limits = SettleThresholds()
    for robot_id in ids:
        state = states[robot_id]
        radius_err = spacing_err = phase_err = None
        i = slot.get(robot_id)  # its place in the ring, None for a stranger
        out = i is not None and robot_id not in fresh
        if spec is not None and i is not None and not out and state.radius_m is not None:
            radius_err = state.radius_m - mission.formation.radii_m[i]
            if state.phase_rad is not None:
                # its slot where it was when it reported: at the state's own time
                turned_rad = spec.rotation_rad_s * (state.stamp_s - mission.t0_s)
                phase_err = _wrap(state.phase_rad - desired_rad[i] - turned_rad)
            # its successor: the robot that follows it in the ring flown now
            j = successor_of.get(i, i)
            successor = states.get(ring[j])
            if (
                j != i
                and successor is not None
                and successor.phase_rad is not None
                and state.phase_rad is not None
            ):
                spacing = successor.phase_rad - state.phase_rad
                desired = desired_rad[j] - desired_rad[i]
                spacing_err = _wrap(spacing - desired)
        age_s = now_s - state.stamp_s
        # the run metrics' definition (SettleThresholds): radius and spacing errors, and
        # the phase error of the ring's first robot still in it, which anchors the phase
        anchor = i is not None and i == anchor_slot
        if (
            i is not None
            and not out
            and not (
                state.mode == "running"
                and radius_err is not None
                and abs(radius_err) < limits.radius_err_m
                and (
                    spacing_err is None
                    if alone
                    else spacing_err is not None and abs(spacing_err) < limits.spacing_err_rad
                )
                and (
                    not anchor or (phase_err is not None and abs(phase_err) < limits.phase1_err_rad)
                )
            )
        ):
            settled = False
        agents = len((duplicates or {}).get(robot_id, ())) or 1
        reason = f"no state for {age_s:.1f} s (was {state.mode})" if out else state.reason
        if agents > 1:
            reason = f"duplicate robot id: {agents} agents publish as {robot_id}"
            settled = False
        row = Row(
            robot_id, "out" if out else state.mode, reason, radius_err, spacing_err,
            state.phase_rad, phase_err, age_s, state.front_id, state.link, state.rejected,
            state.deadline_misses, agents,
        )  # fmt: skip
        rows.append(row)
    if mission is not None and any(r not in states for r in ring):
        settled = False  # never heard of: not part of a settled formation
    return rows, settled


def fleet_now_s(newest_stamp_s: float, wall_s: float) -> float:
    """The fleet's time: simulated fleets stamp with simulated time (small numbers), so
    their ages are measured against the newest stamp heard; real fleets against the wall."""
    return wall_s if newest_stamp_s > 1e9 else newest_stamp_s


def _num(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:+.{digits}f}"


def render(
    rows: list[Row], settled: bool, status: FleetStatus | None, rejected: int,
    router_note: str | None = None, keys_note: str | None = None,
) -> object:  # fmt: skip
    """The table; `router_note` (the monitor's own router is gone) heads it instead;
    `keys_note` (the operator's keys, what the last one did) goes under it."""
    from rich.table import Table

    fleet_state = status.state if status else "unknown"
    latched = [row.robot_id for row in rows if row.mode == "estop"]
    if latched:  # never "running" while a robot stands e-stopped
        told = f" (told {fleet_state})" if fleet_state != "estop" else ""
        fleet_state = f"e-stop latched on {', '.join(latched)}{told}"
    title = f"fleet: {fleet_state} · {'settled' if settled else 'not settled'}"
    if router_note is not None:
        title = f"[bold red]{router_note}[/] · as last heard: {title}"
    caption = f"rejected by the monitor: {rejected}"
    shared = [f"{row.robot_id} ({row.agents} agents)" for row in rows if row.agents > 1]
    if shared:
        caption = f"[bold red]duplicate robot id: {', '.join(shared)}[/] · {caption}"
    if keys_note is not None:
        caption = f"{caption}\n{keys_note}"
    table = Table(title=title, caption=caption)
    for column in (
        "robot", "mode", "reason", "follows", "radius err m", "spacing err rad", "phase rad",
        "age s", "link", "rejected", "deadline misses",
    ):  # fmt: skip
        table.add_column(column)
    for row in rows:
        table.add_row(
            row.robot_id, row.mode, row.reason, row.front_id or "-", _num(row.radius_err_m),
            _num(row.spacing_err_rad), _num(row.phase_rad), f"{row.age_s:.2f}", row.link,
            str(row.rejected), str(row.deadline_misses),
            style="bold red" if row.agents > 1 else None,
        )  # fmt: skip
    return table


def run_monitor(
    bus: FleetBus, stop: threading.Event, refresh_hz: float = 4.0,
    once_after_s: float | None = None, operator: bool = False,
) -> None:  # fmt: skip
    """The table until `stop`; on a terminal, the operator's keys too (`operator`: they
    send, else they say they may not)."""
    from rich.console import Console
    from rich.live import Live

    states: dict[str, RobotState] = {}
    agents = AgentsSeen()
    latest: dict[str, object] = {}
    lock = threading.Lock()

    def on_state(key: str, state: RobotState) -> None:
        with lock:
            if state.robot_id in states or len(states) < _ROBOTS_MAX:
                states[state.robot_id] = state
                agents.add(state)

    def on_other(key: str, message: object) -> None:
        with lock:
            latest[type(message).__name__] = message

    keys = bus.keys
    router = RouterLink(bus.router_endpoints())
    bus.watch_router(router.changed)
    bus.subscribe(keys.robot_states, RobotState, on_state)
    bus.subscribe(keys.mission, Mission, on_other)
    bus.subscribe(keys.status, FleetStatus, on_other)
    for model, key in ((Mission, keys.mission), (FleetStatus, keys.status)):
        answers, _ = bus.query(key, model, timeout_s=1.0)
        if answers:
            on_other(key, answers[0])

    def table(keys_note: str | None = None) -> object:
        lost_at_s = router.lost_at_s
        with lock:
            mission = latest.get("Mission")
            status = latest.get("FleetStatus")
            snapshot = dict(states)
            # with the router gone, the fleet as it was then: no robot is out for it
            wall_s = time.time() if lost_at_s is None else lost_at_s
            newest_s = max((s.stamp_s for s in snapshot.values()), default=wall_s)
            now_s = fleet_now_s(newest_s, wall_s)
            timeout_s = defaults.STATE_TIMEOUT_S
            if isinstance(mission, Mission):
                timeout_s = mission.state_timeout_s
            duplicates = agents.duplicates(now_s, timeout_s)
        rows, settled = fleet_rows(snapshot, mission, now_s, duplicates=duplicates)  # type: ignore[arg-type]
        return render(rows, settled, status, bus.rejected_total, router.note(), keys_note)  # type: ignore[arg-type]

    keys = OperatorKeys(permitted=operator)
    # what the line under the table says, in two parts: the newest e-stop's delivery
    # (its report comes up to a second after the key, from a thread of its own) and
    # what the newest key did or asks. Neither hides the other: a question asked while
    # the e-stop was still being delivered stays on the line until a key answers it.
    said: dict[str, str | None] = {"estop": None, "key": None}
    said_lock = threading.Lock()  # the key reader's and the e-stop's threads both say
    sent = [0]  # the actions sent so far: an e-stop reports only until the next
    seq = itertools.count(1)

    def keys_line() -> str:
        with said_lock:
            # (the key's words first: a question must not wrap past the table's width)
            return " · ".join(w for w in (KEYS_HELP, said["key"], said["estop"]) if w)

    def on_key(key: str) -> None:  # the key reader's thread
        action, words = keys.press(key)
        if action is not None:
            with said_lock:
                sent[0] += 1
                sent_as = sent[0]
                said["estop"] = said["key"] = None
            words = _send(action, sent_as)
        if words is not None:
            with said_lock:
                said["key"] = words

    def _send(action: str, sent_as: int) -> str | None:
        if action == "estop":  # repeated until every live robot shows it, in a thread
            with said_lock:
                said["estop"] = (
                    f"estop sent to every robot at {time.strftime('%H:%M:%S')}, repeating"
                )
            threading.Thread(
                target=_estop, args=(sent_as,), name="monitor-estop", daemon=True
            ).start()
            return None
        try:
            if action == "start":
                with lock:
                    snapshot, status = list(states.values()), latest.get("FleetStatus")
                refuse_start_if_latched(snapshot, status)  # type: ignore[arg-type]
            command = send_command(bus, action, None, next(seq))
        except FleetError as err:
            return f"{action} NOT sent: {err}"
        return f"{command.action} sent to every robot at {time.strftime('%H:%M:%S')}"

    def _estop(sent_as: int) -> None:
        try:
            delivery = deliver_estop(bus)
        except Exception as err:  # a closed session at exit: said, never a traceback
            report = f"estop: {err}"
        else:
            outcome = (
                "every robot in estop" if delivery.delivered
                else f"NOT in estop: {', '.join(delivery.missing)}"
            )  # fmt: skip
            report = f"estop sent {delivery.sends} times: {outcome}"
        with said_lock:
            if sent[0] == sent_as:  # no action sent since, which it would hide
                said["estop"] = report

    terminal = sys.stdout.isatty()
    # printed to a pipe or a file (--once in a script, `| tee`), the table keeps every
    # column whole and plain
    console = Console() if terminal else Console(width=200, color_system=None)
    if once_after_s is not None:
        stop.wait(once_after_s)
        console.print(table())
        return
    if not terminal:  # a plain table once a second: a live display would print nothing
        while not stop.wait(_PLAIN_PERIOD_S):
            console.print(table())
            sys.stdout.flush()
        return
    with (
        terminal_keys(on_key, stop) as reading,
        Live(table(), console=console, refresh_per_second=refresh_hz) as live,  # type: ignore[arg-type]
    ):
        while not stop.wait(1.0 / refresh_hz):
            live.update(table(keys_line() if reading else None))  # type: ignore[arg-type]
