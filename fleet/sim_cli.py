"""`fleet scenarios` and `fleet sim`: list the built-in scenarios, run one, print a summary."""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleet import defaults
from fleet.cli_args import (
    add_link_tcp_arguments,
    add_pose_fix_arguments,
    add_view_backlog,
    fleet_id,
    path_arg,
    positive_of,
    seed,
    speedup,
)
from fleet.errors import FleetError

if TYPE_CHECKING:
    from fleet.scenario import Scenario

# Runs cheaper than this many robot-steps finish in well under a second: no progress bar.
PROGRESS_MIN_ROBOT_STEPS = 200_000


def add_parser(commands: argparse._SubParsersAction) -> None:
    listing = commands.add_parser("scenarios", help="list the built-in scenarios")
    listing.set_defaults(func=list_scenarios)

    sim = commands.add_parser(
        "sim",
        help="simulate a scenario: summary, plots, per-step arrays",
        description="Simulate a scenario (a built-in name or a TOML file): print a summary, "
        "write summary.json, trace.npz and the paper's six panels; with --monte-carlo N, run "
        "N random starts together and write monte-carlo.json. See docs/scenarios.md.",
    )
    sim.add_argument("scenario", help="a built-in scenario name or a path to a .toml file")
    sim.add_argument(
        "--out",
        type=path_arg,
        metavar="DIR",
        help="output folder (default runs/<scenario>-<UTC time>)",
    )
    sim.add_argument("--no-plot", action="store_true", help="skip the PNG plots")
    sim.add_argument(
        "--monte-carlo", type=int, metavar="N", help="N runs from random initial poses"
    )
    sim.add_argument(
        "--seed", type=seed, default=0, help="random seed for --monte-carlo (default 0)"
    )
    sim.add_argument(
        "--spacing-law", choices=("paper", "neighbour"), help="override formation.spacing_law"
    )
    sim.add_argument(
        "--repulsion", choices=("paper", "gradient"), help="override control.repulsion"
    )
    sim.add_argument(
        "--duration-s", type=float, metavar="S", help="override the scenario's duration_s"
    )
    fleet = sim.add_argument_group(
        "distributed", "run the real processes (router, ground station, recorder, agents)"
    )
    fleet.add_argument(
        "--distributed", action="store_true", help="one process per component, over Zenoh"
    )
    fleet.add_argument(
        "--backend", choices=defaults.SIM_BACKENDS, default=defaults.SIM_BACKENDS[0],
        help="each agent's simulated motor controller: the Python model in the agent "
        "(loopback, the default) or behind a pty (sim-pty), or the reference C firmware "
        "behind a pty, the real AVR binary in simavr (avr) or the hosted build (hosted); "
        "all but loopback in real time only",
    )  # fmt: skip
    fleet.add_argument(
        "--robot-backend", action="append", default=[], metavar="ID=BACKEND",
        help="this robot on another backend than --backend (repeatable), e.g. r1=avr: a "
        "fleet of which some robots run the real firmware binary",
    )  # fmt: skip
    fleet.add_argument(
        "--link-profile", metavar="NAME|FILE",
        help="each robot's agent in a network namespace of its own, reaching the router over "
        "an emulated WLAN link: wlan-good, wlan-busy, wlan-poor, perfect, or a .toml file of "
        "a profile's fields (real time only; needs root, else said and run without)",
    )  # fmt: skip
    fleet.add_argument(
        "--link-transport", choices=defaults.LINK_TRANSPORTS, default="tcp",
        help="what the robots' sessions run over on their emulated links: tcp (the "
        "default), quic, or udp (a best-effort udp link for the per-tick streams beside a "
        "reliable tcp one)",
    )  # fmt: skip
    add_link_tcp_arguments(fleet)
    fleet.add_argument(
        "--hosts", type=int, default=0, metavar="N",
        help="the robots' agents spread over N network namespaces, each joined to this one "
        "by a veth pair, ring neighbours on different hosts (needs root, else said and run "
        "on the loopback; lockstep or real time)",
    )  # fmt: skip
    fleet.add_argument(
        "--routers", type=int, choices=(1, 2), default=1,
        help="2: a second router meshed with the first, every second host's robots (or "
        "every second robot's) on it; the ground station on the first",
    )  # fmt: skip
    fleet.add_argument(
        "--agents-per-process", type=int, default=1, metavar="N",
        help="up to N agents in one process (`robot-agent host`: each its own session and "
        "loop; cheaper for large fleets on one machine); a robot with a dropout or a "
        "clock offset, or on an emulated link, runs alone (default 1: one per robot)",
    )  # fmt: skip
    fleet.add_argument(
        "--estop-rounds", type=int, default=0, metavar="N",
        help="after the run, N operator e-stops, each repeated until every robot shows it "
        "and then cleared: the times in the summary (real time only)",
    )  # fmt: skip
    fleet.add_argument(
        "--clock-offset", action="append", default=[], metavar="ID=S",
        help="this robot's wall clock S seconds ahead of the others' (negative: behind; "
        "repeatable; real time only), as an unsynchronised robot's: its agent must find it",
    )  # fmt: skip
    fleet.add_argument(
        "--speedup", type=speedup, default="1", metavar="K|max",
        help="1 (default): wall-clock real time; K or max: lockstep simulated time, at most "
        "K× real time",
    )  # fmt: skip
    fleet.add_argument(
        "--router", metavar="ENDPOINT", help="use this running router (default: start one)"
    )
    fleet.add_argument(
        "--fleet-id", type=fleet_id, default="sim", help="the fleet's id (default sim)"
    )
    fleet.add_argument(
        "--profile", choices=("local", "secure"), default="local",
        help="secure: mutual TLS and the fleet's access control (certificates made in "
        "OUT/certs unless --certs DIR)",
    )  # fmt: skip
    fleet.add_argument("--certs", type=path_arg, metavar="DIR", help="the fleet's certificates")
    sim.add_argument(
        "--mcap", action="store_true",
        help="also write OUT/run.mcap as a fleet records it: the fleet's keys and the view's "
        "channels, for Foxglove and `ground-station plot` (in-process runs; costs more than "
        "the stepping)",
    )  # fmt: skip
    view_at = f"{defaults.VIEW_HOST}:{defaults.VIEW_PORT}"
    fleet.add_argument(
        "--view", nargs="?", const=view_at, metavar="HOST:PORT",
        help=f"serve the live Foxglove view (default {view_at}; the recorder serves it, so "
        "run.mcap holds the same frames); off unless asked for",
    )  # fmt: skip
    add_view_backlog(fleet, when="with --view: ")
    fleet.add_argument(
        "--absolute-pose-hz", type=positive_of("rate in Hz", defaults.MAX_RATE_HZ), metavar="F",
        help="add a simulated motion-capture feed (PoseFix) at F Hz",
    )  # fmt: skip
    fleet.add_argument(
        "--firmware", action="append", default=[], metavar="NAME=VALUE",
        help="a simulated firmware parameter for every robot, as in a sim URL "
        "(frame_fault_rate=0.01; docs/firmware-bridge.md); repeat for more",
    )  # fmt: skip
    add_pose_fix_arguments(fleet)
    # what each distributed-only option is when not given, as argparse converts it
    distributed_only = {
        action.option_strings[0]: (
            action.dest,
            action.type(action.default)
            if isinstance(action.default, str) and callable(action.type)
            else action.default,
        )
        for action in fleet._group_actions
        if action.dest != "distributed"
    }
    sim.set_defaults(func=run_sim, distributed_only=distributed_only)


def list_scenarios(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from fleet.scenario_files import builtin_names, load_scenario

    table = Table(title="built-in scenarios (run one with: fleet sim NAME)")
    for column in ("name", "robots", "target", "obstacles", "duration_s", "description"):
        table.add_column(column)
    for name in builtin_names():
        scenario = load_scenario(name)
        table.add_row(
            name, str(len(scenario.robots)), scenario.target.motion, str(len(scenario.obstacles)),
            f"{scenario.duration_s:g}", scenario.description,
        )  # fmt: skip
    Console().print(table)
    return 0


def run_sim(args: argparse.Namespace) -> int:
    from fleet.errors import warn
    from fleet.scenario_files import load_scenario
    from fleet.settling import scenario_warnings

    scenario = load_scenario(args.scenario)
    scenario = _with_overrides(scenario, args)
    # (a distributed run steps at the mission's loop_hz, but is compared with an in-process
    # run at dt_s, so the step warnings are for it too)
    warn("fleet sim", scenario_warnings(scenario))
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    out_dir = args.out or Path("runs") / f"{scenario.name}-{stamp}"
    if not args.distributed:
        given = [
            flag for flag, (dest, default) in args.distributed_only.items()
            if getattr(args, dest) != default
        ]  # fmt: skip
        if given:
            raise FleetError(f"{', '.join(given)}: for --distributed runs only")
    if args.distributed:
        if args.view is not None:
            from fleet.extras import require

            require("foxglove", "--view")
            from ground_station.view import parse_listen

            parse_listen(args.view, "--view")  # a bad HOST:PORT said now, not by a child process
        if args.mcap:
            raise FleetError("--mcap is for in-process runs: a distributed run records run.mcap")
        return _run_distributed(scenario, out_dir, args)
    runs = args.monte_carlo
    if args.mcap and runs is not None:
        raise FleetError("--mcap records one run, not a Monte-Carlo batch")
    if args.mcap:
        from fleet.extras import require

        require("foxglove", "--mcap (it writes the view's channels)")
    from fleet.sim.allocator import retain_freed_memory

    retain_freed_memory()  # a batch's large temporaries reuse freed pages (see the module)
    robot_steps = (runs or 1) * len(scenario.robots) * (scenario.steps + 1)
    with _ProgressBar(scenario.steps + 1, robot_steps, f"{scenario.name}") as progress:
        if runs is None:
            from fleet.sim.run import run_scenario

            result = run_scenario(scenario, out_dir, not args.no_plot, progress)
            summary = result.summary
            if args.mcap:
                from ground_station.view_sim_recording import write_run_mcap

                write_run_mcap(out_dir / "run.mcap", scenario, result.t_s, result.trace)
        else:
            from fleet.sim.run import run_monte_carlo

            report = run_monte_carlo(scenario, runs, args.seed, out_dir, not args.no_plot, progress)
    # tables only once the progress bar is gone, so the two never share a line
    if runs is None:
        _print_summary(summary, out_dir)
    else:
        _print_monte_carlo(report, out_dir)
    return 0


def _run_distributed(scenario: Scenario, out_dir: Path, args: argparse.Namespace) -> int:
    from fleet.sim.distributed import DistributedOptions, run_distributed
    from fleet.sim.emulated_links import LinkSettings

    if args.monte_carlo is not None:
        raise FleetError("--monte-carlo runs in-process only, not with --distributed")
    _link_options_need_links(scenario, args)
    options = DistributedOptions(
        backend=args.backend, robot_backends=_robot_backends(args.robot_backend),
        clock_offsets=_clock_offsets(args.clock_offset), speedup=args.speedup,
        link_profile=args.link_profile, link_transport=args.link_transport,
        link_settings=LinkSettings.from_args(args),
        estop_rounds=args.estop_rounds, hosts=args.hosts, routers=args.routers,
        agents_per_process=args.agents_per_process, router=args.router,
        fleet_id=args.fleet_id, seed=args.seed,
        absolute_pose_hz=args.absolute_pose_hz, pose_fix_std_m=args.pose_fix_std_m,
        pose_fix_std_rad=args.pose_fix_std_rad, pose_fix_latency_s=args.pose_fix_latency_s,
        plot=not args.no_plot, firmware_options=_firmware_options(args.firmware),
        profile=args.profile, certs=args.certs, view=args.view,
        view_backlog_messages=args.view_backlog,
    )  # fmt: skip
    summary = run_distributed(scenario, out_dir, options)
    _print_summary(summary, out_dir)
    return 0


def _robot_backends(texts: list[str]) -> tuple[tuple[str, str], ...]:
    """--robot-backend ID=BACKEND pairs; the ids and backends are checked by the run."""
    pairs = []
    for text in texts:
        robot_id, sep, backend = text.partition("=")
        if not sep or not robot_id or backend not in defaults.SIM_BACKENDS:
            raise FleetError(
                f"--robot-backend takes ID=BACKEND with a backend of "
                f"{', '.join(defaults.SIM_BACKENDS)}, got {text!r}"
            )
        pairs.append((robot_id, backend))
    return tuple(pairs)


def _clock_offsets(texts: list[str]) -> tuple[tuple[str, float], ...]:
    """--clock-offset ID=S pairs; the ids are checked by the run."""
    pairs = []
    for text in texts:
        robot_id, sep, seconds = text.partition("=")
        try:
            offset_s = float(seconds)
        except ValueError:
            offset_s = math.nan
        if not sep or not robot_id or not math.isfinite(offset_s):
            raise FleetError(f"--clock-offset takes ID=SECONDS, got {text!r}")
        pairs.append((robot_id, offset_s))
    return tuple(pairs)


_SET_BY_THE_RUN = ("seed", "initial_pose", "record")  # each robot's own, from the scenario


def _link_options_need_links(scenario: Scenario, args: argparse.Namespace) -> None:
    """The emulated links' options, given where there are no links (no --link-profile and
    none in the scenario): refused, not left to do nothing."""
    from fleet.sim.emulated_links import wanted

    if wanted(scenario, args.link_profile):
        return
    given = [
        flag for flag, value, default in (
            ("--link-tcp", args.link_tcp, defaults.LINK_TCP_CONGESTION_CONTROL),
            ("--link-stream-hz", args.link_stream_hz, defaults.WLAN_STREAM_HZ),
            ("--link-rto-min-ms", args.link_rto_min_ms, defaults.WLAN_TCP_RTO_MIN_MS),
            ("--link-delayed-acks", args.link_delayed_acks, False),
        ) if value != default
    ]  # fmt: skip
    if given:
        raise FleetError(f"{', '.join(given)}: for emulated links only (--link-profile NAME)")


def _firmware_options(texts: list[str]) -> tuple[tuple[str, str], ...]:
    """--firmware NAME=VALUE pairs, checked as every agent's firmware will check them."""
    from firmware_bridge.sim_firmware.config import firmware_config_from_options

    options = []
    for text in texts:
        name, sep, value = text.partition("=")
        if not sep or not name or not value or "&" in text:
            raise FleetError(f"--firmware takes NAME=VALUE, got {text!r}")
        if name in _SET_BY_THE_RUN:
            raise FleetError(f"--firmware {name}: each robot's {name} is set by the run")
        if any(name == given for given, _ in options):  # a URL takes each option once
            raise FleetError(f"--firmware {name}: given twice")
        options.append((name, value))
    try:
        firmware_config_from_options(dict(options))
    except FleetError as err:
        raise FleetError(f"--firmware: {err}") from None
    return tuple(options)


def _with_overrides(scenario: Scenario, args: argparse.Namespace) -> Scenario:
    formation, control = scenario.formation, scenario.control
    if args.spacing_law:
        formation = formation.model_copy(update={"spacing_law": args.spacing_law})
    if args.repulsion:
        control = control.model_copy(update={"repulsion": args.repulsion})
    update: dict[str, Any] = {"formation": formation, "control": control}
    if args.duration_s is not None:
        from pydantic import ValidationError

        from fleet.scenario import Scenario, describe_validation_error

        data = scenario.model_dump()
        data.update(formation=formation.model_dump(), control=control.model_dump())
        data["duration_s"] = args.duration_s
        try:
            return Scenario.model_validate(data)  # checked again: a whole number of steps
        except ValidationError as err:
            raise FleetError(
                f"--duration-s {args.duration_s:g}: not a duration for {scenario.name}\n"
                f"{describe_validation_error(err)}"
            ) from None
    return scenario.model_copy(update=update)


class _ProgressBar:
    """A rich progress bar on stderr, only for long runs and only on a terminal."""

    def __init__(self, total_steps: int, robot_steps: int, label: str) -> None:
        self.total_steps, self.label = total_steps, label
        self.enabled = sys.stderr.isatty() and robot_steps >= PROGRESS_MIN_ROBOT_STEPS
        self._bar: Any = None

    def __enter__(self) -> Any:
        if not self.enabled:
            return None
        from rich.console import Console
        from rich.progress import Progress

        self._bar = Progress(console=Console(stderr=True), transient=True)
        self._bar.start()
        task = self._bar.add_task(self.label, total=self.total_steps)
        return lambda step: self._bar.update(task, completed=step)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.4g}{unit}"
    return f"{value}{unit}"


def _print_table(title: str, rows: list[tuple[str, str]], out_dir: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in rows:
        table.add_row(name, value)
    console = Console()
    console.print(table)
    console.print(f"results in {out_dir}/")


def _separation(summary: dict[str, Any]) -> str:
    if summary["min_robot_separation_m"] is None and summary["robots"] > 1:
        # above 80 robots the spatial index only sees pairs within rho0
        return "no pair ever within ρ₀"
    return _fmt(summary["min_robot_separation_m"], " m")


def speed_text(realtime_factor: float) -> str:
    """`2.8× real time`: a distributed run goes a few times real time (a tenth matters),
    the in-process one hundreds of times."""
    digits = 1 if realtime_factor < 10 else 0
    return f"{realtime_factor:.{digits}f}× real time"


def _print_summary(summary: dict[str, Any], out_dir: Path) -> None:
    final = summary["final"]
    settle_s = summary["settle_time_s"]
    wall = f"{summary['sim_wall_time_s']:.3f} s ({speed_text(summary['realtime_factor'])})"
    rows = [
        ("settle time", "never" if settle_s is None else _fmt(settle_s, " s")),
        ("final radius error (max)", _fmt(final["radius_err_max_m"], " m")),
        ("final spacing error (max)", _fmt(final["spacing_err_max_rad"], " rad")),
        ("final phase error, robot 1", _fmt(final["phase1_err_rad"], " rad")),
        ("min obstacle clearance", _fmt(summary["min_obstacle_clearance_m"], " m")),
        ("min robot separation", _separation(summary)),
        ("max |v|", _fmt(summary["max_speed_m_s"], " m/s")),
        ("max |ω|", _fmt(summary["max_turn_rate_rad_s"], " rad/s")),
        ("simulation wall time", wall),
    ]
    if "inprocess_settle_time_s" in summary:  # a distributed run: the other truth as well
        truth = summary.get("truth_final") or {}
        rows[1:1] = [("in-process settle time", _fmt(summary["inprocess_settle_time_s"], " s"))]
        rows += [
            ("truth: final radius error (max)", _fmt(truth.get("radius_err_max_m"), " m")),
            ("truth: final spacing error (max)", _fmt(truth.get("spacing_err_max_rad"), " rad")),
            ("EKF error against truth, max", _fmt(summary.get("localization_err_max_m"), " m")),
        ]
    title = f"{summary['scenario']}: {summary['robots']} robots, {summary['duration_s']:g} s"
    _print_table(title, rows, out_dir)


def _print_monte_carlo(report: dict[str, Any], out_dir: Path) -> None:
    settle = report["settle_time_s"]
    rows = [
        ("settled", f"{100 * report['settled_fraction']:.1f} %"),
        (
            "settle time p50 / p90 / max",
            " / ".join(_fmt(settle[q], " s") for q in ("p50", "p90", "max")),
        ),
        ("min obstacle clearance", _fmt(report["min_obstacle_clearance_m"], " m")),
        ("min robot separation", _fmt(report["min_robot_separation_m"], " m")),
        ("simulation wall time", f"{report['sim_wall_time_s']:.3f} s"),
        ("robot-steps per second", f"{report['robot_steps_per_s']:.3g}"),
    ]
    title = f"{report['scenario']}: {report['runs']} Monte-Carlo runs (seed {report['seed']})"
    _print_table(title, rows, out_dir)
