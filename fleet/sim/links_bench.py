"""The fleet on emulated WLAN links, by profile and transport (`fleet bench links`).

For each profile and transport, one real-time distributed run of a built-in scenario with
every robot on its own emulated link (`fleet sim --distributed --link-profile P
--link-transport T`), then the operator's e-stops (`--estop-rounds`). Each row:

- `settle_time_s`: when the formation (on the agents' estimates) settled for good; None:
  not within the run;
- `truth_final_m`, `truth_spacing_final_rad`: the true formation's worst radius and
  spacing errors at the end;
- `stale_s_max`: of the robots, the most seconds one went without fresh inputs: its own
  state missing for longer than the state timeout (as the fleet heard it), waiting for a
  stale or missing target, or following another robot than its own front because its
  front's state went stale;
- `target_age_p50_ms`, `target_age_p99_ms`: the target's age when a running agent used it;
- `estop_p50_ms`, `estop_p99_ms`, `estop_max_ms`: first send until the last robot showed
  `estop` (nearest rank: of ten rounds, p99 is the worst); `estop_missed` rounds where a
  robot never showed it;
- `bytes_per_s_per_robot`: bytes into each robot's link, both directions, per second;
- `reconnects`: the agents' sessions that lost their router and found it again;
- `stalls`: the links' stalls in the run's formation part (every robot's, merged, clipped
  to it); `between_stalls`: each
  interval between them, with when the formation had settled for the rest of it (None:
  not by its end); `resettle_due`, `resettled`: of the intervals after the first one it
  settled in, how many, and in how many it settled again; `resettle_s_max`: the longest
  that took from a stall's end (None: none due, or one not settled);
- `tcp_congestion_control`: the TCP congestion control the connections over the links ran
  at the run's end, at the ground's end and the robots' (`{"ground": "cubic", "robots":
  "cubic"}`, read from the sockets): `--link-tcp`, by default cubic, a stock Linux's;
  the figures depend on it (docs/scale.md); `stream_hz`: the rate the routers thinned
  each robot's state and the target to on the links (`--link-stream-hz`; None: every one);
  `tcp_rto_min_ms`: the floor of TCP's retransmission timeout on the links' routes
  (`--link-rto-min-ms`; None: the kernel's, 200 ms); `tcp_quickack`: whether they
  acknowledge every segment at once (False: the kernel's delayed ACKs,
  `--link-delayed-acks`);
  (everything but the e-stops is of the run's formation part, before them)
- `wheel_setpoints`, `bad_wheel_commands`: the wheel setpoints the simulated firmware
  decoded, and those of them not finite or beyond its wheel-speed limit (as `fleet bench
  faults` counts them).

Then the handover (`handover_s`, `handover`): the same scenario over two WLAN cells, cell
a's router (the ground station's) meshed with cell b's; the last two robots start in
cell b, and the middle one moves from cell a to cell b (its link to a cut, its link to b
opened) at `--handover-at-s`. `handover_s` is the time from the cut until the ground
heard it again, through the other router; with it, the formation's worst errors from the
cut until 5 s after it was back, and whether every robot still followed its own front at
the end (the run lasts 10 s after the handover). `--handover-only` runs that alone, on
the first profile and transport, with the e-stops and its own row (`handover.row`).

Needs root (network namespaces); real time throughout, so its figures depend on the
machine's load as a real fleet's would.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleet import defaults
from fleet.cli_args import add_link_tcp_arguments
from fleet.errors import FleetError
from fleet.sim.fault_bench import bad_wheel_setpoints
from fleet.sim.quantile import nearest_rank

if TYPE_CHECKING:
    from fleet.sim.between_stalls import Interval
    from fleet.sim.emulated_links import LinkSettings

PROFILES = ("wlan-good", "wlan-busy", "wlan-poor")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profiles", default=",".join(PROFILES), metavar="P,…",
        help=f"link profiles (default {','.join(PROFILES)})",
    )  # fmt: skip
    parser.add_argument(
        "--transports", default=",".join(defaults.LINK_TRANSPORTS), metavar="T,…",
        help=f"transports (default {','.join(defaults.LINK_TRANSPORTS)})",
    )  # fmt: skip
    parser.add_argument("--scenario", default="paper-case-1", help="a built-in scenario")
    parser.add_argument(
        "--duration-s", type=float, default=40.0, help="each run's length (default 40 s)"
    )
    parser.add_argument(
        "--estop-rounds", type=int, default=10, metavar="N",
        help="operator e-stops after each run (default 10)",
    )  # fmt: skip
    parser.add_argument(
        "--handover-at-s", type=float, default=30.0, metavar="S",
        help="when the handover run's robot moves to the other cell (default 30 s; "
        "0: no handover run)",
    )  # fmt: skip
    parser.add_argument(
        "--handover-only", action="store_true",
        help="only the handover run, on the first profile and transport, with its own row",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=int, default=0, help="the runs' seed (the links' losses, the robots)"
    )
    add_link_tcp_arguments(parser)
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep every run's folder here")


def run(args: argparse.Namespace) -> int:
    profiles, transports, settings = _checked(args)
    with tempfile.TemporaryDirectory(prefix="fleet-bench-links-") as scratch:
        root = args.keep or Path(scratch)
        rows = [] if args.handover_only else [
            measure(args.scenario, profile, transport, args.duration_s, args.estop_rounds,
                    root / f"{profile}-{transport}", args.seed, settings)
            for profile in profiles
            for transport in transports
        ]  # fmt: skip
        handover = None
        if args.handover_at_s > 0:
            handover = measure_handover(
                args.scenario, profiles[0], transports[0],
                args.handover_at_s, args.handover_at_s + 10.0, root / "handover", args.seed,
                estop_rounds=args.estop_rounds if args.handover_only else 0,
                settings=settings,
            )  # fmt: skip
    report = {"scenario": args.scenario, "duration_s": args.duration_s, "links": rows,
              "handover_s": None if handover is None else handover["handover_s"],
              "handover": handover}  # fmt: skip
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print(report)
    return 0


def _checked(args: argparse.Namespace) -> tuple[list[str], list[str], LinkSettings]:
    """The profiles, transports and link settings asked for; FleetError for anything
    wrong, before the first run (each takes a minute)."""
    from fleet.scenario_files import load_scenario
    from fleet.sim.emulated_links import LinkSettings
    from fleet.sim.link_model import load_profile

    profiles = [p for p in args.profiles.split(",") if p]
    transports = [t for t in args.transports.split(",") if t]
    if not profiles or not transports:
        raise FleetError("--profiles and --transports each need one name at least")
    for profile in profiles:
        load_profile(profile)  # an unknown name or a bad file, said now
    unknown = [t for t in transports if t not in defaults.LINK_TRANSPORTS]
    if unknown:
        raise FleetError(f"unknown transport {unknown[0]!r}: {', '.join(defaults.LINK_TRANSPORTS)}")
    if not args.duration_s > 0:
        raise FleetError(f"--duration-s must be more than 0, not {args.duration_s:g}")
    if args.estop_rounds < 0:
        raise FleetError(f"--estop-rounds must be 0 or more, not {args.estop_rounds}")
    if not args.handover_at_s >= 0:
        raise FleetError(f"--handover-at-s must be 0 or more, not {args.handover_at_s:g}")
    if args.handover_only and args.handover_at_s == 0:
        raise FleetError("--handover-only needs a handover: --handover-at-s S, S > 0")
    settings = LinkSettings.from_args(args)
    load_scenario(args.scenario)  # an unknown scenario, said now
    return profiles, transports, settings


def _with(scenario: Any, **changes: Any) -> Any:
    """`scenario` with `changes`, checked as a scenario file is."""
    return type(scenario).model_validate({**scenario.model_dump(), **changes})


def _recording(out_dir: Path) -> dict[str, list[Any]]:
    """The run's recording, read once for every figure taken from it."""
    from fleet.recording import read_recording

    return read_recording(out_dir / "run.mcap")


def _formation_states(
    recording: dict[str, list[Any]], duration_s: float
) -> tuple[float, list[Any]]:
    """The run's t0 and its robots' states up to its end (not the e-stops after it)."""
    t0_s = recording["Mission"][-1].message.t0_s
    end_s = t0_s + duration_s
    return t0_s, [r.message for r in recording["RobotState"] if r.message.stamp_s <= end_s]


def measure(
    scenario_name: str, profile: str, transport: str, duration_s: float, estop_rounds: int,
    out_dir: Path, seed: int = 0, settings: LinkSettings | None = None,
) -> dict[str, Any]:  # fmt: skip
    """One run's row (see the module's docstring)."""
    from fleet.output import output_folder
    from fleet.scenario_files import load_scenario
    from fleet.sim.distributed import DistributedOptions
    from fleet.sim.emulated_links import LinkSettings

    scenario = _with(load_scenario(scenario_name), duration_s=duration_s)
    output_folder(out_dir)
    options = DistributedOptions(
        link_profile=profile, link_transport=transport, estop_rounds=estop_rounds,
        plot=False, seed=seed, link_settings=settings or LinkSettings(),
    )  # fmt: skip
    summary = _run(scenario, out_dir, options)
    return row(summary, out_dir, scenario)


def _run(scenario: Any, out_dir: Path, options: Any) -> dict[str, Any]:
    """A distributed run whose own lines (where its routers listen) go to stderr: the
    bench's stdout is its table or its JSON."""
    from fleet.sim.distributed import run_distributed

    with contextlib.redirect_stdout(sys.stderr):
        summary = run_distributed(scenario, out_dir, options)
    if not summary["links"]["emulated"]:
        raise FleetError(f"links not emulated ({summary['links']['why_not']}): run as root")
    return summary


def two_cells(scenario: Any, handover_at_s: float, duration_s: float) -> Any:
    """`scenario` over two cells: its last robot in cell b (its last two, from five
    robots up), its middle one moving from cell a to cell b at `handover_at_s`."""
    from fleet.scenario import LinkEventConfig

    n = len(scenario.robots)
    if n < 3:
        raise FleetError(f"a handover run needs 3 robots or more, not {n}")
    in_b = 2 if n >= 5 else 1
    robots = [{**r.model_dump(), "cell": "b" if k >= n - in_b else "a"}
              for k, r in enumerate(scenario.robots)]  # fmt: skip
    mover = f"r{(n - in_b + 1) // 2 + 1}"
    event = LinkEventConfig(at_s=handover_at_s, robot_id=mover, handover="b")
    return _with(scenario, robots=robots, link_events=[event.model_dump()], duration_s=duration_s)


def measure_handover(
    scenario_name: str, profile: str, transport: str, handover_at_s: float,
    duration_s: float, out_dir: Path, seed: int = 0, estop_rounds: int = 0,
    settings: LinkSettings | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The handover run and its figures (the module's docstring); with `estop_rounds`,
    also its row of the table (`row`), e-stops included."""
    from fleet.output import output_folder
    from fleet.scenario_files import load_scenario
    from fleet.sim.distributed import DistributedOptions
    from fleet.sim.emulated_links import LinkSettings

    scenario = two_cells(load_scenario(scenario_name), handover_at_s, duration_s)
    output_folder(out_dir)
    options = DistributedOptions(
        link_profile=profile, link_transport=transport, plot=False, seed=seed,
        estop_rounds=estop_rounds, link_settings=settings or LinkSettings(),
    )  # fmt: skip
    summary = _run(scenario, out_dir, options)
    figures = handover_figures(out_dir, scenario)
    handover = {"profile": profile, "transport": transport,
                "settle_time_s": summary["settle_time_s"], **figures}  # fmt: skip
    if estop_rounds:
        handover["row"] = row(summary, out_dir, scenario)
    return handover


def handover_figures(out_dir: Path, scenario: Any) -> dict[str, Any]:
    """The first handover of a two-cell run, from its recording."""
    import numpy as np

    from fleet.sim.fleet_run import errors_and_trace, load_fleet_run

    event = next(e for e in scenario.link_events if e.handover is not None)
    recording = _recording(out_dir)
    run = load_fleet_run(out_dir / "run.mcap", until_s=scenario.duration_s, recorded=recording)
    dt_s, ring = run.dt_s, run.mission.ring
    t0_s, states = _formation_states(recording, scenario.duration_s)
    heard = sorted(s.stamp_s - t0_s for s in states if s.robot_id == event.robot_id)
    # its outage: from the cut to the first state after a gap of more than three ticks
    since = [event.at_s, *(t for t in heard if t > event.at_s)]
    back_s = next((b for a, b in itertools.pairwise(since) if b - a > 3 * dt_s), None)
    if back_s is None and len(since) > 1:
        back_s = since[1]  # no outage the ground could see
    errors, _, _ = errors_and_trace(run)
    until_s = (back_s if back_s is not None else scenario.duration_s) + 5.0
    window = (run.t_s >= event.at_s) & (run.t_s <= until_s)
    last = {s.robot_id: s for s in sorted(states, key=lambda s: s.stamp_s)}
    fronts = _fronts(ring)
    return {
        "robot_id": event.robot_id,
        "at_s": event.at_s,
        "handover_s": None if back_s is None else back_s - event.at_s,
        "radius_err_max_m": _nanmax(np.abs(errors.radius_err_m[window])),
        "spacing_err_max_rad": _nanmax(np.abs(errors.spacing_err_rad[window])),
        "final_spacing_err_max_rad": _nanmax(np.abs(errors.spacing_err_rad[-1])),
        "kept_places": all(last[r].front_id == f for r, f in fronts.items() if r in last),
        "modes_at_end": {r: last[r].mode for r in ring if r in last},
    }


def _nanmax(values: Any) -> float | None:
    import numpy as np

    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def row(summary: dict[str, Any], out_dir: Path, scenario: Any) -> dict[str, Any]:
    """The figures of a run's summary and folder."""
    from fleet.mission import mission_from_scenario
    from fleet.sim.link_hosts import LinkHosts

    mission = mission_from_scenario(scenario, 0.0)
    recording = _recording(out_dir)
    _, states = _formation_states(recording, scenario.duration_s)
    ages_ms = [1000.0 * s.target_age_s for s in states
               if s.mode == "running" and s.target_age_s is not None]  # fmt: skip
    links = summary["links"]
    at_end = links.get("at_run_end") or {}
    counts = at_end.get("counts") or links.get("counts") or {}
    wall_s = summary["sim_wall_time_s"] or scenario.duration_s
    by_robot: dict[str, float] = {}  # a robot's links (two for one that moves between cells)
    for link, c in counts.items():
        robot_id = LinkHosts.robot_of_link(link)
        both = c["up"]["bytes_in"] + c["down"]["bytes_in"]
        by_robot[robot_id] = by_robot.get(robot_id, 0.0) + both
    per_robot = [total / wall_s for total in by_robot.values()]
    estops = summary.get("estops") or {}
    truth = summary["truth_final"]
    bad, setpoints = bad_wheel_setpoints(out_dir / "firmware")
    from fleet.sim.between_stalls import merged, resettling

    stalls = [stall for mine in (links.get("stalls_s") or {}).values() for stall in mine]
    found = _between_stalls(out_dir, recording, scenario.duration_s, stalls)
    again = resettling(found)
    return {
        "profile": next(iter(links["profiles"].values())),
        "transport": links.get("transport", "tcp"),
        "settle_time_s": summary["settle_time_s"],
        "truth_final_m": truth["radius_err_max_m"],
        "truth_spacing_final_rad": truth["spacing_err_max_rad"],
        "stale_s_max": max(stale_s(states, mission).values(), default=None),
        "target_age_p50_ms": nearest_rank(ages_ms, 0.50),
        "target_age_p99_ms": nearest_rank(ages_ms, 0.99),
        "estop_p50_ms": estops.get("estop_p50_ms"),
        "estop_p99_ms": estops.get("estop_p99_ms"),
        "estop_max_ms": estops.get("estop_max_ms"),
        "estop_missed": len(estops.get("missing", [])),
        "bytes_per_s_per_robot": sum(per_robot) / len(per_robot) if per_robot else None,
        "reconnects": sum((at_end.get("router_back") or {}).values()),
        "bad_wheel_commands": bad,
        "wheel_setpoints": setpoints,
        "stalls": len(merged(stalls, scenario.duration_s)),
        "between_stalls": [dataclasses.asdict(i) for i in found],
        "resettle_due": again.due,
        "resettled": again.settled,
        "resettle_s_max": again.longest_s,
        "tcp_congestion_control": links.get("tcp_congestion_control"),
        "stream_hz": links.get("stream_hz"),
        "tcp_rto_min_ms": links.get("tcp_rto_min_ms"),
        "tcp_quickack": links.get("tcp_quickack"),
    }


def _between_stalls(
    out_dir: Path, recording: dict[str, list[Any]], duration_s: float, stalls: list[Any]
) -> list[Interval]:
    """The run's intervals between its links' stalls (`fleet.sim.between_stalls`), judged
    on the agents' estimates as `settle_time_s` is."""
    from fleet.sim.between_stalls import intervals
    from fleet.sim.fleet_run import errors_and_trace, load_fleet_run
    from fleet.sim.metrics import SettleThresholds

    run = load_fleet_run(out_dir / "run.mcap", until_s=duration_s, recorded=recording)
    errors, _, _ = errors_and_trace(run)
    return intervals(run.t_s, SettleThresholds().within(errors), stalls, duration_s)


def stale_s(states: list[Any], mission: Any) -> dict[str, float]:
    """Per robot, the seconds it went without fresh inputs (the module's docstring)."""
    ring = mission.ring
    fronts = _fronts(ring)
    out: dict[str, float] = {}
    for robot_id in ring:
        mine = sorted((s for s in states if s.robot_id == robot_id), key=lambda s: s.stamp_s)
        total_s = 0.0
        for a, b in itertools.pairwise(mine):
            gap_s = b.stamp_s - a.stamp_s
            if gap_s > mission.state_timeout_s:
                total_s += gap_s  # the robot itself went unheard
            elif a.mode == "waiting" and (a.reason.startswith("target") or a.reason == "no target"):
                total_s += gap_s
            elif a.mode == "running" and a.front_id != fronts.get(robot_id):
                total_s += gap_s  # followed another robot: its front went stale
        out[robot_id] = total_s
    return out


def _fronts(ring: list[str]) -> dict[str, str]:
    """Each robot's own front while the whole ring is there: the one before it (the
    first robot follows no one)."""
    return {robot_id: ring[k - 1] for k, robot_id in enumerate(ring) if k > 0}


def _print(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"fleet bench links: {report['scenario']}, {report['duration_s']:g} s "
                        "runs on emulated WLAN links")  # fmt: skip

    def figures(row: dict[str, Any], pattern: str, *keys: str) -> str:
        return "/".join(fmt_or_dash(row[key], pattern) for key in keys)

    columns = {
        "profile": ("{}", "profile"), "transport": ("{}", "transport"),
        "settle s": ("{:.1f}", "settle_time_s"), "truth m": ("{:.3f}", "truth_final_m"),
        "stale s": ("{:.1f}", "stale_s_max"),
        "target age p50/p99 ms": ("{:.0f}", "target_age_p50_ms", "target_age_p99_ms"),
        "e-stop p50/p99/max ms": ("{:.0f}", "estop_p50_ms", "estop_p99_ms", "estop_max_ms"),
        "B/s/robot": ("{:,.0f}", "bytes_per_s_per_robot"), "reconnects": ("{}", "reconnects"),
        "settled again": ("{}", "resettled", "resettle_due"),
    }  # fmt: skip
    for title in columns:
        table.add_column(title, justify="right")
    for r in report["links"]:
        table.add_row(*(figures(r, *spec) for spec in columns.values()))
    console = Console(width=160)
    console.print(table)
    for ground, robots in dict.fromkeys(
        (r["tcp_congestion_control"]["ground"], r["tcp_congestion_control"]["robots"])
        for r in report["links"]
    ):
        console.print(f"TCP congestion control: ground {ground}, robots {robots}")
    for rto_ms in dict.fromkeys(r["tcp_rto_min_ms"] for r in report["links"]):
        said = "the kernel's (200 ms)" if rto_ms is None else f"{rto_ms} ms"
        console.print(f"TCP retransmission timeout at least: {said}")
    for quickack in dict.fromkeys(r["tcp_quickack"] for r in report["links"]):
        said = "at once (quickack)" if quickack else "delayed, the kernel's"
        console.print(f"TCP acknowledgements: {said}")
    for hz in dict.fromkeys(r["stream_hz"] for r in report["links"]):
        said = "every one" if hz is None else f"at most {hz:g} Hz"
        console.print(f"robots' states and the target on the links: {said}")
    h = report.get("handover")
    if h is not None:
        gone = "never back" if h["handover_s"] is None else f"back after {h['handover_s']:.2f} s"
        console.print(
            f"handover ({h['profile']}, {h['transport']}): {h['robot_id']} moved to cell b at "
            f"{h['at_s']:g} s, {gone}; worst errors until 5 s after: "
            f"{fmt_or_dash(h['radius_err_max_m'], '{:.3f}')} m, "
            f"{fmt_or_dash(h['spacing_err_max_rad'], '{:.3f}')} rad; at the end "
            f"{fmt_or_dash(h['final_spacing_err_max_rad'], '{:.3f}')} rad, every robot "
            f"{'behind its own front' if h['kept_places'] else 'NOT behind its own front'}"
        )


def fmt_or_dash(value: Any, pattern: str) -> str:
    return "—" if value is None else pattern.format(value)
