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
- `reconnects`: the agents' sessions that lost their router and found it again.

Needs root (network namespaces); real time throughout, so its figures depend on the
machine's load as a real fleet's would.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
from pathlib import Path
from typing import Any

from fleet import defaults
from fleet.errors import FleetError
from fleet.sim.quantile import nearest_rank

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
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep every run's folder here")


def run(args: argparse.Namespace) -> int:
    profiles = [p for p in args.profiles.split(",") if p]
    transports = [t for t in args.transports.split(",") if t]
    unknown = [t for t in transports if t not in defaults.LINK_TRANSPORTS]
    if unknown:
        raise FleetError(f"unknown transport {unknown[0]!r}: {', '.join(defaults.LINK_TRANSPORTS)}")
    with tempfile.TemporaryDirectory(prefix="fleet-bench-links-") as scratch:
        root = args.keep or Path(scratch)
        rows = [
            measure(args.scenario, profile, transport, args.duration_s, args.estop_rounds,
                    root / f"{profile}-{transport}", args.seed)
            for profile in profiles
            for transport in transports
        ]  # fmt: skip
    report = {"scenario": args.scenario, "duration_s": args.duration_s, "links": rows}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print(report)
    return 0


def measure(
    scenario_name: str, profile: str, transport: str, duration_s: float, estop_rounds: int,
    out_dir: Path, seed: int = 0,
) -> dict[str, Any]:  # fmt: skip
    """One run's row (see the module's docstring)."""
    from fleet.output import output_folder
    from fleet.scenario_files import load_scenario
    from fleet.sim.distributed import DistributedOptions, run_distributed

    scenario = load_scenario(scenario_name).model_copy(update={"duration_s": duration_s})
    output_folder(out_dir)
    options = DistributedOptions(
        link_profile=profile, link_transport=transport, estop_rounds=estop_rounds,
        plot=False, seed=seed,
    )  # fmt: skip
    summary = run_distributed(scenario, out_dir, options)
    if not summary["links"]["emulated"]:
        raise FleetError(f"links not emulated ({summary['links']['why_not']}): run as root")
    return row(summary, out_dir, scenario)


def row(summary: dict[str, Any], out_dir: Path, scenario: Any) -> dict[str, Any]:
    """The figures of a run's summary and folder."""
    from fleet.mission import mission_from_scenario
    from fleet.recording import read_recording

    mission = mission_from_scenario(scenario, 0.0)
    states = [r.message for r in read_recording(out_dir / "run.mcap")["RobotState"]]
    ages_ms = [1000.0 * s.target_age_s for s in states
               if s.mode == "running" and s.target_age_s is not None]  # fmt: skip
    links = summary["links"]
    counts = links.get("counts") or {}
    wall_s = summary["sim_wall_time_s"] or scenario.duration_s
    per_robot = [(c["up"]["bytes_in"] + c["down"]["bytes_in"]) / wall_s for c in counts.values()]
    estops = summary.get("estops") or {}
    truth = summary["truth_final"]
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
        "reconnects": reconnects(out_dir / "logs", mission.ring),
    }


def stale_s(states: list[Any], mission: Any) -> dict[str, float]:
    """Per robot, the seconds it went without fresh inputs (the module's docstring)."""
    ring = mission.ring
    fronts = {robot_id: ring[k - 1] for k, robot_id in enumerate(ring)}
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
            elif a.mode == "running" and robot_id != ring[0] and a.front_id != fronts[robot_id]:
                total_s += gap_s  # followed another robot: its front went stale
        out[robot_id] = total_s
    return out


def reconnects(logs: Path, ring: list[str]) -> int:
    """How many times the agents said their router was back after losing it."""
    count = 0
    for robot_id in ring:
        path = logs / f"{robot_id}.log"
        if path.is_file():
            count += sum(1 for line in path.read_text().splitlines() if "router back at" in line)
    return count


def _print(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"fleet bench links: {report['scenario']}, {report['duration_s']:g} s "
                        "runs on emulated WLAN links")  # fmt: skip
    columns = [
        ("profile", "profile", "{}"), ("transport", "transport", "{}"),
        ("settle s", "settle_time_s", "{:.1f}"), ("truth m", "truth_final_m", "{:.3f}"),
        ("stale s", "stale_s_max", "{:.1f}"), ("target age p50/p99 ms", None, ""),
        ("e-stop p50/p99/max ms", None, ""), ("B/s/robot", "bytes_per_s_per_robot", "{:,.0f}"),
        ("reconnects", "reconnects", "{}"),
    ]  # fmt: skip
    for title, *_ in columns:
        table.add_column(title, justify="right")

    def fmt(value: Any, pattern: str) -> str:
        return "—" if value is None else pattern.format(value)

    for r in report["links"]:
        cells = []
        for title, key, pattern in columns:
            if title.startswith("target age"):
                cells.append(f"{fmt(r['target_age_p50_ms'], '{:.0f}')}/"
                             f"{fmt(r['target_age_p99_ms'], '{:.0f}')}")  # fmt: skip
            elif title.startswith("e-stop"):
                keys = ("estop_p50_ms", "estop_p99_ms", "estop_max_ms")
                cells.append("/".join(fmt(r[k], "{:.0f}") for k in keys))
            else:
                cells.append(fmt(r[key], pattern))
        table.add_row(*cells)
    Console(width=160).print(table)
