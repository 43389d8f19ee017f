"""The robot agent's shell: Zenoh callbacks, the fixed-rate loop, the motor controller.

Callbacks (Zenoh's and the serial reader's) only store what arrived; the loop, in one
thread, does the work each tick: telemetry → EKF (+ pose fixes) → `AgentCore.tick` →
wheel speeds → motor controller → own `RobotState` (and `SimTruth` in simulation).

Two clocks: in real time the loop runs on the monotonic clock at the mission's
`loop_hz` and stamps with UNIX time (a tick more than one period late is a deadline
miss); with `sim_time` it follows the fleet's lockstep clock (`sim/clock`), and before
each tick waits for the previous tick's states of everyone the clock waited for, so a
run is the same whatever the machine's load.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from firmware_bridge.link import LinkState
from firmware_bridge.messages import StatusFlag, Telemetry
from firmware_bridge.motor import MotorController
from fleet import defaults
from fleet.agents_seen import AgentsSeen
from fleet.bus import FleetBus, MessageQueue
from fleet.clock_offset import ClockOffset
from fleet.errors import FleetError
from fleet.freshness import Freshness
from fleet.messages import (
    PROCESS_SESSION_ID,
    Command,
    FleetRoster,
    FleetStatus,
    Mission,
    PoseFix,
    RobotState,
    RosterEntry,
    SimClock,
    SimTruth,
    TargetState,
)
from fleet.pacing import Pacer
from fleet.roster import (
    KEEP_FACTOR,
    bias_speed_max_m_s,
    full_rate_ids,
    newest_entries,
    roster_every_ticks,
    roster_timeout_s,
    watch_radius_m,
)
from fleet.sim.tick_follower import TickFollower, poll_until
from robot_agent.config import RobotAgentConfig
from robot_agent.core import AgentCore, TickResult, within_fleet
from robot_agent.ekf import PlanarEkf
from robot_agent.estimator import TelemetryEstimator
from robot_agent.identity import check_id_free, confirm_state_passes
from robot_agent.say import Say
from robot_agent.stats import AgentStats

_log = logging.getLogger(__name__)
M = TypeVar("M", RobotState, TargetState, FleetRoster)


@dataclass
class _Inbox:
    """What callbacks handed over since the last tick (guarded by `lock`)."""

    mission: Mission | None = None
    status: FleetStatus | None = None  # the newest fleet status heard
    # a status not yet applied: each is applied once, so a status that has not changed
    # since an e-stop cannot latch it again after a `clear` command came in directly
    status_unapplied: FleetStatus | None = None


REALTIME_RING, LOCKSTEP_RING = 16, 256  # samples of one key kept until drained
_MOTOR_FAULT = int(StatusFlag.MOTOR_FAULT)  # (an int: & on a telemetry status runs in C)
_NEIGHBOURS_MAX = 1000  # robots remembered; a flood of made-up ids cannot grow memory
CONNECTING = "connecting: checking that the router passes this robot's state"


def _as_of(history: collections.deque[M], sim_tick: int | None) -> M | None:
    """The newest message; in lockstep tick k, the newest from a tick before k."""
    for message in reversed(history):
        tick = getattr(message, "sim_tick", None)
        if sim_tick is None or tick is None or tick < sim_tick:
            return message
    return None


class AgentClock:
    """The agent's time: simulated (moved by the lockstep clock) or the machine's own."""

    def __init__(self, sim_time: bool, offset_s: float = 0.0) -> None:
        self.sim_time = sim_time
        self.sim_now_s = 0.0  # the current tick's time, in sim_time mode
        # simulation: how far this robot's wall clock runs ahead of the machine's, as an
        # unsynchronised robot's would (the agent must find it out)
        self.offset_s = offset_s
        self.correction_s = 0.0  # taken off, as found against the ground station's stamps

    def raw_s(self) -> float:
        """This robot's own wall clock, uncorrected."""
        return time.time() + self.offset_s

    def now_s(self) -> float:
        """Fleet time: simulated time in lockstep, else UNIX time (for stamps and ages),
        corrected by the offset found against the ground station's clock."""
        return self.sim_now_s if self.sim_time else self.raw_s() - self.correction_s

    def motor_s(self) -> float:
        """What a simulated motor controller runs on: simulated time, else monotonic."""
        return self.sim_now_s if self.sim_time else time.monotonic()


class RobotAgent:
    """One robot: call `run(stop)` in the thread that owns the loop."""

    def __init__(
        self, config: RobotAgentConfig, bus: FleetBus, motor: MotorController,
        clock: AgentClock | None = None,
    ) -> None:  # fmt: skip
        self.config = config
        self.robot_id = config.robot_id
        # what it tells its operator, written by a thread of its own (never the loop's)
        self.say = Say(f"robot-agent {config.robot_id}: ")
        self.bus = bus
        self.motor = motor
        self.time = clock or AgentClock(sim_time=False)
        self.sim_time = self.time.sim_time
        self.keys = bus.keys
        self.core = AgentCore(config.robot_id, config.wheels.geometry())
        self.lock = threading.Condition()
        self.inbox = _Inbox()
        self.commands: collections.deque[Command] = collections.deque(maxlen=256)
        # the newest few states of each neighbour and targets: in lockstep a fast sender's
        # tick-k message may arrive before this agent's tick k, which must use tick k − 1
        self.neighbours: dict[str, collections.deque[RobotState]] = {}
        self.targets: collections.deque[TargetState] = collections.deque(maxlen=4)
        self.rosters: collections.deque[FleetRoster] = collections.deque(maxlen=4)
        self.pose_fixes: collections.deque[PoseFix] = collections.deque(maxlen=64)
        self.present: set[str] = set()  # robots whose liveliness token is there (real time)
        self.telemetry: collections.deque[tuple[Telemetry, float]] = collections.deque(maxlen=1024)
        self.clock = TickFollower(self.lock)
        self.target_queue: MessageQueue[TargetState] | None = None
        # every robot's state (without a roster), or those heard at full rate: robot id
        # → (queue, the first tick whose state it takes: in lockstep the tick after the
        # one that subscribed, the first the subscription is sure to have caught)
        self.state_queue: MessageQueue[RobotState] | None = None
        self.full_rate: dict[str, tuple[MessageQueue[RobotState], int]] = {}
        self.roster_queue: MessageQueue[FleetRoster] | None = None
        self.scoped = False  # it goes by the roster (else it hears every robot's state)
        # what the robots heard at full rate were last chosen by (`_rescope`)
        self._scoped_by: tuple[str, int, str | None, bool] | None = None
        # each robot's newest roster entry, kept after the roster forgets it: a ring
        # member that left still repels from where it was last known
        self.remembered: dict[str, RosterEntry] = {}
        # the roster the tick took last, and what was made of it (a roster serves
        # loop_hz / roster_hz ticks: read once)
        self._roster_view: tuple[FleetRoster, dict[str, RosterEntry], list[RosterEntry]] | None
        self._roster_view = None
        self.fix_queue: MessageQueue[PoseFix] | None = None
        # states on this robot's own key from another agent: a duplicate robot id
        self.self_queue: MessageQueue[RobotState] | None = None
        self.as_self: RobotState | None = None  # the newest such state
        self._duplicate_said: str | None = None  # the other agent's session, once said
        # each robot id's newest state per agent: two agents on one id are two robots
        self.agents = AgentsSeen(_NEIGHBOURS_MAX)
        self.estimator: TelemetryEstimator | None = None
        self.seq = 0
        self.deadline_misses = 0
        self.ticks = 0
        # which tick last took its inputs, and after which one an e-stop was heard: the
        # loop says which tick took the e-stop in (the next one, or the loop held it up)
        self._inputs_tick = -1
        self._estop_heard_after: int | None = None
        self.command_errors = 0
        self._router_lost = False
        self._rejoined = threading.Event()  # the session is back (a lockstep tick waits not)
        self.last_result: TickResult | None = None
        self.stats = AgentStats()
        self._last_telemetry_s = -math.inf
        self._motor_fault = False  # the latest telemetry's MOTOR_FAULT flag
        self._rebaseline = False
        self._awaiting_fix = config.initial_pose == "first_pose_fix"
        self._last_fix_stamp_s = -math.inf
        self._still_until_s = math.inf  # set when the motor controller opens
        # this clock against the ground station's, from the targets' stamps (real time)
        self.clock_offset = ClockOffset(min_samples=defaults.CLOCK_OFFSET_SAMPLES)
        self._clock_checked_s = -math.inf
        self._clock_note: str | None = None  # set while the clock is too far off to use

    # --- clock ----------------------------------------------------------------------------
    def now_s(self) -> float:
        """Fleet time: simulated time in lockstep, else UNIX time."""
        return self.time.now_s()

    # --- wiring ---------------------------------------------------------------------------
    def connect(self, stop: threading.Event | None = None) -> None:
        """Subscribe, fetch the mission and fleet status by query, then announce presence.

        In simulated time the token waits until both are in (by query or as published), so
        that the lockstep clock, which starts when every token is present, never runs a
        tick that some agent meets without its mission.
        """
        keys, bus = self.keys, self.bus
        # replays and (in real time) stale stamps are dropped on every key; in lockstep
        # every stamp is simulated time and the clock orders the ticks
        window_s = None if self.sim_time else self.config.timeouts.stamp_window_s
        bus.guard(Freshness(window_s, self.now_s))
        bus.subscribe(keys.mission, Mission, self._on_mission)
        bus.subscribe(keys.status, FleetStatus, self._on_status)
        bus.subscribe(keys.cmd, Command, self._on_command)
        self.subscribe_streams()
        if self.sim_time:
            bus.subscribe(keys.clock, SimClock, self.clock.on_clock)
        else:
            # who is there: a robot whose token goes leaves the ring at once. In lockstep
            # the ring follows the states' simulated stamps alone, so every run is the same.
            bus.watch_liveliness(keys.alive_robots, self._on_alive)
        # in real time the next state (and truth) replaces this one, so congestion towards a
        # slow subscriber never holds the loop up, and it may share a batch with others; in
        # lockstep each is a tick's input, sent at once
        realtime = not self.sim_time
        bus.declare_stream(keys.robot_state(self.robot_id), RobotState, realtime=realtime)
        bus.declare_stream(keys.truth(self.robot_id), SimTruth, realtime=realtime)
        missions, _ = bus.query(keys.mission, Mission)
        statuses, _ = bus.query(keys.status, FleetStatus)
        if missions:
            self._on_mission(keys.mission, missions[0])
        if statuses:
            self._on_status(keys.status, statuses[0])
        if self.sim_time:
            with self.lock:
                while self.inbox.mission is None or self.inbox.status is None:
                    if stop is not None and stop.is_set():
                        return
                    self.lock.wait(0.1)
        # its id is its own: no other agent holds it, and the router passes its state
        check_id_free(
            bus, self.robot_id, self._heard_as_self, defaults.AGENT_OTHER_HEARD_WAIT_S,
            wall_clock=not self.sim_time,
        )  # fmt: skip
        if bus.is_client():  # (a session of peers without a router has none to check)
            confirm_state_passes(
                bus, self.robot_id, self._publish_connecting, stop or threading.Event(),
                defaults.AGENT_STATE_ECHO_S,
            )  # fmt: skip
        bus.declare_token(keys.alive_robot(self.robot_id))

    def router_changed(self, linked: bool) -> None:
        """Zenoh's thread: the router lost or back. What was published meanwhile (a
        start, a clear, a new mission) is lost to this session, so once it is back the
        mission and the fleet status are asked for again, as at connect: in a thread of
        its own, never blocking Zenoh's or the loop's."""
        if not linked:
            self._router_lost = True
            if self.sim_time:  # a tick that came before the loss may be one the clock left
                self.clock.session_lost()
        elif self._router_lost:  # (not a second transport's event on a live session)
            self._router_lost = False
            self._rejoined.set()
        if linked:
            threading.Thread(target=self._ask_again, name="ask-again", daemon=True).start()

    def _ask_again(self) -> None:
        """The mission and the status, asked for until the ground station answers each (a
        query made as the session comes back can find no route to it yet), a few times."""
        keys = self.keys
        wanted: dict[str, tuple[Any, Callable[[str, Any], None]]] = {
            keys.mission: (Mission, self._on_mission), keys.status: (FleetStatus, self._on_status),
        }  # fmt: skip
        for attempt in range(defaults.ASK_AGAIN_TRIES):
            if attempt:
                time.sleep(defaults.ASK_AGAIN_GAP_S)  # its own thread: the loop goes on meanwhile
            for key, (model, take) in list(wanted.items()):
                try:
                    answers, _ = self.bus.query(key, model)
                except Exception as err:  # the session closing, the router gone again
                    _log.warning("could not ask for the mission and status again: %s", err)
                    return
                if answers:
                    del wanted[key]
                    take(key, answers[0])
            if not wanted:
                return

    def subscribe_streams(self) -> None:
        """The target, the neighbours' states and the pose fixes: they arrive every tick, so
        they are kept in rings and drained by the loop (no thread is woken per sample); the
        rarer messages (mission, status, commands) use callbacks."""
        keys, bus = self.keys, self.bus
        self.target_queue = bus.subscribe_queue(keys.target, TargetState, 256)
        own = keys.robot_state(self.robot_id)
        self.roster_queue = bus.subscribe_queue(keys.roster, FleetRoster, self._ring_capacity())
        # every robot's state until the loop goes by a roster (`_choose_hearing`)
        self.state_queue = bus.subscribe_queue(keys.robot_states, RobotState, 1024, own)
        self.fix_queue = bus.subscribe_queue(keys.pose_fix(self.robot_id), PoseFix, 256)
        # its own key, from other sessions only: empty unless another agent has its id
        self.self_queue = bus.subscribe_queue(own, RobotState, 16, remote_only=True)

    def _ring_capacity(self) -> int:
        """How many samples a one-key ring (a robot's state, the roster) keeps until the
        loop drains it. In real time few: a flood on the key costs a tick the draining of
        that many at most, and the newest is all a tick uses. In lockstep every tick's
        message is an input the run cannot do without: enough that a flood's burst on the
        key cannot push one out before the loop drains it."""
        return LOCKSTEP_RING if self.sim_time else REALTIME_RING

    # --- whom it hears at full rate (fleet.roster) -----------------------------------------
    def _roster_hz(self) -> float | None:
        status = self.inbox.status
        return None if status is None else status.roster_hz

    def _roster_due(self) -> bool:
        """Whether it goes by the roster: the fleet status says one is published. A roster
        that stops coming then means waiting (`AgentCore.tick`), not hearing everyone: on
        a congested link that would multiply its traffic just when it can least carry it."""
        return self._roster_hz() is not None

    def _choose_hearing(self) -> None:
        """Every robot's state, or the roster and those at full rate (in the loop's thread;
        in lockstep before a tick takes its inputs, so what it takes is the same each run)."""
        if self.roster_queue is None:
            return  # not connected yet
        scoped = self._roster_due()
        if scoped and not self.scoped:
            if self.state_queue is not None:
                self.state_queue.close()
                self.state_queue = None
            with self.lock:
                self.neighbours.clear()  # from now on only what is heard at full rate
            self._scoped_by = None
        elif not scoped and self.scoped:
            for queue, _since in self.full_rate.values():
                queue.close()
            self.full_rate.clear()
        if not scoped and self.state_queue is None:
            own = self.keys.robot_state(self.robot_id)
            self.state_queue = self.bus.subscribe_queue(
                self.keys.robot_states, RobotState, 1024, own
            )
        self.scoped = scoped

    def _rescope(
        self, result: TickResult, roster: FleetRoster | None,
        entries: dict[str, RosterEntry] | None, now_s: float, sim_tick: int | None,
    ) -> None:  # fmt: skip
        """After a tick: hear at full rate its predecessor and the robots within the watch
        radius (`fleet.roster.full_rate_ids`), subscribing before this tick's state goes
        out: in lockstep, every state of the next tick on is then sure to come. Done
        when a new roster came, the front changed or this robot found where it is: the
        watch radius covers what robots close until the next roster."""
        ctx = self.core.context
        roster_hz = self._roster_hz()
        if roster is None or entries is None or ctx is None or roster_hz is None:
            return
        if not self.scoped:
            return
        known = all(math.isfinite(c) for c in result.bias_m)
        news = (roster.session_id, roster.seq, result.front_id, known)
        if news == self._scoped_by:
            return
        self._scoped_by = news
        gains = ctx.gains
        radius_m = self._watch_radius_m()
        with self.lock:
            heard = {r: h[-1] for r, h in self.neighbours.items() if h and r in self.full_rate}
        wanted = full_rate_ids(
            result.bias_m, entries, now_s, gains.bias_m, ctx.mission.state_timeout_s,
            radius_m, result.front_id, self.full_rate, heard,
        )  # fmt: skip
        for robot_id in sorted(set(self.full_rate) - wanted):
            queue, _since = self.full_rate.pop(robot_id)
            queue.close()
            with self.lock:
                self.neighbours.pop(robot_id, None)
        since_tick = 0 if sim_tick is None else sim_tick + 1
        for robot_id in sorted(wanted - set(self.full_rate)):
            if len(self.full_rate) >= _NEIGHBOURS_MAX:
                break
            key = self.keys.robot_state(robot_id)
            try:
                queue = self.bus.subscribe_queue(key, RobotState, self._ring_capacity())
            except Exception as err:  # the session closing; tried again at the next roster
                _log.warning("could not subscribe to %s: %s", key, err)
                self._scoped_by = None
                continue
            self.full_rate[robot_id] = (queue, since_tick)

    def _read_roster(self, roster: FleetRoster) -> tuple[dict[str, RosterEntry], list[RosterEntry]]:
        """Every robot's newest entry (this roster's, else the last one that listed it),
        and the further entries of duplicate ids; once per roster."""
        view = self._roster_view
        if view is not None and view[0] is roster:
            return view[1], view[2]
        listed, further = newest_entries(roster, self.robot_id)
        for robot_id, entry in listed.items():
            if robot_id in self.remembered or len(self.remembered) < _NEIGHBOURS_MAX:
                self.remembered[robot_id] = entry
        entries = {**self.remembered, **listed}
        self._roster_view = (roster, entries, further)
        return entries, further

    def _watch_radius_m(self) -> float:
        """The watch radius of this robot (`fleet.roster.watch_radius_m`)."""
        ctx, roster_hz = self.core.context, self._roster_hz()
        if ctx is None or roster_hz is None:
            return math.inf
        gains = ctx.gains
        speed_m_s = bias_speed_max_m_s(
            self.core.geometry, self.motor.max_wheel_speed_rad_s, gains.bias_m
        )
        return watch_radius_m(gains.rho0_m, speed_m_s, roster_hz, ctx.mission.state_timeout_s)

    def _roster_max_age_s(self) -> float | None:
        """How old a roster it still drives by (`fleet.roster.roster_timeout_s`)."""
        ctx, roster_hz = self.core.context, self._roster_hz()
        if ctx is None or roster_hz is None:
            return None
        return roster_timeout_s(roster_hz, ctx.mission.state_timeout_s)

    def _on_mission(self, key: str, mission: Mission) -> None:
        with self.lock:
            self.inbox.mission = mission
            self.lock.notify_all()

    def _on_status(self, key: str, status: FleetStatus) -> None:
        with self.lock:
            current = self.inbox.status
            if (
                current is None
                or current.session_id != status.session_id
                or (status.seq > current.seq)
            ):
                self.inbox.status = self.inbox.status_unapplied = status
                if status.state_of(self.robot_id) == "estop":
                    self._heard_estop()
                self.lock.notify_all()

    def _on_alive(self, key: str, alive: bool) -> None:
        robot_id = self.keys.robot_of(key)
        if robot_id is None:
            return
        with self.lock:
            if not alive:
                self.present.discard(robot_id)
            elif len(self.present) < _NEIGHBOURS_MAX:
                self.present.add(robot_id)

    def _on_command(self, key: str, command: Command) -> None:
        with self.lock:
            self.commands.append(command)
            if command.action == "estop" and command.robot_id in (None, self.robot_id):
                self._heard_estop()

    def _heard_estop(self) -> None:
        """Under the lock: an e-stop arrived after the last tick took its inputs."""
        if self._estop_heard_after is None:
            self._estop_heard_after = self._inputs_tick

    def _drain_streams(self) -> None:
        """Take what arrived on the streamed keys (in the loop's thread)."""
        if self.target_queue is None or self.fix_queue is None:
            return  # not connected yet
        for key, target in self.target_queue.drain():
            self._on_target(key, target)
        if self.state_queue is not None:
            for key, state in self.state_queue.drain():
                self._on_state(key, state)
        for queue, since_tick in self.full_rate.values():
            for key, state in queue.drain():
                if self.sim_time and (state.sim_tick or 0) < since_tick:
                    continue  # caught by chance: a lockstep run takes what is sure to come
                self._on_state(key, state)
        if self.roster_queue is not None:
            for _key, roster in self.roster_queue.drain():
                with self.lock:
                    self.rosters.append(roster)
        for key, fix in self.fix_queue.drain():
            self._on_pose_fix(key, fix)
        if self.self_queue is not None:
            for _key, state in self.self_queue.drain():
                if state.session_id != PROCESS_SESSION_ID:
                    self.as_self = state

    def _heard_as_self(self) -> RobotState | None:
        """The newest state another agent published as this robot (before the loop runs)."""
        self._drain_streams()
        return self.as_self

    def _on_target(self, key: str, target: TargetState) -> None:
        with self.lock:
            if not self.sim_time:
                self.clock_offset.add(self.time.raw_s(), target.stamp_s)
            self.targets.append(target)
            self.lock.notify_all()

    def _on_state(self, key: str, state: RobotState) -> None:
        if state.robot_id == self.robot_id:
            return
        if self.sim_time and state.sim_tick is None:
            return  # an agent's connecting state: no tick's input
        with self.lock:
            history = self.neighbours.get(state.robot_id)
            if history is None:
                if len(self.neighbours) >= _NEIGHBOURS_MAX:
                    return
                history = self.neighbours[state.robot_id] = collections.deque(maxlen=4)
            history.append(state)
            self.agents.add(state)
            self.lock.notify_all()

    def _on_pose_fix(self, key: str, fix: PoseFix) -> None:
        with self.lock:
            self.pose_fixes.append(fix)
            self._last_fix_stamp_s = fix.stamp_s
            self.lock.notify_all()

    def _on_telemetry(self, telemetry: Telemetry, _arrived_s: float) -> None:
        self.telemetry.append((telemetry, self.now_s()))

    def _on_link_state(self, state: LinkState) -> None:
        if state is LinkState.CONNECTED:
            self._rebaseline = True  # the MCU may have restarted: no delta spans the gap
            self._motor_fault = False  # known again from its next telemetry

    def open_motor(self) -> None:
        self.motor.on_telemetry = self._on_telemetry
        self.motor.on_state_change = self._on_link_state
        firmware = self.motor.open()
        pose = self.config.initial_pose
        x0 = np.zeros(6)
        if isinstance(pose, tuple):
            x0[:3] = pose
        else:
            x0[:3] = math.nan
        # the geometry the commands are made for: a calibration corrects the odometry too
        self.estimator = TelemetryEstimator.for_firmware(
            firmware, self.core.geometry, ekf=PlanarEkf(x0),
            gyro_z_gain=self.config.imu.gyro_z_gain,
        )  # fmt: skip
        self._still_until_s = self.now_s() + self.config.estimator.still_at_start_s
        self._stop_wheels()

    def check_clock(self) -> None:
        """Correct this clock by its offset from the ground station's when it is off by
        more than CLOCK_CORRECT_ABOVE_S, and say so; wait while it is off by more than
        CLOCK_OFFSET_MAX_S. Never a silent mis-extrapolation (real time only)."""
        raw_s = self.time.raw_s()
        if self.sim_time or raw_s - self._clock_checked_s < defaults.CLOCK_CHECK_PERIOD_S:
            return
        self._clock_checked_s = raw_s
        with self.lock:
            offset_s = self.clock_offset.estimate_s()
        if offset_s is None:
            return
        if abs(offset_s) > defaults.CLOCK_OFFSET_MAX_S:
            note = (
                f"clock {offset_s:+.2f} s off the ground station's: fix its time sync "
                "(chrony, docs/deploy.md)"
            )
            if note != self._clock_note:
                self.say(f"waiting: {note}")
            self._clock_note = note
            return
        if self._clock_note is not None:
            self._clock_note = None
        if abs(offset_s - self.time.correction_s) > defaults.CLOCK_CORRECT_ABOVE_S:
            self.time.correction_s = offset_s
            self.say(
                f"clock {offset_s * 1e3:+.0f} ms off the ground station's (from the targets' "
                "stamps): corrected; fix its time sync (chrony, docs/deploy.md)"
            )

    def _estimate_note(self, now_s: float) -> str | None:
        if self._clock_note is not None:
            return self._clock_note
        if self._awaiting_fix:
            return "waiting for the first pose fix"
        if now_s < self._still_until_s:
            return "standing still to learn the gyro bias"
        return None

    # --- the loop -------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        try:
            if self.sim_time:
                self._run_lockstep(stop)
            else:
                self._run_realtime(stop)
        finally:
            self.stats.loop_ended()

    def _run_realtime(self, stop: threading.Event) -> None:
        pacer = Pacer()
        while pacer.wait(1.0 / self._loop_hz(), stop):
            self.deadline_misses = pacer.misses  # a tick more than one period late
            self.stats.jitter_ms.append(pacer.lateness_s * 1e3)
            self.tick(None)

    def _run_lockstep(self, stop: threading.Event) -> None:
        last_tick: int | None = None
        # the first tick taken since the session came back: it may be one the clock sent
        # again, whose messages (and those of the tick before) went out before this
        # session's subscriptions were back at the router
        back_at_tick: int | None = None
        while not stop.is_set():
            tick = self.clock.next_tick(stop)
            if tick is None:
                continue
            # a thawed agent may hold a tick sent while it was frozen, before its session
            # finds that the router dropped it: doing it would move the robot in a tick the
            # fleet went on from without it
            if self.clock.moved_on_from(tick, stop, defaults.ZENOH_LEASE_MS / 1000):
                self.say(
                    f"lockstep tick {tick.tick} came while this agent was frozen or cut off, "
                    "and the clock has moved on from it: not done"
                )
                continue
            self._choose_hearing()
            if self._rejoined.is_set():
                self._rejoined.clear()
                back_at_tick = tick.tick
            missed = back_at_tick is not None and tick.tick - 1 <= back_at_tick
            if last_tick is None or (tick.tick == last_tick + 1 and not missed):
                self._wait_for_previous_tick(tick)
            # else this agent was away (frozen, cut off, its session just back): what the
            # others sent for the tick before went out while it could not hear it, so
            # there is none to wait for
            last_tick = tick.tick
            self.time.sim_now_s = tick.t_s
            if self.estimator is None:
                self.open_motor()
            self.tick(tick.tick)

    def _wait_for_previous_tick(self, tick: SimClock) -> None:
        """Wait (bounded) until the tick k − 1 messages of everyone the clock counted are
        in; if some never come, go on without them and say so: from there on this run
        may differ from another of the same seed. A session back from a lost router ends
        the wait at once (what it missed meanwhile is lost, and the router loss was said)."""
        previous = tick.tick - 1
        roster_hz = self._roster_hz()
        roster_tick = (
            self.scoped and roster_hz is not None
            and previous % roster_every_ticks(self._loop_hz(), roster_hz) == 0
        )  # fmt: skip

        def arrived() -> bool:
            if self._rejoined.is_set():
                return True  # the session came back meanwhile: what it missed is lost
            return next(self._missing_inputs(tick, roster_tick), None) is None

        if poll_until(arrived, self._drain_streams, defaults.LOCKSTEP_INPUT_WAIT_S):
            return
        missing = ", ".join(self._missing_inputs(tick, roster_tick))
        self.say(
            f"lockstep tick {tick.tick}: went on without tick {previous}'s {missing} (not in "
            f"after {defaults.LOCKSTEP_INPUT_WAIT_S:g} s); from here this run may differ "
            "from another of the same seed"
        )

    def _missing_inputs(self, tick: SimClock, roster_tick: bool) -> Iterator[str]:
        """What of tick k − 1 is not in yet: the pose fix, the ground station's target (and
        roster), the states of the robots heard at full rate (all, without a roster).
        Scoped, only those robots are looked up: the clock names every robot that
        reported, and a look at each of fifty, every poll of every tick, was most of it."""
        previous = tick.tick - 1
        fix_s = tick.pose_fix_stamp_s
        if fix_s is not None and self._last_fix_stamp_s < fix_s:
            yield "pose fix"
        reported = tick.reported
        if "ground" in reported:
            target = self.targets[-1] if self.targets else None
            if target is None or target.sim_tick is None or target.sim_tick < previous:
                yield "target"
            else:
                # the roster of that tick, from the station that sent the target: one
                # that joined mid-run sends its first at a later roster tick
                roster = self.rosters[-1] if self.rosters else None
                if roster_tick and (
                    roster is None
                    or (roster.session_id == target.session_id
                        and (roster.sim_tick or 0) < previous)
                ):  # fmt: skip
                    yield "roster"
        if self.scoped:
            # heard at full rate since before that tick (not yet for sure: not waited for)
            awaited = sorted(
                robot_id for robot_id, (_queue, since_tick) in self.full_rate.items()
                if since_tick <= previous and robot_id in reported
            )  # fmt: skip
        else:
            awaited = [r for r in reported if r not in ("ground", self.robot_id)]
        for participant in awaited:
            history = self.neighbours.get(participant)
            state = history[-1] if history else None
            if state is None or state.sim_tick is None or state.sim_tick < previous:
                yield f"state of {participant}"

    def _loop_hz(self) -> float:
        mission = self.inbox.mission
        return mission.loop_hz if mission is not None else defaults.LOOP_HZ

    def _stop_wheels(self) -> None:
        try:
            self.motor.stop()
            self.stats.command_sent(False)
        except FleetError:
            self.command_errors += 1

    # --- one tick -------------------------------------------------------------------------
    def tick(self, sim_tick: int | None) -> TickResult:
        if not self.ticks:
            self.stats.loop_started(self.bus.received, self.bus.received_bytes)
        started = time.perf_counter()
        started_cpu = time.thread_time()
        simulated_cpu_before_s = self.motor.simulated_cpu_s
        self._drain_streams()
        if not self.sim_time:
            self._choose_hearing()
        self.check_clock()
        self.motor.poll()
        estimator = self.estimator
        if estimator is not None:
            if self._rebaseline:
                self._rebaseline = False
                estimator.rebaseline()
            while self.telemetry:
                telemetry, arrived_s = self.telemetry.popleft()
                estimator.update(telemetry)
                self._last_telemetry_s = arrived_s
                self._motor_fault = bool(telemetry.status & _MOTOR_FAULT)
        tick_id = sim_tick if sim_tick is not None else self.ticks
        with self.lock:
            self._inputs_tick = tick_id
            estop_heard_after, self._estop_heard_after = self._estop_heard_after, None
            mission, status = self.inbox.mission, self.inbox.status_unapplied
            self.inbox.status_unapplied = None
            target = _as_of(self.targets, sim_tick)
            commands = list(self.commands)
            self.commands.clear()
            fixes = list(self.pose_fixes)
            self.pose_fixes.clear()
            present = None if self.sim_time else frozenset(self.present)
            neighbours = {}
            for robot_id, history in self.neighbours.items():
                state = _as_of(history, sim_tick)
                if state is not None:
                    neighbours[robot_id] = state
            roster = _as_of(self.rosters, sim_tick) if self.scoped else None
            entries: dict[str, RosterEntry] | None = None
            also_there: list[RobotState | RosterEntry]
            if roster is not None:
                entries, further = self._read_roster(roster)
                also_there = list(further)  # a duplicate id's other robots, as listed
            elif self.scoped:
                entries, also_there = {}, []  # no roster yet: nobody else known
            else:
                # the other robots of a duplicate id: repellers too
                also_there = [
                    other for robot_id in self.agents.shared
                    for other in self.agents.by_id[robot_id].values()
                    if robot_id not in neighbours
                    or other.session_id != neighbours[robot_id].session_id
                ]  # fmt: skip
        # now, after the inputs were taken: none of them is newer than the tick's time
        now_s = self.now_s()
        core = self.core
        if mission is not None:
            core.set_mission(mission)
        if status is not None:
            core.apply_status(status)
        for command in commands:
            core.apply_command(command)
        state_timeout_s = mission.state_timeout_s if mission else defaults.STATE_TIMEOUT_S
        for fix in fixes:
            self._fuse_fix(fix, now_s, state_timeout_s)
        as_self = self.as_self
        duplicate = None
        if as_self is not None and abs(now_s - as_self.stamp_s) <= state_timeout_s:
            duplicate = as_self.session_id
        pose = estimator.pose if estimator is not None else (math.nan,) * 3
        link_state = self.motor.link_state
        telemetry_age_s = now_s - self._last_telemetry_s
        telemetry_timeout_s = self.config.timeouts.telemetry_timeout_s
        link_ok = link_state == LinkState.CONNECTED.value and telemetry_age_s <= telemetry_timeout_s
        link_why = link_state  # what the operator reads after "motor controller link"
        if link_state == LinkState.CONNECTED.value and not link_ok:
            heard = "yet" if math.isinf(telemetry_age_s) else f"for {telemetry_age_s:.2f} s"
            link_why = f"silent: no telemetry {heard} (telemetry_timeout_s {telemetry_timeout_s:g})"
        result = core.tick(
            now_s, pose, link_ok, link_why, target, neighbours,
            self.motor.max_wheel_speed_rad_s, self._estimate_note(now_s), present,
            motor_fault=link_ok and self._motor_fault, duplicate_session=duplicate,
            also_there=also_there, roster=entries,
            roster_stamp_s=None if roster is None else roster.stamp_s,
            repel_ids=self.full_rate.keys() if self.scoped else None,
            near_m=self._watch_radius_m() * KEEP_FACTOR,
            roster_max_age_s=self._roster_max_age_s(),
        )  # fmt: skip
        if duplicate != self._duplicate_said:
            self._say_duplicate(duplicate)
        if result.wheels_rad_s is None:
            self._stop_wheels()
        else:
            try:
                self.motor.set_wheel_speeds(*result.wheels_rad_s)
                self.stats.command_sent(True)
                if target is not None and not self.sim_time:
                    self.stats.target_age_ms.append((time.time() - target.stamp_s) * 1e3)
            except FleetError:
                self.command_errors += 1
                self._stop_wheels()
        self._rescope(result, roster, entries, now_s, sim_tick)
        self._publish(result, pose, now_s, link_state, sim_tick)
        if estop_heard_after is not None:  # what an operator checks after an e-stop
            heard = (
                "before its first tick" if estop_heard_after < 0
                else f"after tick {estop_heard_after} took its inputs"
            )  # fmt: skip
            self.say(f"e-stop heard {heard}; tick {tick_id} took it in: {result.mode}")
        self.stats.tick_done(
            time.perf_counter() - started, time.thread_time() - started_cpu,
            self.motor.simulated_cpu_s - simulated_cpu_before_s,
        )  # fmt: skip
        self.last_result = result
        self.ticks += 1
        return result

    def _say_duplicate(self, session_id: str | None) -> None:
        """Say (once each way) that another agent publishes as this robot, or no longer."""
        if session_id is not None:
            self.say(f"duplicate robot id: another agent (session {session_id}) publishes as "
                     f"{self.robot_id}; waiting until it stops")  # fmt: skip
        else:
            self.say("the other agent with this robot id is no longer heard")
        self._duplicate_said = session_id

    def _publish_connecting(self) -> None:
        """A state saying the agent is connecting (no pose, no command), before its loop;
        in lockstep stamped with the newest tick heard, and no tick's own (sim_tick None:
        no participant takes it as a tick's input)."""
        estimator = self.estimator
        pose = estimator.pose if estimator is not None else (math.nan,) * 3
        result = TickResult(
            "waiting", CONNECTING, None, 0.0, 0.0, (math.nan, math.nan), None, None, None, None
        )
        tick = self.clock.latest
        now_s = tick.t_s if self.sim_time and tick is not None else self.now_s()
        self._publish(result, pose, now_s, self.motor.link_state, None, with_truth=False)

    def _fuse_fix(self, fix: PoseFix, now_s: float, timeout_s: float) -> None:
        if self.estimator is None or not abs(now_s - fix.stamp_s) <= timeout_s:
            return
        if self._awaiting_fix:
            self._awaiting_fix = False
            self.estimator.ekf.set_pose(
                fix.x_m, fix.y_m, fix.theta_rad, fix.std_xy_m, fix.std_theta_rad
            )
            return
        covariance = np.diag([fix.std_xy_m**2, fix.std_xy_m**2, fix.std_theta_rad**2])
        try:
            self.estimator.update_pose(fix.x_m, fix.y_m, fix.theta_rad, covariance)
        except ValueError:
            self.bus.count_rejection("pose_fix")

    def _publish(
        self, result: TickResult, pose: tuple[float, float, float], now_s: float,
        link_state: str, sim_tick: int | None, with_truth: bool = True,
    ) -> None:  # fmt: skip
        # null where a state could not carry it: not finite, or a diverged estimate
        known = math.isfinite(pose[2]) and within_fleet(pose[0], pose[1], *result.bias_m)
        x_m, y_m, theta_rad = pose if known else (None, None, None)
        bias_x, bias_y = result.bias_m if known else (None, None)
        radius_m = result.radius_m if known and within_fleet(result.radius_m or 0.0) else None
        phase_rad = result.phase_rad if radius_m is not None else None
        ctx = self.core.context
        state = RobotState(
            robot_id=self.robot_id, seq=self.seq, stamp_s=now_s, x_m=x_m, y_m=y_m,
            theta_rad=None if theta_rad is None else math.remainder(theta_rad, math.tau),
            bias_x_m=bias_x, bias_y_m=bias_y, phase_rad=phase_rad,
            radius_m=radius_m, v_m_s=result.v_m_s, w_rad_s=result.w_rad_s,
            mode=result.mode, reason=result.reason, front_id=result.front_id,
            target_age_s=None if result.target_age_s is None else abs(result.target_age_s),
            link=link_state, rejected=self.bus.rejected_total,
            deadline_misses=self.deadline_misses,
            mission_id=ctx.mission.mission_id if ctx else None, sim_tick=sim_tick,
            full_rate_ids=sorted(self.full_rate) if self.scoped else None,
        )  # fmt: skip
        self.seq += 1
        try:
            self.bus.publish(self.keys.robot_state(self.robot_id), state)
            truth = self.motor.truth() if with_truth else None
            if truth is not None:
                self.bus.publish(
                    self.keys.truth(self.robot_id),
                    SimTruth(
                        robot_id=self.robot_id, stamp_s=now_s, x_m=truth.x_m, y_m=truth.y_m,
                        theta_rad=math.remainder(truth.theta_rad, math.tau),
                        v_m_s=truth.v_m_s, w_rad_s=truth.w_rad_s, sim_tick=sim_tick,
                    ),
                )  # fmt: skip
        except Exception as err:  # a closed session at shutdown; never kill the loop
            _log.warning("could not publish state: %s", err)

    def shutdown(self) -> None:
        """Wheels stopped, motor controller closed (the session is the caller's)."""
        try:
            for k in range(defaults.EXIT_STOP_FRAMES):
                if k:
                    time.sleep(defaults.EXIT_STOP_GAP_S)
                self._stop_wheels()
        finally:
            self.motor.close()
            self.say.close()
