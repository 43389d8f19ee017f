"""Fleet over Zenoh: real agent processes and router in wall-clock time, and lockstep speed.

`fleet bench agent [--json]`. For each fleet size (`--sizes`, default 5, 10, 20) a real
fleet runs on this machine in real time: a router (`ground-station router`), the ground
station (`ground-station run MISSION --no-router --start`) and one `robot-agent
--stats-out` per robot with a loopback motor controller (`--backend sim-pty`: the simulated
firmware in a process of its own behind a real pty, as an MCU would be), on a ring scenario
of that many robots (`ring_scenario`). Once every agent reports `running`, the fleet runs
`--seconds`; during that window a probe puts timestamped messages at a steady rate on a key
under the fleet's root from one Zenoh session of this process and receives them in another,
both through the router (the raw one-way latency, receive time − send time), and the
agents' CPU time is read from /proc. Then an e-stop Command is published from this process
(its wall time stamped) and the bench waits until every agent reports mode `estop`: the
e-stop latency is the largest, over robots, of (stamp of the robot's first `estop` state −
send time). That state's stamp is the wall time of the tick that sent the firmware its
Stop, read once the tick has taken its inputs and before it computes and sends the Stop:
the figure is command → last robot's zero command, short of it by at most one tick's
compute. Then everything is stopped (SIGTERM; the agents write their stats) and the stats
are read.

Tick cost (`tick_p50_ms`, `tick_p99_ms`: the tick's compute, the CPU time of the loop's
thread from taking its inputs to publishing its state; its wall time, which adds the
time the process waited for a core, is in the table, and so is the compute less what the
loop's thread spent standing in for the MCU, the loopback firmware's physics and its side
of the wire: what the agent itself computes, as it would on a robot:
`agent_tick_p50_ms`, `agent_tick_p99_ms`), loop jitter (how
late each tick started), target age at command time, memory (`ru_maxrss`) and deadline
misses come from the agents' `--stats-out` files, over their whole run. Start-up
(`agent_start_s`) is from spawning the process to its first wheel command (the Stop at
open, after which the agent prints `waiting for the router`), interpreter and imports
included; the stats' own `first_command_s` counts from the agent object's construction,
after the imports, and is shown next to it in the table.

The top-level figures (tick cost, jitter, target age, Zenoh latency, e-stop, memory and
start-up) are those of the reference fleet: the size closest to `--reference-robots`
(default 10); the table shows them for every size. `fleets` has each size's deadline-miss
rate (misses / ticks over all its agents) and CPU percent (the agents' utime + stime over
the window / the window's wall time × 100; 100 % is one core; with sim-pty the firmware
processes are not counted).

Lockstep speed: `fleet sim SCENARIO --distributed --speedup max --duration-s D --no-plot`
(called in this process, as that command does), with `paper-case-1` for 5 robots and the
ring scenario otherwise; `realtime_factor` of its summary.json, best of `--repeats`.
`python` is the interpreter's `sys.version`: every process of the bench runs on it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet import defaults
from fleet.cli_args import path_arg, positive_count, realtime_priority
from fleet.errors import FleetError
from fleet.output import output_folder
from fleet.scenario import Scenario
from fleet.signals import termination_unwinds
from fleet.sim.processes import ANY_PORT_TCP, Child, ChildGroup, command

FLEET_ID = "bench"
START_TIMEOUT_S = 180.0  # twenty Python processes starting at once on two busy cores
ESTOP_TIMEOUT_S = 60.0  # an overloaded fleet (20 agents on two cores) queues for seconds
PROBE_WARMUP_TIMEOUT_S = 10.0
RING_RADII_M = (1.0, 1.8, 2.6)  # neighbours in phase sit on different circles
START_ARC_M = 1.5  # between neighbouring robots at the start
START_RADIUS_MIN_M = 4.0
LOCKSTEP_BUILTIN = {5: "paper-case-1"}
# What each figure aims at, for the table (the docs say the same).
AIM_TICK_SHARE = 0.05  # tick p99 under 5 % of the loop period
AIM_TARGET_SLACK_MS = 2.0  # target age p99 ≤ one target period + Zenoh p99 + this
AIM_ESTOP_MS = 100.0  # e-stop ≤ this + one loop period
AIM_RSS_MB = 80.0
AIM_MISS_RATE = 0.001  # at AIM_MISS_ROBOTS agents
AIM_MISS_ROBOTS = 10
AIM_LOCKSTEP_FACTOR = 3.0  # at AIM_LOCKSTEP_ROBOTS robots
AIM_LOCKSTEP_ROBOTS = 5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sizes", type=_sizes, default=[5, 10, 20], metavar="N,N,…",
        help="fleet sizes run in real time (default 5,10,20)",
    )  # fmt: skip
    parser.add_argument(
        "--seconds", type=float, default=30.0, metavar="S",
        help="how long each real-time fleet runs once every agent is running (default 30)",
    )  # fmt: skip
    parser.add_argument(
        "--reference-robots", type=positive_count, default=AIM_MISS_ROBOTS, metavar="N",
        help="the fleet size whose figures are the top-level ones (the closest run; default 10)",
    )  # fmt: skip
    parser.add_argument(
        "--probe-hz", type=float, default=defaults.TARGET_HZ, metavar="F",
        help="rate of the Zenoh latency probe's messages (default the target's rate)",
    )  # fmt: skip
    parser.add_argument(
        "--lockstep-sizes", type=_sizes, default=[5, 20], metavar="N,N,…",
        help="fleet sizes of the lockstep runs (default 5,20; 5 is paper-case-1)",
    )  # fmt: skip
    parser.add_argument(
        "--lockstep-duration-s", type=float, default=20.0, metavar="S",
        help="simulated duration of each lockstep run (default 20)",
    )  # fmt: skip
    parser.add_argument(
        "--repeats", type=int, default=3, help="lockstep runs per size; the best is kept"
    )
    parser.add_argument(
        "--realtime-priority", type=realtime_priority, metavar="1-99",
        help="run each real-time agent's loop under SCHED_FIFO at this priority, as a robot "
        "configured with [loop] realtime_priority does (default: the normal scheduler)",
    )  # fmt: skip
    parser.add_argument(
        "--backend", choices=defaults.SIM_MOTOR_SCHEMES, default=defaults.SIM_MOTOR_SCHEMES[0],
        help="the agents' motor controllers: the simulated firmware inside each agent's "
        "process (loopback, the default) or in a process of its own behind a real pty "
        "(sim-pty: the agent computes what it would on a robot, the firmware's work and "
        "memory are elsewhere, as on an MCU)",
    )  # fmt: skip
    parser.add_argument(
        "--keep", type=path_arg, metavar="DIR",
        help="keep every run's files (logs, missions, stats) and figures.json, every size's "
        "figures, in DIR (default: a temporary folder)",
    )  # fmt: skip


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of robot counts: {text!r}") from None
    if any(n < 1 for n in sizes):
        raise argparse.ArgumentTypeError(f"robot counts must be positive: {text!r}")
    return sizes


# --- the scenario ---------------------------------------------------------------------------
def ring_scenario(robots: int, duration_s: float = 60.0) -> Scenario:
    """`robots` robots evenly spaced in phase (2π/n) about a static target, their radii
    cycling through 1.0, 1.8 and 2.6 m; they start on a circle around the formation, 1.5 m
    apart, no obstacles."""
    if robots < 1:
        raise FleetError("a ring scenario needs at least one robot")
    start_radius_m = max(START_RADIUS_MIN_M, START_ARC_M * robots / (2.0 * math.pi))
    poses = []
    for k in range(robots):
        bearing = 2.0 * math.pi * (k + 0.5) / robots
        x_m, y_m = start_radius_m * math.cos(bearing), start_radius_m * math.sin(bearing)
        poses.append({"pose": [x_m, y_m, math.remainder(bearing + math.pi / 2.0, math.tau)]})
    data = {
        "name": f"ring-{robots}",
        "description": f"{robots} robots, static target, no obstacles (fleet bench agent)",
        "duration_s": duration_s,
        "dt_s": 0.01,
        "formation": {
            "radii_m": [RING_RADII_M[k % len(RING_RADII_M)] for k in range(robots)],
            "spacings_rad": [2.0 * math.pi / robots] * robots,
            "phase1_rad": 0.0,
        },
        "target": {"motion": "static", "position_m": [0.0, 0.0]},
        "robots": poses,
    }
    from pydantic import ValidationError

    from fleet.scenario import describe_validation_error as describe

    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise FleetError(f"ring scenario of {robots} robots: {describe(err)}") from None


# --- measurements -----------------------------------------------------------------------------
def percentile(values: list[float], q: float, what: str) -> float:
    if not values:
        raise FleetError(f"no samples of {what}")
    return float(np.percentile(np.asarray(values, dtype=np.float64), q))


def stat_cpu_s(stat_path: Path) -> tuple[str, float]:
    """The command name and utime + stime (s) in a /proc `stat` file: a process's
    (`/proc/<pid>/stat`, every thread) or one thread's (`/proc/<pid>/task/<tid>/stat`)."""
    stat = stat_path.read_text()
    name = stat[stat.index("(") + 1 : stat.rindex(")")]  # a name may hold spaces, ")"
    fields = stat[stat.rindex(")") + 1 :].split()
    # after the command name: state is field 3, utime 14 and stime 15 (1-based)
    return name, (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_time_s(pid: int) -> float:
    """utime + stime of a process (every thread), from /proc/<pid>/stat."""
    return stat_cpu_s(Path(f"/proc/{pid}/stat"))[1]


@dataclass(frozen=True)
class FleetFigures:
    """What one real-time fleet measured."""

    robots: int
    tick_p50_ms: float  # compute: CPU time of the loop's thread for one tick
    tick_p99_ms: float
    # the same less what the loop's thread spent standing in for the MCU (the loopback
    # firmware's physics and its side of the wire): what a robot's agent computes
    agent_tick_p50_ms: float
    agent_tick_p99_ms: float
    tick_wall_p50_ms: float  # wall time of one tick: compute + waiting for a core
    tick_wall_p99_ms: float
    jitter_p99_ms: float
    target_age_p50_ms: float
    target_age_p99_ms: float
    zenoh_oneway_p50_ms: float
    zenoh_oneway_p99_ms: float
    probe_received: int
    probe_sent: int
    estop_latency_ms: float
    agent_rss_mb: float
    agent_start_s: float  # max over agents: process spawned → its first wheel command
    agent_first_command_s: float  # max over agents of the stats' first_command_s
    ticks: int
    deadline_misses: int
    cpu_percent: float
    window_s: float

    @property
    def deadline_miss_rate(self) -> float:
        return self.deadline_misses / self.ticks if self.ticks else 0.0


class StateWatch:
    """The agents' RobotStates, parsed cheaply: the latest mode of each robot and the stamp
    of each robot's first `estop` state. A session of its own, closed when done."""

    def __init__(self, router: str, fleet_id: str) -> None:
        from fleet.bus import FleetBus
        from fleet.zenoh_config import client_config_dict

        self.bus = FleetBus(client_config_dict("local", [router]), fleet_id)
        self.cv = threading.Condition()
        self.mode: dict[str, str] = {}
        self.reason: dict[str, str] = {}
        self.front: dict[str, str | None] = {}  # the robot each one follows in its ring
        self.arrived_s: dict[str, float] = {}  # monotonic time its newest state arrived
        self.first_estop_s: dict[str, float] = {}

    def __enter__(self) -> StateWatch:
        self.bus.open()
        self.bus.subscribe_raw(self.bus.keys.robot_states, self._on_state)
        return self

    def __exit__(self, *exc: object) -> None:
        self.bus.close()

    def _on_state(self, key: str, payload: bytes, encoding: str) -> None:
        robot = self.bus.keys.robot_of(key)
        if robot is None:
            return
        try:
            state = json.loads(payload)
            mode, stamp_s = str(state["mode"]), float(state["stamp_s"])
        except (ValueError, KeyError, TypeError):
            return
        with self.cv:
            self.mode[robot] = mode
            self.reason[robot] = str(state.get("reason", ""))
            front = state.get("front_id")
            self.front[robot] = front if isinstance(front, str) else None
            self.arrived_s[robot] = time.monotonic()
            if mode == "estop" and robot not in self.first_estop_s:
                self.first_estop_s[robot] = stamp_s
            self.cv.notify_all()

    def wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> float:
        """Wait until `done()` (called under the lock, at each state); FleetError naming
        `what` if not within `timeout_s`. Returns the monotonic time it became true."""
        with self.cv:
            if not self.cv.wait_for(done, timeout=timeout_s):
                raise FleetError(
                    f"{what} within {timeout_s:g} s; modes now {self.mode}, fronts {self.front}"
                )
            return time.monotonic()


class LatencyProbe:
    """Timestamped messages from one Zenoh session to another through the router."""

    def __init__(self, router: str, fleet_id: str) -> None:
        from fleet.bus import FleetBus
        from fleet.zenoh_config import client_config_dict

        config = client_config_dict("local", [router])
        self.sender = FleetBus(config, fleet_id)
        self.receiver = FleetBus(config, fleet_id)
        self.key = f"{self.sender.keys.root}/bench/probe"
        self.cv = threading.Condition()
        self.latency_ms: list[float] = []
        self.received = 0
        self.sent = 0

    def __enter__(self) -> LatencyProbe:
        from fleet.messages import PositionFix

        self.receiver.open()
        self.sender.open()
        self.receiver.subscribe_raw(self.key, self._on_sample)
        # a declared real-time stream (batched, DROP): the agents' streams go that way
        self.sender.declare_stream(self.key, PositionFix, realtime=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.sender.close()
        self.receiver.close()

    def _on_sample(self, key: str, payload: bytes, encoding: str) -> None:
        now_s = time.time()
        try:
            sent_s = float(json.loads(payload)["stamp_s"])
        except (ValueError, KeyError, TypeError):
            return
        with self.cv:
            self.latency_ms.append((now_s - sent_s) * 1e3)
            self.received += 1
            self.cv.notify_all()

    def _put(self, seq: int) -> None:
        from fleet.messages import PositionFix

        now_s = time.time()
        self.sender.publish(
            self.key, PositionFix(seq=seq, stamp_s=now_s, x_m=0.0, y_m=0.0, std_m=1.0)
        )

    def warm_up(self) -> None:
        """Put until the receiver has one (the subscription has reached the router)."""
        deadline_s = time.monotonic() + PROBE_WARMUP_TIMEOUT_S
        while True:
            self._put(0)
            with self.cv:
                if self.cv.wait_for(lambda: self.received > 0, timeout=0.05):
                    break
            if time.monotonic() > deadline_s:
                raise FleetError(
                    f"the latency probe received nothing in {PROBE_WARMUP_TIMEOUT_S:g} s"
                )
        time.sleep(0.1)  # the stragglers of the warm-up arrive and are dropped
        with self.cv:
            self.latency_ms.clear()
            self.received = 0

    def run(self, duration_s: float, hz: float) -> None:
        """Put at `hz` for `duration_s` (wall clock), then wait briefly for the last ones."""
        period_s = 1.0 / hz
        start_s = next_s = time.monotonic()
        while next_s < start_s + duration_s:
            delay_s = next_s - time.monotonic()
            if delay_s > 0:
                time.sleep(delay_s)
            elif -delay_s > period_s:
                next_s = time.monotonic()  # late (a busy machine): no burst to catch up
            self.sent += 1
            self._put(self.sent)
            next_s += period_s
        with self.cv:
            self.cv.wait_for(lambda: self.received >= self.sent, timeout=1.0)


def _agent_config(
    robot_id: str, motor: str, pose: tuple[float, float, float], router: str,
    realtime_priority: int | None,
) -> str:  # fmt: skip
    from fleet.sim.distributed import robot_config_toml

    return robot_config_toml(robot_id, FLEET_ID, motor, pose, router, realtime_priority)


def _wait_started(
    agents: list[Child], spawned_s: dict[str, float], watch: StateWatch
) -> dict[str, float]:
    """Wait until every agent runs; return each agent's spawn → first wheel command (s),
    seen as its `waiting for the router` line, printed right after the Stop at open."""
    first_command_s: dict[str, float] = {}
    deadline_s = time.monotonic() + START_TIMEOUT_S
    names = {agent.name for agent in agents}
    while True:
        now_s = time.monotonic()
        for agent in agents:
            if agent.name in first_command_s:
                continue
            if any(line.endswith(": waiting for the router") for line in agent.lines):
                first_command_s[agent.name] = now_s - spawned_s[agent.name]
            elif not agent.alive():
                raise FleetError(
                    f"{agent.name} exited ({agent.process.returncode}); see {agent.log_path}"
                )
        with watch.cv:
            running = {r for r, mode in watch.mode.items() if mode == "running"}
            if len(first_command_s) == len(agents) and names <= running:
                return first_command_s
            for agent in agents:
                if not agent.alive():
                    raise FleetError(
                        f"{agent.name} exited ({agent.process.returncode}); see {agent.log_path}"
                    )
            if now_s > deadline_s:
                not_running = {r: watch.reason.get(r, "no state") for r in sorted(names - running)}
                raise FleetError(f"agents not running after {START_TIMEOUT_S:g} s: {not_running}")
            watch.cv.wait(0.01)


def run_fleet(
    robots: int,
    seconds: float,
    probe_hz: float,
    out_dir: Path,
    log: Callable[[str], None],
    realtime_priority: int | None = None,
    backend: str = "loopback",
) -> FleetFigures:
    """One real-time fleet of `robots` agents; every process stopped before it returns."""
    from fleet.messages import Command
    from fleet.mission import mission_from_scenario
    from fleet.sim.distributed import motor_url

    scenario = ring_scenario(robots)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "firmware").mkdir(exist_ok=True)
    t0_s = time.time()
    mission = mission_from_scenario(scenario, t0_s)
    mission_path = out_dir / "mission.json"
    mission_path.write_text(mission.model_dump_json(indent=2))
    stats_paths: dict[str, Path] = {}
    with ChildGroup(out_dir / "logs") as children:
        router = children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TCP)
        ).wait_for_router(START_TIMEOUT_S)
        zenoh_args = ["--connect", router, "--fleet-id", FLEET_ID]
        ground_args = [
            "run", str(mission_path), "--no-router", "--start", "--t0-s", repr(t0_s), *zenoh_args,
        ]  # fmt: skip
        children.start("ground", command("ground_station.cli", *ground_args)).wait_for_line(
            "ground-station: ready", START_TIMEOUT_S
        )
        log(f"{robots} agents: starting")
        agents: list[Child] = []
        spawned_s: dict[str, float] = {}
        with StateWatch(router, FLEET_ID) as watch:
            for k, robot_id in enumerate(mission.ring):
                pose = mission.initial_poses[robot_id] if mission.initial_poses else (0.0, 0.0, 0.0)
                url = motor_url(backend, k + 1, pose, out_dir / "firmware" / f"{robot_id}.jsonl")
                config_path = out_dir / f"{robot_id}.toml"
                config_text = _agent_config(robot_id, url, pose, router, realtime_priority)
                config_path.write_text(config_text)
                stats_paths[robot_id] = out_dir / f"{robot_id}.stats.json"
                argv = [
                    "--config", str(config_path), "--stats-out", str(stats_paths[robot_id]),
                    *zenoh_args,
                ]  # fmt: skip
                spawned_s[robot_id] = time.monotonic()
                agents.append(children.start(robot_id, command("robot_agent.cli", *argv)))
            spawn_to_command = _wait_started(agents, spawned_s, watch)
        if realtime_priority is not None:
            for agent in agents:  # figures of a fleet that fell back would be mislabelled
                line = agent.wait_for_line(f"robot-agent {agent.name}: loop ", START_TIMEOUT_S)
                if "normal scheduler" in line:
                    raise FleetError(f"--realtime-priority: {line}")
        log(f"{robots} agents: running; measuring for {seconds:g} s")
        with LatencyProbe(router, FLEET_ID) as probe:
            probe.warm_up()
            pids = [agent.process.pid for agent in agents]
            cpu_before_s = sum(cpu_time_s(pid) for pid in pids)
            window_start_s = time.monotonic()
            probe.run(seconds, probe_hz)
            window_s = time.monotonic() - window_start_s
            cpu_s = sum(cpu_time_s(pid) for pid in pids) - cpu_before_s
        ring = set(mission.ring)
        with StateWatch(router, FLEET_ID) as watch:
            watch.wait(
                lambda: ring <= set(watch.mode), START_TIMEOUT_S, "not every agent's state arrived"
            )
            sent_s = time.time()
            watch.bus.publish(watch.bus.keys.cmd, Command(seq=0, stamp_s=sent_s, action="estop"))
            watch.wait(
                lambda: ring <= set(watch.first_estop_s),
                ESTOP_TIMEOUT_S,
                "not every agent reported estop",
            )
            estop_ms = (max(watch.first_estop_s.values()) - sent_s) * 1e3
        log(f"{robots} agents: e-stopped; stopping")
        codes = children.stop_all()
    failed = {name: code for name, code in codes.items() if name in ring and code != 0}
    if failed:
        raise FleetError(f"agents exited with errors {failed}; see {out_dir / 'logs'}")
    stats = [json.loads(path.read_text()) for path in stats_paths.values()]
    ticks = sum(int(s["ticks"]) for s in stats)
    tick_ms = [v for s in stats for v in s["tick_cpu_ms"]]
    agent_tick_ms = [
        t - m for s in stats for t, m in zip(s["tick_cpu_ms"], s["simulated_cpu_ms"], strict=True)
    ]
    tick_wall_ms = [v for s in stats for v in s["tick_ms"]]
    jitter_ms = [v for s in stats for v in s["jitter_ms"]]
    age_ms = [v for s in stats for v in s["target_age_ms"]]
    first_command = [s["first_command_s"] for s in stats]
    if any(v is None for v in first_command):
        raise FleetError("an agent never sent a wheel command")
    return FleetFigures(
        robots=robots,
        tick_p50_ms=percentile(tick_ms, 50, "tick compute"),
        tick_p99_ms=percentile(tick_ms, 99, "tick compute"),
        agent_tick_p50_ms=percentile(agent_tick_ms, 50, "the agent's own tick compute"),
        agent_tick_p99_ms=percentile(agent_tick_ms, 99, "the agent's own tick compute"),
        tick_wall_p50_ms=percentile(tick_wall_ms, 50, "tick wall time"),
        tick_wall_p99_ms=percentile(tick_wall_ms, 99, "tick wall time"),
        jitter_p99_ms=percentile(jitter_ms, 99, "loop jitter"),
        target_age_p50_ms=percentile(age_ms, 50, "target age"),
        target_age_p99_ms=percentile(age_ms, 99, "target age"),
        zenoh_oneway_p50_ms=percentile(probe.latency_ms, 50, "Zenoh latency"),
        zenoh_oneway_p99_ms=percentile(probe.latency_ms, 99, "Zenoh latency"),
        probe_received=probe.received,
        probe_sent=probe.sent,
        estop_latency_ms=estop_ms,
        agent_rss_mb=max(float(s["rss_mb"]) for s in stats),
        agent_start_s=max(spawn_to_command.values()),
        agent_first_command_s=max(float(v) for v in first_command),
        ticks=ticks,
        deadline_misses=sum(int(s["deadline_misses"]) for s in stats),
        cpu_percent=cpu_s / window_s * 100.0,
        window_s=window_s,
    )


def lockstep_factor(robots: int, duration_s: float, out_dir: Path) -> float:
    """One `fleet sim … --distributed --speedup max --no-plot` run's realtime_factor."""
    from fleet.scenario_files import load_scenario
    from fleet.sim.distributed import DistributedOptions, run_distributed

    if robots in LOCKSTEP_BUILTIN:
        base = load_scenario(LOCKSTEP_BUILTIN[robots])
    else:
        base = ring_scenario(robots)
    data = base.model_dump()
    data["duration_s"] = duration_s
    from pydantic import ValidationError

    from fleet.scenario import describe_validation_error as describe

    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as err:
        raise FleetError(f"--lockstep-duration-s {duration_s:g}: {describe(err)}") from None
    options = DistributedOptions(speedup=None, fleet_id=FLEET_ID, plot=False)
    with contextlib.redirect_stdout(io.StringIO()):  # it names its router on stdout
        run_distributed(scenario, out_dir, options)
    factor = json.loads((out_dir / "summary.json").read_text()).get("realtime_factor")
    if not isinstance(factor, int | float) or not factor > 0:
        raise FleetError(f"the lockstep run wrote no realtime_factor; see {out_dir}")
    return float(factor)


# --- the command ------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    if not args.sizes:
        raise FleetError("--sizes needs at least one fleet size")
    if not args.seconds > 0 or not args.probe_hz > 0 or not args.lockstep_duration_s > 0:
        raise FleetError("--seconds, --probe-hz and --lockstep-duration-s must be positive")
    if args.repeats < 1:
        raise FleetError("--repeats must be at least 1")

    def log(text: str) -> None:
        print(f"fleet bench agent: {text}", file=sys.stderr, flush=True)

    with contextlib.ExitStack() as stack, termination_unwinds():
        if args.keep is not None:
            root = args.keep
            output_folder(root, "--keep folder")
        else:
            root = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-agent-")))
        priority, backend = args.realtime_priority, args.backend
        fleets = [
            run_fleet(
                n, args.seconds, args.probe_hz, root / f"realtime-{n}", log, priority, backend
            )
            for n in args.sizes
        ]
        lockstep: dict[int, list[float]] = {}
        for n in args.lockstep_sizes:
            for k in range(args.repeats):
                log(f"lockstep {n} robots, run {k + 1} of {args.repeats}")
                factor = lockstep_factor(
                    n, args.lockstep_duration_s, root / f"lockstep-{n}-{k + 1}"
                )
                lockstep.setdefault(n, []).append(factor)
    reference = min(fleets, key=lambda f: (abs(f.robots - args.reference_robots), f.robots))
    report: dict[str, Any] = {
        "tick_p50_ms": reference.tick_p50_ms,
        "tick_p99_ms": reference.tick_p99_ms,
        "agent_tick_p50_ms": reference.agent_tick_p50_ms,
        "agent_tick_p99_ms": reference.agent_tick_p99_ms,
        "jitter_p99_ms": reference.jitter_p99_ms,
        "target_age_p50_ms": reference.target_age_p50_ms,
        "target_age_p99_ms": reference.target_age_p99_ms,
        "zenoh_oneway_p99_ms": reference.zenoh_oneway_p99_ms,
        "estop_latency_ms": reference.estop_latency_ms,
        "agent_rss_mb": reference.agent_rss_mb,
        "agent_start_s": reference.agent_start_s,
        "fleets": [
            {
                "robots": f.robots,
                "deadline_miss_rate": f.deadline_miss_rate,
                "cpu_percent": f.cpu_percent,
            }
            for f in fleets
        ],
        "lockstep_realtime_factor": [
            {"robots": n, "factor": max(factors)} for n, factors in lockstep.items()
        ],
        # the figures depend on the interpreter's build as much as on the code
        "python": sys.version,
        "backend": args.backend,
    }
    if args.keep is not None:
        details = {
            "fleets": [{**asdict(f), "deadline_miss_rate": f.deadline_miss_rate} for f in fleets],
            "lockstep_runs": [{"robots": n, "factors": v} for n, v in lockstep.items()],
        }
        (args.keep / "figures.json").write_text(json.dumps(details, indent=2) + "\n")
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    _print_tables(report, fleets, reference, lockstep, args)
    return 0


def _print_tables(
    report: dict[str, Any], fleets: list[FleetFigures], reference: FleetFigures,
    lockstep: dict[int, list[float]], args: argparse.Namespace,
) -> None:  # fmt: skip
    from rich.console import Console
    from rich.table import Table

    console = Console()
    title = f"fleet bench agent: real-time fleets, {args.seconds:g} s each ({args.backend} motors)"
    table = Table(title=title)
    table.add_column("robots")
    for f in fleets:
        table.add_column(str(f.robots), justify="right")
    rows: list[tuple[str, Callable[[FleetFigures], str]]] = [
        ("tick compute p50 / p99 ms", lambda f: f"{f.tick_p50_ms:.2f} / {f.tick_p99_ms:.2f}"),
        ("… less the simulated MCU p50 / p99 ms",
         lambda f: f"{f.agent_tick_p50_ms:.2f} / {f.agent_tick_p99_ms:.2f}"),
        ("tick wall time p50 / p99 ms",
         lambda f: f"{f.tick_wall_p50_ms:.2f} / {f.tick_wall_p99_ms:.2f}"),
        ("loop jitter p99 ms", lambda f: f"{f.jitter_p99_ms:.2f}"),
        ("target age p50 / p99 ms",
         lambda f: f"{f.target_age_p50_ms:.1f} / {f.target_age_p99_ms:.1f}"),
        ("Zenoh one-way p50 / p99 ms",
         lambda f: f"{f.zenoh_oneway_p50_ms:.2f} / {f.zenoh_oneway_p99_ms:.2f}"),
        ("probe messages in / out", lambda f: f"{f.probe_received} / {f.probe_sent}"),
        ("e-stop → last zero ms", lambda f: f"{f.estop_latency_ms:.1f}"),
        ("agent memory, max MB", lambda f: f"{f.agent_rss_mb:.1f}"),
        ("spawn → 1st command, max s", lambda f: f"{f.agent_start_s:.2f}"),
        ("stats first_command_s, max", lambda f: f"{f.agent_first_command_s:.4f}"),
        ("deadline misses / ticks", lambda f: f"{f.deadline_misses} / {f.ticks}"),
        ("deadline-miss rate", lambda f: f"{f.deadline_miss_rate:.3%}"),
        ("agents' CPU % (100 = 1 core)", lambda f: f"{f.cpu_percent:.0f}"),
    ]  # fmt: skip
    for name, cell in rows:
        table.add_row(name, *(cell(f) for f in fleets))
    console.print(table)
    if lockstep:
        steps = Table(
            title=f"lockstep fleet, {args.lockstep_duration_s:g} s simulated, speedup max"
        )
        for column in ("robots", "scenario", "realtime factor, best", "every run"):
            steps.add_column(column, justify="right")
        for n, factors in lockstep.items():
            steps.add_row(
                str(n), LOCKSTEP_BUILTIN.get(n, f"ring-{n}"), f"{max(factors):.2f}×",
                ", ".join(f"{v:.2f}×" for v in factors),
            )  # fmt: skip
        console.print(steps)
    period_ms = 1e3 / defaults.LOOP_HZ
    target_period_ms = 1e3 / defaults.TARGET_HZ
    aims = Table(title=f"aims (top-level figures: the {reference.robots}-agent fleet)")
    for column in ("figure", "measured", "aim", "met"):
        aims.add_column(column)
    estop_aim_ms = AIM_ESTOP_MS + period_ms
    tick_aim_ms = AIM_TICK_SHARE * period_ms
    age_aim_ms = target_period_ms + report["zenoh_oneway_p99_ms"] + AIM_TARGET_SLACK_MS
    aim_rows: list[tuple[str, str, str, bool | None]] = [
        ("tick compute p99", f"{report['tick_p99_ms']:.2f} ms", f"≤ {tick_aim_ms:g} ms",
         report["tick_p99_ms"] <= tick_aim_ms),
        ("target age p99", f"{report['target_age_p99_ms']:.1f} ms", f"≤ {age_aim_ms:.1f} ms",
         report["target_age_p99_ms"] <= age_aim_ms),
        ("e-stop → last zero", f"{report['estop_latency_ms']:.1f} ms",
         f"≤ {estop_aim_ms:g} ms", report["estop_latency_ms"] <= estop_aim_ms),
        ("agent memory", f"{report['agent_rss_mb']:.1f} MB", f"< {AIM_RSS_MB:g} MB",
         report["agent_rss_mb"] < AIM_RSS_MB),
    ]  # fmt: skip
    at_aim = [f for f in fleets if f.robots == AIM_MISS_ROBOTS]
    aim_rows.append((
        f"deadline misses, {AIM_MISS_ROBOTS} agents",
        f"{at_aim[0].deadline_miss_rate:.3%}" if at_aim else "not run",
        f"< {AIM_MISS_RATE:.1%}", at_aim[0].deadline_miss_rate < AIM_MISS_RATE if at_aim else None,
    ))  # fmt: skip
    factor = lockstep.get(AIM_LOCKSTEP_ROBOTS)
    aim_rows.append((
        f"lockstep, {AIM_LOCKSTEP_ROBOTS} robots",
        f"{max(factor):.2f}×" if factor else "not run", f"≥ {AIM_LOCKSTEP_FACTOR:g}×",
        max(factor) >= AIM_LOCKSTEP_FACTOR if factor else None,
    ))  # fmt: skip
    for name, measured, aim, met in aim_rows:
        aims.add_row(name, measured, aim, "—" if met is None else ("yes" if met else "NO"))
    console.print(aims)
