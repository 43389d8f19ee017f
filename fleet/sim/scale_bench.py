"""The fleet's cost as it grows: 5 to 50 robots in lockstep (`fleet bench scale`).

For each fleet size, one lockstep distributed run (`fleet sim --distributed --speedup
max --no-plot`, one process per robot on the loopback backend) of a ring scenario: for
5, 10 and 20 robots the ring `fleet bench agent` flies (static target, radii cycling
through 1.0, 1.8 and 2.6 m), for 50 the built-in `ring-50` (five circles). Each agent
writes its figures from its first tick to its last (`robot-agent --stats-out`). Each
object of `fleets`:

- `cpu_ms_per_agent_tick`: the agents' whole-process CPU time (Zenoh's threads and the
  simulated motor controller included) over their ticks;
- `tick_p50_ms`, `tick_p99_ms`: one tick's compute (the CPU time of the loop's thread);
- `rx_msgs_per_s_per_robot`, `bytes_per_s_per_robot`: the messages (and their payload
  bytes) each agent's session received, per second of simulated time: what it would
  receive flying in real time;
- `router_cpu_percent`: the router's CPU over the run's wall time;
- `lockstep_realtime_factor`: simulated seconds per wall second;
- `agent_rss_mb`: the largest agent's resident memory (in an agent host, its even share
  of the process's);
- `agents_per_process`: 1, or up to N with `--agents-per-process N` (`robot-agent host`:
  each agent's CPU time is then its even share of its process's);
- `settle_time_s` (None: not within the run), `min_separation_m` (the closest two
  robots' bias points came, on their estimates), `min_true_separation_m` (the closest
  two true robots' axle centres came, from the simulated firmwares' truth; the
  documented minimum is twice the bias distance) and `unheard_close_ticks` (agent ticks
  at which a robot within ρ₀ was not heard at full rate: `fleet.roster`'s promise).

`--no-roster` runs the same fleets with every agent hearing every robot's state, the
baseline. `--hosts N --routers 2` spreads each fleet's agents over N network namespaces
and two meshed routers (`fleet.sim.spread_hosts`); `router_cpu_percent` is then both
routers' together. `--repeats N` keeps each figure's best of N runs (the machine is shared).
`--baseline-python PY` runs every second agent in ring order (the other half in the next
repeat, so each robot's place in the ring falls to both) under another Python: another
checkout's environment (`OTHER/.venv/bin/python`), so the build this one would replace
runs in the same fleet at the same time, under the same load. `cpu_ms_per_agent_tick` is
then this build's agents' alone, `baseline_cpu_ms_per_agent_tick` the others', and
`cpu_ratios_to_baseline` each run's ratio of the two; every other figure stays the whole
fleet's (and the best runs of the two halves, kept apart, need not be of one run, so
their quotient is not the ratio). The two halves of the ring do not cost the same (their
places differ), so `cpu_ratio_to_baseline` is the ratios' geometric mean, which cancels
that over an even number of runs (an odd `--repeats` is refused). Every agent then runs
with `python -P`, so the halves differ in their builds alone. On a shared machine a far
steadier comparison than runs one after another.
`--profile` profiles every agent's loop (cProfile: it runs slower, so its figures are
not the others') and prints, per fleet, where the loops' time went, every agent's
profile merged.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from fleet.errors import FleetError
from fleet.sim.quantile import nearest_rank

SIZES = (5, 10, 20, 50)
BUILTIN = {50: "ring-50"}
LOWER_IS_BETTER = (
    "cpu_ms_per_agent_tick", "tick_p50_ms", "tick_p99_ms", "router_cpu_percent",
    "agent_rss_mb",
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sizes", default=",".join(map(str, SIZES)), metavar="N,…",
        help=f"fleet sizes (default {','.join(map(str, SIZES))})",
    )  # fmt: skip
    parser.add_argument(
        "--duration-s", type=float, default=20.0,
        help="simulated seconds of each run (default 20)",
    )  # fmt: skip
    parser.add_argument("--repeats", type=int, default=1, help="runs per size, best kept")
    parser.add_argument(
        "--no-roster", action="store_true",
        help="every agent hears every robot's state (the baseline)",
    )  # fmt: skip
    parser.add_argument(
        "--hosts", type=int, default=0, metavar="N",
        help="each fleet's agents spread over N network namespaces (default 0: the loopback)",
    )  # fmt: skip
    parser.add_argument(
        "--routers", type=int, choices=(1, 2), default=1,
        help="2: a second router meshed with the first, every second host's robots on it",
    )  # fmt: skip
    parser.add_argument(
        "--agents-per-process", type=int, default=1, metavar="N",
        help="up to N agents in one process (`robot-agent host`; default 1: one per robot)",
    )  # fmt: skip
    parser.add_argument(
        "--baseline-python", metavar="PY",
        help="every second agent runs under this Python (another checkout's .venv/bin/python)",
    )  # fmt: skip
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the runs' files here")
    parser.add_argument(
        "--profile", action="store_true",
        help="profile the agents' loops and print where their time went (to stderr)",
    )  # fmt: skip


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise FleetError(f"--sizes {text!r}: fleet sizes separated by commas") from None
    if not sizes or any(n < 2 or n > 200 for n in sizes):
        raise FleetError(f"--sizes {text!r}: each from 2 to 200 robots")
    return sizes


def scenario_of(robots: int, duration_s: float) -> Any:
    from fleet.scenario import Scenario
    from fleet.scenario_files import load_scenario
    from fleet.sim.agent_bench.scenario import ring_scenario

    base = load_scenario(BUILTIN[robots]) if robots in BUILTIN else ring_scenario(robots)
    data = base.model_dump()
    data["duration_s"] = duration_s
    return Scenario.model_validate(data)


def unheard_close_ticks(states: list[Any], rho0_m: float) -> tuple[int, float]:
    """Of recorded lockstep states: the agent ticks at which a robot whose bias point was
    within `rho0_m` was not among those the agent heard at full rate (as its state two
    ticks before listed them: a subscription of tick k takes the states of tick k + 1 on),
    and the closest two bias points came. Without a roster an agent hears everyone."""
    import numpy as np

    from fleet.neighbours import pairs_within

    by_tick: dict[int, dict[str, Any]] = {}
    for state in states:
        if state.sim_tick is not None and state.bias_x_m is not None:
            by_tick.setdefault(state.sim_tick, {})[state.robot_id] = state
    unheard, closest_m = 0, math.inf
    for tick, here in by_tick.items():
        ids = list(here)
        points = np.array([complex(here[r].bias_x_m, here[r].bias_y_m) for r in ids])
        closest_m = min(closest_m, _closest_m(points))
        before = by_tick.get(tick - 2, {})
        for i, j, _gap_m in zip(*pairs_within(points, rho0_m), strict=True):
            mine = before.get(ids[i])  # each pair comes once from each side
            heard = None if mine is None else mine.full_rate_ids
            if heard is not None and ids[j] not in heard:
                unheard += 1
    return unheard, closest_m


def closest_truths_m(truths: list[Any]) -> float:
    """The closest two true robots came (axle centres, m), over the ticks at which two
    or more truths were recorded."""
    import numpy as np

    by_tick: dict[int, dict[str, complex]] = {}
    for truth in truths:
        if truth.sim_tick is not None:
            by_tick.setdefault(truth.sim_tick, {})[truth.robot_id] = complex(truth.x_m, truth.y_m)
    closest = (_closest_m(np.array(list(here.values()))) for here in by_tick.values())
    return min(closest, default=math.inf)


def _closest_m(points: Any) -> float:
    """The least distance between two of these points (complex x + iy); inf for fewer."""
    import numpy as np

    if len(points) < 2:
        return math.inf
    gaps = np.abs(points[:, None] - points[None, :])
    np.fill_diagonal(gaps, math.inf)
    return float(gaps.min())


def baseline_half(robots: int, run_index: int) -> frozenset[str]:
    """The robots a run's baseline Python runs: every second in ring order, from the
    first in even runs and from the second in odd ones."""
    from fleet.scenario import ring_ids

    return frozenset(r for i, r in enumerate(ring_ids(robots)) if i % 2 == run_index % 2)


def measure(
    robots: int, duration_s: float, roster: bool, out_dir: Path, profile: bool = False,
    hosts: int = 0, routers: int = 1, agents_per_process: int = 1,
    baseline_python: str | None = None, run_index: int = 0,
) -> dict[str, Any]:  # fmt: skip
    """One lockstep fleet of `robots` (spread over `hosts` and `routers`, up to
    `agents_per_process` agents in a process; with `baseline_python`, every second agent
    under it, which half by `run_index`); its figures."""
    import contextlib
    import io

    from fleet.sim.distributed import DistributedOptions, run_distributed

    scenario = scenario_of(robots, duration_s)
    baseline = baseline_half(robots, run_index) if baseline_python else frozenset()
    options = DistributedOptions(
        speedup=None, fleet_id="scale", plot=False, roster=roster, agent_stats=True,
        agent_profile=profile, hosts=min(hosts, robots), routers=routers,
        agents_per_process=agents_per_process, baseline_python=baseline_python,
        baseline_robots=baseline,
    )  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):  # it names its router on stdout
        summary = run_distributed(scenario, out_dir, options)
    spread = summary.get("spread") or {}
    if spread.get("why_not"):  # never silently on the loopback
        print(f"bench scale: {robots} robots not spread over hosts ({spread['why_not']}): "
              "every robot on the loopback", file=sys.stderr, flush=True)  # fmt: skip
    return figures(out_dir, robots, duration_s, roster)


def figures(out_dir: Path, robots: int, duration_s: float, roster: bool) -> dict[str, Any]:
    """The figures of one run's files (`measure`, or a run kept with --keep)."""
    from fleet.recording import read_recording

    scenario = scenario_of(robots, duration_s)
    summary = json.loads((out_dir / "summary.json").read_text())
    mission = json.loads((out_dir / "mission.json").read_text())
    loop_hz = float(mission["loop_hz"])
    by_robot = {
        p.name.removesuffix(".stats.json"): json.loads(p.read_text())
        for p in sorted(out_dir.glob("*.stats.json"))
    }  # fmt: skip
    stats = list(by_robot.values())
    if len(stats) != robots or any(s.get("loop") is None for s in stats):
        raise FleetError(f"not every agent wrote its figures; see {out_dir / 'logs'}")
    ticks = sum(int(s["ticks"]) for s in stats)
    if ticks == 0:
        raise FleetError(f"no agent ticked; see {out_dir / 'logs'}")
    cpu = cpu_figures(by_robot, set(summary.get("baseline_robots", [])), out_dir / "logs")
    tick_cpu_ms = [v for s in stats for v in s["tick_cpu_ms"]]
    sim_s = [int(s["ticks"]) / loop_hz for s in stats]
    rx = [s["loop"]["rx_messages"] / t for s, t in zip(stats, sim_s, strict=True) if t > 0]
    rx_bytes = [s["loop"]["rx_bytes"] / t for s, t in zip(stats, sim_s, strict=True) if t > 0]
    wall_s = float(summary["total_wall_time_s"])
    router_cpu = sum(summary.get("router_cpu_s", {}).values())
    recorded = read_recording(out_dir / "run.mcap")
    unheard, closest_m = unheard_close_ticks(
        [r.message for r in recorded.get("RobotState", [])], scenario.control.rho0_m
    )
    true_closest_m = closest_truths_m([r.message for r in recorded.get("SimTruth", [])])
    spread = summary.get("spread") or {}
    return {
        "robots": robots,
        "roster": roster,
        "hosts": spread.get("hosts", 0),
        "routers": spread.get("routers", 1),
        "agents_per_process": max(int(s.get("process_agents", 1)) for s in stats),
        "tick_p50_ms": nearest_rank(tick_cpu_ms, 0.5),
        "tick_p99_ms": nearest_rank(tick_cpu_ms, 0.99),
        "rx_msgs_per_s_per_robot": sum(rx) / len(rx),
        "bytes_per_s_per_robot": sum(rx_bytes) / len(rx_bytes),
        "router_cpu_percent": router_cpu / wall_s * 100.0,
        "lockstep_realtime_factor": summary.get("realtime_factor"),
        "agent_rss_mb": max(float(s["rss_mb"]) for s in stats),
        "settle_time_s": summary.get("settle_time_s"),
        "min_separation_m": closest_m,
        "min_true_separation_m": true_closest_m,
        "unheard_close_ticks": unheard,
        "ticks": ticks,
        **cpu,
    }


def cpu_figures(
    by_robot: dict[str, dict[str, Any]], baseline: set[str], logs: Path
) -> dict[str, Any]:
    """`cpu_ms_per_agent_tick` of the agents not in `baseline` (each agent's figures by
    robot id); with a baseline, its half's too and the run's ratio of the two."""

    def ms_per_tick(stats: list[dict[str, Any]]) -> float:
        ticks = sum(int(s["ticks"]) for s in stats)
        if ticks == 0:
            raise FleetError(f"a half of the fleet never ticked; see {logs}")
        return sum(s["loop"]["cpu_s"] for s in stats) / ticks * 1e3

    subject_ms = ms_per_tick([s for r, s in by_robot.items() if r not in baseline])
    if not baseline:
        return {"cpu_ms_per_agent_tick": subject_ms}
    baseline_ms = ms_per_tick([s for r, s in by_robot.items() if r in baseline])
    return {
        "cpu_ms_per_agent_tick": subject_ms,
        "baseline_cpu_ms_per_agent_tick": baseline_ms,
        "cpu_ratios_to_baseline": [subject_ms / baseline_ms],
        "cpu_ratio_to_baseline": subject_ms / baseline_ms,
    }


def _best(runs: list[dict[str, Any]]) -> dict[str, Any]:
    best = dict(runs[0])
    if "cpu_ratios_to_baseline" in best:
        best["cpu_ratios_to_baseline"] = list(best["cpu_ratios_to_baseline"])
    for run in runs[1:]:
        for key in LOWER_IS_BETTER:
            best[key] = min(best[key], run[key])
        factor = run["lockstep_realtime_factor"]
        if factor is not None and factor > (best["lockstep_realtime_factor"] or 0.0):
            best["lockstep_realtime_factor"] = factor
        best["unheard_close_ticks"] = max(best["unheard_close_ticks"], run["unheard_close_ticks"])
        for key in ("min_separation_m", "min_true_separation_m"):
            best[key] = min(best[key], run[key])
        if "baseline_cpu_ms_per_agent_tick" in run:
            best["baseline_cpu_ms_per_agent_tick"] = min(
                best["baseline_cpu_ms_per_agent_tick"], run["baseline_cpu_ms_per_agent_tick"]
            )
            best["cpu_ratios_to_baseline"] += run["cpu_ratios_to_baseline"]
    if "cpu_ratios_to_baseline" in best:
        best["cpu_ratio_to_baseline"] = statistics.geometric_mean(best["cpu_ratios_to_baseline"])
    best["runs"] = len(runs)
    return best


def run(args: argparse.Namespace) -> int:
    sizes = _sizes(args.sizes)
    if args.repeats < 1:
        raise FleetError(f"--repeats must be 1 or more, not {args.repeats}")
    if not args.duration_s > 2.0:
        raise FleetError(f"--duration-s must be more than 2 s, not {args.duration_s:g}")
    if args.baseline_python is not None:
        if args.repeats % 2:
            raise FleetError(
                f"--baseline-python needs an even --repeats, not {args.repeats}: each half "
                "of the ring runs on each build as often, or the halves' own difference "
                "(about 2 %) stays in the ratio"
            )
        if not Path(args.baseline_python).is_file():
            raise FleetError(f"--baseline-python {args.baseline_python}: no such Python")
        if args.agents_per_process > 1:
            raise FleetError("--baseline-python runs one process per robot: not with "
                             "--agents-per-process")  # fmt: skip
    from fleet.sim.spread_hosts import MAX_HOSTS

    if not 0 <= args.hosts <= MAX_HOSTS:  # a fleet smaller than that: one robot a host
        raise FleetError(f"--hosts must be from 0 to {MAX_HOSTS}, not {args.hosts}")
    fleets = []
    with tempfile.TemporaryDirectory(prefix="fleet-bench-scale-") as tmp:
        root = args.keep or Path(tmp)
        for robots in sizes:
            runs = []
            for k in range(args.repeats):
                out_dir = root / f"{robots}-robots-{k}"
                out_dir.mkdir(parents=True, exist_ok=True)
                print(f"bench scale: {robots} robots, run {k + 1} of {args.repeats}",
                      file=sys.stderr, flush=True)  # fmt: skip
                figures_of_run = measure(
                    robots, args.duration_s, not args.no_roster, out_dir, args.profile,
                    args.hosts, args.routers, args.agents_per_process,
                    args.baseline_python, k,
                )  # fmt: skip
                runs.append(figures_of_run)
                if args.profile:
                    print_profile(out_dir, robots)
            fleets.append(_best(runs))
    if args.json:
        print(json.dumps({"fleets": fleets}, indent=2))
        return 0
    _print_table(fleets)
    return 0


def _print_table(fleets: list[dict[str, Any]]) -> None:
    columns = (
        ("robots", "robots", "{:d}"), ("cpu_ms_per_agent_tick", "CPU ms/tick", "{:.2f}"),
        ("tick_p50_ms", "tick p50 ms", "{:.2f}"), ("tick_p99_ms", "tick p99 ms", "{:.2f}"),
        ("rx_msgs_per_s_per_robot", "rx msg/s", "{:.0f}"),
        ("bytes_per_s_per_robot", "rx kB/s", "{:.1f}"),
        ("router_cpu_percent", "router %", "{:.0f}"),
        ("lockstep_realtime_factor", "× real time", "{:.2f}"),
        ("agent_rss_mb", "RSS MB", "{:.0f}"), ("settle_time_s", "settle s", "{}"),
        ("min_separation_m", "closest m", "{:.2f}"),
        ("min_true_separation_m", "true closest m", "{:.2f}"),
        ("unheard_close_ticks", "unheard", "{:d}"),
    )  # fmt: skip
    if any("cpu_ratio_to_baseline" in fleet for fleet in fleets):
        columns += (
            ("baseline_cpu_ms_per_agent_tick", "baseline ms/tick", "{:.2f}"),
            ("cpu_ratio_to_baseline", "× baseline", "{:.3f}"),
        )  # fmt: skip
    print(" | ".join(title for _key, title, _fmt in columns))
    for fleet in fleets:
        cells = []
        for key, _title, fmt in columns:
            value = fleet.get(key)
            if key == "bytes_per_s_per_robot":
                value = value / 1e3
            cells.append("—" if value is None else fmt.format(value))
        print(" | ".join(cells))


def print_profile(out_dir: Path, robots: int, top: int = 30) -> None:
    """Every agent's loop profile of one run, merged: the functions that took the most
    time of their own, and the per-tick share of each (to stderr)."""
    import pstats

    paths = sorted(out_dir.glob("*.prof"))
    if not paths:
        raise FleetError(f"no agent wrote a profile; see {out_dir / 'logs'}")
    merged = pstats.Stats(str(paths[0]), stream=sys.stderr)
    for path in paths[1:]:
        merged.add(str(path))
    print(f"--- {robots} robots: the agents' loops, {len(paths)} profiles merged ---",
          file=sys.stderr)  # fmt: skip
    merged.sort_stats("tottime").print_stats(top)
    merged.sort_stats("cumulative").print_stats(top)
