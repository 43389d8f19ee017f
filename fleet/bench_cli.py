"""`fleet bench sim|serial|firmware|agent|links|scale|faults|ekf|view`: benchmarks that
print tables, or one JSON object with --json."""

from __future__ import annotations

import argparse
from types import ModuleType


def add_parser(commands: argparse._SubParsersAction) -> None:
    from firmware_bridge import bench as serial_bench
    from firmware_bridge import firmware_bench
    from fleet.sim import agent_bench, links_bench, scale_bench
    from fleet.sim import bench as sim_bench

    bench = commands.add_parser("bench", help="measure speed against in-process baselines")
    which = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    _add(which, "sim", sim_bench)
    _add(which, "serial", serial_bench)
    _add(which, "firmware", firmware_bench)
    _add(which, "agent", agent_bench)
    _add(which, "links", links_bench)
    _add(which, "scale", scale_bench)
    _add_faults(which)
    # The EKF benchmark with its filterpy baseline, and the view's with its headless viewer,
    # are benchmark-only code: they live in `benchmarks`, which a source checkout has and
    # the wheel does not.
    _add_benchmark_only(which, "ekf", "EKF benchmark")
    _add_benchmark_only(which, "view", "live view benchmark")


def _add_benchmark_only(which: argparse._SubParsersAction, name: str, what: str) -> None:
    import importlib

    try:
        module = importlib.import_module(
            {"ekf": "benchmarks.ekf", "view": "benchmarks.view_bench"}[name]
        )
    except ModuleNotFoundError as err:
        if err.name != "benchmarks":
            raise
        summary = f"{what} (not installed: it needs a source checkout)"
        parser = which.add_parser(name, help=summary, description=summary)
        parser.set_defaults(func=_not_installed, missing=what)
    else:
        _add(which, name, module)


def _add(which: argparse._SubParsersAction, name: str, module: ModuleType) -> None:
    summary = (module.__doc__ or name).splitlines()[0]
    sub = which.add_parser(name, help=summary, description=summary)
    sub.add_argument("--json", action="store_true", help="print one JSON object")
    module.add_arguments(sub)
    sub.set_defaults(func=module.run)


def _add_faults(which: argparse._SubParsersAction) -> None:
    # The fault bench lives in `fleet`, which does not import the serial bridge: its serial
    # part is handed in here, where the packages are wired together.
    from firmware_bridge import fault_bench as serial_faults
    from fleet.sim import fault_bench

    _add(which, "faults", fault_bench)
    which.choices["faults"].set_defaults(
        func=lambda args: fault_bench.run(args, serial_faults.measure)
    )


def _not_installed(args: argparse.Namespace) -> int:
    from fleet.errors import FleetError

    raise FleetError(
        f"the {args.missing} is not installed: run it from a source checkout with the dev "
        "dependencies (uv sync --group dev)"
    )
