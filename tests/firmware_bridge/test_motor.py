import math
import time

import pytest
from waiting import eventually

from firmware_bridge.link import LinkState
from firmware_bridge.motor import (
    LoopbackMotorController,
    MotorController,
    SerialMotorController,
    SimPtyMotorController,
    open_motor_controller,
    parse_sim_url,
    read_record,
)
from fleet.errors import FleetError


class FakeClock:
    def __init__(self):
        self.now_s = 100.0

    def __call__(self):
        return self.now_s


def test_the_url_picks_the_backend_and_every_backend_is_a_motor_controller(tmp_path):
    loopback = open_motor_controller("loopback://seed=3")
    assert isinstance(loopback, LoopbackMotorController)
    device = open_motor_controller("/dev/ttyUSB0")
    assert isinstance(device, SerialMotorController)
    assert isinstance(open_motor_controller("socket://127.0.0.1:9"), SerialMotorController)
    pty = open_motor_controller("sim-pty://seed=1")
    try:
        assert isinstance(pty, SimPtyMotorController)
        for backend in (loopback, device, pty):
            # the Protocol checked at run time: every member the agent uses is there
            assert isinstance(backend, MotorController), type(backend).__name__
            assert backend.link_state == LinkState.CLOSED.value
            assert backend.truth() is None if backend is device else backend.truth() is not None
    finally:
        pty.close()


def test_sim_url_options_reach_the_firmware_model(tmp_path):
    record = tmp_path / "r.jsonl"
    scheme, seed, path, config = parse_sim_url(
        f"loopback://seed=7&initial_pose=1.5,-2,0.25&wheel_radius_error=0.02&record={record}"
    )
    assert (scheme, seed, path) == ("loopback", 7, record)
    assert config.initial_pose == (1.5, -2.0, 0.25)
    assert config.wheel_radius_error == 0.02


@pytest.mark.parametrize(
    ("url", "complaint"),
    [
        ("loopback://seed=x", "seed"),
        ("loopback://bogus=1", "bogus"),
        ("loopback://telemetry_hz=50.5", "telemetry_hz"),
        ("loopback://seed", "name=value"),
        ("loopback://seed=1&seed=2", "twice"),
        ("loopback://record=/nonexistent/dir/r.jsonl", "record="),
        ("loopback://record=/tmp", "record="),
    ],
)
def test_a_bad_sim_url_is_refused_naming_the_option(url, complaint):
    with pytest.raises(FleetError, match=complaint):
        parse_sim_url(url)


def test_loopback_handshakes_streams_telemetry_on_its_clock_and_records(tmp_path):
    clock = FakeClock()
    record = tmp_path / "record.jsonl"
    motor = open_motor_controller(f"loopback://seed=1&record={record}", clock=clock)
    states, frames = [], []
    motor.on_state_change = states.append
    motor.on_telemetry = lambda telemetry, arrived: frames.append((telemetry, arrived))
    firmware = motor.open()
    assert firmware.firmware_name and motor.firmware == firmware
    assert states == [LinkState.CONNECTED] and motor.link_state == "connected"
    motor.poll()
    assert frames == []  # no time has passed on its clock
    clock.now_s += 0.1
    motor.poll()
    assert len(frames) == round(0.1 * firmware.telemetry_hz)
    assert frames[-1][0].mcu_time_us == 100_000 and frames[-1][1] == clock.now_s
    for _ in range(10):  # commands more often than the watchdog, as an agent does
        motor.set_wheel_speeds(5.0, 5.0)
        clock.now_s += 0.1
        motor.poll()
    truth = motor.truth()
    assert truth is not None and truth.x_m > 0.1 and abs(truth.y_m) < 0.05
    motor.poll()
    clock.now_s += 0.5  # no command for longer than the watchdog: the firmware brakes
    motor.poll()
    assert motor.truth().v_m_s == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(FleetError, match="non-finite"):
        motor.set_wheel_speeds(math.nan, 0.0)
    motor.set_wheel_speeds(1e6, -1e6)  # clamped to the firmware's limit, never beyond
    motor.stop()
    motor.close()
    lines = read_record(record)
    types = [line["type"] for line in lines]
    # the handshake, its wiring (none: sent anyway, as SerialLink does), then STATS after
    # the handshake and once a second of its clock
    assert types[:3] == ["Hello", "SetWiring", "GetStats"] and types.count("GetStats") == 2
    # the second STATS (at 1.1 s) counts every frame before it: HELLO, SET_WIRING,
    # 2 GET_STATS, 10 commands
    assert motor.mcu_stats is not None
    assert (motor.mcu_stats.boot_count, motor.mcu_stats.frames_rx) == (1, 14)
    assert [t for t in types[3:] if t != "GetStats"] == ["SetWheelSpeeds"] * 11 + ["Stop"]
    limit = firmware.max_wheel_speed_rad_s
    assert lines[-2]["left_rad_s"] == limit and lines[-2]["right_rad_s"] == -limit
    assert lines[3]["mcu_time_us"] == 100_000  # the first command, on the controller's clock


def test_loopback_commands_fail_cleanly_when_closed():
    motor = open_motor_controller("loopback://", clock=FakeClock())
    with pytest.raises(FleetError):
        motor.stop()


def test_sim_pty_runs_the_real_serial_path(tmp_path):
    record = tmp_path / "pty.jsonl"
    motor: MotorController = open_motor_controller(f"sim-pty://seed=2&record={record}")
    frames = []
    motor.on_telemetry = lambda telemetry, arrived: frames.append(telemetry)
    try:
        firmware = motor.open()
        assert firmware.telemetry_hz > 0
        assert eventually(lambda: len(frames) >= 3)
        motor.set_wheel_speeds(2.0, -2.0)
        assert eventually(lambda: abs(motor.truth().w_rad_s) > 0.1)
        motor.stop()
    finally:
        motor.close()
    lines = read_record(record)
    messages = [line["type"] for line in lines]
    assert messages[0] == "Hello" and messages[-1] == "Stop"
    # the command crossed the pty intact: the firmware got exactly what was sent
    sent = [(line["left_rad_s"], line["right_rad_s"]) for line in lines
            if line["type"] == "SetWheelSpeeds"]  # fmt: skip
    assert sent == [(2.0, -2.0)]


def test_the_simulated_mcus_cpu_is_counted_apart_from_the_hosts():
    clock = FakeClock()
    motor = open_motor_controller("loopback://seed=4", clock=clock)
    motor.open()
    motor.set_wheel_speeds(5.0, 5.0)
    before_s, thread_before_s = motor.simulated_cpu_s, time.thread_time()
    for _ in range(50):
        clock.now_s += 0.02  # a tick's physics (twenty 1 ms steps) and its telemetry
        motor.poll()
        motor.set_wheel_speeds(5.0, 5.0)
    simulated_s = motor.simulated_cpu_s - before_s
    # a part of what the thread spent, and not nothing: the physics alone is most of it
    assert 0.0 < simulated_s < time.thread_time() - thread_before_s
    motor.close()
    hardware = open_motor_controller("socket://127.0.0.1:9")
    assert hardware.simulated_cpu_s == 0.0  # a robot's MCU runs on the MCU
