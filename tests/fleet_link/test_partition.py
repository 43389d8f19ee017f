"""One robot partitioned from the rest, in real time: its link to the router goes silent,
then heals. The robot stops within its timeouts, the others re-link the ring over it, and
on heal it rejoins, in the fleet's state as it changed meanwhile (the operator stopped it
while it was cut off: a command it never heard).

The partitioned agent runs in a network namespace of its own, joined to the router by a
veth pair whose link is taken down and up. That needs root, which CI is: as root a
namespace that cannot be made fails the test; elsewhere it is skipped, saying why.
"""

import contextlib
import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
from waiting import eventually

from fleet.bus import FleetBus
from fleet.messages import Command, RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim import netns
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import ChildGroup, command
from fleet.zenoh_config import client_config_dict

FLEET = "part"
RING = ["r1", "r2", "r3", "r4", "r5"]


class Watch:
    """The newest state of every robot, and r4's front over time (wall-clock stamped)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latest: dict[str, RobotState] = {}
        self.fronts: list[tuple[float, str | None]] = []

    def on_state(self, key: str, state: RobotState) -> None:
        with self.lock:
            self.latest[state.robot_id] = state
            if state.robot_id == "r4":
                self.fronts.append((time.monotonic(), state.front_id))

    def mode(self, robot_id: str) -> str | None:
        with self.lock:
            state = self.latest.get(robot_id)
            return None if state is None else state.mode

    def fresh_since(self, robot_id: str, unix_s: float) -> str | None:
        """Its mode, if its newest state was stamped after `unix_s`."""
        with self.lock:
            state = self.latest.get(robot_id)
            return state.mode if state is not None and state.stamp_s > unix_s else None

    def front_of_r4(self) -> str | None:
        with self.lock:
            return self.fronts[-1][1] if self.fronts else None


@dataclass
class Partition:
    """How the partitioned robot reaches the router, and how its link is cut."""

    router: str  # what everyone else connects to
    endpoint: str  # what the partitioned robot connects to
    wrap: Callable[[list[str]], list[str]]  # how its agent is started
    cut: Callable[[], None]
    heal: Callable[[], None]


def _needs_namespaces() -> None:
    """As root (as in CI) a veth link must be cut for real; elsewhere the test cannot run."""
    why_not = netns.missing()
    if why_not is not None:
        if os.geteuid() == 0:
            pytest.fail(f"{why_not}: as root (as in CI) the cut link must be tested")
        pytest.skip(f"{why_not}: the test cuts a veth link (CI runs it as root)")


@pytest.fixture
def partition(tmp_path) -> Iterator[Partition]:
    _needs_namespaces()
    with netns.VethNamespace() as ns, _router(tmp_path, ["127.0.0.1", ns.host_ip]) as bound:
        yield Partition(bound["127.0.0.1"], bound[ns.host_ip], ns.wrap, ns.cut, ns.heal)


@contextlib.contextmanager
def _router(tmp_path, hosts: list[str]) -> Iterator[dict[str, str]]:
    """A router listening on a port of the system's choice on each of `hosts`; yields the
    endpoint it got on each."""
    with ChildGroup(tmp_path / "router-logs") as children:
        argv = ["router", *(arg for host in hosts for arg in ("--listen", f"tcp/{host}:0"))]
        bound = children.start("router", command("ground_station.cli", *argv)).wait_for_endpoints(
            60.0
        )
        yield {host: next(e for e in bound if e.startswith(f"tcp/{host}:")) for host in hosts}


def test_a_partitioned_robot_stops_the_others_relink_and_it_rejoins_on_heal(partition, tmp_path):
    scenario = load_scenario("paper-case-1")
    mission = mission_from_scenario(scenario, time.time())
    mission_path = tmp_path / "mission.json"
    mission_path.write_text(mission.model_dump_json())
    router = partition.router
    zenoh = ["--fleet-id", FLEET]
    watch = Watch()
    with ChildGroup(tmp_path / "logs") as children:
        children.start(
            "ground", command("ground_station.cli", "run", str(mission_path), "--no-router",
                              "--connect", router, *zenoh, "--start"),
        ).wait_for_line("ground-station: ready", 60.0)  # fmt: skip
        for k, robot_id in enumerate(RING):
            pose = scenario.robots[k].pose
            record = tmp_path / f"{robot_id}.jsonl"
            endpoint = partition.endpoint if robot_id == "r3" else router
            wrap = partition.wrap if robot_id == "r3" else (lambda argv: argv)
            config = tmp_path / f"{robot_id}.toml"
            config.write_text(robot_config_toml(
                robot_id, FLEET, motor_url("loopback", k + 1, pose, record), pose, endpoint
            ))  # fmt: skip
            argv = command("robot_agent.cli", "--config", str(config), *zenoh)
            children.start(robot_id, wrap(argv))
        for child in children.children[1:]:
            child.wait_for_line(f"robot-agent {child.name}: connected", 60.0)
        with FleetBus(client_config_dict("local", [router]), FLEET) as bus:
            bus.subscribe(bus.keys.robot_states, RobotState, watch.on_state)
            assert eventually(lambda: all(watch.mode(r) == "running" for r in RING), 60.0)
            assert eventually(lambda: watch.front_of_r4() == "r3", 10.0)
            partition.cut()
            cut_s = time.monotonic()
            assert eventually(lambda: watch.front_of_r4() == "r2", 10.0)
            relinked_s = next(t for t, front in watch.fronts if t > cut_s and front == "r2")
            assert all(watch.mode(r) == "running" for r in RING if r != "r3")
            # the partition lasts until the router has given r3 up (its lease ran out) and
            # r3's own target timeout has long passed
            alive_r3 = bus.keys.alive_robot("r3")
            assert eventually(lambda: alive_r3 not in bus.liveliness_present(alive_r3), 10.0)
            outlasted_s = cut_s + 3 * mission.target_timeout_s + 0.5
            # meanwhile the operator stops r3: the ground station's status says so
            bus.publish(bus.keys.cmd, Command(seq=1, stamp_s=time.time(), action="stop",
                                              robot_id="r3"))  # fmt: skip
            assert eventually(lambda: time.monotonic() > outlasted_s, 10.0)
            partition.heal()
            healed_unix_s = time.time()
            # back, r3 asks for the fleet status again and takes what it missed
            assert eventually(lambda: watch.fresh_since("r3", healed_unix_s) == "stopped", 30.0)
            bus.publish(bus.keys.cmd, Command(seq=2, stamp_s=time.time(), action="start",
                                              robot_id="r3"))  # fmt: skip
            assert eventually(lambda: watch.fresh_since("r3", healed_unix_s) == "running", 30.0)
            assert eventually(lambda: watch.front_of_r4() == "r3", 10.0)
        codes = children.stop_all()
    assert set(codes.values()) == {0}, codes
    # the others noticed within 2 s (wall clock, on a loaded machine too)
    assert relinked_s - cut_s < 2.0
    # r3, cut off, stopped by itself: its firmware got a run of zero-speed commands (target
    # stale) between driving before the cut and driving after the heal
    lines = [json.loads(line) for line in (tmp_path / "r3.jsonl").read_text().splitlines()]
    commands = [line for line in lines if line["type"] in ("SetWheelSpeeds", "Stop")]
    driving = [not zero(line) for line in commands]
    first_drive = driving.index(True)
    last_drive = len(driving) - 1 - driving[::-1].index(True)
    streak = longest_run(driving[first_drive:last_drive], False)
    assert streak >= 20  # at least 0.4 s of 50 Hz commands, all zero


def zero(line):
    return line["type"] == "Stop" or (line["left_rad_s"] == 0.0 and line["right_rad_s"] == 0.0)


def longest_run(flags, value):
    best = run = 0
    for flag in flags:
        run = run + 1 if flag == value else 0
        best = max(best, run)
    return best


def test_a_session_whose_router_went_silent_closes_without_an_error(tmp_path, capfd):
    """A process that ends while its link is cut (as the last stall of a WLAN run can
    catch an agent): Zenoh gives up closing the session after its own timeout, and the
    process, its work done, must not fail for that."""
    from fleet.messages import TargetState

    _needs_namespaces()
    with netns.VethNamespace() as ns, ChildGroup(tmp_path / "logs") as children:
        argv = ns.wrap(command("ground_station.cli", "router", "--listen", f"tcp/{ns.ns_ip}:0"))
        endpoint = children.start("router", argv).wait_for_endpoints(60.0)[0]
        bus = FleetBus(client_config_dict("local", [endpoint]), FLEET).open()
        bus.declare_stream(bus.keys.target, TargetState, realtime=True)  # never blocks
        target = TargetState(
            seq=1, stamp_s=time.time(), x_m=0.0, y_m=0.0, vx_m_s=0.0, vy_m_s=0.0, source="model"
        )
        ns.cut()  # silence: no reset, the router simply unreachable
        for _ in range(5000):  # queued for a link that takes nothing any more
            bus.publish(bus.keys.target, target)
        # closed within the lease, while the session still has its router: Zenoh cannot
        # flush what is queued and gives up after its close timeout (10 s), which raised
        # zenoh.ZError out of close() before (this line); a lease that ran out first (a
        # slow machine) leaves nothing to flush, and the close is quick. Near the timeout
        # Zenoh may also end the close without an error (one clean-clone run: 10.05 s)
        closing_s = time.monotonic()
        bus.close()
        took_s = time.monotonic() - closing_s
    said = capfd.readouterr().err
    # what was said is said only of a close that gave up, at Zenoh's timeout
    if "the Zenoh session did not close cleanly" in said:
        assert took_s > 5.0, (took_s, said)
