"""The live Foxglove view, measured: its process's CPU, the bytes a viewer and a recording take.

`fleet bench view [--json]`. For each fleet size (`--sizes`, default 5 and 50) a router
(`ground-station router`), the view (`ground-station view --view-hz 20`, the measured
process) and a recorder (`ground-station record`, which writes the fleet's keys and the
view's frames) run on this machine in real time, and this process plays the fleet: every
robot's `RobotState` and `SimTruth` and the target at 50 Hz (robots turning on their
circles), the mission once a second. One headless viewer (`benchmarks.foxglove_client`)
subscribes to every channel the view advertises. Once the view draws every robot, for
`--seconds`:

- `view_cpu_percent`: the view process's utime + stime (every thread: Zenoh ingest,
  validation, building the frames, serving) from /proc over the window / the window × 100
  (100 % is one core);
- `live_bytes_per_s`: what the viewer read (every WebSocket frame's length) / the window;
- `mcap_bytes_per_hour`: the recording's growth over the window (it flushes once a
  second) × 3600 / the window: the fleet's keys and the view's frames together;
- `view_cpu_by_thread_percent`: the same CPU split by the view's threads (`thread_cpu_s`):
  Python (validation, building), Zenoh's runtime (ingest), the SDK's server;
- `viewer_messages_per_s`: the messages the viewer read / the window;
- `player_late_max_s`: how late the stand-in fleet started its worst tick in the window
  (well under its 20 ms period, or it sent less than a fleet would and the view's figure
  is too low).

Aims: the view at most 6 % of a core at 5 robots and 25 % at 50.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from benchmarks.foxglove_client import ViewClient
from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.messages import RobotState, SimTruth, TargetState
from fleet.mission import mission_from_scenario
from fleet.pacing import Pacer
from fleet.sim.agent_bench.probes import cpu_time_s, stat_cpu_s
from fleet.sim.agent_bench.scenario import ring_scenario
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command
from fleet.zenoh_config import client_config_dict

AIMS_PERCENT = {5: 6.0, 50: 25.0}
FLEET_HZ = 50.0  # how often each robot's state and truth, and the target, are published
VIEW_HZ = 20.0
FLEET_ID = "viewbench"
START_S = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sizes", type=lambda t: [int(x) for x in t.split(",") if x], default=[5, 50],
        metavar="N,N,…", help="fleet sizes (default 5,50)",
    )  # fmt: skip
    parser.add_argument(
        "--seconds", type=float, default=20.0, metavar="S",
        help="measured window per size, once the view draws every robot (default 20)",
    )  # fmt: skip


class FleetPlayer:
    """This process's stand-in fleet: states, truths and the target at `FLEET_HZ`."""

    def __init__(self, bus: FleetBus, robots: int) -> None:
        self.bus = bus
        scenario = ring_scenario(robots)
        self.mission = mission_from_scenario(scenario, time.time())
        self.radii_m = list(self.mission.formation.radii_m)
        self.stop = threading.Event()
        self.pacer = Pacer()
        # `measuring`: set by the bench when its window opens; the lateness is written by
        # the player's thread alone
        self.measuring = False
        self.window_late_max_s = 0.0  # how late a tick started, worst, while measuring
        self.thread = threading.Thread(target=self._run, name="fleet-player", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        bus, keys, ring = self.bus, self.bus.keys, self.mission.ring
        # as a real-time fleet sends them: the agents' streams and the ground station's
        bus.declare_stream(keys.target, TargetState, realtime=True)
        for robot_id in ring:
            bus.declare_stream(keys.robot_state(robot_id), RobotState, realtime=True)
            bus.declare_stream(keys.truth(robot_id), SimTruth, realtime=True)
        last_mission_s = -math.inf
        seq = 0
        while self.pacer.wait(1.0 / FLEET_HZ, self.stop):
            if self.measuring:
                self.window_late_max_s = max(self.window_late_max_s, self.pacer.lateness_s)
            now_s = time.time()
            if now_s - last_mission_s >= 1.0:
                bus.publish(keys.mission, self.mission)
                last_mission_s = now_s
            target = TargetState(
                seq=seq, stamp_s=now_s, x_m=0.0, y_m=0.0, vx_m_s=0.0, vy_m_s=0.0, source="model"
            )
            bus.publish(keys.target, target)
            for k, robot_id in enumerate(ring):
                phase = 2 * math.pi * k / len(ring) + 0.2 * (now_s - self.mission.t0_s)
                r = self.radii_m[k]
                x, y = r * math.cos(phase), r * math.sin(phase)
                heading = math.remainder(phase + math.pi / 2, math.tau)
                state = RobotState(
                    robot_id=robot_id, seq=seq, stamp_s=now_s, x_m=x, y_m=y, theta_rad=heading,
                    bias_x_m=x, bias_y_m=y, phase_rad=math.remainder(phase, math.tau),
                    radius_m=r, v_m_s=0.2 * r, w_rad_s=0.2, mode="running", reason="",
                    front_id=ring[k - 1] if k else None, target_age_s=0.0, link="connected",
                    rejected=0, deadline_misses=0,
                )  # fmt: skip
                truth = SimTruth(
                    robot_id=robot_id, stamp_s=now_s, x_m=x, y_m=y, theta_rad=heading,
                    v_m_s=0.2 * r, w_rad_s=0.2,
                )  # fmt: skip
                bus.publish(keys.robot_state(robot_id), state)
                bus.publish(keys.truth(robot_id), truth)
            seq += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)


def measure(robots: int, seconds: float, root: Path) -> dict[str, Any]:
    """One fleet size: the view's CPU, the viewer's bytes, the recording's growth."""
    out = root / f"view-{robots}"
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "run.mcap"
    with ChildGroup(out / "logs") as children, contextlib.ExitStack() as stack:
        router = children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TCP)
        ).wait_for_router(START_S)
        zenoh = ["--connect", router, "--fleet-id", FLEET_ID]
        view_args = ["view", *zenoh, "--view-listen", "127.0.0.1:0", "--view-hz", repr(VIEW_HZ)]
        view = children.start("view", command("ground_station.cli", *view_args))
        url = view.wait_for_line("view: ws://", START_S).split()[1]
        recorder = children.start(
            "recorder", command("ground_station.cli", "record", str(recording), *zenoh)
        )
        recorder.wait_for_line("recording: ", START_S)
        bus = stack.enter_context(FleetBus(client_config_dict("local", [router]), FLEET_ID))
        player = FleetPlayer(bus, robots)
        player.start()
        stack.callback(player.close)
        wanted = {f"/fleet/robot/{r}/errors" for r in player.mission.ring}
        viewer = stack.enter_context(ViewClient(url, keep=False))  # counts, keeps nothing
        viewer.wait_for(lambda c: wanted <= c.topics(), START_S)
        viewer.wait_for(lambda c: c.messages_read > 10 * robots, START_S)
        pid = view.process.pid
        cpu0, bytes0, size0 = cpu_time_s(pid), viewer.bytes_read, _size(recording)
        threads0, messages0, wall0 = thread_cpu_s(pid), viewer.messages_read, time.monotonic()
        player.measuring = True  # the player's lateness within the window only
        time.sleep(seconds)  # the measured window: nothing to wait for but time
        cpu1, bytes1, size1 = cpu_time_s(pid), viewer.bytes_read, _size(recording)
        threads1, messages1 = thread_cpu_s(pid), viewer.messages_read
        wall_s = time.monotonic() - wall0
        return {
            "robots": robots,
            "percent": 100.0 * (cpu1 - cpu0) / wall_s,
            "by_thread_percent": {
                kind: 100.0 * (threads1[kind] - threads0[kind]) / wall_s for kind in threads1
            },
            "live_bytes_per_s": (bytes1 - bytes0) / wall_s,
            "mcap_bytes_per_hour": (size1 - size0) * 3600.0 / wall_s,
            "viewer_messages_per_s": (messages1 - messages0) / wall_s,
            "player_late_max_s": player.window_late_max_s,
        }


def thread_cpu_s(pid: int) -> dict[str, float]:
    """utime + stime of a process's threads, summed by what they are: `python` (the
    interpreter's threads: validation, building the frames), `zenoh` (its runtime: rx, tx,
    net, app), `server` (the SDK's tokio workers: encoding, serving), `other`."""
    out = {"python": 0.0, "zenoh": 0.0, "server": 0.0, "other": 0.0}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name, seconds = stat_cpu_s(Path(f"/proc/{pid}/task/{tid}/stat"))
        except FileNotFoundError:
            continue  # a thread that ended meanwhile
        if name.startswith("python") or name.startswith("Thread"):
            kind = "python"
        elif name.split("-")[0] in ("rx", "tx", "net", "app", "acc"):
            kind = "zenoh"
        elif name.startswith("tokio"):
            kind = "server"
        else:
            kind = "other"
        out[kind] += seconds
    return out


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


def run(args: argparse.Namespace) -> int:
    if not args.sizes or min(args.sizes) < 1:
        raise FleetError("--sizes needs fleet sizes of at least one robot")
    if not args.seconds > 0:
        raise FleetError("--seconds must be positive")
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        for robots in args.sizes:
            print(f"fleet bench view: {robots} robots …", file=sys.stderr, flush=True)
            results.append(measure(robots, args.seconds, Path(tmp)))

    def per_size(key: str, name: str = "value") -> list[dict[str, float]]:
        return [{"robots": r["robots"], name: r[key]} for r in results]

    report = {
        "view_cpu_percent": per_size("percent", "percent"),
        "live_bytes_per_s": per_size("live_bytes_per_s"),
        "mcap_bytes_per_hour": per_size("mcap_bytes_per_hour"),
        "view_cpu_by_thread_percent": per_size("by_thread_percent", "percent"),
        "viewer_messages_per_s": per_size("viewer_messages_per_s"),
        # the stand-in fleet's worst lateness in the window: well under its 20 ms period,
        # or it sent fewer messages than a fleet would and the view's figure is too low
        "player_late_max_s": per_size("player_late_max_s"),
        "seconds": args.seconds,
        "view_hz": VIEW_HZ,
        "fleet_hz": FLEET_HZ,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"fleet bench view: {VIEW_HZ:g} Hz frames, one viewer, {args.seconds:g} s")
    columns = ("robots", "view CPU (% of a core)", "aim", "Python / Zenoh / server",
               "live kB/s", "MCAP MB/hour")  # fmt: skip
    for column in columns:
        table.add_column(column)
    for r in results:
        aim = AIMS_PERCENT.get(r["robots"])
        met = "" if aim is None else f"≤ {aim:g} % ({'met' if r['percent'] <= aim else 'NOT met'})"
        split = r["by_thread_percent"]
        table.add_row(
            str(r["robots"]), f"{r['percent']:.1f}", met,
            f"{split['python']:.1f} / {split['zenoh']:.1f} / {split['server']:.1f}",
            f"{r['live_bytes_per_s'] / 1e3:.1f}", f"{r['mcap_bytes_per_hour'] / 1e6:.0f}",
        )  # fmt: skip
    Console().print(table)
    return 0
