"""A robot's motor controller falls silent (its firmware frozen, the device still there),
then its serial device goes away (its USB cable pulled: here the simulated firmware's pty
disappears with its process) and comes back: each time the agent stops commanding, says
why, and drives on when the controller is back; after the cable it reconnects by itself
and drives on from where its estimate was."""

import math
import os
import signal
import threading

from waiting import eventually

from fleet import defaults
from fleet.bus import FleetBus
from fleet.messages import RobotState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import robot_config_toml
from fleet.sim.processes import ChildGroup, command
from fleet.zenoh_config import client_config_dict

FLEET = "usb"


def test_an_agent_whose_serial_device_goes_waits_and_resumes_when_it_returns(router, tmp_path):
    scenario = load_scenario("paper-case-1")
    mission_path = tmp_path / "mission.json"
    mission_path.write_text(mission_from_scenario(scenario, 0.0).model_dump_json())
    device = tmp_path / "ttyFLEET0"  # the firmware's pty appears here, as a USB device would
    pose = scenario.robots[0].pose
    config = tmp_path / "r1.toml"
    # as a robot is deployed: the loop under SCHED_FIFO where the user may have it
    config.write_text(robot_config_toml("r1", FLEET, str(device), pose, router, 20))
    zenoh = ["--connect", router, "--fleet-id", FLEET]
    latest: list[RobotState] = []
    lock = threading.Lock()

    def on_state(key: str, state: RobotState) -> None:
        with lock:
            latest.append(state)

    def now() -> RobotState | None:
        with lock:
            return latest[-1] if latest else None

    def in_mode(mode: str) -> bool:
        state = now()
        return state is not None and state.mode == mode

    with ChildGroup(tmp_path / "logs") as children:
        firmware = children.start(
            "firmware", command("fleet.cli", "firmware-sim", "--link", str(device), "--seed", "3")
        )
        firmware.wait_for_line(str(device), 60.0)
        children.start(
            "ground", command("ground_station.cli", "run", str(mission_path), "--no-router",
                              *zenoh, "--start"),
        ).wait_for_line("ground-station: ready", 60.0)  # fmt: skip
        agent = children.start("r1", command("robot_agent.cli", "--config", str(config), *zenoh))
        loop = agent.wait_for_line("robot-agent r1: loop ", 60.0)
        assert loop.endswith("loop at SCHED_FIFO priority 20") or "not permitted" in loop
        with FleetBus(client_config_dict("local", [router]), FLEET) as bus:
            bus.subscribe(bus.keys.robot_state("r1"), RobotState, on_state)
            assert eventually(lambda: in_mode("running"), 60.0)
            assert eventually(lambda: (now().v_m_s or 0.0) != 0.0, 30.0)  # driving
            # the MCU hangs: the device stays, its telemetry stops
            os.kill(firmware.process.pid, signal.SIGSTOP)
            try:
                assert eventually(lambda: in_mode("waiting"), 30.0)
                silent = now()
            finally:
                os.kill(firmware.process.pid, signal.SIGCONT)
            assert silent.link == "connected" and silent.v_m_s == 0.0
            assert silent.reason.startswith("motor controller link silent: no telemetry for ")
            timeout = f"s (telemetry_timeout_s {defaults.AGENT_TELEMETRY_TIMEOUT_S:g})"
            assert silent.reason.endswith(timeout), silent.reason
            assert eventually(lambda: in_mode("running"), 30.0)
            children.stop("firmware")  # the cable is pulled
            assert eventually(lambda: in_mode("waiting"), 30.0)
            cut = now()
            assert cut.link != "connected" and cut.reason.startswith("motor controller link")
            assert cut.v_m_s == 0.0 and cut.w_rad_s == 0.0
            # a new MCU (its counters start again from zero) on the same device path
            children.start(
                "firmware-again",
                command("fleet.cli", "firmware-sim", "--link", str(device), "--seed", "4"),
            ).wait_for_line(str(device), 60.0)
            assert eventually(lambda: in_mode("running") and now().link == "connected", 60.0)
            back = now()
    assert cut.x_m is not None and back.x_m is not None
    # the EKF took the new counters as a new baseline: no jump from the old ones
    assert math.hypot(back.x_m - cut.x_m, back.y_m - cut.y_m) < 0.3


def test_a_lockstep_agent_keeps_the_normal_scheduler_and_says_why(router, tmp_path):
    """`realtime_priority` is for wall-clock loops: under --sim-time the motor controller
    opens inside the loop, whose threads would inherit the policy, so it is not applied."""
    from fleet.sim.distributed import motor_url

    pose = (0.0, 0.0, 0.0)
    config = tmp_path / "r1.toml"
    url = motor_url("loopback", 1, pose, tmp_path / "r1.jsonl")
    config.write_text(robot_config_toml("r1", FLEET, url, pose, router, 20))
    argv = ["--config", str(config), "--connect", router, "--fleet-id", FLEET, "--sim-time"]
    with ChildGroup(tmp_path / "logs") as children:
        agent = children.start("r1", command("robot_agent.cli", *argv))
        loop = agent.wait_for_line("robot-agent r1: loop ", 60.0)
    assert loop.endswith("realtime_priority is for wall-clock time, not --sim-time")
