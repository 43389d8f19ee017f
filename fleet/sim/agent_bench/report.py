"""`fleet bench agent`'s report: the top-level figures (those of the reference fleet), the
tables, and what each figure aims at."""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Callable
from typing import Any

from fleet import defaults
from fleet.sim.agent_bench.runner import (
    FleetFigures,
)
from fleet.sim.agent_bench.scenario import LOCKSTEP_BUILTIN

# What each figure aims at, for the table (the docs say the same).
AIM_TICK_SHARE = 0.05  # tick p99 under 5 % of the loop period
AIM_TARGET_SLACK_MS = 2.0  # target age p99 ≤ one target period + Zenoh p99 + this
AIM_ESTOP_MS = 100.0  # e-stop ≤ this + one loop period
AIM_RSS_MB = 80.0
AIM_ESTOP_COMMAND_WARM_MS = 1000.0  # `ground-station estop` started → its command published
AIM_MISS_RATE = 0.001  # at AIM_MISS_ROBOTS agents
AIM_MISS_ROBOTS = 10
AIM_LOCKSTEP_FACTOR = 3.0  # at AIM_LOCKSTEP_ROBOTS robots
AIM_LOCKSTEP_ROBOTS = 5


def report_of(
    fleets: list[FleetFigures], reference: FleetFigures, lockstep: dict[int, list[float]],
    backend: str, link_profile: str | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The JSON report: the reference fleet's figures at the top, each size's and each
    lockstep size's below."""
    operator = reference.operator
    return {
        "tick_p50_ms": reference.tick_p50_ms,
        "tick_p99_ms": reference.tick_p99_ms,
        "agent_tick_p50_ms": reference.agent_tick_p50_ms,
        "agent_tick_p99_ms": reference.agent_tick_p99_ms,
        "jitter_p99_ms": reference.jitter_p99_ms,
        "target_age_p50_ms": reference.target_age_p50_ms,
        "target_age_p99_ms": reference.target_age_p99_ms,
        "zenoh_oneway_p99_ms": reference.zenoh_oneway_p99_ms,
        "estop_latency_ms": reference.estop_latency_ms,
        # the operator's e-stops (None when --estop-rounds 0): the monitor's key, the
        # worst round; the e-stop command's process, its first (cold) run and warm median
        "monitor_estop_ms": max(operator.monitor_ms) if operator else None,
        "monitor_estop_p50_ms": statistics.median(operator.monitor_ms) if operator else None,
        "estop_command_cold_ms": operator.cold_ms if operator else None,
        "estop_command_warm_ms": operator.warm_median_ms if operator else None,
        "agent_rss_mb": reference.agent_rss_mb,
        "agent_start_s": reference.agent_start_s,
        "fleets": [
            {
                "robots": f.robots,
                "deadline_miss_rate": f.deadline_miss_rate,
                "cpu_percent": f.cpu_percent,
            }
            for f in fleets
        ],
        "lockstep_realtime_factor": [
            {"robots": n, "factor": max(factors)} for n, factors in lockstep.items()
        ],
        # the figures depend on the interpreter's build as much as on the code
        "python": sys.version,
        "backend": backend,
        # each agent a host of its own on an emulated link of this profile (None: loopback)
        "link_profile": link_profile,
    }


def print_tables(
    report: dict[str, Any], fleets: list[FleetFigures], reference: FleetFigures,
    lockstep: dict[int, list[float]], args: argparse.Namespace,
) -> None:  # fmt: skip
    from rich.console import Console
    from rich.table import Table

    console = Console()
    title = f"fleet bench agent: real-time fleets, {args.seconds:g} s each ({args.backend} motors)"
    table = Table(title=title)
    table.add_column("robots")
    for f in fleets:
        table.add_column(str(f.robots), justify="right")
    rows: list[tuple[str, Callable[[FleetFigures], str]]] = [
        ("tick compute p50 / p99 ms", lambda f: f"{f.tick_p50_ms:.2f} / {f.tick_p99_ms:.2f}"),
        ("… less the simulated MCU p50 / p99 ms",
         lambda f: f"{f.agent_tick_p50_ms:.2f} / {f.agent_tick_p99_ms:.2f}"),
        ("tick wall time p50 / p99 ms",
         lambda f: f"{f.tick_wall_p50_ms:.2f} / {f.tick_wall_p99_ms:.2f}"),
        ("loop jitter p99 ms", lambda f: f"{f.jitter_p99_ms:.2f}"),
        ("target age p50 / p99 ms",
         lambda f: f"{f.target_age_p50_ms:.1f} / {f.target_age_p99_ms:.1f}"),
        ("Zenoh one-way p50 / p99 ms",
         lambda f: f"{f.zenoh_oneway_p50_ms:.2f} / {f.zenoh_oneway_p99_ms:.2f}"),
        ("probe messages in / out", lambda f: f"{f.probe_received} / {f.probe_sent}"),
        ("e-stop → last zero ms", lambda f: f"{f.estop_latency_ms:.1f}"),
        ("agent memory, max MB", lambda f: f"{f.agent_rss_mb:.1f}"),
        ("spawn → 1st command, max s", lambda f: f"{f.agent_start_s:.2f}"),
        ("stats first_command_s, max", lambda f: f"{f.agent_first_command_s:.4f}"),
        ("deadline misses / ticks", lambda f: f"{f.deadline_misses} / {f.ticks}"),
        ("deadline-miss rate", lambda f: f"{f.deadline_miss_rate:.3%}"),
        ("agents' CPU % (100 = 1 core)", lambda f: f"{f.cpu_percent:.0f}"),
    ]  # fmt: skip
    for name, cell in rows:
        table.add_row(name, *(cell(f) for f in fleets))
    console.print(table)
    if lockstep:
        steps = Table(
            title=f"lockstep fleet, {args.lockstep_duration_s:g} s simulated, speedup max"
        )
        for column in ("robots", "scenario", "realtime factor, best", "every run"):
            steps.add_column(column, justify="right")
        for n, factors in lockstep.items():
            steps.add_row(
                str(n), LOCKSTEP_BUILTIN.get(n, f"ring-{n}"), f"{max(factors):.2f}×",
                ", ".join(f"{v:.2f}×" for v in factors),
            )  # fmt: skip
        console.print(steps)
    operator = reference.operator
    if operator is not None:
        estops = Table(title=f"the operator's e-stops, {reference.robots} agents "
                       f"({len(operator.monitor_ms)} rounds)")  # fmt: skip
        for column in ("from → to", "best", "median", "worst"):
            estops.add_column(column, justify="right")
        warm = operator.command_ms[1:]
        for name, values in (("monitor's e → every robot in estop", operator.monitor_ms),
                             ("ground-station estop, warm: start → command", warm)):  # fmt: skip
            estops.add_row(name, *(f"{f(values):.1f} ms" for f in (min, statistics.median, max)))
        estops.add_row(
            "ground-station estop, cold (the first)", f"{operator.cold_ms:.1f} ms", "", ""
        )
        console.print(estops)
    period_ms = 1e3 / defaults.LOOP_HZ
    target_period_ms = 1e3 / defaults.TARGET_HZ
    aims = Table(title=f"aims (top-level figures: the {reference.robots}-agent fleet)")
    for column in ("figure", "measured", "aim", "met"):
        aims.add_column(column)
    estop_aim_ms = AIM_ESTOP_MS + period_ms
    tick_aim_ms = AIM_TICK_SHARE * period_ms
    age_aim_ms = target_period_ms + report["zenoh_oneway_p99_ms"] + AIM_TARGET_SLACK_MS
    aim_rows: list[tuple[str, str, str, bool | None]] = [
        ("tick compute p99", f"{report['tick_p99_ms']:.2f} ms", f"≤ {tick_aim_ms:g} ms",
         report["tick_p99_ms"] <= tick_aim_ms),
        ("target age p99", f"{report['target_age_p99_ms']:.1f} ms", f"≤ {age_aim_ms:.1f} ms",
         report["target_age_p99_ms"] <= age_aim_ms),
        ("e-stop → last zero", f"{report['estop_latency_ms']:.1f} ms",
         f"≤ {estop_aim_ms:g} ms", report["estop_latency_ms"] <= estop_aim_ms),
        ("agent memory", f"{report['agent_rss_mb']:.1f} MB", f"< {AIM_RSS_MB:g} MB",
         report["agent_rss_mb"] < AIM_RSS_MB),
    ]  # fmt: skip
    warm_ms = report["estop_command_warm_ms"]
    aim_rows.append((
        "ground-station estop, warm (median)",
        "not run" if warm_ms is None else f"{warm_ms:.0f} ms",
        f"< {AIM_ESTOP_COMMAND_WARM_MS:g} ms",
        None if warm_ms is None else warm_ms < AIM_ESTOP_COMMAND_WARM_MS,
    ))  # fmt: skip
    at_aim = [f for f in fleets if f.robots == AIM_MISS_ROBOTS]
    aim_rows.append((
        f"deadline misses, {AIM_MISS_ROBOTS} agents",
        f"{at_aim[0].deadline_miss_rate:.3%}" if at_aim else "not run",
        f"< {AIM_MISS_RATE:.1%}", at_aim[0].deadline_miss_rate < AIM_MISS_RATE if at_aim else None,
    ))  # fmt: skip
    factor = lockstep.get(AIM_LOCKSTEP_ROBOTS)
    aim_rows.append((
        f"lockstep, {AIM_LOCKSTEP_ROBOTS} robots",
        f"{max(factor):.2f}×" if factor else "not run", f"≥ {AIM_LOCKSTEP_FACTOR:g}×",
        max(factor) >= AIM_LOCKSTEP_FACTOR if factor else None,
    ))  # fmt: skip
    for name, measured, aim, met in aim_rows:
        aims.add_row(name, measured, aim, "—" if met is None else ("yes" if met else "NO"))
    console.print(aims)
