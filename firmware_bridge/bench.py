"""Benchmark being built (issue 3)."""

from __future__ import annotations

import argparse

from fleet.errors import FleetError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser


def run(args: argparse.Namespace) -> int:
    raise FleetError("this benchmark is not built yet (issue 3)")
