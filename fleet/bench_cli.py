"""`fleet bench sim|serial|ekf`: benchmarks that print tables, or one JSON object with --json."""

from __future__ import annotations

import argparse


def add_parser(commands: argparse._SubParsersAction) -> None:
    from firmware_bridge import bench as serial_bench
    from fleet.sim import bench as sim_bench
    from robot_agent import ekf_bench

    bench = commands.add_parser("bench", help="measure speed against in-process baselines")
    which = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    for name, module in (("sim", sim_bench), ("serial", serial_bench), ("ekf", ekf_bench)):
        summary = module.__doc__.splitlines()[0]
        sub = which.add_parser(name, help=summary, description=summary)
        sub.add_argument("--json", action="store_true", help="print one JSON object")
        module.add_arguments(sub)
        sub.set_defaults(func=module.run)
