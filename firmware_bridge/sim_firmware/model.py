"""The simulated motor controller's physics, sensors and command handling. Pure and seeded.

Time is the MCU's own clock in integer microseconds, advanced only by `advance_to`, so the
model runs identically under a real-time pty server, a benchmark or a test. It keeps the
robot's true pose (never sent over the protocol) and records every message it received.
"""

from __future__ import annotations

import collections
import math
import random
from dataclasses import dataclass, field

from firmware_bridge.codec import Decoded, StreamDecoder
from firmware_bridge.messages import (
    FAULT_REPLIES_PER_S,
    FAULT_REPLY_BURST,
    U16_MAX,
    Configure,
    Fault,
    FaultCode,
    GetStats,
    Hello,
    HelloReply,
    Message,
    MessageId,
    Ping,
    Pong,
    SetWheelSpeeds,
    Stats,
    StatusFlag,
    Stop,
    Telemetry,
    configure_in_range,
    host_to_mcu,
)
from firmware_bridge.sim_firmware.config import FirmwareConfig
from fleet import defaults
from fleet.kinematics import ARC_SERIES_HALF_TURN_RAD

GRAVITY_M_S2 = 9.80665
_U32 = 1 << 32


def _wrap_i32(value: int) -> int:
    return ((value + (1 << 31)) % _U32) - (1 << 31)


@dataclass(frozen=True, slots=True)
class ReceivedMessage:
    """A message as the firmware received it, stamped with the MCU clock."""

    mcu_time_us: int
    seq: int
    message: Message


@dataclass
class TruePose:
    """Ground truth of the simulated robot, in the world frame."""

    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0


@dataclass
class _Wheel:
    setpoint_rad_s: float = 0.0
    speed_rad_s: float = 0.0
    angle_rad: float = 0.0
    ticks_offset: int = 0


@dataclass
class FirmwareModel:
    """Simulated MCU: call `handle` for each received frame and `advance_to` to let time pass."""

    config: FirmwareConfig = field(default_factory=FirmwareConfig)
    seed: int = defaults.SIM_SEED

    def __post_init__(self) -> None:
        cfg = self.config
        self._rng = random.Random(self.seed)
        self._true_geometry = cfg.true_geometry
        self.time_us = cfg.initial_time_us
        self.pose = TruePose(*cfg.initial_pose)
        self.left = _Wheel(ticks_offset=cfg.initial_ticks[0])
        self.right = _Wheel(ticks_offset=cfg.initial_ticks[1])
        self.gyro_bias_rad_s = self._rng.gauss(0.0, cfg.gyro_bias_std_rad_s)
        # What the handshake reports, exactly as configured (whole ms, whole Hz).
        self.watchdog_ms = cfg.watchdog_ms
        self.telemetry_hz = int(cfg.telemetry_hz)
        self.watchdog_us = self.watchdog_ms * 1000
        self.telemetry_period_us = round(1e6 / self.telemetry_hz)
        self.next_telemetry_us = self.time_us + self.telemetry_period_us
        self.last_command_us = self.time_us
        # Boot state (protocol §7): no command yet, wheels held, not handshaken.
        self.last_command_seq = 0
        self.status = StatusFlag.STOPPED
        self.handshaken = not cfg.speaks_v2  # version 1 obeys without a handshake
        self.decoder = StreamDecoder(cfg.protocol_version)
        self._rx_expected_seq: int | None = None
        self.rx_seq_gaps = 0
        self.faults_sent = 0
        self.faults_suppressed = 0
        self.watchdog_trips = 0
        self._fault_tokens = float(FAULT_REPLY_BURST)
        self._fault_tokens_us = self.time_us
        # Every message received, with its MCU time: the newest `received_log_max`.
        self.received: collections.deque[ReceivedMessage] = collections.deque(
            maxlen=cfg.received_log_max
        )
        # True pose at each telemetry sample, keyed by the frame's mcu_time_us (last minute).
        self.truth_at_telemetry: collections.OrderedDict[int, tuple[float, float, float]] = (
            collections.OrderedDict()
        )
        self._yaw_integral_rad = 0.0
        self._v_at_last_telemetry = 0.0
        self._since_telemetry_us = 0

    # --- commands -------------------------------------------------------------------------
    def hello_reply(self) -> HelloReply:
        cfg = self.config
        return HelloReply(
            protocol_version=cfg.protocol_version,
            firmware_major=cfg.firmware_major,
            firmware_minor=cfg.firmware_minor,
            firmware_name=cfg.firmware_name,
            counts_per_rev=cfg.counts_per_rev,
            max_wheel_speed_rad_s=cfg.max_wheel_speed_rad_s,
            max_wheel_accel_rad_s2=cfg.max_wheel_accel_rad_s2,
            watchdog_ms=self.watchdog_ms,
            telemetry_hz=self.telemetry_hz,
        )

    def receive(self, data: bytes) -> list[Message]:
        """Bytes from the line at the current MCU time: decode, apply, return the replies.

        A frame the decoder rejected raises RX_ERROR in the next telemetry; a HELLO of
        another version is answered anyway (protocol §5), without raising RX_ERROR.
        """
        decoder = self.decoder
        rejected = decoder.stats.rejected
        corrupt_before = decoder.stats.rejected_total - rejected["version"]
        hellos_before = decoder.hellos_of_other_versions
        replies: list[Message] = []
        for decoded in decoder.feed(data):
            replies.extend(self.handle(decoded))
        if decoder.stats.rejected_total - rejected["version"] != corrupt_before:
            self.note_rx_error()
        # each HELLO of another version gets its HELLO_REPLY (after this chunk's others)
        replies += [self.hello_reply()] * (decoder.hellos_of_other_versions - hellos_before)
        return replies

    def handle(self, decoded: Decoded) -> list[Message]:
        """Apply one received frame at the current MCU time; return the replies to send."""
        msg = decoded.message
        self.received.append(ReceivedMessage(self.time_us, decoded.seq, msg))
        # A HELLO of version 2 starts a host session whose seq restarts: no frames lost.
        new_session = isinstance(msg, Hello) and self.config.speaks_v2
        if self._rx_expected_seq is not None and not new_session:
            self.rx_seq_gaps += (decoded.seq - self._rx_expected_seq) & 0xFF
        self._rx_expected_seq = (decoded.seq + 1) & 0xFF
        if not host_to_mcu(int(msg.TYPE_ID)):
            return self._fault(FaultCode.UNEXPECTED_MESSAGE, decoded)
        if isinstance(msg, Hello):
            # A HELLO of this version starts a host session (version 2): the host's seq
            # restarts, so the last session's command seq means nothing to it any more.
            if new_session:
                self.handshaken = True
                self.last_command_seq = 0
            return [self.hello_reply()]
        if isinstance(msg, Ping):
            return [Pong(msg.token, self.time_us % _U32)]
        if isinstance(msg, GetStats):
            return [self.stats()]
        if isinstance(msg, Stop):
            # Stopping is always safe, so STOP is obeyed before a handshake too.
            self._brake()
            self.status = (self.status | StatusFlag.STOPPED) & ~StatusFlag.WATCHDOG_TRIPPED
            self._command_applied(decoded.seq)
            return []
        if not self.handshaken:
            return self._fault(FaultCode.HANDSHAKE_REQUIRED, decoded)
        if isinstance(msg, SetWheelSpeeds):
            speeds = (msg.left_rad_s, msg.right_rad_s)
            if not all(math.isfinite(s) for s in speeds):
                # refused whole: a command with one good wheel is not half-applied
                return self._fault(FaultCode.NON_FINITE_COMMAND, decoded)
            limit = self.config.max_wheel_speed_rad_s
            clamped = [max(-limit, min(limit, s)) for s in speeds]
            self.status &= ~(StatusFlag.STOPPED | StatusFlag.WATCHDOG_TRIPPED)
            self.status = (
                self.status | StatusFlag.SPEED_LIMITED
                if clamped != list(speeds)
                else self.status & ~StatusFlag.SPEED_LIMITED
            )
            if not self.status & StatusFlag.MOTOR_FAULT:
                self.left.setpoint_rad_s, self.right.setpoint_rad_s = clamped
            self._command_applied(decoded.seq)
            return []
        if isinstance(msg, Configure):
            cap = self.config.max_telemetry_hz
            if not configure_in_range(msg.watchdog_ms, msg.telemetry_hz, cap):
                return self._fault(FaultCode.CONFIG_OUT_OF_RANGE, decoded)
            self.watchdog_ms, self.telemetry_hz = msg.watchdog_ms, msg.telemetry_hz
            self.watchdog_us = msg.watchdog_ms * 1000
            self.telemetry_period_us = round(1e6 / msg.telemetry_hz)
            self.next_telemetry_us = self.time_us + self.telemetry_period_us
            return []
        return self._fault(FaultCode.UNEXPECTED_MESSAGE, decoded)

    def stats(self) -> Stats:
        """The STATS reply as of now (counters saturate at their field's maximum)."""
        rejected = self.decoder.stats.rejected

        def u16(n: int) -> int:
            return min(n, U16_MAX)

        return Stats(
            boot_count=self.config.boot_count,
            mcu_time_us=self.time_us % _U32,
            max_telemetry_hz=self.config.max_telemetry_hz,
            frames_rx=self.decoder.stats.frames % _U32,
            rx_bad_crc=u16(rejected["bad_crc"]),
            rx_bad_length=u16(rejected["bad_length"]),
            rx_unknown_type=u16(rejected["unknown_type"]),
            rx_stuffing=u16(rejected["stuffing"]),
            rx_oversize=u16(rejected["oversize"]),
            rx_version=u16(rejected["version"]),
            rx_seq_gaps=u16(self.rx_seq_gaps),
            faults_sent=u16(self.faults_sent),
            faults_suppressed=u16(self.faults_suppressed),
            watchdog_trips=u16(self.watchdog_trips),
        )

    def set_motor_fault(self, faulted: bool) -> list[Message]:
        """Simulate the motor driver reporting (or clearing) a fault."""
        if faulted:
            self._brake()
            self.status |= StatusFlag.MOTOR_FAULT
            self.faults_sent += 1  # a driver fault is always reported: no rate limit
            return [Fault(FaultCode.MOTOR_FAULT, 0, 0, self.time_us % _U32)]
        self.status &= ~StatusFlag.MOTOR_FAULT
        return []

    def note_rx_error(self) -> None:
        """The transport rejected a frame: reported once in the next telemetry."""
        self.status |= StatusFlag.RX_ERROR

    def _command_applied(self, seq: int) -> None:
        self.last_command_us = self.time_us
        self.last_command_seq = seq

    def _fault(self, code: FaultCode, decoded: Decoded) -> list[Message]:
        """The FAULT reply to a refused frame, unless the rate limit holds it back (v2):
        a burst of FAULT_REPLY_BURST, then FAULT_REPLIES_PER_S on average."""
        if self.config.speaks_v2:
            elapsed_s = (self.time_us - self._fault_tokens_us) * 1e-6
            self._fault_tokens_us = self.time_us
            self._fault_tokens = min(
                float(FAULT_REPLY_BURST), self._fault_tokens + elapsed_s * FAULT_REPLIES_PER_S
            )
            if self._fault_tokens < 1.0:
                self.faults_suppressed += 1
                return []
            self._fault_tokens -= 1.0
        self.faults_sent += 1
        return [Fault(code, int(decoded.message.TYPE_ID), decoded.seq, self.time_us % _U32)]

    def _brake(self) -> None:
        # Immediate, as protocol §6 says of STOP and the watchdog: setpoints and the drive
        # go to zero at once (a real driver brakes the motor), with no ramp.
        for wheel in (self.left, self.right):
            wheel.setpoint_rad_s = 0.0
            wheel.speed_rad_s = 0.0
        self.status &= ~StatusFlag.SPEED_LIMITED

    # --- time -----------------------------------------------------------------------------
    def advance_to(self, mcu_time_us: int) -> list[Telemetry]:
        """Run physics up to `mcu_time_us`; return the telemetry frames due on the way."""
        out: list[Telemetry] = []
        while self.time_us < mcu_time_us:
            self._physics_until(min(mcu_time_us, self.next_telemetry_us))
            if self.time_us >= self.next_telemetry_us:
                out.append(self._sample_telemetry())
                self.next_telemetry_us += self.telemetry_period_us
        return out

    def _physics_until(self, end_us: int) -> None:
        """Physics steps of at most `physics_step_s` up to `end_us`.

        The hot loop of every simulated robot (a thousand steps a simulated second): the
        state lives in local variables for the run of steps and is written back once, the
        constants of a whole step are computed once, and the arithmetic is that of
        `body_velocity` and `arc_step`, in the same order, so the result is the same to
        the last bit as calling them step by step.
        """
        cfg = self.config
        step_us_max = max(1, round(cfg.physics_step_s * 1e6))
        time_constant_s = cfg.wheel_time_constant_s
        accel_rad_s2 = cfg.max_wheel_accel_rad_s2
        slip_std = cfg.wheel_slip_std
        walk = cfg.gyro_bias_walk_rad_s_sqrt_s
        gauss = self._rng.gauss
        geometry = self._true_geometry
        left_radius_m, right_radius_m = geometry.left_radius_m, geometry.right_radius_m
        separation_m = geometry.wheel_separation_m
        remainder, cos, sin, sqrt, tau = math.remainder, math.cos, math.sin, math.sqrt, math.tau
        series_below = ARC_SERIES_HALF_TURN_RAD
        full_h = step_us_max * 1e-6
        full_lag = 1.0 - math.exp(-full_h / time_constant_s)
        full_max_change = accel_rad_s2 * full_h
        full_sqrt_h = sqrt(full_h)
        left, right, pose = self.left, self.right, self.pose
        x, y, theta = pose.x_m, pose.y_m, pose.theta_rad
        v, omega = pose.v_m_s, pose.omega_rad_s
        left_set, right_set = left.setpoint_rad_s, right.setpoint_rad_s
        left_speed, right_speed = left.speed_rad_s, right.speed_rad_s
        left_angle, right_angle = left.angle_rad, right.angle_rad
        yaw_rad, bias_rad_s = self._yaw_integral_rad, self.gyro_bias_rad_s
        t_us = self.time_us
        start_us = t_us
        # the step at which the watchdog trips, if it has not yet
        trip_us = (
            None
            if self.status & StatusFlag.WATCHDOG_TRIPPED
            else self.last_command_us + self.watchdog_us
        )
        while t_us < end_us:
            step_us = min(step_us_max, end_us - t_us)
            if step_us == step_us_max:
                h, lag, max_change, sqrt_h = full_h, full_lag, full_max_change, full_sqrt_h
            else:
                h = step_us * 1e-6
                lag = 1.0 - math.exp(-h / time_constant_s)
                max_change, sqrt_h = accel_rad_s2 * h, sqrt(h)
            t_us += step_us
            if trip_us is not None and t_us >= trip_us:
                self._brake()  # (writes the wheels and the status; the locals follow)
                self.status |= StatusFlag.WATCHDOG_TRIPPED
                self.watchdog_trips += 1
                trip_us = None
                left_set = right_set = left_speed = right_speed = 0.0
            change = (left_set - left_speed) * lag
            left_speed += max(-max_change, min(max_change, change))
            left_angle += left_speed * h
            ground_left = left_speed * (1.0 + (gauss(0.0, slip_std) if slip_std else 0.0))
            change = (right_set - right_speed) * lag
            right_speed += max(-max_change, min(max_change, change))
            right_angle += right_speed * h
            ground_right = right_speed * (1.0 + (gauss(0.0, slip_std) if slip_std else 0.0))
            left_m_s = left_radius_m * ground_left
            right_m_s = right_radius_m * ground_right
            v = (left_m_s + right_m_s) / 2.0
            omega = (right_m_s - left_m_s) / separation_m
            if v != 0.0 or omega != 0.0:  # standing still, arc_step returns the same pose
                half_turn_rad = 0.5 * omega * h
                if abs(half_turn_rad) < series_below:
                    sinc = 1.0 - half_turn_rad * half_turn_rad / 6.0
                else:
                    sinc = sin(half_turn_rad) / half_turn_rad
                chord_m = v * h * sinc
                mid_rad = theta + half_turn_rad
                x, y = x + chord_m * cos(mid_rad), y + chord_m * sin(mid_rad)
                theta += omega * h
            theta = remainder(theta, tau)
            yaw_rad += omega * h
            if walk:
                bias_rad_s += gauss(0.0, walk) * sqrt_h
        pose.x_m, pose.y_m, pose.theta_rad = x, y, theta
        pose.v_m_s, pose.omega_rad_s = v, omega
        left.speed_rad_s, right.speed_rad_s = left_speed, right_speed
        left.angle_rad, right.angle_rad = left_angle, right_angle
        self._yaw_integral_rad, self.gyro_bias_rad_s = yaw_rad, bias_rad_s
        self._since_telemetry_us += t_us - start_us
        self.time_us = t_us

    def ticks(self) -> tuple[int, int]:
        """Encoder counts as the MCU would report them (quantised, wrapped to int32)."""
        per_rad = self.config.counts_per_rev / math.tau
        return (
            _wrap_i32(math.floor(self.left.angle_rad * per_rad) + self.left.ticks_offset),
            _wrap_i32(math.floor(self.right.angle_rad * per_rad) + self.right.ticks_offset),
        )

    def _sample_telemetry(self) -> Telemetry:
        cfg = self.config
        rate_hz = 1e6 / self.telemetry_period_us
        gyro_std = cfg.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(rate_hz)
        accel_std = cfg.accel_noise_density_m_s2_sqrt_hz * math.sqrt(rate_hz)
        period_s = max(self._since_telemetry_us, 1) * 1e-6
        gauss = self._rng.gauss
        mean_yaw_rate = self._yaw_integral_rad / period_s
        forward_accel = (self.pose.v_m_s - self._v_at_last_telemetry) / period_s
        self._yaw_integral_rad = 0.0
        self._since_telemetry_us = 0
        self._v_at_last_telemetry = self.pose.v_m_s
        ticks_left, ticks_right = self.ticks()
        truth = self.truth_at_telemetry
        truth[self.time_us % _U32] = (self.pose.x_m, self.pose.y_m, self.pose.theta_rad)
        if len(truth) > 60 * rate_hz:
            truth.popitem(last=False)
        status = int(self.status)
        self.status &= ~StatusFlag.RX_ERROR
        return Telemetry(
            mcu_time_us=self.time_us % _U32,
            ticks_left=ticks_left,
            ticks_right=ticks_right,
            gyro_x_rad_s=gauss(0.0, gyro_std),
            gyro_y_rad_s=gauss(0.0, gyro_std),
            gyro_z_rad_s=(1.0 + cfg.gyro_scale_error) * mean_yaw_rate
            + self.gyro_bias_rad_s
            + gauss(0.0, gyro_std),
            accel_x_m_s2=forward_accel + gauss(0.0, accel_std),
            accel_y_m_s2=self.pose.v_m_s * self.pose.omega_rad_s + gauss(0.0, accel_std),
            accel_z_m_s2=GRAVITY_M_S2 + gauss(0.0, accel_std),
            status=status,
            last_command_seq=self.last_command_seq,
        )


__all__ = ["FirmwareConfig", "FirmwareModel", "MessageId", "ReceivedMessage", "TruePose"]
