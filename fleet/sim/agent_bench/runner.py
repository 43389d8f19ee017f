"""One real-time fleet of `fleet bench agent`, start to stop, and one lockstep run: the
processes started, the measurements taken, the figures gathered."""

from __future__ import annotations

import contextlib
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fleet.errors import FleetError
from fleet.estop_delivery import deliver_estop
from fleet.scenario import Scenario
from fleet.sim.agent_bench.operator_estop import OperatorEstops, operator_estops
from fleet.sim.agent_bench.probes import LatencyProbe, StateWatch, cpu_time_s, percentile
from fleet.sim.agent_bench.scenario import LOCKSTEP_BUILTIN, ring_scenario
from fleet.sim.emulated_links import loopback_endpoint
from fleet.sim.processes import ANY_PORT_TCP, Child, ChildGroup, command

FLEET_ID = "bench"
START_TIMEOUT_S = 180.0  # twenty Python processes starting at once on two busy cores
ESTOP_TIMEOUT_S = 60.0  # an overloaded fleet (20 agents on two cores) queues for seconds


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
    operator: OperatorEstops | None = None  # the operator's e-stops, where they were run

    @property
    def deadline_miss_rate(self) -> float:
        return self.deadline_misses / self.ticks if self.ticks else 0.0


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
    operator_rounds: int = 0,
    drop_caches: bool = False,
    link_profile: str | None = None,
) -> FleetFigures:
    """One real-time fleet of `robots` agents; every process stopped before it returns.
    With `link_profile`, each agent is a host of its own on an emulated WLAN link."""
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
    links = None
    if link_profile is not None:
        from fleet.sim import link_hosts
        from fleet.sim.emulated_links import EmulatedLinks, LinkSettings

        why_not = link_hosts.missing()
        if why_not is not None:
            raise FleetError(f"--link-profile: {why_not}")
        # its router listens on the links but thins nothing on them
        settings = LinkSettings(stream_hz=None)
        links = EmulatedLinks(scenario, mission.ring, link_profile, out_dir, 0, settings=settings)
    with contextlib.ExitStack() as link_stack, ChildGroup(out_dir / "logs") as children:
        listen = ["--listen", ANY_PORT_TCP]
        if links is not None:
            link_stack.callback(links.close)  # after the children: their exit stops them first
            links.start()
            listen += [a for endpoint in links.listen() for a in ("--listen", endpoint)]
        endpoints = children.start(
            "router", command("ground_station.cli", "router", *listen)
        ).wait_for_endpoints(START_TIMEOUT_S)
        router = loopback_endpoint(endpoints)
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
                robot_router = (
                    router if links is None else links.endpoints(robot_id, {"a": endpoints})[0]
                )
                config_text = _agent_config(robot_id, url, pose, robot_router, realtime_priority)
                config_path.write_text(config_text)
                stats_paths[robot_id] = out_dir / f"{robot_id}.stats.json"
                argv = [
                    "--config", str(config_path), "--stats-out", str(stats_paths[robot_id]),
                    "--connect", robot_router, "--fleet-id", FLEET_ID,
                ]  # fmt: skip
                agent_argv = command("robot_agent.cli", *argv)
                if links is not None:
                    agent_argv = links.wrap(robot_id, agent_argv)
                spawned_s[robot_id] = time.monotonic()
                agents.append(children.start(robot_id, agent_argv))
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
            # repeated until every robot shows it, as the operator's commands do: a lossy
            # link may lose one
            deliver_estop(watch.bus, timeout_s=ESTOP_TIMEOUT_S)
            watch.wait(
                lambda: ring <= set(watch.first_estop_s),
                ESTOP_TIMEOUT_S,
                "not every agent reported estop",
            )
            estop_ms = (max(watch.first_estop_s.values()) - sent_s) * 1e3
        operator = None
        if operator_rounds:
            log(f"{robots} agents: the operator's e-stops, {operator_rounds} rounds")
            operator = operator_estops(router, FLEET_ID, mission.ring, operator_rounds, drop_caches)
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
        operator=operator,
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
