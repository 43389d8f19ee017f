"""`fleet sim SCENARIO --distributed`: the real processes of a fleet, on one machine.

Each component runs in its own process, started through its command, so each can fail
alone: the router, the recorder, the ground station, one `robot-agent` per robot (ids
r1 … rN in ring order, each with its own simulated motor controller and the scenario's
initial pose), and, in simulated time, the lockstep clock. This module imports none of
them. When the run is over every process is stopped, and the recording is analysed into
`summary.json` and the plots.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from fleet import defaults
from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.messages import Mission
from fleet.mission import mission_from_scenario
from fleet.output import output_folder
from fleet.scenario import Scenario, ring_ids
from fleet.sim import spread_hosts
from fleet.sim.dropouts import DropoutDriver
from fleet.sim.emulated_links import (
    EmulatedLinks,
    LinkSettings,
    emulated_links,
    loopback_endpoint,
)
from fleet.sim.emulated_links import wanted as emulated_links_wanted
from fleet.sim.processes import (
    ANY_PORT_TCP,
    ANY_PORT_TLS,
    RECORDER_FINISH_TIMEOUT_S,
    STOP_TIMEOUT_S,
    Child,
    ChildGroup,
    command,
)
from fleet.sim.spread_hosts import SpreadHosts
from fleet.zenoh_config import profile_config

START_TIMEOUT_S = 60.0  # a loaded CI machine starts a Python process in seconds, not minutes
# and every agent started at once shares the cores: fifty agents on two cores take minutes
START_S_PER_AGENT = 3.0
FREEZE_TIMEOUT_S = 5.0  # from a dropout's SIGSTOP to every thread of the agent stopped


@dataclass(frozen=True)
class DistributedOptions:
    backend: str = "loopback"  # one of defaults.SIM_BACKENDS
    # robots on another backend than `backend`: (robot id, backend) pairs
    robot_backends: tuple[tuple[str, str], ...] = ()
    # robots whose wall clock runs ahead of the others': (robot id, seconds) pairs
    clock_offsets: tuple[tuple[str, float], ...] = ()
    # 1.0: wall-clock real time, no clock; K: lockstep at most K× real time; None: as fast
    # as the agents go (lockstep)
    speedup: float | None = 1.0
    router: str | None = None  # an existing router to use; default: start one on a free port
    fleet_id: str = defaults.FLEET_ID
    seed: int = 0
    absolute_pose_hz: float | None = None
    pose_fix_std_m: float = defaults.POSE_FIX_STD_M
    pose_fix_std_rad: float = defaults.POSE_FIX_STD_RAD
    pose_fix_latency_s: float = defaults.POSE_FIX_LATENCY_S
    plot: bool = True
    firmware_options: tuple[tuple[str, str], ...] = ()  # for every robot's simulated firmware
    profile: Literal["local", "secure"] = "local"  # secure: mutual TLS and access control
    certs: Path | None = None  # secure: the fleet's certificates (default: made in OUT/certs)
    view: str | None = None  # HOST:PORT: the recorder serves the Foxglove view there
    view_backlog_messages: int = defaults.VIEW_BACKLOG_MESSAGES  # per viewer, in its server
    # every robot's emulated WLAN link (a profile's name or .toml file); a scenario's own
    # `link_profile` and `[[link_events]]` ask for emulated links too (real time only)
    link_profile: str | None = None
    # what the robots' sessions run over on their emulated links (emulated_links.TRANSPORTS)
    link_transport: str = "tcp"
    # the emulated links' TCP at both ends, and the routers' thinning on them
    link_settings: LinkSettings = field(default_factory=LinkSettings)
    # after the run, this many operator e-stops (each repeated until every robot shows
    # it, then cleared): how long until the last robot showed `estop`, in the summary
    estop_rounds: int = 0
    # the ground station's roster (fleet.roster); False: every agent hears every robot
    roster: bool = True
    # each agent writes its figures (`robot-agent --stats-out`) to OUT/<robot>.stats.json
    agent_stats: bool = False
    # each agent profiles its loop (`robot-agent --profile-out`) to OUT/<robot>.prof
    agent_profile: bool = False
    # the agents spread over this many network namespaces (hosts; 0: this machine's
    # loopback), and a second router meshed with the first (fleet.sim.spread_hosts)
    hosts: int = 0
    routers: int = 1
    # up to this many agents in one process (`robot-agent host`), each with its own
    # session and loop; a robot with a dropout or a clock offset, or on an emulated link,
    # runs alone. 1: one process per robot, as on real robots
    agents_per_process: int = 1
    # these robots' agents run under another Python (another checkout's environment, so
    # its build of the agent): a benchmark's baseline, in the same fleet at the same time
    baseline_python: str | None = None
    baseline_robots: frozenset[str] = frozenset()

    @property
    def spread(self) -> bool:
        return self.hosts > 0 or self.routers > 1

    @property
    def lockstep(self) -> bool:
        return self.speedup != 1.0


def robot_config_toml(
    robot_id: str, fleet_id: str, motor_url: str, pose: tuple[float, float, float],
    router: str, realtime_priority: int | None = None, zenoh_profile: str = "local",
) -> str:  # fmt: skip
    """An agent's config file; `zenoh_profile` wlan for a robot on an emulated WLAN link."""
    x, y, theta = pose
    loop = ""
    if realtime_priority is not None:
        loop = f"[loop]\nrealtime_priority = {realtime_priority}\n\n"
    return (
        f'robot_id = "{robot_id}"\n'
        f'fleet_id = "{fleet_id}"\n'
        f'motor_controller = "{motor_url}"\n'
        f"initial_pose = [{x!r}, {y!r}, {theta!r}]\n\n"
        f"{loop}"
        "[zenoh]\n"
        f'profile = "{zenoh_profile}"\n'
        f'connect = ["{router}"]\n'
    )


# The reference C firmware's backends, each in a process of its own behind a pty.
_C_FIRMWARE_SCHEMES = {"avr": "sim-avr", "hosted": "sim-hosted"}


def motor_url(
    backend: str, seed: int, pose: tuple[float, float, float], record: Path,
    options: tuple[tuple[str, str], ...] = (),
) -> str:  # fmt: skip
    x, y, theta = pose
    extra = "".join(f"&{name}={value}" for name, value in options)
    scheme = _C_FIRMWARE_SCHEMES.get(backend, backend)
    return f"{scheme}://seed={seed}&initial_pose={x!r},{y!r},{theta!r}&record={record}{extra}"


def _backends_of(scenario: Scenario, options: DistributedOptions) -> dict[str, str]:
    """Each robot's backend, checked: known, and real time where it must be (a C firmware
    not built is said by the agent that cannot start it, with the make command)."""
    ring = ring_ids(len(scenario.robots))
    chosen = {robot_id: options.backend for robot_id in ring}
    for robot_id, backend in options.robot_backends:
        if robot_id not in chosen:
            raise FleetError(
                f"--robot-backend {robot_id}: the scenario's robots are {', '.join(ring)}"
            )
        chosen[robot_id] = backend
    for backend in dict.fromkeys(chosen.values()):
        if backend not in defaults.SIM_BACKENDS:
            raise FleetError(f"unknown backend {backend!r}: {', '.join(defaults.SIM_BACKENDS)}")
        if backend != "loopback" and options.lockstep:
            raise FleetError(
                f"{backend} runs in real time only (its firmware follows the wall clock): "
                "give --speedup 1"
            )
    if options.backend in _C_FIRMWARE_SCHEMES and options.firmware_options:
        raise FleetError(
            f"the simulated firmware's options are the Python model's: the {options.backend} "
            "firmware takes none"
        )
    return chosen


def _clock_offsets_of(scenario: Scenario, options: DistributedOptions) -> dict[str, float]:
    ring = ring_ids(len(scenario.robots))
    offsets = dict(options.clock_offsets)
    unknown = sorted(set(offsets) - set(ring))
    if unknown:
        raise FleetError(
            f"--clock-offset {unknown[0]}: the scenario's robots are {', '.join(ring)}"
        )
    if offsets and options.lockstep:
        raise FleetError("--clock-offset shifts wall clocks: real time only (give --speedup 1)")
    return offsets


def run_distributed(
    scenario: Scenario, out_dir: Path, options: DistributedOptions
) -> dict[str, Any]:
    """Run the scenario as a fleet of processes; return the summary (also written)."""
    backends = _backends_of(scenario, options)
    spread_hosts.checked(options.hosts, options.routers, len(scenario.robots))
    emulating = emulated_links_wanted(scenario, options.link_profile)
    if options.spread and (emulating or options.profile == "secure" or options.router):
        raise FleetError(
            "--hosts and --routers need the run's own plain router and no emulated links "
            "(a scenario's cells place robots on links of their own): not --router, "
            "--link-profile or the secure profile"
        )
    if options.agents_per_process < 1:
        raise FleetError(
            f"--agents-per-process must be 1 or more, not {options.agents_per_process}"
        )
    if options.baseline_robots and (options.baseline_python is None
                                    or options.agents_per_process > 1):  # fmt: skip
        raise FleetError("baseline robots need a baseline Python, one process per robot")
    if options.estop_rounds < 0:
        raise FleetError(f"--estop-rounds must be 0 or more, not {options.estop_rounds}")
    if options.estop_rounds and options.lockstep:
        raise FleetError("--estop-rounds measures wall time: real time only (give --speedup 1)")
    estops = None
    clock_offsets = _clock_offsets_of(scenario, options)
    output_folder(out_dir / "firmware")
    secure = options.profile == "secure"
    if options.profile not in ("local", "secure"):
        raise FleetError(f"unknown profile {options.profile!r}: local or secure")
    lockstep = options.lockstep
    t0_s = 0.0 if lockstep else time.time()
    mission = mission_from_scenario(scenario, t0_s)
    mission_path = out_dir / "mission.json"
    mission_path.write_text(mission.model_dump_json(indent=2))
    ring = mission.ring
    router_args = ["router", "--listen", ANY_PORT_TLS if secure else ANY_PORT_TCP]
    certs = options.certs
    secure_args: list[str] = []
    if secure:
        if certs is None:
            certs = out_dir / "certs"
            _make_certs(certs, options.fleet_id, ring)
        secure_args = ["--profile", "secure", "--certs", str(certs)]
        router_args += ["--certs", str(certs), "--fleet-id", options.fleet_id,
                        "--robots", ",".join(ring)]  # fmt: skip
    wall_start_s = time.monotonic()
    links, links_missing = emulated_links(
        scenario, ring, options.link_profile, out_dir, options.seed, lockstep,
        transport=options.link_transport, settings=options.link_settings,
    )  # fmt: skip
    if links is not None and (secure or options.router is not None):
        raise FleetError("emulated links need the run's own plain router (not --router, "
                         "not the secure profile)")  # fmt: skip
    spread: SpreadHosts | None = None
    with contextlib.ExitStack() as link_stack, ChildGroup(out_dir / "logs") as children:
        router = options.router
        endpoints = [router] if router is not None else []
        quic_certs: Path | None = None
        if links is not None:
            # closed after the children: the ChildGroup's exit stops them first
            link_stack.callback(links.close)
            links.start()
            router_args += links.router_args("a", options.fleet_id)
            if links.transport == "quic":  # the routers' certificate for the links
                quic_certs = out_dir / "certs"
                _make_certs(quic_certs, options.fleet_id, ring, tuple(links.ground_addresses()))
                router_args += ["--quic-certs", str(quic_certs)]
        if options.spread:
            spread = SpreadHosts(ring, options.hosts, options.routers)
            link_stack.callback(spread.close)  # after the children, as the links
            router_args += [a for endpoint in spread.listen("a") for a in ("--listen", endpoint)]
        if router is None:  # on a port of its own choosing: nothing can take it first
            endpoints = children.start(
                "router", command("ground_station.cli", *router_args)
            ).wait_for_endpoints(START_TIMEOUT_S)
            router = loopback_endpoint(endpoints)
        print(f"router: {router}", flush=True)
        by_cell = {"a": endpoints}
        if links is not None and "b" in links.cells:
            # cell b's router, meshed with cell a's (the ground station's): Zenoh routes
            # between their clients as one
            cell_b = ["router", "--connect", router, *links.router_args("b", options.fleet_id)]
            if quic_certs is not None:
                cell_b += ["--quic-certs", str(quic_certs)]
            by_cell["b"] = children.start(
                "router-b", command("ground_station.cli", *cell_b)
            ).wait_for_endpoints(START_TIMEOUT_S)
            print(f"router of cell b: {' '.join(by_cell['b'])}", flush=True)
        if spread is not None and spread.routers == 2:
            cell_b = ["router", "--connect", router,
                      *(a for e in spread.listen("b") for a in ("--listen", e))]  # fmt: skip
            by_cell["b"] = children.start(
                "router-b", command("ground_station.cli", *cell_b)
            ).wait_for_endpoints(START_TIMEOUT_S)
            print(f"router of cell b: {' '.join(by_cell['b'])}", flush=True)
        spread_summary = None if spread is None else spread.summary()
        # every process's fleet and security flags; the router to dial with them
        fleet_args = ["--fleet-id", options.fleet_id, *secure_args]
        zenoh_args = ["--connect", router, *fleet_args]
        own_session = profile_config(options.profile, [router], certs, "ground")
        # Recorder, ground station and agents start together (each waits for the router,
        # and asks for the mission as well as listening for it); the clock waits for them.
        record_args = ["record", str(out_dir / "run.mcap"), *zenoh_args]
        if lockstep:
            record_args.append("--sim-time")
        if options.view is not None:  # served by the recorder: the recording has its frames
            record_args += ["--view", "--view-listen", options.view, "--view-backlog",
                            str(options.view_backlog_messages)]  # fmt: skip
        recorder = children.start("recorder", command("ground_station.cli", *record_args))
        ground_args = ["run", str(mission_path), "--no-router", *zenoh_args]
        ground_args += ["--t0-s", repr(t0_s)]
        if lockstep:
            ground_args += ["--sim-time", "--start"]
        if not options.roster:
            ground_args.append("--no-roster")
        ground = children.start("ground", command("ground_station.cli", *ground_args))
        # a robot signalled alone (a dropout) or on a clock of its own runs alone
        groups = agent_groups(
            ring, options.agents_per_process,
            {event.robot_id for event in scenario.events} | set(clock_offsets),
            emulated=links is not None,
            place_of=spread.placement if spread is not None else lambda robot_id: ("a", None),
        )  # fmt: skip
        hosted = {robot_id for group in groups for robot_id in group}
        agents: list[tuple[str, Child]] = []  # (robot id, the process that runs it)
        for k, robot_id in enumerate(ring):
            pose = mission.initial_poses[robot_id] if mission.initial_poses else (0.0, 0.0, 0.0)
            record = out_dir / "firmware" / f"{robot_id}.jsonl"
            backend = backends[robot_id]
            url = motor_url(
                backend, options.seed * 1000 + k + 1, pose, record,
                () if backend in _C_FIRMWARE_SCHEMES else options.firmware_options,
            )  # fmt: skip
            config_path = _robot_config_path(out_dir, robot_id)
            # over its emulated link, the router's endpoints on that link
            robot_routers = [router] if links is None else links.endpoints(robot_id, by_cell)
            if spread is not None:
                robot_routers = [spread.endpoint(robot_id, by_cell)]
            config_path.write_text(robot_config_toml(
                robot_id, options.fleet_id, url, pose, robot_routers[0],
                zenoh_profile="local" if links is None else "wlan",
            ))  # fmt: skip
            argv = [*(a for e in robot_routers for a in ("--connect", e)),
                    "--config", str(config_path), *fleet_args]  # fmt: skip
            own = None if links is None else links.client_config(
                robot_routers, None if quic_certs is None else quic_certs / "ca.pem"
            )  # fmt: skip
            if own is not None:
                own_path = out_dir / f"{robot_id}-zenoh.json5"
                own_path.write_text(json.dumps(own, indent=2) + "\n")
                argv += ["--zenoh-config", str(own_path)]
            if robot_id in hosted:  # started below, with the others of its host
                continue
            if lockstep:
                argv.append("--sim-time")
            if options.agent_stats:
                argv += ["--stats-out", str(out_dir / f"{robot_id}.stats.json")]
            if options.agent_profile:
                argv += ["--profile-out", str(out_dir / f"{robot_id}.prof")]
            if robot_id in clock_offsets:
                argv += ["--sim-clock-offset-s", repr(clock_offsets[robot_id])]
            agent_argv = agent_command(robot_id, argv, options)
            if links is not None:
                agent_argv = links.wrap(robot_id, agent_argv)
            if spread is not None:
                agent_argv = spread.wrap(robot_id, agent_argv)
            agents.append((robot_id, children.start(robot_id, agent_argv)))
        agents += _start_hosts(children, groups, options, out_dir, fleet_args, lockstep, spread)
        # the recorder must hear tick 0: the clock starts once it listens (and then waits
        # for the agents' and the ground station's tokens by itself)
        recorder.wait_for_line("recording: ", START_TIMEOUT_S)
        clock = None
        by_id: dict[str, Child] = {}  # the agents, once started
        dropouts = DropoutDriver(
            scenario.events,
            lambda robot_id, signum: _signal_agent(by_id[robot_id], signum, lockstep),
        )
        if lockstep:
            clock_args = [
                "sim-clock", *zenoh_args, "--period-s", repr(1.0 / mission.loop_hz),
                "--until-s", repr(scenario.duration_s), "--expect", ",".join([*ring, "ground"]),
                "--speedup", "max" if options.speedup is None else repr(options.speedup),
            ]  # fmt: skip
            for at_s in dropouts.times_s():
                clock_args += ["--hold-at-s", repr(at_s)]
            if options.absolute_pose_hz:
                clock_args += _pose_fix_args(options)
            clock = children.start(
                "clock", command("fleet.cli", *clock_args), stdin_pipe=bool(scenario.events)
            )
        ground.wait_for_line("ground-station: ready", START_TIMEOUT_S)
        if options.view is not None:
            print(recorder.wait_for_line("view: ws", START_TIMEOUT_S).strip(), flush=True)
            print(recorder.wait_for_line("view app: ", START_TIMEOUT_S).strip(), flush=True)
            print(recorder.wait_for_line("view: operator ", START_TIMEOUT_S).strip(), flush=True)
        connect_by_s = time.monotonic() + START_TIMEOUT_S + START_S_PER_AGENT * len(agents)
        for robot_id, agent in agents:
            agent.wait_for_line(
                f"robot-agent {robot_id}: connected", max(1.0, connect_by_s - time.monotonic())
            )
        by_id.update(agents)
        if clock is not None:
            clock.wait_for_line("sim-clock: ready", START_TIMEOUT_S)
            sim_start_s = time.monotonic()
            _release_holds(clock, dropouts)
            code = clock.process.wait()
            wall_s = time.monotonic() - sim_start_s
            if code != 0:
                raise FleetError(f"the lockstep clock failed ({code}); see {clock.log_path}")
        else:
            wall_s, estops = _run_realtime(
                children, mission, scenario.duration_s, zenoh_args, own_session, options,
                dropouts, links,
            )  # fmt: skip
        # the routers' CPU over the whole run (they start first and are stopped last)
        from fleet.cpu_time import cpu_time_s

        router_cpu_s = {
            child.name: cpu_time_s(child.process.pid) for child in children.children
            if child.name.startswith("router") and child.alive()
        }  # fmt: skip
        codes = children.stop_all(
            last_timeout_s=RECORDER_FINISH_TIMEOUT_S if options.lockstep else STOP_TIMEOUT_S
        )
        link_summary = None if links is None else links.stop()
    # a process killed by a signal (a fault injected on purpose) is reported, not an error
    failed = {name: code for name, code in codes.items() if code is not None and code > 0}
    from fleet.sim.fleet_run import load_fleet_run, plot_fleet_run, summarise

    run = load_fleet_run(out_dir / "run.mcap", until_s=scenario.duration_s)
    summary = summarise(run, wall_s)
    summary["router"] = router
    summary["fleet_id"] = options.fleet_id
    summary["backend"] = options.backend
    summary["robot_backends"] = backends
    summary["lockstep"] = lockstep
    summary["links"] = (
        {"emulated": False, "why_not": links_missing} if link_summary is None
        else {"emulated": True, **link_summary}
    )  # fmt: skip
    summary["spread"] = spread_summary
    summary["estops"] = estops
    summary["process_exit_codes"] = codes
    summary["total_wall_time_s"] = time.monotonic() - wall_start_s
    summary["router_cpu_s"] = router_cpu_s
    if options.baseline_robots:  # (fleet bench scale --baseline-python)
        summary["baseline_robots"] = sorted(options.baseline_robots)
    summary["inprocess_settle_time_s"] = _inprocess_settle_time(scenario)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if options.plot:
        plot_fleet_run(run, out_dir)
    if failed:
        raise FleetError(f"processes exited with errors {failed}; see {out_dir / 'logs'}")
    return summary


def _robot_config_path(out_dir: Path, robot_id: str) -> Path:
    """Where a run writes a robot's configuration file."""
    return out_dir / f"{robot_id}.toml"


def agent_command(robot_id: str, argv: list[str], options: DistributedOptions) -> list[str]:
    """The command of one robot's agent process: this Python's `robot-agent`, or the
    baseline Python's for a baseline robot. Beside a baseline every agent runs with
    `-P` (the modules of its Python's environment, never a checkout's from the working
    directory), so the two halves differ in their builds alone."""
    agent_argv = command("robot_agent.cli", *argv)
    if options.baseline_python is None:
        return agent_argv
    python = options.baseline_python if robot_id in options.baseline_robots else agent_argv[0]
    return [python, "-P", *agent_argv[1:]]


def agent_groups(
    ring: Sequence[str], agents_per_process: int, alone: Collection[str], emulated: bool,
    place_of: Callable[[str], tuple[str, str | None]],
) -> list[list[str]]:  # fmt: skip
    """The robots that share agent hosts (`robot-agent host`), a list a process: those of
    one place (`place_of`: cell and host) in ring order, `agents_per_process` at most to a
    process. A robot in `alone` (the runner signals its process: a dropout; or on a clock
    of its own), and every robot on an emulated link (each link a namespace of its own),
    is in none: it runs in a process of its own."""
    if agents_per_process <= 1 or emulated:
        return []
    by_place: dict[tuple[str, str | None], list[str]] = {}
    for robot_id in ring:
        if robot_id not in alone:
            by_place.setdefault(place_of(robot_id), []).append(robot_id)
    return [
        robots[first : first + agents_per_process]
        for robots in by_place.values()
        for first in range(0, len(robots), agents_per_process)
    ]


def _start_hosts(
    children: ChildGroup, groups: list[list[str]], options: DistributedOptions,
    out_dir: Path, fleet_args: list[str], lockstep: bool, spread: SpreadHosts | None,
) -> list[tuple[str, Child]]:  # fmt: skip
    """The agent hosts, one a group (`agent_groups`); each robot dials the router its own
    file names (no --connect for all). Returns (robot id, its host) in the order started."""
    started: list[tuple[str, Child]] = []
    for group in groups:
        argv = ["host", *fleet_args]
        for robot_id in group:
            argv += ["--config", str(_robot_config_path(out_dir, robot_id))]
        if lockstep:
            argv.append("--sim-time")
        if options.agent_stats:
            argv += ["--stats-dir", str(out_dir)]
        if options.agent_profile:
            argv += ["--profile-dir", str(out_dir)]
        host_argv = command("robot_agent.cli", *argv)
        if spread is not None:
            host_argv = spread.wrap(group[0], host_argv)
        name = f"agents-{group[0]}-{group[-1]}" if len(group) > 1 else group[0]
        child = children.start(name, host_argv)
        started += [(robot_id, child) for robot_id in group]
    return started


def _make_certs(
    directory: Path, fleet_id: str, ring: list[str], addresses: tuple[str, ...] = ()
) -> None:  # fmt: skip
    """A fresh CA and certificates for this run, by the command an operator would use;
    the router's names `addresses` too."""
    import subprocess

    extra = [a for address in addresses for a in ("--address", address)]
    result = subprocess.run(
        command("ground_station.cli", "certs", "init", str(directory), "--fleet-id", fleet_id,
                "--robots", ",".join(ring), "--force", *extra),
        capture_output=True, text=True, timeout=START_TIMEOUT_S, check=False,
    )  # fmt: skip
    if result.returncode != 0:
        raise FleetError(f"could not make the run's certificates: {result.stderr.strip()}")


def _pose_fix_args(options: DistributedOptions) -> list[str]:
    return [
        "--absolute-pose-hz", repr(options.absolute_pose_hz),
        "--pose-fix-std-m", repr(options.pose_fix_std_m),
        "--pose-fix-std-rad", repr(options.pose_fix_std_rad),
        "--pose-fix-latency-s", repr(options.pose_fix_latency_s),
        "--seed", str(options.seed),
    ]  # fmt: skip


def _signal_agent(agent: Child, signum: int, lockstep: bool) -> None:
    """A dropout's signal. In lockstep a freeze has landed when this returns: the clock
    goes on to the next tick right after. (In real time it is sent from a timer, which
    waits for nothing: the robot's time is the wall clock's.)"""
    agent.signal(signum)
    if lockstep and signum == signal.SIGSTOP and not agent.wait_frozen(FREEZE_TIMEOUT_S):
        raise FleetError(
            f"{agent.name}'s agent was not frozen {FREEZE_TIMEOUT_S:g} s after SIGSTOP"
        )


def _release_holds(clock: Child, dropouts: DropoutDriver) -> None:
    """Lockstep: at each of the clock's holds (one before the first tick at or after an
    event's time), the events due then, and the clock goes on."""
    hold = 0
    while dropouts.pending:
        hold += 1
        line = clock.wait_for_line(f"sim-clock: hold {hold} at t_s ", math.inf)
        dropouts.due(float(line.rsplit(" ", 1)[1]))
        assert clock.process.stdin is not None
        clock.process.stdin.write("go\n")
        clock.process.stdin.flush()


def _run_realtime(
    children: ChildGroup, mission: Mission, duration_s: float, zenoh_args: list[str],
    own_session: dict[str, Any], options: DistributedOptions, dropouts: DropoutDriver,
    links: EmulatedLinks | None = None,
) -> tuple[float, dict[str, Any] | None]:  # fmt: skip
    """Wall-clock run: hand the ground station the mission with t0 = now, start the fleet
    (as `ground-station mission push` and `start` would, from a session opened before,
    so that no process start-up falls between t0 and the start), wait duration_s; then
    the operator's e-stops if asked for. The run's wall time, and the e-stops' figures."""
    from fleet.messages import Command, encode

    if options.absolute_pose_hz:
        children.start(
            "mocap", command("fleet.cli", "sim-clock", "--mocap-only", *zenoh_args,
                             *_pose_fix_args(options)),
        ).wait_for_line("sim-clock: ready", START_TIMEOUT_S)  # fmt: skip
    with FleetBus(own_session, options.fleet_id) as bus:
        t0_s = time.time() + defaults.SIM_MISSION_LEAD_S
        timed = mission.model_copy(update={"t0_s": t0_s})
        answers, errors = bus.query(bus.keys.mission_push, Mission, payload=encode(timed))
        if not answers:
            raise FleetError(f"the ground station did not take the mission: {errors}")
        bus.publish(bus.keys.cmd, Command(seq=0, stamp_s=time.time(), action="start"))
        start_s = time.monotonic()
        dropouts.schedule(t0_s)
        if links is not None:
            links.schedule(t0_s)
        delay_s = t0_s + duration_s + 2.0 / mission.loop_hz - time.time()
        time.sleep(max(delay_s, 0.0))
        dropouts.cancel()
    wall_s = time.monotonic() - start_s
    if links is not None:
        links.snapshot()  # what the links carried during the run, before the e-stops
    estops = None
    if options.estop_rounds:
        from fleet.sim.estop_rounds import estop_rounds

        estops = estop_rounds(own_session, options.fleet_id, options.estop_rounds, mission.ring)
    return wall_s, estops


def _inprocess_settle_time(scenario: Scenario) -> float | None:
    """The in-process simulator's settle time on the same scenario."""
    import tempfile

    from fleet.sim.run import run_scenario

    with tempfile.TemporaryDirectory() as tmp:
        settle = run_scenario(scenario, Path(tmp), plot=False).summary["settle_time_s"]
    return settle if settle is None or math.isfinite(settle) else None
