"""The simulated firmware model on its own: dynamics, limits, sensors, watchdog, commands."""

from __future__ import annotations

import dataclasses
import math
import statistics

import pytest

from firmware_bridge.codec import Decoded
from firmware_bridge.messages import (
    Configure,
    Fault,
    FaultCode,
    Hello,
    HelloReply,
    Ping,
    Pong,
    SetWheelSpeeds,
    StatusFlag,
    Stop,
    Telemetry,
)
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.model import FirmwareModel
from fleet import defaults
from fleet.errors import FleetError


def _cmd(model: FirmwareModel, message, seq: int = 1):
    """Hand the model one frame, as a host would: after its handshake (of its version)."""
    if not model.handshaken:
        model.handle(Decoded(0, Hello(model.config.protocol_version)))
    return model.handle(Decoded(seq, message))


def test_same_seed_same_telemetry_other_seed_other_noise():
    def run(seed: int) -> list[Telemetry]:
        m = FirmwareModel(FirmwareConfig(), seed)
        _cmd(m, SetWheelSpeeds(3.0, 4.0))
        return m.advance_to(150_000)

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_wheel_follows_a_first_order_lag():
    cfg = FirmwareConfig(max_wheel_accel_rad_s2=1e9).noiseless()
    m = FirmwareModel(cfg)
    _cmd(m, SetWheelSpeeds(10.0, 10.0))
    m.advance_to(round(cfg.wheel_time_constant_s * 1e6))
    assert m.left.speed_rad_s == pytest.approx(10.0 * (1 - math.exp(-1)), rel=1e-9)


def test_speed_and_acceleration_limits():
    cfg = FirmwareConfig().noiseless()
    m = FirmwareModel(cfg)
    _cmd(m, SetWheelSpeeds(100.0, -100.0))
    m.advance_to(10_000)
    assert m.left.speed_rad_s == pytest.approx(cfg.max_wheel_accel_rad_s2 * 0.01)
    m.advance_to(2_000_000)  # the watchdog would trip; keep it fed
    assert m.status & StatusFlag.WATCHDOG_TRIPPED
    _cmd(m, SetWheelSpeeds(100.0, -100.0))
    for k in range(1, 200):
        _cmd(m, SetWheelSpeeds(100.0, -100.0))
        telemetry = m.advance_to(2_000_000 + k * 10_000)
    assert m.left.speed_rad_s == pytest.approx(cfg.max_wheel_speed_rad_s, rel=1e-6)
    assert m.right.speed_rad_s == pytest.approx(-cfg.max_wheel_speed_rad_s, rel=1e-6)
    assert telemetry[-1].status & StatusFlag.SPEED_LIMITED


def test_encoder_counts_are_quantised_wheel_angle():
    cfg = FirmwareConfig().noiseless()
    m = FirmwareModel(cfg)
    _cmd(m, SetWheelSpeeds(5.0, 2.0))
    telemetry = m.advance_to(100_000)[-1]
    per_rad = cfg.counts_per_rev / math.tau
    assert telemetry.ticks_left == math.floor(m.left.angle_rad * per_rad)
    assert telemetry.ticks_right == math.floor(m.right.angle_rad * per_rad)


def test_systematic_errors_bend_a_nominally_straight_path():
    straight = FirmwareModel(FirmwareConfig().noiseless())
    biased = FirmwareModel(FirmwareConfig(gyro_noise_density_rad_s_sqrt_hz=0.0))
    for m in (straight, biased):
        for k in range(1, 100):
            _cmd(m, SetWheelSpeeds(6.0, 6.0))
            m.advance_to(k * 10_000)
    assert straight.pose.theta_rad == pytest.approx(0.0, abs=1e-12)
    # The left wheel is 1 % larger: the robot turns right although both encoders agree.
    assert biased.pose.theta_rad < -1e-3
    assert biased.ticks() == straight.ticks()


def test_slip_moves_the_robot_without_the_encoders_seeing_it():
    clean_cfg = FirmwareConfig().noiseless()
    slip_cfg = dataclasses.replace(clean_cfg, wheel_slip_std=0.2)
    slipping, clean = FirmwareModel(slip_cfg, seed=1), FirmwareModel(clean_cfg)
    for m in (slipping, clean):
        for k in range(1, 50):
            _cmd(m, SetWheelSpeeds(6.0, 6.0))
            m.advance_to(k * 10_000)
    assert slipping.ticks() == clean.ticks()
    assert slipping.pose.theta_rad != pytest.approx(clean.pose.theta_rad, abs=1e-6)


def test_gyro_noise_bias_and_accelerometer_at_rest():
    cfg = FirmwareConfig()
    m = FirmwareModel(cfg, seed=3)
    frames = m.advance_to(5_000_000)
    gz = [t.gyro_z_rad_s for t in frames]
    expected_std = cfg.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(cfg.telemetry_hz)
    assert statistics.stdev(gz) == pytest.approx(expected_std, rel=0.15)
    assert statistics.fmean(gz) == pytest.approx(m.gyro_bias_rad_s, abs=4 * expected_std)
    # Zero-rate offsets across units: a few °/s, far above the white noise.
    biases = [FirmwareModel(cfg, seed).gyro_bias_rad_s for seed in range(300)]
    assert statistics.stdev(biases) == pytest.approx(cfg.gyro_bias_std_rad_s, rel=0.15)
    assert statistics.fmean(t.accel_z_m_s2 for t in frames) == pytest.approx(9.80665, abs=0.01)


def test_watchdog_trips_exactly_after_its_timeout_in_mcu_time():
    cfg = FirmwareConfig().noiseless()
    m = FirmwareModel(cfg)
    m.advance_to(50_000)
    _cmd(m, SetWheelSpeeds(5.0, 5.0))
    m.advance_to(50_000 + 199_000)
    assert not m.status & StatusFlag.WATCHDOG_TRIPPED and m.left.speed_rad_s > 0
    m.advance_to(50_000 + 200_000)
    assert m.status & StatusFlag.WATCHDOG_TRIPPED
    assert m.left.speed_rad_s == 0.0 and m.right.speed_rad_s == 0.0


def test_stop_configure_ping_hello_and_faults():
    # version 2: a refused CONFIGURE is a FAULT (version 3 answers CONFIGURE_REPLY)
    m = FirmwareModel(FirmwareConfig(protocol_version=2))
    assert _cmd(m, Stop(), seq=4) == []
    telemetry = m.advance_to(10_000)[-1]
    assert telemetry.status & StatusFlag.STOPPED and telemetry.last_command_seq == 4
    assert _cmd(m, Configure(500, 50)) == []
    assert len(m.advance_to(10_000 + 100_000)) == 5  # 50 Hz now
    assert m.hello_reply().watchdog_ms == 500 and m.hello_reply().telemetry_hz == 50
    (fault,) = _cmd(m, Configure(5, 50), seq=8)
    assert fault == Fault(FaultCode.CONFIG_OUT_OF_RANGE, 0x04, 8, m.time_us)
    assert _cmd(m, Ping(77)) == [Pong(77, m.time_us)]
    (reply,) = _cmd(m, Hello(1))
    assert isinstance(reply, HelloReply) and reply.counts_per_rev == 1440
    (fault,) = _cmd(m, SetWheelSpeeds(math.nan, 1.0), seq=9)
    assert fault.code == FaultCode.NON_FINITE_COMMAND and m.left.setpoint_rad_s == 0.0
    (fault,) = _cmd(m, telemetry, seq=10)
    assert fault.code == FaultCode.UNEXPECTED_MESSAGE
    assert [r.seq for r in m.received][-3:] == [1, 9, 10]


def test_motor_fault_holds_the_wheels():
    m = FirmwareModel(FirmwareConfig().noiseless())
    _cmd(m, SetWheelSpeeds(5.0, 5.0))
    m.advance_to(50_000)
    (fault,) = m.set_motor_fault(True)
    assert fault.code == FaultCode.MOTOR_FAULT
    _cmd(m, SetWheelSpeeds(5.0, 5.0))
    telemetry = m.advance_to(100_000)
    assert telemetry[-1].status & StatusFlag.MOTOR_FAULT
    assert telemetry[-1].ticks_left == telemetry[0].ticks_left


def test_counters_wrap_like_the_mcu():
    cfg = FirmwareConfig(initial_time_us=2**32 - 15_000, initial_ticks=(2**31 - 3, 0))
    m = FirmwareModel(cfg.noiseless())
    _cmd(m, SetWheelSpeeds(10.0, 10.0))
    frames = m.advance_to(2**32 + 50_000)
    assert frames[-1].mcu_time_us == 45_000  # sampled every 10 ms from 2³² − 15 ms
    assert frames[-1].ticks_left < 0 < frames[0].ticks_left


@pytest.mark.parametrize(
    "bad",
    [
        {"counts_per_rev": 0},
        {"telemetry_hz": -1.0},
        {"watchdog_s": 0.0},
        {"wheel_time_constant_s": math.nan},
        {"telemetry_hz": 5000.0},
        {"wheel_separation_error": 1.5},
        {"gyro_scale_error": -1.0},
        {"wheel_radius_error": 2.0},
        {"received_log_max": 0},
    ],
)
def test_impossible_configurations_are_refused_with_a_clear_error(bad):
    with pytest.raises(FleetError, match="simulated firmware"):
        FirmwareConfig(**bad)


def test_gyro_scale_error_scales_the_measured_yaw_rate():
    clean = FirmwareConfig().noiseless()
    scaled = dataclasses.replace(clean, gyro_scale_error=0.01)
    rates = []
    for cfg in (clean, scaled):
        m = FirmwareModel(cfg)
        frames = []
        for k in range(1, 60):
            _cmd(m, SetWheelSpeeds(-5.0, 5.0))
            frames += m.advance_to(k * 10_000)
        rates.append(frames[-1].gyro_z_rad_s)
    assert rates[0] > 1.0  # spinning
    assert rates[1] == pytest.approx(1.01 * rates[0], rel=1e-6)


def test_mean_wheel_radius_error_scales_distance_but_not_ticks():
    clean = FirmwareConfig().noiseless()
    bigger = dataclasses.replace(clean, wheel_radius_error=0.005)
    assert bigger.true_left_radius_m == pytest.approx(clean.wheel_radius_m * 1.005)
    models = [FirmwareModel(clean), FirmwareModel(bigger)]
    for m in models:
        for k in range(1, 100):
            _cmd(m, SetWheelSpeeds(6.0, 6.0))
            m.advance_to(k * 10_000)
    assert models[1].ticks() == models[0].ticks()
    assert models[1].pose.x_m == pytest.approx(1.005 * models[0].pose.x_m, rel=1e-9)


def test_the_received_record_is_bounded_to_the_newest_messages():
    m = FirmwareModel(dataclasses.replace(FirmwareConfig(), received_log_max=5))
    for seq in range(1, 21):
        _cmd(m, Ping(seq), seq=seq)
    assert [r.seq for r in m.received] == [16, 17, 18, 19, 20]
    assert FirmwareModel().received.maxlen == defaults.SIM_RECEIVED_LOG_MAX


def test_a_hello_mid_session_starts_a_host_session_only_and_configure_restarts_telemetry():
    m = FirmwareModel(FirmwareConfig().noiseless())
    _cmd(m, SetWheelSpeeds(5.0, 5.0), seq=7)
    m.advance_to(55_000)
    before = (m.left.setpoint_rad_s, m.last_command_us, m.status)
    assert m.last_command_seq == 7
    (reply,) = _cmd(m, Hello(2), seq=0)
    assert isinstance(reply, HelloReply)
    # Wheels, watchdog and flags are untouched; only the old session's command seq is gone.
    assert (m.left.setpoint_rad_s, m.last_command_us, m.status) == before
    assert m.last_command_seq == 0
    # CONFIGURE at 55 ms: the next frame one new period (20 ms) later, then every 20 ms.
    _cmd(m, Configure(200, 50), seq=9)
    frames = m.advance_to(140_000)
    assert [t.mcu_time_us for t in frames] == [75_000, 95_000, 115_000, 135_000]


def test_motor_fault_clears_only_from_the_driver_and_the_wheels_wait_for_a_command():
    m = FirmwareModel(FirmwareConfig().noiseless())
    _cmd(m, SetWheelSpeeds(5.0, 5.0), seq=1)
    m.set_motor_fault(True)
    _cmd(m, SetWheelSpeeds(5.0, 5.0), seq=2)  # acknowledged, not applied
    frame = m.advance_to(30_000)[-1]
    assert frame.last_command_seq == 2 and frame.status & StatusFlag.MOTOR_FAULT
    m.set_motor_fault(False)
    frames = m.advance_to(60_000)
    assert not frames[-1].status & StatusFlag.MOTOR_FAULT
    assert frames[-1].ticks_left == frame.ticks_left  # still at zero until commanded
    _cmd(m, SetWheelSpeeds(5.0, 5.0), seq=3)
    assert m.advance_to(120_000)[-1].ticks_left > frame.ticks_left


def _reference_steps(m: FirmwareModel, end_us: int, rng) -> None:
    """The physics one step at a time through `body_velocity` and `arc_step`, as the model
    computed it before its loop kept the state in local variables (no telemetry)."""
    from fleet.diff_drive import body_velocity
    from fleet.kinematics import arc_step

    cfg = m.config
    step_max = round(cfg.physics_step_s * 1e6)
    while m.time_us < end_us:
        step_us = min(step_max, end_us - m.time_us)
        h = step_us * 1e-6
        m.time_us += step_us
        tripped = m.status & StatusFlag.WATCHDOG_TRIPPED
        if m.time_us - m.last_command_us >= m.watchdog_us and not tripped:
            m._brake()
            m.status |= StatusFlag.WATCHDOG_TRIPPED
            m.watchdog_trips += 1
        lag = 1.0 - math.exp(-h / cfg.wheel_time_constant_s)
        max_change = cfg.max_wheel_accel_rad_s2 * h
        ground = []
        for wheel in (m.left, m.right):
            change = (wheel.setpoint_rad_s - wheel.speed_rad_s) * lag
            wheel.speed_rad_s += max(-max_change, min(max_change, change))
            wheel.angle_rad += wheel.speed_rad_s * h
            slip = rng.gauss(0.0, cfg.wheel_slip_std) if cfg.wheel_slip_std else 0.0
            ground.append(wheel.speed_rad_s * (1.0 + slip))
        v, omega = body_velocity(*ground, m._true_geometry)
        pose = m.pose
        theta = pose.theta_rad
        if v != 0.0 or omega != 0.0:
            pose.x_m, pose.y_m, theta = arc_step(pose.x_m, pose.y_m, theta, v, omega, h)
        pose.theta_rad = math.remainder(theta, math.tau)
        pose.v_m_s, pose.omega_rad_s = v, omega
        m._yaw_integral_rad += omega * h
        m._since_telemetry_us += step_us
        if cfg.gyro_bias_walk_rad_s_sqrt_s:
            m.gyro_bias_rad_s += rng.gauss(0.0, cfg.gyro_bias_walk_rad_s_sqrt_s) * math.sqrt(h)


@pytest.mark.parametrize(
    "overrides",
    [{}, {"wheel_slip_std": 0.02}, {"physics_step_s": 0.0025, "gyro_bias_walk_rad_s_sqrt_s": 0.0}],
)
def test_physics_loop_is_step_by_step_kinematics_to_the_last_bit(overrides):
    """The model's hot loop computes, bit for bit, what `body_velocity` and `arc_step`
    give step by step: wheel lag and acceleration limit, slip, watchdog trips, stops."""
    import random

    cfg = FirmwareConfig(**overrides)
    fast, slow = FirmwareModel(cfg, 7), FirmwareModel(cfg, 7)
    slow_rng = slow._rng
    commands = random.Random(3)
    t_us = 0
    trips = 0
    for k in range(400):
        # chunks of every kind: sub-step, whole steps, a whole tick, past the watchdog
        t_us += commands.choice([1, 7, 999, 1000, 1500, 20_000, 20_000, 333_333])
        fast._physics_until(t_us)
        _reference_steps(slow, t_us, slow_rng)
        state = [
            (m.time_us, m.pose.x_m, m.pose.y_m, m.pose.theta_rad, m.pose.v_m_s,
             m.pose.omega_rad_s, m.left.speed_rad_s, m.right.speed_rad_s, m.left.angle_rad,
             m.right.angle_rad, m.gyro_bias_rad_s, m._yaw_integral_rad,
             m._since_telemetry_us, int(m.status), m.watchdog_trips)
            for m in (fast, slow)
        ]  # fmt: skip
        assert state[0] == state[1], k
        trips = fast.watchdog_trips
        message = SetWheelSpeeds(commands.uniform(-30, 30), commands.uniform(-30, 30))
        if commands.random() < 0.1:
            message = Stop()
        for m in (fast, slow):
            _cmd(m, message, seq=k % 256)
    assert trips > 0 and fast.pose.x_m != 0.0  # the watchdog tripped; the robot moved
