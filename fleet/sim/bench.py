"""Simulator speed: robot-steps per second, vectorised against a per-robot Python loop."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser


def run(args: argparse.Namespace) -> int:
    from fleet.sim.speed import measure

    results = measure()
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title="fleet bench sim: robot-steps per second (same process)")
    for column in ("case", "vectorised", "per-robot loop", "speed-up", "µs per robot-step"):
        table.add_column(column, justify="right")
    for name, row in results.items():
        if not isinstance(row, dict):
            continue
        rate, base = row["robot_steps_per_s"], row["baseline_robot_steps_per_s"]
        table.add_row(
            name, f"{rate:,.0f}", f"{base:,.0f}", f"{rate / base:.1f}×", f"{1e6 / rate:.2f}"
        )
    console = Console()
    console.print(table)
    factor = results["paper_case_1_realtime_factor"]
    console.print(f"paper-case-1, one run: {factor:.0f}× faster than real time")
    return 0
