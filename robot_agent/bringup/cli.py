"""`robot-agent check` and `robot-agent calibrate`: a new robot's bring-up (the composition
root of `robot_agent.bringup`).

Both open the motor controller the robot config names, with its [wiring] corrections, as
the agent does (the agent must not be running: two programs cannot share the serial
device). A `loopback://` robot runs in simulated time; every other one in real time.
Exit status: 0 all passed, 1 something failed (or the operator declined), 2 an error,
130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from typing import TextIO

from fleet.cli_args import path_arg
from fleet.errors import FleetError, run_command
from robot_agent.bringup.diagnosis import Diagnosis
from robot_agent.bringup.operator import (
    DeclinedError,
    Operator,
    PoseMeasure,
    SimulatedTape,
    TapeMeasure,
    TerminalOperator,
)
from robot_agent.bringup.session import DriveSession, SteppedClock, WallClock
from robot_agent.config import RobotAgentConfig, WiringConfig, load_robot_config


def _common(parser: argparse.ArgumentParser) -> None:
    from fleet.zenoh_config import add_zenoh_arguments

    parser.add_argument("--config", type=path_arg, required=True, help="the robot's TOML file")
    parser.add_argument(
        "--yes", action="store_true",
        help="confirm every step without asking (scripts); the robot still moves",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="the result as JSON on stdout")
    measure = parser.add_mutually_exclusive_group()
    measure.add_argument(
        "--pose-fix", action="store_true",
        help="measure where the robot stopped from its pose fixes over Zenoh (motion capture, "
        "UWB), not by tape measure",
    )  # fmt: skip
    measure.add_argument(
        "--sim-tape", action="store_true",
        help="a simulated robot only: measured from its true pose with a tape measure's "
        "noise (1 cm, 1°)",
    )  # fmt: skip
    add_zenoh_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robot-agent",
        description="A new robot's bring-up (docs/bring-up.md); run the agent itself with "
        "`robot-agent --config FILE`.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    check = commands.add_parser(
        "check", help="name the robot's wiring faults: on blocks, then on the floor",
        description="Check a robot's link, wheels, encoders, watchdog and IMU on blocks, then "
        "its driving and turning on the floor; say what each failure means and its fix.",
    )  # fmt: skip
    _common(check)
    check.add_argument(
        "--apply", action="store_true",
        help="write the corrections found ([wiring], [imu] mounted_upside_down) into the "
        "robot config, keeping its comments",
    )  # fmt: skip
    check.add_argument(
        "--phase", choices=("blocks", "floor", "both"), default="both",
        help="run one phase only (default both)",
    )  # fmt: skip
    calibrate = commands.add_parser(
        "calibrate", help="UMBmark squares and turns in place: wheel radii, separation, gyro",
        description="Calibrate the wheels' radii and separation (UMBmark: squares driven "
        "clockwise and counter-clockwise on the encoders alone) and the gyro's scale (turns "
        "in place against an absolute heading); write the corrections into the config.",
    )  # fmt: skip
    _common(calibrate)
    calibrate.add_argument(
        "--side-m", type=float, default=4.0, help="the square's side (default 4 m)"
    )
    calibrate.add_argument(
        "--runs", type=int, default=5, help="squares each way, and turns (default 5)"
    )
    calibrate.add_argument(
        "--no-verify", action="store_true",
        help="skip the squares driven again with the corrections (the figures after)",
    )  # fmt: skip
    calibrate.add_argument(
        "--dry-run", action="store_true", help="print the corrections, write nothing"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # an error is one line and status 2, Ctrl-C 130: the wheels are stopped on the way out
    return run_command(f"robot-agent {args.command}", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    config = load_robot_config(args.config)
    try:
        with _bench(args, config) as (session, operator, measure):
            if args.command == "check":
                return run_check(args, config, session, operator, measure)
            from robot_agent.bringup.calibrate_cli import run_calibrate

            return run_calibrate(args, config, session, operator, measure)
    except DeclinedError as err:
        print(f"robot-agent {args.command}: {err}", file=sys.stderr)
        return 1


@contextlib.contextmanager
def _bench(
    args: argparse.Namespace, config: RobotAgentConfig
) -> Iterator[tuple[DriveSession, Operator, PoseMeasure]]:
    """The motor controller, the operator and the measure, closed on the way out."""
    from firmware_bridge.motor import open_motor_controller

    url = config.motor_controller
    clock = SteppedClock() if url.startswith("loopback://") else WallClock()
    out = sys.stderr if args.json else sys.stdout
    operator = TerminalOperator(yes=args.yes, out=out)
    motor = open_motor_controller(url, clock=clock.now_s, wiring=config.wiring.flags())
    session = DriveSession(motor, clock, config.wheels.geometry())
    with contextlib.ExitStack() as stack:
        stack.callback(session.close)
        measure: PoseMeasure
        if args.pose_fix:
            from robot_agent.bringup.pose_fix import PoseFixMeasure
            from robot_agent.cli import robot_bus

            bus = robot_bus(args, config)
            stack.callback(bus.close)
            bus.open(timeout_s=10.0, who=f"robot-agent {args.command}")
            measure = PoseFixMeasure(bus, config.robot_id)
        elif args.sim_tape:
            from fleet import defaults

            simulated = (*defaults.SIM_MOTOR_SCHEMES, *defaults.FIRMWARE_PROCESS_SCHEMES)
            if url.partition("://")[0] not in simulated:
                raise FleetError(f"--sim-tape: {url} is not a simulated robot")
            measure = SimulatedTape(motor.truth)
        else:
            measure = TapeMeasure(operator)
        yield session, operator, measure


# --- check ----------------------------------------------------------------------------------
def run_check(
    args: argparse.Namespace, config: RobotAgentConfig, session: DriveSession,
    operator: Operator, measure: PoseMeasure,
) -> int:  # fmt: skip
    from robot_agent.bringup.check import BringUpCheck

    phases = ("blocks", "floor") if args.phase == "both" else (args.phase,)
    check = BringUpCheck(
        session, operator, measure, config.motor_controller, config.wiring.flags(), config.imu
    )
    diagnosis = check.run(phases)
    session.stand_still(0.1)
    changes = corrections(config, diagnosis)
    if args.json:
        print(json.dumps(check_json(diagnosis, changes), indent=2))
    else:
        print_table(diagnosis, sys.stdout)
    if changes and args.apply:
        from robot_agent.bringup.config_edit import update_robot_config

        summary = update_robot_config(args.config, changes)
        say = operator.say
        say(f"\nwrote into {args.config}:\n{summary}")
        say("run the check again: it should pass now")
    elif changes:
        operator.say(f"\n`robot-agent check --config {args.config} --apply` writes the corrections")
    return 0 if diagnosis.passed else 1


def corrections(config: RobotAgentConfig, diagnosis: Diagnosis) -> dict[str, dict[str, object]]:
    """What the robot config must say to correct what the check found (empty: nothing)."""
    changes: dict[str, dict[str, object]] = {}
    wiring = WiringConfig.from_flags(diagnosis.wiring)
    if wiring != config.wiring:
        changes["wiring"] = wiring.model_dump()
    if diagnosis.upside_down:
        changes["imu"] = {"mounted_upside_down": not config.imu.mounted_upside_down}
    return changes


def check_json(diagnosis: Diagnosis, changes: dict[str, dict[str, object]]) -> dict[str, object]:
    return {
        "passed": diagnosis.passed,
        "faults": diagnosis.faults,
        "corrections": changes,
        "findings": [asdict(f) for f in diagnosis.findings],
    }


def print_table(diagnosis: Diagnosis, out: TextIO) -> None:
    rows = [("phase", "check", "result", "measured", "expected")]
    rows += [
        (f.phase, f.name, "pass" if f.passed else "FAIL", f.measured, f.expected)
        for f in diagnosis.findings
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    print(file=out)
    for row in rows:
        cells = [cell.ljust(width) for cell, width in zip(row[:4], widths, strict=True)]
        print("  ".join([*cells, row[4]]), file=out)
    failed = [f for f in diagnosis.findings if not f.passed]
    for f in failed:
        print(f"\n{f.phase} / {f.name}: {f.meaning}\n  fix: {f.fix}", file=out)
    verdict = "all passed" if not failed else f"{len(failed)} failed"
    faults = f" (faults: {', '.join(diagnosis.faults)})" if diagnosis.faults else ""
    print(f"\n{verdict}{faults}", file=out)
