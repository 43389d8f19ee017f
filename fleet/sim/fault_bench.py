"""Every fault injected for real and timed: the record of docs/reliability.md.

`fleet bench faults [--json]`. Three parts, each on the real thing:

- **The formation** (in-process simulator, formation time): `paper-case-1` settled, then
  r3 leaves at `LEAVE_AT_S` under each dropout policy (`reform_settle_s`: from the leave
  until the survivors' errors stay below the settle thresholds); and r3 leaving on its way
  in, at `EARLY_LEAVE_AT_S`, and returning at `RETURN_AT_S` under `hold`
  (`rejoin_settle_s`: from the return until the whole ring is settled again).
- **The serial link** (a `SerialLink` to the simulated firmware on a pty; measured by the
  callable the command line passes in, since `fleet` does not import the bridge): the
  device vanishes for `--serial-gone-s` and a new MCU appears on the same path
  (`serial_reconnect_s`: from its appearance to the link connected again, worst of
  `--repeats`); and random, bit-flipped and truncated frames fed to the firmware model and
  the host decoder (fuzz cases, crashes, out-of-limit or non-finite setpoints).
- **The fleet over Zenoh** (wall clock): router, ground station and the five agents of
  `paper-case-1` in real time, loopback motor controllers recording every command, r4
  reaching the router through a TCP relay. In turn: r3 frozen (SIGSTOP) and thawed, r3
  killed (SIGKILL) and started again, r4 partitioned (the relay drops everything) and
  healed; each time `dropout_detect_s` runs from the fault to the first state of its
  successor in the ring naming another robot as its front, and the rejoin from the
  thaw / restart / heal to its successor following it again. The ground station killed
  (detect: until every agent is `waiting`) and a new one started (recover: from its ready
  line until every agent runs again). Then `--repeats` e-stops
  (`estop_latency_ms`: Command published → the last robot's first `estop` state, whose
  stamp is the tick that sent the Stop, as `fleet bench agent` measures it); the router
  killed and a new one started on the port the first was given
  (`router_restart_recover_s`: from the new router's ready line until every robot
  publishes and runs again); then hostile input (`fleet.sim.hostile`) on every key the
  agents and the ground station read, at `--fuzz-hz` for `--fuzz-s`. Last, every process
  is stopped: one that died or exited with an error, other than those killed on purpose,
  is a crash; every wheel command in the firmware records that is non-finite or beyond
  the firmware's limit is counted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import random
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from fleet import defaults
from fleet.cli_args import path_arg
from fleet.errors import FleetError
from fleet.messages import Command
from fleet.mission import mission_from_scenario
from fleet.output import output_folder
from fleet.scenario import Scenario
from fleet.scenario_files import load_scenario
from fleet.signals import termination_unwinds
from fleet.sim import hostile
from fleet.sim.agent_bench.probes import StateWatch
from fleet.sim.agent_bench.runner import START_TIMEOUT_S
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import ANY_PORT_TCP, Child, ChildGroup, command
from fleet.sim.run import simulate_and_judge
from fleet.sim.tcp_relay import TcpRelay
from fleet.zenoh_config import client_config_dict

FLEET_ID = "faults"
SCENARIO = "paper-case-1"
DROPPED, SUCCESSOR = "r3", "r4"  # the robot frozen and killed, and the one that follows it
# (r1 anchors the ring and follows nobody, so the last robot has no successor to watch)
PARTITIONED, PARTITION_SUCCESSOR = "r4", "r5"
# Re-forming is timed from a settled fleet (it settles at about 24 s). Rejoining is timed
# for a robot that dropped out on its way in (at 10 s), so that it comes back away from
# its slot, once the others have settled without it.
LEAVE_AT_S, EARLY_LEAVE_AT_S, RETURN_AT_S, AFTER_S = 40.0, 10.0, 40.0, 40.0
FAULT_TIMEOUT_S = 20.0
# The aims the record is judged against (docs/reliability.md).
AIM_DROPOUT_DETECT_S = 2.0
AIM_ESTOP_MS = 100.0 + 1e3 / defaults.LOOP_HZ  # 100 ms plus one control period

SerialPart = Callable[[Path, int, float, int], dict[str, Any]]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--repeats", type=int, default=3, metavar="N",
        help="e-stops and serial reconnections measured; the worst is reported (default 3)",
    )  # fmt: skip
    parser.add_argument(
        "--fuzz-s", type=float, default=3.0, metavar="S",
        help="how long hostile input floods the running fleet (default 3)",
    )  # fmt: skip
    parser.add_argument(
        "--fuzz-hz", type=float, default=10_000.0, metavar="HZ",
        help="the rate it is aimed at (default 10000)",
    )  # fmt: skip
    parser.add_argument(
        "--serial-fuzz-frames", type=int, default=20_000, metavar="N",
        help="hostile frames fed to the firmware model and the host decoder (default 20000)",
    )  # fmt: skip
    parser.add_argument(
        "--serial-gone-s", type=float, default=1.0, metavar="S",
        help="how long the serial device stays away each time (default 1)",
    )  # fmt: skip
    parser.add_argument(
        "--keep", type=path_arg, default=None, metavar="DIR",
        help="keep the fleet's logs and firmware records in DIR (default: a temporary folder)",
    )  # fmt: skip


# --- the formation, in process ------------------------------------------------------------------
def _with_events(
    scenario: Scenario, policy: str, events: list[dict[str, Any]], end_s: float
) -> Scenario:
    data = scenario.model_dump(mode="json")
    data["formation"]["dropout"] = policy
    data["events"] = events
    data["duration_s"] = end_s
    return Scenario.model_validate(data)


def _settle_s(scenario: Scenario) -> float | None:
    """When the run settled for good (formation time), or None if it never did."""
    settle = float(simulate_and_judge(scenario).metrics.settle_time_s)
    return settle if math.isfinite(settle) else None


def _after(settle_s: float | None, event_s: float) -> float | None:
    return None if settle_s is None else round(max(0.0, settle_s - event_s), 3)


def formation_part(scenario: Scenario) -> dict[str, Any]:
    """reform_settle_s per policy and rejoin_settle_s, in formation time (s); None where
    the formation does not settle again within AFTER_S."""
    baseline = _settle_s(scenario)
    if baseline is None or baseline >= LEAVE_AT_S:
        raise FleetError(f"{scenario.name} does not settle before the leave at {LEAVE_AT_S:g} s")
    leave = [{"at_s": LEAVE_AT_S, "robot_id": DROPPED, "action": "leave"}]
    reform = []
    for policy in ("hold", "redistribute"):
        run = _with_events(scenario, policy, leave, LEAVE_AT_S + AFTER_S)
        reform.append({"policy": policy, "s": _after(_settle_s(run), LEAVE_AT_S)})
    back = [
        {"at_s": EARLY_LEAVE_AT_S, "robot_id": DROPPED, "action": "leave"},
        {"at_s": RETURN_AT_S, "robot_id": DROPPED, "action": "return"},
    ]
    without = _settle_s(_with_events(scenario, "hold", back[:1], RETURN_AT_S))
    if without is None or without >= RETURN_AT_S:
        raise FleetError(f"{scenario.name} without r3 does not settle before {RETURN_AT_S:g} s")
    rejoin = _settle_s(_with_events(scenario, "hold", back, RETURN_AT_S + AFTER_S))
    return {"settle_s": baseline, "reform_settle_s": reform,
            "rejoin_settle_s": _after(rejoin, RETURN_AT_S)}  # fmt: skip


# --- the fleet over Zenoh ---------------------------------------------------------------------
DROPOUTS = ("freeze", "kill", "partition")  # the faults `dropout_detect_s` is the worst of
Action = Literal["start", "stop", "estop", "clear"]


class _Fleet:
    """The running fleet: its children and the watch on its states."""

    def __init__(self, out: Path, children: ChildGroup, watch: StateWatch) -> None:
        self.out, self.children, self.watch = out, children, watch
        self.command_seq = 0

    def child(self, name: str) -> Child:
        return next(c for c in reversed(self.children.children) if c.name == name)

    def wait(self, done: Callable[[], bool], what: str) -> float:
        return self.watch.wait(done, FAULT_TIMEOUT_S, what)

    def follows(self, robot: str, front: str) -> bool:
        return self.watch.front.get(robot) == front and self.watch.mode.get(front) == "running"

    def all_in(self, ring: list[str], mode: str) -> bool:
        return all(self.watch.mode.get(r) == mode for r in ring)

    def command(self, action: Action) -> float:
        self.command_seq += 1
        sent_s = time.time()
        bus = self.watch.bus
        bus.publish(bus.keys.cmd, Command(seq=self.command_seq, stamp_s=sent_s, action=action))
        return sent_s

    def outage(
        self, name: str, inject: Callable[[], object], gone: Callable[[], bool],
        restore: Callable[[], object], back: Callable[[], bool], log: Callable[[str], None],
    ) -> dict[str, float]:  # fmt: skip
        """One fault: from a fleet where `back()` holds, `inject()`, time until `gone()`;
        then `restore()`, time from its return until `back()` holds again."""
        self.wait(back, f"not ready for the {name}")
        log(name)
        t_s = time.monotonic()
        inject()
        detect_s = self.wait(gone, f"the {name} was not noticed") - t_s
        restore()
        t_s = time.monotonic()
        return {
            "detect_s": detect_s,
            "rejoin_s": self.wait(back, f"no recovery from the {name}") - t_s,
        }


def _start_agent(
    fleet: _Fleet, name: str, robot_id: str, index: int, pose: tuple[float, float, float],
    connect: str,
) -> None:  # fmt: skip
    url = motor_url("loopback", index + 1, pose, fleet.out / "firmware" / f"{name}.jsonl")
    config = fleet.out / f"{name}.toml"
    config.write_text(robot_config_toml(robot_id, FLEET_ID, url, pose, connect))
    argv = ["--config", str(config), "--connect", connect, "--fleet-id", FLEET_ID]
    fleet.children.start(name, command("robot_agent.cli", *argv))


def fleet_part(
    out: Path, repeats: int, fuzz_s: float, fuzz_hz: float, log: Callable[[str], None]
) -> dict[str, Any]:
    scenario = load_scenario(SCENARIO)
    (out / "firmware").mkdir(parents=True, exist_ok=True)
    t0_s = time.time()
    mission = mission_from_scenario(scenario, t0_s)
    (out / "mission.json").write_text(mission.model_dump_json(indent=2))
    ring = list(mission.ring)
    poses = {r: scenario.robots[k].pose for k, r in enumerate(ring)}
    result: dict[str, Any] = {}
    on_purpose = {DROPPED, "router", "ground"}  # killed by the bench: not crashes
    with ChildGroup(out / "logs") as children, TcpRelay(None) as relay:
        router = children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TCP)
        ).wait_for_router(START_TIMEOUT_S)
        relay.retarget(int(router.rpartition(":")[2]))  # the partitioned robot's way in
        zenoh_args = ["--connect", router, "--fleet-id", FLEET_ID]
        ground = ["run", str(out / "mission.json"), "--no-router", "--start",
                  "--t0-s", repr(t0_s), *zenoh_args]  # fmt: skip
        children.start("ground", command("ground_station.cli", *ground))
        children.children[-1].wait_for_line("ground-station: ready", START_TIMEOUT_S)
        with StateWatch(router, FLEET_ID) as watch:
            fleet = _Fleet(out, children, watch)
            for k, robot_id in enumerate(ring):
                connect = relay.endpoint if robot_id == PARTITIONED else router
                _start_agent(fleet, robot_id, robot_id, k, poses[robot_id], connect)
            log("starting the fleet")
            watch.wait(
                lambda: fleet.all_in(ring, "running"), START_TIMEOUT_S, "not every agent ran"
            )
            r3 = fleet.child(DROPPED)

            def r3_again() -> None:
                index = ring.index(DROPPED)
                _start_agent(fleet, "r3-again", DROPPED, index, poses[DROPPED], router)

            def ground_again() -> None:
                again = children.start("ground-again", command("ground_station.cli", *ground))
                again.wait_for_line("ground-station: ready", START_TIMEOUT_S)

            def r4_relinked() -> bool:
                return watch.front.get(SUCCESSOR) != DROPPED

            def r4_follows_r3() -> bool:
                return fleet.follows(SUCCESSOR, DROPPED)

            faults = {
                "freeze": fleet.outage(
                    "freeze of r3", lambda: r3.signal(signal.SIGSTOP), r4_relinked,
                    lambda: r3.signal(signal.SIGCONT), r4_follows_r3, log,
                ),
                "kill": fleet.outage(
                    "kill of r3", lambda: r3.signal(signal.SIGKILL), r4_relinked,
                    r3_again, r4_follows_r3, log,
                ),
                "partition": fleet.outage(
                    f"partition of {PARTITIONED}", relay.cut,
                    lambda: watch.front.get(PARTITION_SUCCESSOR) != PARTITIONED,
                    relay.heal, lambda: fleet.follows(PARTITION_SUCCESSOR, PARTITIONED), log,
                ),
                "ground station": fleet.outage(
                    "kill of the ground station",
                    lambda: fleet.child("ground").signal(signal.SIGKILL),
                    lambda: fleet.all_in(ring, "waiting"), ground_again,
                    lambda: fleet.all_in(ring, "running"), log,
                ),
            }  # fmt: skip
            result["faults"] = faults
            log(f"e-stopping {repeats} times")
            estops = []
            for _ in range(repeats):
                with watch.cv:
                    watch.first_estop_s.clear()
                sent_s = fleet.command("estop")
                fleet.wait(lambda: set(ring) <= set(watch.first_estop_s), "no e-stop everywhere")
                estops.append((max(watch.first_estop_s.values()) - sent_s) * 1e3)
                fleet.command("clear")
                fleet.wait(lambda: fleet.all_in(ring, "idle"), "no clear")
                fleet.command("start")
                fleet.wait(lambda: fleet.all_in(ring, "running"), "no start")
            result["estop_ms"] = estops
        # The router alone: killed, and a new one on the same port. A fresh watch (its own
        # session) sees the fleet come back; the relay to r4 reconnects upstream by itself.
        log("restarting the router")
        killed_s = time.monotonic()
        old_router = fleet.child("router")
        old_router.signal(signal.SIGKILL)
        old_router.process.wait(10.0)
        new_router = children.start(
            "router-again", command("ground_station.cli", "router", "--listen", router)
        )
        new_router.wait_for_line("router: ", START_TIMEOUT_S)
        up_s = time.monotonic()
        with StateWatch(router, FLEET_ID) as watch:
            fleet.watch = watch
            recovered = watch.wait(
                lambda: all(watch.arrived_s.get(r, 0.0) > up_s for r in ring)
                and fleet.all_in(ring, "running"),
                FAULT_TIMEOUT_S, "the fleet did not recover from the router restart",
            )  # fmt: skip
            result["router_restart_recover_s"] = recovered - up_s
            result["router_down_s"] = up_s - killed_s  # kill → the new router ready
            log(f"hostile input for {fuzz_s:g} s")
            result["fuzz"] = _fuzz(router, ring, fuzz_s, fuzz_hz)
            fleet.wait(
                lambda: fleet.all_in(ring, "running"),
                "the fleet did not run on after the hostile input",
            )
        dead = [c.name for c in children.children if c.name not in on_purpose and not c.alive()]
        codes = children.stop_all(last=("router-again",))
    crashed = sorted(
        {*dead, *(n for n, code in codes.items() if n not in on_purpose and code != 0)}
    )
    result["crashed"] = crashed
    result["bad_wheel_commands"], result["wheel_setpoints"] = bad_wheel_setpoints(out / "firmware")
    return result


def _fuzz(router: str, ring: list[str], seconds: float, hz: float) -> dict[str, int]:
    from fleet.bus import FleetBus

    rng = random.Random(defaults.SIM_SEED)
    with FleetBus(client_config_dict("local", [router]), FLEET_ID) as bus:
        cases = hostile.cases(rng, bus.keys, ring)
        stop = threading.Event()
        timer = threading.Timer(seconds, stop.set)
        timer.start()
        try:
            sent = hostile.flood(bus, cases, hz, stop)
        finally:
            timer.cancel()
    return {"sent": sent, "kinds": len(cases)}


def bad_wheel_setpoints(records: Path) -> tuple[int, int]:
    """(non-finite or over-limit wheel setpoints, all setpoints) in the firmware records
    (what no robot may ever be sent); FleetError if they hold no wheel command at all."""
    limit = defaults.MAX_WHEEL_SPEED_RAD_S
    bad = total = 0
    for path in sorted(records.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            record = json.loads(line)
            if record.get("type") != "SetWheelSpeeds":
                continue
            for value in (record["left_rad_s"], record["right_rad_s"]):
                total += 1
                bad += not (math.isfinite(value) and abs(value) <= limit)
    if total == 0:
        raise FleetError(f"no wheel commands in the firmware records in {records}")
    return bad, total


# --- the record ---------------------------------------------------------------------------------
def measure(args: argparse.Namespace, serial_part: SerialPart, out: Path) -> dict[str, Any]:
    def log(text: str) -> None:
        print(f"fleet bench faults: {text}", file=sys.stderr, flush=True)

    log("the formation, in process")
    formation = formation_part(load_scenario(SCENARIO))
    log("the serial link")
    serial = serial_part(out / "serial", args.repeats, args.serial_gone_s, args.serial_fuzz_frames)
    fleet = fleet_part(out / "fleet", args.repeats, args.fuzz_s, args.fuzz_hz, log)
    faults = fleet["faults"]
    return {
        "dropout_detect_s": round(max(faults[k]["detect_s"] for k in DROPOUTS), 3),
        "reform_settle_s": formation["reform_settle_s"],
        "rejoin_settle_s": formation["rejoin_settle_s"],
        "router_restart_recover_s": round(fleet["router_restart_recover_s"], 3),
        "serial_reconnect_s": round(max(serial["reconnect_s"]), 3),
        "estop_latency_ms": round(max(fleet["estop_ms"]), 1),
        "fuzz_cases": fleet["fuzz"]["sent"] + serial["fuzz_cases"],
        "fuzz_crashes": len(fleet["crashed"]) + serial["fuzz_crashes"],
        "bad_wheel_commands": fleet["bad_wheel_commands"] + serial["bad_wheel_commands"],
        "details": {
            "faults": {k: {n: round(v, 3) for n, v in f.items()} for k, f in faults.items()},
            "settle_s": formation["settle_s"],
            "router_down_s": round(fleet["router_down_s"], 3),
            "estop_ms": [round(v, 1) for v in fleet["estop_ms"]],
            "serial_reconnect_s": [round(v, 3) for v in serial["reconnect_s"]],
            "zenoh_fuzz_cases": fleet["fuzz"]["sent"],
            "zenoh_fuzz_kinds": fleet["fuzz"]["kinds"],
            "serial_fuzz_cases": serial["fuzz_cases"],
            "crashed": fleet["crashed"],
            "wheel_setpoints_checked": fleet["wheel_setpoints"] + serial["wheel_setpoints"],
        },
    }


def aims_met(record: dict[str, Any]) -> dict[str, bool]:
    return {
        "dropout_detect_s": record["dropout_detect_s"] <= AIM_DROPOUT_DETECT_S,
        "estop_latency_ms": record["estop_latency_ms"] <= AIM_ESTOP_MS,
        "fuzz_crashes": record["fuzz_crashes"] == 0,
        "bad_wheel_commands": record["bad_wheel_commands"] == 0,
    }


def _formation_s(value: float | None) -> str:
    if value is None:
        return f"not settled again within {AFTER_S:g} s of formation time"
    return f"{value:.2f} s of formation time"


def render(record: dict[str, Any]) -> str:
    d = record["details"]
    met = aims_met(record)

    def aim(key: str) -> str:
        return "met" if met[key] else "NOT MET"

    rows = [
        ("fault", "detect", "recover"),
        *(
            (name, f"{f['detect_s']:.3f} s", f"{f['rejoin_s']:.3f} s")
            for name, f in d["faults"].items()
        ),
        ("router restarted", "-", f"{record['router_restart_recover_s']:.3f} s"),
        ("serial device replaced", "-", f"{record['serial_reconnect_s']:.3f} s"),
    ]
    lines = [f"{a:<24} {b:>10} {c:>10}" for a, b, c in rows]
    lines += [
        "",
        f"dropout detected within   {record['dropout_detect_s']:.3f} s (aim ≤ "
        f"{AIM_DROPOUT_DETECT_S:g} s: {aim('dropout_detect_s')})",
        f"e-stop latency, worst     {record['estop_latency_ms']:.1f} ms (aim ≤ "
        f"{AIM_ESTOP_MS:g} ms: {aim('estop_latency_ms')})",
        *(
            f"re-formed ({r['policy']:<12}) {_formation_s(r['s'])}"
            for r in record["reform_settle_s"]
        ),
        f"rejoined and settled      {_formation_s(record['rejoin_settle_s'])}",
        f"fuzz cases                {record['fuzz_cases']:,} ({d['zenoh_fuzz_cases']:,} over "
        f"Zenoh, {d['serial_fuzz_cases']:,} serial frames)",
        f"crashes                   {record['fuzz_crashes']} ({aim('fuzz_crashes')})",
        f"bad wheel commands        {record['bad_wheel_commands']} of "
        f"{d['wheel_setpoints_checked']:,} ({aim('bad_wheel_commands')})",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace, serial_part: SerialPart) -> int:
    if args.repeats < 1 or not args.fuzz_s > 0 or not args.fuzz_hz > 0:
        raise FleetError("--repeats must be at least 1, --fuzz-s and --fuzz-hz positive")
    if args.serial_fuzz_frames < 1 or not args.serial_gone_s >= 0:
        raise FleetError("--serial-fuzz-frames must be at least 1, --serial-gone-s ≥ 0")
    with contextlib.ExitStack() as stack, termination_unwinds():
        if args.keep is not None:
            out = args.keep
            output_folder(out, "--keep folder")
        else:
            out = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fault-bench-")))
        record = measure(args, serial_part, out)
    print(json.dumps(record, indent=2) if args.json else render(record))
    return 0


__all__ = ["add_arguments", "aims_met", "measure", "run"]
