"""`fleet sim-clock`: the lockstep clock of a distributed simulation, as its own process.

Also the simulated motion-capture feed (`--absolute-pose-hz`): in lockstep the clock
sends the fixes itself, just before the tick they belong to; with `--mocap-only` it
sends them in real time from the latest true poses.
"""

from __future__ import annotations

import argparse
import select
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fleet.bus import FleetBus
    from fleet.sim.mocap import MocapFeed


def add_parser(commands: argparse._SubParsersAction) -> None:
    from fleet import defaults
    from fleet.cli_args import (
        add_pose_fix_arguments,
        non_negative_of,
        positive_of,
        seed,
        speedup,
    )
    from fleet.zenoh_config import add_zenoh_arguments

    clock = commands.add_parser(
        "sim-clock",
        help="the simulated-time clock of a distributed simulation",
        description="Publish lockstep ticks on sim/clock: tick k+1 once every participant "
        "whose liveliness token is present has reported tick k, at most --speedup times "
        "real time.",
    )
    clock.add_argument(
        "--period-s",
        type=positive_of("period in s", defaults.MAX_PERIOD_S),
        default=0.02,
        help="tick period (s)",
    )
    clock.add_argument(
        "--until-s", type=positive_of("time in s"), default=60.0, help="last tick's time (s)"
    )
    clock.add_argument(
        "--speedup", type=speedup, default="max", help="at most this many times real time, or max"
    )
    clock.add_argument(
        "--expect", default="", help="comma-separated participants to wait for before tick 0"
    )
    clock.add_argument(
        "--start-timeout-s", type=positive_of("timeout in s"), default=120.0, metavar="S",
        help="give up if the expected participants are not all there within S (default "
        "%(default)s)",
    )  # fmt: skip
    clock.add_argument(
        "--hold-at-s", type=non_negative_of("time in s"), action="append", default=[],
        metavar="T", help="before the first tick at or after T (s), print 'sim-clock: hold N "
        "at t_s T' and wait for a line on stdin (the runner freezes or thaws agents there); "
        "repeatable",
    )  # fmt: skip
    clock.add_argument(
        "--absolute-pose-hz",
        type=positive_of("rate in Hz", defaults.MAX_RATE_HZ),
        help="simulated motion-capture rate",
    )
    add_pose_fix_arguments(clock)
    clock.add_argument(
        "--seed", type=seed, default=0, help="the motion-capture noise's seed (default 0)"
    )
    clock.add_argument(
        "--mocap-only", action="store_true",
        help="no clock: send motion-capture fixes in real time from sim/truth",
    )  # fmt: skip
    add_zenoh_arguments(clock)
    clock.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fleet import defaults
    from fleet.bus import FleetBus
    from fleet.errors import FleetError, StoppedEarly
    from fleet.keys import check_id
    from fleet.signals import stop_on_signals
    from fleet.sim.lockstep import LockstepClock
    from fleet.sim.mocap import MocapFeed
    from fleet.zenoh_config import client_config_from_args

    stop = stop_on_signals()
    mocap = None
    if args.until_s / args.period_s > defaults.MAX_STEPS:  # inf for a tiny period
        raise FleetError(
            f"--until-s {args.until_s:g} at --period-s {args.period_s:g} is "
            f"{args.until_s / args.period_s:.3g} ticks; at most {defaults.MAX_STEPS:,}"
        )
    if args.absolute_pose_hz:
        mocap = MocapFeed(
            args.absolute_pose_hz, args.pose_fix_std_m, args.pose_fix_std_rad,
            args.pose_fix_latency_s, args.seed,
        )  # fmt: skip
    fleet_id = args.fleet_id or defaults.FLEET_ID
    expect = [who for who in args.expect.split(",") if who]
    for who in expect:  # the robots, and the ground station by its reserved name
        if who != "ground":
            check_id(who, "--expect robot id")
    with FleetBus(client_config_from_args(args), fleet_id).open(stop, who="sim-clock") as bus:
        if args.mocap_only:
            if mocap is None:
                raise FleetError("--mocap-only needs --absolute-pose-hz")
            _run_mocap(bus, mocap, stop)
            return 0
        clock = LockstepClock(
            bus, args.period_s, args.until_s, args.speedup, expect, mocap, args.hold_at_s,
            _hold_on_stdin(stop) if args.hold_at_s else None,
        )  # fmt: skip
        clock.connect()
        if expect:
            print(f"sim-clock: waiting for {', '.join(expect)}", flush=True)
        if not clock.wait_for_participants(stop, args.start_timeout_s):
            missing = ", ".join(sorted(set(expect) - clock.alive))
            if stop.is_set():
                raise StoppedEarly(f"stopped while waiting for {missing}")
            raise FleetError(
                f"participants never appeared in {args.start_timeout_s:g} s: {missing}"
            )
        print("sim-clock: ready", flush=True)
        start_s = time.monotonic()
        clock.run(stop)
        wall_s = time.monotonic() - start_s
        print(
            f"sim-clock: {clock.ticks} ticks in {wall_s:.2f} s "
            f"({clock.ticks * args.period_s / max(wall_s, 1e-9):.2f}× real time), "
            f"{clock.passed_over} passed over",
            flush=True,
        )
    return 0


def _hold_on_stdin(stop: threading.Event) -> Callable[[float], None]:
    """A hold that says so on stdout and waits for a line on stdin (or a stop)."""
    from fleet.errors import FleetError

    holds = 0

    def hold(t_s: float) -> None:
        nonlocal holds
        holds += 1
        print(f"sim-clock: hold {holds} at t_s {t_s!r}", flush=True)
        while not stop.is_set():
            ready, _, _ = select.select([sys.stdin], [], [], 0.2)
            if ready:
                if not sys.stdin.readline():
                    raise FleetError(f"stdin closed during hold {holds} (at {t_s:g} s)")
                return

    return hold


def _run_mocap(bus: FleetBus, mocap: MocapFeed, stop: threading.Event) -> None:
    from fleet.messages import SimTruth

    lock = threading.Lock()

    def on_truth(key: str, truth: SimTruth) -> None:
        with lock:
            mocap.add(truth)

    bus.subscribe(bus.keys.truths, SimTruth, on_truth)
    print("sim-clock: ready (motion capture only)", flush=True)
    while not stop.wait(mocap.period_s):
        with lock:
            fixes = mocap.fixes(time.time())
        for robot_id, fix in fixes:
            bus.publish(bus.keys.pose_fix(robot_id), fix)
