"""An agent started before the router waits for it with its wheels stopped; a router
restart needs no agent or ground-station restart."""

import signal
import subprocess
import sys
from pathlib import Path

from waiting import eventually

from fleet.bus import FleetBus
from fleet.messages import RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command, nowhere_endpoint
from fleet.sim.tcp_relay import TcpRelay
from fleet.zenoh_config import client_config_dict


def _port(endpoint: str) -> int:
    return int(endpoint.rpartition(":")[2])


def test_agent_waits_for_the_router_and_rides_out_its_restart(tmp_path):
    """Everyone reaches the router through a relay standing where it will be: the router
    itself listens on a port of its own choosing, before and after its restart."""
    with TcpRelay(None) as relay:
        _waits_and_rides_out(tmp_path, relay)


def _waits_and_rides_out(tmp_path, relay) -> None:
    router = relay.endpoint
    zenoh = ["--connect", router, "--fleet-id", "rr"]
    scenario = load_scenario("paper-case-1")
    mission = mission_from_scenario(scenario, 0.0)
    (tmp_path / "mission.json").write_text(mission.model_dump_json())
    pose = scenario.robots[0].pose
    record = tmp_path / "r1.jsonl"
    (tmp_path / "r1.toml").write_text(
        robot_config_toml("r1", "rr", motor_url("loopback", 1, pose, record), pose, router)
    )
    states: list[RobotState] = []
    with ChildGroup(tmp_path / "logs") as children:
        agent = children.start(
            "r1", command("robot_agent.cli", "--config", str(tmp_path / "r1.toml"), *zenoh)
        )
        agent.wait_for_line("robot-agent r1: waiting for the router", 60)
        assert not any("connected" in line for line in agent.lines)
        start_router = ["ground_station.cli", "router", "--listen", ANY_PORT_TCP]
        relay.retarget(_port(children.start("router", command(*start_router)).wait_for_router(60)))
        agent.wait_for_line("robot-agent r1: connected", 60)
        children.start(
            "ground",
            command("ground_station.cli", "run", str(tmp_path / "mission.json"), "--no-router",
                    "--start", *zenoh),
        ).wait_for_line("ground-station: ready", 60)  # fmt: skip
        # the monitor into a pipe (as `| tee` would): a plain table once a second
        monitor = children.start("monitor", command("ground_station.cli", "monitor", *zenoh))
        with FleetBus(client_config_dict("local", [router]), "rr") as bus:
            bus.subscribe(bus.keys.robot_states, RobotState, lambda key, s: states.append(s))
            assert eventually(lambda: states and states[-1].mode == "running", 60)
            assert eventually(lambda: sum("fleet: running" in x for x in monitor.lines) >= 2, 60)
            children.children[1].signal(signal.SIGKILL)  # the router, alone
            children.children[1].process.wait(10)
            relay.retarget(None)
            # each says so, with the time; the monitor shows the fleet as last heard
            agent.wait_for_line("robot-agent r1: router lost at ", 60)
            assert f"({router})" in next(x for x in agent.lines if "router lost at" in x)
            said = f"no router at {router}: last heard "

            def said_since():  # the lines from the first that says so (centred titles)
                lines = monitor.lines
                first = next((k for k, x in enumerate(lines) if said in x), None)
                return [] if first is None else lines[first:]

            assert eventually(lambda: any("│ r1 " in x for x in said_since()), 60)
            assert "as last heard: fleet: running" in said_since()[0]
            assert all("running" in x for x in said_since() if "│ r1 " in x)  # not out
            before = states[-1].seq
            again = children.start("router-again", command(*start_router))
            relay.retarget(_port(again.wait_for_router(60)))
            assert eventually(lambda: states[-1].seq > before + 25, 60)
            assert eventually(lambda: states[-1].mode == "running", 60)
            back = agent.wait_for_line("robot-agent r1: router back at ", 60)
            assert back.endswith("s after it was lost") and " UTC, " in back
        assert agent.alive()
    codes = {child.name: child.process.returncode for child in children.children}
    assert codes["r1"] == 0 and codes["ground"] == 0


def test_an_agent_waiting_for_a_router_that_never_comes_stops_on_sigterm(tmp_path):
    router = nowhere_endpoint()  # nothing listens there
    pose = (0.0, 0.0, 0.0)
    record = tmp_path / "r1.jsonl"
    (tmp_path / "r1.toml").write_text(
        robot_config_toml("r1", "nr", motor_url("loopback", 1, pose, record), pose, router)
    )
    with ChildGroup(tmp_path / "logs") as children:
        agent = children.start(
            "r1", command("robot_agent.cli", "--config", str(tmp_path / "r1.toml"))
        )
        agent.wait_for_line("robot-agent r1: waiting for the router", 60)
        assert agent.stop(timeout_s=20) == 0
    lines = record.read_text().splitlines()
    assert '"Hello"' in lines[0] and all('"SetWheelSpeeds"' not in line for line in lines)


LONG_RUNNING = {
    "monitor": ["ground_station.cli", "monitor"],
    "record": ["ground_station.cli", "record", "{tmp}/run.mcap"],
    "ground": ["ground_station.cli", "run", "--no-router"],
    "target": ["ground_station.cli", "target", "--mission", "paper-case-1"],
    "clock": ["fleet.cli", "sim-clock"],
}


def test_every_long_running_command_waiting_for_its_router_stops_on_sigterm(tmp_path):
    """zenoh.open blocks in native code, where no signal handler runs: each command waits
    for it from a thread of its own, says so, and leaves at once (0) when told to stop.
    The commands run side by side, each waiting for a router of its own."""
    with ChildGroup(tmp_path / "logs") as children:
        started = {}
        for name, argv in LONG_RUNNING.items():
            router = nowhere_endpoint()  # nothing listens there
            argv = [a.format(tmp=tmp_path) for a in argv]
            child = children.start(name, command(*argv, "--connect", router, "--fleet-id", "nr"))
            started[name] = (child, router)
        outcome = {}
        for name, (child, router) in started.items():
            said = child.wait_for_line("", 60)  # the first line: it is waiting, and for what
            child.signal(signal.SIGTERM)
            outcome[name] = ("waiting for the router at " + router in said,)
        for child, _ in started.values():
            child.process.wait(10)  # not the group's SIGKILL: it would be a timeout here
    for name, (child, _) in started.items():  # the group has read every line by now
        last = child.lines[-1] if child.lines else ""
        outcome[name] += (child.process.returncode, "stopped while waiting for the router" in last)
    assert outcome == {name: (True, 0, True) for name in LONG_RUNNING}


def test_a_one_shot_command_gives_up_on_an_absent_router_saying_nothing_was_sent(tmp_path):
    router = nowhere_endpoint()
    done = subprocess.run(
        [sys.executable, "-m", "ground_station.cli", "estop", "--connect", router,
         "--wait-s", "0.5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert f"estop NOT sent: no router answered at {router} in 0.5 s" in done.stderr


def test_a_distributed_run_told_to_stop_stops_every_process_it_started(tmp_path):
    """SIGTERM to `fleet sim --distributed` (a CI job cancelled, `timeout`): its children,
    each in a session of its own, would otherwise outlive it."""
    out = tmp_path / "out"
    absent = nowhere_endpoint()  # every child waits for this router
    with ChildGroup(tmp_path / "logs") as children:
        run = children.start("sim", command("fleet.cli", "sim", "paper-case-1", "--distributed",
                                            "--router", absent, "--out", str(out)))  # fmt: skip
        run.wait_for_line("router: ", 60)
        logs = out / "logs"
        started = ["recorder", "ground", "r1", "r2", "r3", "r4", "r5"]

        def all_waiting() -> bool:
            paths = [logs / f"{name}.log" for name in started]
            return all(p.exists() and "waiting for the router" in p.read_text() for p in paths)

        assert eventually(all_waiting, 60)
        pids = _child_pids(run.process.pid)
        assert len(pids) == len(started)
        run.signal(signal.SIGTERM)
        run.process.wait(30)
    assert eventually(lambda: not any(_alive(pid) for pid in pids), 10)


def _child_pids(parent: int) -> list[int]:
    children = Path(f"/proc/{parent}/task/{parent}/children").read_text().split()
    return [int(pid) for pid in children]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"
