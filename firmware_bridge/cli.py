"""`fleet firmware-sim`: a simulated motor controller on a pseudo-terminal (being built, issue 3)."""

from __future__ import annotations

import argparse


def add_parser(commands: argparse._SubParsersAction) -> None:
    commands.add_parser("firmware-sim", help="run a simulated motor controller on a pty")
