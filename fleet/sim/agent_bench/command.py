"""`fleet bench agent`: its arguments, and the run of every fleet size and lockstep run."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

from fleet import defaults
from fleet.cli_args import path_arg, positive_count, realtime_priority
from fleet.errors import FleetError
from fleet.output import output_folder
from fleet.signals import termination_unwinds
from fleet.sim.agent_bench.report import AIM_MISS_ROBOTS, print_tables, report_of
from fleet.sim.agent_bench.runner import lockstep_factor, run_fleet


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
        "--estop-rounds", type=int, default=5, metavar="N",
        help="on the reference fleet, N e-stops from the operator's monitor (its e key) and "
        "N + 1 `ground-station estop` processes, the first cold (default 5; 0: none)",
    )  # fmt: skip
    parser.add_argument(
        "--link-profile", metavar="NAME|FILE",
        help="each agent a host of its own (a network namespace) on an emulated WLAN link of "
        "this profile (wlan-good, wlan-busy, wlan-poor, or a .toml file; needs root)",
    )  # fmt: skip
    parser.add_argument(
        "--drop-caches", action="store_true",
        help="drop the page cache before the first `ground-station estop` (root): a start "
        "as after boot",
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


def run(args: argparse.Namespace) -> int:
    if not args.sizes:
        raise FleetError("--sizes needs at least one fleet size")
    if not args.seconds > 0 or not args.probe_hz > 0 or not args.lockstep_duration_s > 0:
        raise FleetError("--seconds, --probe-hz and --lockstep-duration-s must be positive")
    if args.repeats < 1:
        raise FleetError("--repeats must be at least 1")
    if args.estop_rounds < 0:
        raise FleetError("--estop-rounds must be 0 or more")
    if args.drop_caches and os.geteuid() != 0:
        raise FleetError("--drop-caches needs root (it writes /proc/sys/vm/drop_caches)")
    # the fleet whose figures are the top-level ones; the operator's e-stops run on it
    reference_size = min(args.sizes, key=lambda n: (abs(n - args.reference_robots), n))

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
                n, args.seconds, args.probe_hz, root / f"realtime-{n}", log, priority, backend,
                operator_rounds=args.estop_rounds if n == reference_size else 0,
                drop_caches=args.drop_caches, link_profile=args.link_profile,
            )
            for n in args.sizes
        ]  # fmt: skip
        lockstep: dict[int, list[float]] = {}
        for n in args.lockstep_sizes:
            for k in range(args.repeats):
                log(f"lockstep {n} robots, run {k + 1} of {args.repeats}")
                factor = lockstep_factor(
                    n, args.lockstep_duration_s, root / f"lockstep-{n}-{k + 1}"
                )
                lockstep.setdefault(n, []).append(factor)
    reference = next(f for f in fleets if f.robots == reference_size)
    report = report_of(fleets, reference, lockstep, args.backend, args.link_profile)
    if args.keep is not None:
        details = {
            "fleets": [{**asdict(f), "deadline_miss_rate": f.deadline_miss_rate} for f in fleets],
            "lockstep_runs": [{"robots": n, "factors": v} for n, v in lockstep.items()],
        }
        (args.keep / "figures.json").write_text(json.dumps(details, indent=2) + "\n")
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print_tables(report, fleets, reference, lockstep, args)
    return 0
