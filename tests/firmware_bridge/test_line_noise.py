"""Line noise on the simulated serial link: damaged frames are caught by the protocol and
counted, the good ones get through, in both directions."""

import pytest

from firmware_bridge.codec import StreamDecoder, encode
from firmware_bridge.messages import SetWheelSpeeds
from firmware_bridge.motor import LoopbackMotorController
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.line_noise import KINDS, LineNoise
from fleet.errors import FleetError


def test_no_noise_changes_nothing_and_full_noise_damages_every_frame():
    frame = encode(SetWheelSpeeds(1.0, -1.0), 7)
    assert LineNoise(0.0, 1).apply(frame) == frame
    noisy = LineNoise(0.999, 1)
    outputs = [noisy.apply(frame) for _ in range(3000)]
    assert sum(out != frame for out in outputs) > 2990
    assert set(noisy.damaged) == set(KINDS)
    assert min(noisy.damaged.values()) > 800  # the three kinds about equally often


def test_the_same_seed_damages_the_same_frames():
    frame = encode(SetWheelSpeeds(0.5, 0.5), 1)
    a, b = LineNoise(0.1, 3), LineNoise(0.1, 3)
    assert [a.apply(frame) for _ in range(500)] == [b.apply(frame) for _ in range(500)]


def test_the_decoder_keeps_every_good_frame_and_counts_the_damaged_ones():
    noise = LineNoise(0.05, 11)
    decoder = StreamDecoder()
    frames = [encode(SetWheelSpeeds(k * 0.01, -k * 0.01), k & 0xFF) for k in range(2000)]
    clean = StreamDecoder()  # what each frame decodes to on a quiet line (float32 fields)
    sent = [d.message for frame in frames for d in clean.feed(frame)]
    assert len(sent) == len(frames)
    got = []
    for frame in frames:
        got += [d.message for d in decoder.feed(noise.apply(frame))]
    damaged = sum(noise.damaged.values())
    assert 50 < damaged < 150
    assert all(message in sent for message in got)  # nothing made up
    # a flip of a delimiter or garbage can take a neighbour with it: at most two per fault
    assert len(sent) - 2 * damaged <= len(got) <= len(sent) - damaged // 2
    assert decoder.stats.rejected_total > 0


def test_a_loopback_controller_on_a_noisy_line_keeps_driving_on_the_good_frames():
    now = [0.0]
    motor = LoopbackMotorController(FirmwareConfig(frame_fault_rate=0.01), seed=5,
                                    clock=lambda: now[0])  # fmt: skip
    telemetry = []
    motor.on_telemetry = lambda message, _t: telemetry.append(message)
    motor.open()
    for k in range(3000):  # 60 s at 50 Hz
        now[0] = k * 0.02
        motor.poll()
        motor.set_wheel_speeds(2.0, 2.0)
    received = [r for r in motor.model.received if isinstance(r.message, SetWheelSpeeds)]
    assert 2900 < len(received) < 3000  # about 1 % lost on the way to the MCU
    assert 5400 < len(telemetry) < 6000  # 100 Hz telemetry, about 1 % lost on the way back
    assert sum(motor.noise.damaged.values()) > 50


def test_a_fault_rate_outside_0_to_1_is_refused():
    with pytest.raises(FleetError, match="frame_fault_rate"):
        FirmwareConfig(frame_fault_rate=1.0)
    with pytest.raises(FleetError, match="frame_fault_rate"):
        FirmwareConfig(frame_fault_rate=-0.1)
