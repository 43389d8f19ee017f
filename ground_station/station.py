"""The operator's long-running ground station: mission, fleet status, target, commands.

It answers the mission and fleet-status queryables (a robot that joins late asks them),
publishes both on change, turns operator commands into the fleet status, and publishes
the target state at the mission's `target_hz`: from the mission's motion model, or,
relaying a tracker's `PositionFix`es through a velocity filter. With `sim_time` it
follows the lockstep clock and publishes one target state per tick. It listens to the
robots' states too, says when two agents publish as one robot id (and when that
ends), and publishes the roster of every agent it hears at `roster_hz` (`fleet.roster`):
in lockstep at every roster tick, from the states of the tick before, once they are in.
"""

from __future__ import annotations

import collections
import logging
import threading
import time

import numpy as np
from pydantic import ValidationError

from fleet import defaults
from fleet.agents_seen import AgentsSeen
from fleet.bus import FleetBus, MessageQueue
from fleet.freshness import Freshness
from fleet.messages import (
    Command,
    FleetRoster,
    FleetState,
    FleetStatus,
    MessageRejectedError,
    Mission,
    PositionFix,
    RobotState,
    SimClock,
    TargetState,
    decode,
)
from fleet.pacing import Pacer
from fleet.roster import build_roster, roster_every_ticks
from fleet.sim.tick_follower import TickFollower, poll_until
from fleet.target import target_trajectory
from ground_station.commands import ACTION_STATE
from ground_station.target_filter import TargetVelocityFilter

_log = logging.getLogger(__name__)


class GroundStation:
    """Holds the mission and the fleet status; call `run(stop)` in one thread."""

    def __init__(
        self, bus: FleetBus, mission: Mission | None, start: bool = False,
        sim_time: bool = False, relay_fixes: bool = False, publish_target: bool = True,
        fix_key: str | None = None, stamp_window_s: float = defaults.STAMP_WINDOW_S,
        roster_hz: float | None = defaults.ROSTER_HZ,
    ) -> None:  # fmt: skip
        self.bus = bus
        self.keys = bus.keys
        self.sim_time = sim_time
        # replayed commands and fixes, and in real time stale ones, are dropped and counted
        bus.guard(Freshness(None if sim_time else stamp_window_s, self.now_s))
        self.relay_fixes = relay_fixes
        self.publish_targets = publish_target
        self.fix_key = fix_key or self.keys.target_fix
        self.lock = threading.Condition()
        self.mission = mission
        self.roster_hz = roster_hz
        self.status = FleetStatus(
            seq=0, stamp_s=0.0, state="running" if start else "idle",
            mission_id=mission.mission_id if mission else None, roster_hz=roster_hz,
        )  # fmt: skip
        self.target_seq = 0
        self.clock = TickFollower(self.lock)
        self.filter = TargetVelocityFilter()
        self._reported_rejections = 0
        self._next_report_s = time.monotonic() + defaults.REJECTION_REPORT_S
        self.agents = AgentsSeen()
        self.duplicates: dict[str, list[str]] = {}  # as last said
        self._states: MessageQueue[RobotState] | None = None
        # each agent's newest few states, by (robot id, session id): the roster's source
        self._recent: dict[tuple[str, str], collections.deque[RobotState]] = {}
        self.roster_seq = 0
        self._first_tick: int | None = None  # in lockstep, the first tick it did
        self._next_roster_s = 0.0

    @property
    def clock_tick(self) -> SimClock | None:
        return self.clock.latest

    def now_s(self) -> float:
        tick = self.clock_tick
        if self.sim_time:
            return tick.t_s if tick is not None else 0.0
        return time.time()

    # --- wiring ---------------------------------------------------------------------------
    def connect(self) -> None:
        bus, keys = self.bus, self.keys
        bus.serve(keys.mission, lambda _payload: self.mission)
        bus.serve(keys.status, lambda _payload: self.status)
        bus.serve(keys.mission_push, self._on_push)
        bus.subscribe(keys.cmd, Command, self._on_command)
        # an onlooker's: the view may share this session and check the same states. The
        # ring bounds the work a flood of states costs a target period (the oldest go)
        self._states = bus.subscribe_queue(keys.robot_states, RobotState, 512, fresh=False)
        # in real time its first roster waits a state timeout: a robot the roster leaves
        # out is dead to the agents, and only by then has every live one been heard
        self._next_roster_s = time.monotonic() + self._state_timeout_s()
        # as the target: in lockstep sent at once and in order with it, so an agent that
        # has a tick's target has that tick's roster too
        bus.declare_stream(keys.roster, FleetRoster, realtime=not self.sim_time)
        self.connect_target_only()
        self._set_status(self.status.state, self.status.robots)
        if self.mission is not None:
            bus.publish(keys.mission, self.mission)
        bus.declare_token(keys.alive_ground)

    def connect_target_only(self) -> None:
        """What publishing the target needs: the tracker's fixes, the lockstep clock."""
        # in real time the next target replaces this one; in lockstep each is a tick's input
        self.bus.declare_stream(self.keys.target, TargetState, realtime=not self.sim_time)
        if self.relay_fixes:
            self.bus.subscribe(self.fix_key, PositionFix, self._on_fix)
        if self.sim_time:
            self.bus.subscribe(self.keys.clock, SimClock, self.clock.on_clock)

    def _on_push(self, payload: bytes | None) -> Mission | str:
        if payload is None:
            return "mission_push needs a Mission as the query's payload"
        try:
            mission = decode(Mission, payload)
        except MessageRejectedError as err:
            self.bus.count_rejection(err.kind)
            return f"refused: {err}"
        with self.lock:
            self.mission = mission
        self.bus.publish(self.keys.mission, mission)
        self._set_status(self.status.state, self.status.robots, mission.mission_id)
        return mission

    def _on_command(self, key: str, command: Command) -> None:
        state = ACTION_STATE[command.action]
        with self.lock:
            status = self.status
            robots = dict(status.robots)
            fleet_state = status.state
            if command.robot_id is None:
                fleet_state, robots = state, {}
            else:
                robots[command.robot_id] = state
        self._set_status(fleet_state, robots)

    def _set_status(
        self, state: FleetState, robots: dict[str, FleetState], mission_id: str | None = None
    ) -> None:
        with self.lock:
            current = self.status
            self.status = FleetStatus(
                seq=current.seq + 1, stamp_s=self.now_s(), state=state, robots=robots,
                mission_id=mission_id or current.mission_id, roster_hz=self.roster_hz,
            )  # fmt: skip
            status = self.status
        self.bus.publish(self.keys.status, status)

    def _on_fix(self, key: str, fix: PositionFix) -> None:
        with self.lock:
            self.filter.update(fix.stamp_s, fix.x_m, fix.y_m, fix.std_m)

    # --- the target -----------------------------------------------------------------------
    def target_at(self, now_s: float) -> TargetState | None:
        """The target state to publish now: the model's, or the filtered tracker's."""
        mission = self.mission
        if self.relay_fixes:
            with self.lock:
                estimate = self.filter.predict(now_s)
            if estimate is None:
                return None
            x, y, vx, vy = estimate
            source = "relay"
        else:
            if mission is None or mission.target is None:
                return None
            position, velocity = target_trajectory(mission.target, np.array([now_s - mission.t0_s]))
            x, y = float(position[0].real), float(position[0].imag)
            vx, vy = float(velocity[0].real), float(velocity[0].imag)
            source = "model"
        tick = self.clock_tick
        try:
            return TargetState(
                seq=self.target_seq, stamp_s=now_s, x_m=x, y_m=y, vx_m_s=vx, vy_m_s=vy,
                source=source, sim_tick=tick.tick if self.sim_time and tick else None,
            )  # fmt: skip
        except ValidationError:
            # one a TargetState cannot carry is none (the robots wait), never a crash: not
            # finite, a model driven past ±1e6 m, a tracker's filter gone astray
            return None

    def publish_target(self) -> None:
        if not self.publish_targets:
            return
        target = self.target_at(self.now_s())
        if target is None:
            return
        self.target_seq += 1
        try:
            self.bus.publish(self.keys.target, target)
        except Exception as err:  # a closed session at shutdown
            _log.warning("could not publish the target: %s", err)

    def run(self, stop: threading.Event) -> None:
        try:
            if self.sim_time:
                while not stop.is_set():
                    tick = self.clock.next_tick(stop)
                    if tick is not None:
                        if self._first_tick is None:
                            self._first_tick = tick.tick
                        if self._roster_tick(tick):
                            self._wait_for_states(tick)
                            self.publish_roster()
                        self.publish_target()
                        self.watch_agents()
                    self.report_rejections()
                return
            pacer = Pacer()
            while pacer.wait(1.0 / self._target_hz(), stop):
                self.publish_target()
                self.watch_agents()
                if self.roster_hz is not None and time.monotonic() >= self._next_roster_s:
                    self._next_roster_s = time.monotonic() + 1.0 / self.roster_hz
                    self.publish_roster()
                self.report_rejections()
        finally:
            self.report_rejections(final=True)

    def watch_agents(self) -> dict[str, list[str]]:
        """Take the robots' states that came; say (stdout) when two or more agents start
        publishing as one robot id, and when it is one agent again."""
        if self._states is None:
            return {}
        # every state, not the newest of each key: of two agents on one key, one may be the
        # later every period
        for _key, state in self._states.drain():
            self.agents.add(state)
            self._remember(state)
        now = self.agents.duplicates(self.now_s(), self._state_timeout_s())
        for robot_id, sessions in sorted(now.items()):
            if len(sessions) > len(self.duplicates.get(robot_id, ())):
                print(f"ground-station: duplicate robot id {robot_id}: {len(sessions)} agents "
                      f"publish as it (sessions {', '.join(sessions)}); each waits until it "
                      "is alone: stop the one that should not be there", flush=True)  # fmt: skip
        for robot_id in sorted(set(self.duplicates) - set(now)):
            print(f"ground-station: robot id {robot_id} is one agent again", flush=True)
        self.duplicates = now
        return now

    # --- the roster ------------------------------------------------------------------------
    def _remember(self, state: RobotState) -> None:
        if self.sim_time and state.sim_tick is None:
            return  # an agent's connecting state: no tick's, so no lockstep roster's
        heard = self._recent.get((state.robot_id, state.session_id))
        if heard is None:
            if len(self._recent) >= 1000:  # a flood of made-up ids cannot grow memory
                return
            heard = self._recent[(state.robot_id, state.session_id)] = collections.deque(maxlen=4)
        elif state.seq <= heard[-1].seq:
            return  # played back (this onlooker's queue checks no seq): never the newest
        heard.append(state)

    def _roster_tick(self, tick: SimClock) -> bool:
        """Lockstep: whether tick k gets a roster (built from the tick k − 1 states). A
        station that joined a running fleet at tick j > 0 may have had tick j from the
        clock sent again, after the agents did it: their tick j states went out before it
        listened. Those of tick j + 1 on are sure to reach it (the agents took its target
        j first), so its first roster is at a roster tick from j + 2 on. Until then the
        agents wait (the last roster, its predecessor's, is stale by then)."""
        if self.roster_hz is None or self._states is None:
            return False
        first = self._first_tick  # set by the loop before it asks
        if first is not None and first > 0 and tick.tick < first + 2:
            return False
        return tick.tick % roster_every_ticks(self._loop_hz(), self.roster_hz) == 0

    def _wait_for_states(self, tick: SimClock) -> None:
        """Lockstep: wait (bounded) until the tick k − 1 states of every robot the clock
        counted are in, so that tick k's roster is the same each run."""
        previous = tick.tick - 1
        robots = set(tick.reported) - {"ground"}

        def arrived() -> bool:
            newest: dict[str, int] = {}
            for (robot_id, _session), heard in self._recent.items():
                newest[robot_id] = max(newest.get(robot_id, -1), heard[-1].sim_tick or 0)
            return all(newest.get(robot_id, -1) >= previous for robot_id in robots)

        poll_until(arrived, self.watch_agents, defaults.LOCKSTEP_INPUT_WAIT_S)

    def roster_now(self) -> FleetRoster:
        """The roster of every agent heard within ROSTER_MEMORY_S; in lockstep tick k,
        from each agent's newest state of a tick before k."""
        now_s = self.now_s()
        tick = self.clock_tick
        sim_tick = tick.tick if self.sim_time and tick is not None else None
        newest = []
        for key, heard in list(self._recent.items()):
            if now_s - heard[-1].stamp_s > defaults.ROSTER_MEMORY_S:
                del self._recent[key]  # an agent gone (or restarted: a new session)
                continue
            for state in reversed(heard):
                if sim_tick is None or (state.sim_tick or 0) < sim_tick:
                    newest.append(state)
                    break
        return build_roster(newest, now_s, self.roster_seq, sim_tick)

    def publish_roster(self) -> None:
        if self._states is None:
            return  # a station that only publishes the target lists no one
        roster = self.roster_now()
        self.roster_seq += 1
        try:
            self.bus.publish(self.keys.roster, roster)
        except Exception as err:  # a closed session at shutdown
            _log.warning("could not publish the roster: %s", err)

    def _loop_hz(self) -> float:
        return self.mission.loop_hz if self.mission else defaults.LOOP_HZ

    def _state_timeout_s(self) -> float:
        return self.mission.state_timeout_s if self.mission else defaults.STATE_TIMEOUT_S

    def report_rejections(self, final: bool = False) -> None:
        """Say (stdout) how many malformed, replayed or stale messages this process's
        session dropped (the view's too, where it shares the session): when there are new
        ones, at most every REJECTION_REPORT_S, and at the end if there were any."""
        if not final and time.monotonic() < self._next_report_s:
            return
        self._next_report_s = time.monotonic() + defaults.REJECTION_REPORT_S
        counts = self.bus.rejected_by_kind()
        total = sum(counts.values())
        if total == 0 or (total == self._reported_rejections and not final):
            return
        self._reported_rejections = total
        kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(counts.items()))
        print(f"ground-station: dropped {total} messages in all ({kinds})", flush=True)

    def _target_hz(self) -> float:
        return self.mission.target_hz if self.mission else defaults.TARGET_HZ
