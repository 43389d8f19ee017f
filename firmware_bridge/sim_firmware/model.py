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
    WIRING_FLAGS_ALL,
    Configure,
    ConfigureReply,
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
    SetWiring,
    Stats,
    StatusFlag,
    Stop,
    Telemetry,
    WiringFlag,
    configure_in_range,
    host_to_mcu,
)
from firmware_bridge.sim_firmware.config import FirmwareConfig, reversed_channels
from fleet import defaults
from fleet.kinematics import ARC_SERIES_HALF_TURN_RAD

# The status bits as plain ints: the model's status is an int, as the MCU's status byte
# is (an IntFlag's operators run in Python, a dozen times a tick of every robot).
_MOTOR_FAULT = int(StatusFlag.MOTOR_FAULT)
_RX_ERROR = int(StatusFlag.RX_ERROR)
_SPEED_LIMITED = int(StatusFlag.SPEED_LIMITED)
_STOPPED = int(StatusFlag.STOPPED)
_WATCHDOG_TRIPPED = int(StatusFlag.WATCHDOG_TRIPPED)

GRAVITY_M_S2 = 9.80665
_U32 = 1 << 32
_TOKEN_US = 1_000_000 // FAULT_REPLIES_PER_S  # one reply's worth of refill
_MOTOR_FLAGS = (WiringFlag.LEFT_MOTOR_REVERSED, WiringFlag.RIGHT_MOTOR_REVERSED)
_ENCODER_FLAGS = (WiringFlag.LEFT_ENCODER_REVERSED, WiringFlag.RIGHT_ENCODER_REVERSED)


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
    """A physical wheel: the speed its loop drives it towards, its speed and its angle."""

    setpoint_rad_s: float = 0.0
    speed_rad_s: float = 0.0
    angle_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class _WheelPath:
    """How one of the MCU's wheels (after its SET_WIRING corrections) reaches the robot:
    the physical wheel (0 left, 1 right) its channel drives and counts, and the signs of
    its drive and of its count."""

    physical: int
    drive_sign: int
    count_sign: int


class _Bucket:
    """A reply limiter on the MCU clock: a burst of FAULT_REPLY_BURST, refilled at
    FAULT_REPLIES_PER_S; it starts full. Levels in µs of refill, so the sums are exact."""

    def __init__(self, now_us: int) -> None:
        self.level_us = FAULT_REPLY_BURST * _TOKEN_US
        self.at_us = now_us

    def take(self, now_us: int) -> bool:
        self.level_us = min(FAULT_REPLY_BURST * _TOKEN_US, self.level_us + now_us - self.at_us)
        self.at_us = now_us
        if self.level_us < _TOKEN_US:
            return False
        self.level_us -= _TOKEN_US
        return True

    def ready_at_us(self) -> int:
        """When a token will be there (now, if there is one)."""
        return self.at_us + max(0, _TOKEN_US - self.level_us)


@dataclass
class _NeverLost:
    """(v3) A reply that goes through a bucket of its own and is never lost: a reply that
    finds the bucket empty waits in one pending slot, where a newer one replaces it."""

    bucket: _Bucket
    pending: Message | None = None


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
        self.left = _Wheel()
        self.right = _Wheel()
        self._ticks_offset = cfg.initial_ticks  # the counts reported at start, left and right
        # On blocks the wheels turn and the body stays; an operator may move it (`place`).
        self.on_blocks = cfg.on_blocks
        self.gyro_bias_rad_s = self._rng.gauss(0.0, cfg.gyro_bias_std_rad_s)
        # What the handshake reports, exactly as configured (whole ms, whole Hz); version 3
        # clamps a default rate the link cannot carry.
        self.watchdog_ms = cfg.watchdog_ms
        self.telemetry_hz = cfg.boot_telemetry_hz
        self.watchdog_us = self.watchdog_ms * 1000
        self.telemetry_period_us = round(1e6 / self.telemetry_hz)
        self.next_telemetry_us = self.time_us + self.telemetry_period_us
        self.last_command_us = self.time_us
        # Boot state (protocol §7): no command yet, wheels held, not handshaken.
        self.last_command_seq = 0
        self.status = _STOPPED
        self.handshaken = not cfg.speaks_v2  # version 1 obeys without a handshake
        self.session_version: int | None = None  # the version of the host's session
        # The wheel setpoints in force as the MCU sees its wheels (after its corrections).
        self.setpoints_rad_s = (0.0, 0.0)
        self.wiring = 0  # the SET_WIRING corrections in force (version 3)
        self._paths = self._wheel_paths()
        self.decoder = StreamDecoder(cfg.protocol_version, cfg.session_versions)
        self._rx_expected_seq: int | None = None
        self.rx_seq_gaps = 0
        self.rx_duplicates = 0
        self.faults_sent = 0
        self.faults_suppressed = 0
        self.watchdog_trips = 0
        self._faults = _Bucket(self.time_us)  # every rate-limited FAULT code together
        self._configure_replies = _NeverLost(_Bucket(self.time_us))  # (v3)
        self._handshake_refusals = _NeverLost(_Bucket(self.time_us))  # (v3)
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
    def hello_reply(self, protocol_version: int | None = None) -> HelloReply:
        """HELLO_REPLY of `protocol_version` (default: the highest this MCU speaks)."""
        cfg = self.config
        return HelloReply(
            protocol_version=protocol_version or cfg.protocol_version,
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
        # A HELLO of a version this MCU speaks starts a host session whose seq restarts
        # (the decoder lets no other through; `handle` called directly answers any).
        opens_session = isinstance(msg, Hello) and self._opens_session(msg)
        self._track_seq(decoded, opens_session)
        if not host_to_mcu(int(msg.TYPE_ID)):
            return self._fault(FaultCode.UNEXPECTED_MESSAGE, decoded)
        if isinstance(msg, Hello):
            if not opens_session:
                return [self.hello_reply()]  # the highest version it speaks
            self._open_session(msg.protocol_version)
            return [self.hello_reply(msg.protocol_version)]
        if isinstance(msg, Ping):
            return [Pong(msg.token, self.time_us % _U32)]
        if isinstance(msg, GetStats):
            return [self.stats().in_layout_of(self._stats_version)]
        if isinstance(msg, Stop):
            # Stopping is always safe, so STOP is obeyed before a handshake too.
            self._brake()
            self.status = (self.status | _STOPPED) & ~_WATCHDOG_TRIPPED
            self._command_applied(decoded.seq)
            return []
        if not self.handshaken:
            return self._refuse_before_handshake(decoded)
        if isinstance(msg, SetWheelSpeeds):
            return self._set_wheel_speeds(msg, decoded)
        if isinstance(msg, Configure):
            return self._configure(msg, decoded)
        if isinstance(msg, SetWiring) and self._in_v3_session:
            return self._set_wiring(msg, decoded)
        return self._fault(FaultCode.UNEXPECTED_MESSAGE, decoded)

    def _opens_session(self, hello: Hello) -> bool:
        cfg = self.config
        return cfg.speaks_v2 and hello.protocol_version in cfg.session_versions

    @property
    def _in_v3_session(self) -> bool:
        return self.session_version is not None and self.session_version >= 3

    @property
    def _stats_version(self) -> int:
        """The layout STATS goes out in: the session's, or (before one) the MCU's own."""
        return self.session_version or self.config.protocol_version

    def _open_session(self, version: int) -> None:
        # The host's seq restarts, so the last session's command seq means nothing to it
        # any more. Version 3: the types and layouts of the session's version, and the
        # wiring as built (the host sends its corrections after every HELLO).
        self.handshaken = True
        self.last_command_seq = 0
        if not self.config.speaks_v3:
            return
        self.session_version = version
        self.decoder.use_version(version)
        if self.wiring:
            self._apply_wiring(0)
        # A reply still waiting answers a frame of no session, or of the last host's: the
        # new host is not told (a version-2 one could not even decode a CONFIGURE_REPLY).
        for limiter in (self._configure_replies, self._handshake_refusals):
            if limiter.pending is not None:
                limiter.pending = None
                self.faults_suppressed += 1

    def _track_seq(self, decoded: Decoded, opens_session: bool) -> None:
        """Count lost host frames (protocol §4); version 3 also counts repeats, and counts a
        frame it rejected once, as its rejection, not also as a gap."""
        if not self.config.speaks_v3:
            if self._rx_expected_seq is not None and not opens_session:
                self.rx_seq_gaps += (decoded.seq - self._rx_expected_seq) & 0xFF
            self._rx_expected_seq = (decoded.seq + 1) & 0xFF
            return
        if opens_session:
            self._rx_expected_seq = (decoded.seq + 1) & 0xFF
            return
        if self._rx_expected_seq is None:
            return  # before any session nothing is counted as lost
        ahead = (decoded.seq - self._rx_expected_seq) & 0xFF
        if ahead >= 128:  # a repeat or an old frame: acted on, the order unchanged
            self.rx_duplicates += 1
            return
        self.rx_seq_gaps += max(0, ahead - decoded.rejected_before)
        self._rx_expected_seq = (decoded.seq + 1) & 0xFF

    def _set_wheel_speeds(self, msg: SetWheelSpeeds, decoded: Decoded) -> list[Message]:
        speeds = (msg.left_rad_s, msg.right_rad_s)
        if not all(math.isfinite(s) for s in speeds):
            # refused whole: a command with one good wheel is not half-applied
            return self._fault(FaultCode.NON_FINITE_COMMAND, decoded)
        limit = self.config.max_wheel_speed_rad_s
        left, right = (max(-limit, min(limit, s)) for s in speeds)
        self.status &= ~(_STOPPED | _WATCHDOG_TRIPPED)
        self.status = (
            self.status | _SPEED_LIMITED
            if (left, right) != speeds
            else self.status & ~_SPEED_LIMITED
        )
        if not self.status & _MOTOR_FAULT:
            self._set_setpoints(left, right)
        self._command_applied(decoded.seq)
        return []

    def _configure(self, msg: Configure, decoded: Decoded) -> list[Message]:
        cap_hz = self.config.max_telemetry_hz
        applied = configure_in_range(msg.watchdog_ms, msg.telemetry_hz, cap_hz)
        if applied:
            self.watchdog_ms, self.telemetry_hz = msg.watchdog_ms, msg.telemetry_hz
            self.watchdog_us = msg.watchdog_ms * 1000
            self.telemetry_period_us = round(1e6 / msg.telemetry_hz)
            self.next_telemetry_us = self.time_us + self.telemetry_period_us
        if self._in_v3_session:
            return self._configure_reply(applied, decoded)
        return [] if applied else self._fault(FaultCode.CONFIG_OUT_OF_RANGE, decoded)

    def _set_wiring(self, msg: SetWiring, decoded: Decoded) -> list[Message]:
        applied = not msg.flags & ~WIRING_FLAGS_ALL
        if applied:
            self._apply_wiring(msg.flags)
        return self._configure_reply(applied, decoded)

    def _apply_wiring(self, flags: int) -> None:
        # What the wheel loops mean changes: brake, and restart them from the new paths.
        self.wiring = flags
        self._paths = self._wheel_paths()
        self._brake()

    def _configure_reply(self, applied: bool, decoded: Decoded) -> list[Message]:
        """(v3) CONFIGURE_REPLY: the values in force after judging the frame."""
        reply = ConfigureReply(
            result=0 if applied else int(FaultCode.CONFIG_OUT_OF_RANGE),
            related_type=int(decoded.message.TYPE_ID),
            related_seq=decoded.seq,
            watchdog_ms=self.watchdog_ms,
            telemetry_hz=self.telemetry_hz,
            wiring=self.wiring,
        )
        return self._send_or_keep(self._configure_replies, reply)

    def _refuse_before_handshake(self, decoded: Decoded) -> list[Message]:
        """FAULT HANDSHAKE_REQUIRED: rate-limited with the others in version 2, never lost
        (a bucket and a pending slot of its own) in version 3."""
        if not self.config.speaks_v3:
            return self._fault(FaultCode.HANDSHAKE_REQUIRED, decoded)
        fault = self._fault_of(FaultCode.HANDSHAKE_REQUIRED, decoded)
        return self._send_or_keep(self._handshake_refusals, fault)

    def _send_or_keep(self, limiter: _NeverLost, reply: Message) -> list[Message]:
        if limiter.pending is None and limiter.bucket.take(self.time_us):
            return [self._counted(reply)]
        if limiter.pending is not None:
            self.faults_suppressed += 1  # coalesced: the newer reply replaces it
        limiter.pending = reply
        return []

    def _due_replies(self) -> list[Message]:
        """The pending replies whose bucket has a token again (version 3)."""
        out: list[Message] = []
        for limiter in (self._configure_replies, self._handshake_refusals):
            if limiter.pending is not None and limiter.bucket.take(self.time_us):
                out.append(self._counted(limiter.pending))
                limiter.pending = None
        return out

    def _next_reply_due_us(self) -> int | None:
        due = [
            limiter.bucket.ready_at_us()
            for limiter in (self._configure_replies, self._handshake_refusals)
            if limiter.pending is not None
        ]
        return min(due, default=None)

    def _counted(self, reply: Message) -> Message:
        self.faults_sent += isinstance(reply, Fault)
        return reply

    def stats(self) -> Stats:
        """The STATS reply as of now, in the version-3 layout (counters saturate at their
        field's maximum); `Stats.in_layout_of(2)` is what a version-2 session gets."""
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
            rx_duplicates=u16(self.rx_duplicates),
        )

    def stats_reply(self) -> Stats:
        """STATS as this MCU would send it now, in the layout of the session."""
        return self.stats().in_layout_of(self._stats_version)

    def set_motor_fault(self, faulted: bool) -> list[Message]:
        """Simulate the motor driver reporting (or clearing) a fault."""
        if faulted:
            self._brake()
            self.status |= _MOTOR_FAULT
            self.faults_sent += 1  # a driver fault is always reported: no rate limit
            return [Fault(FaultCode.MOTOR_FAULT, 0, 0, self.time_us % _U32)]
        self.status &= ~_MOTOR_FAULT
        return []

    def note_rx_error(self) -> None:
        """The transport rejected a frame: reported once in the next telemetry."""
        self.status |= _RX_ERROR

    def _command_applied(self, seq: int) -> None:
        self.last_command_us = self.time_us
        # version 3: a STOP obeyed before any session leaves it 0
        if self.session_version is not None or not self.config.speaks_v3:
            self.last_command_seq = seq

    def _fault_of(self, code: FaultCode, decoded: Decoded) -> Fault:
        return Fault(code, int(decoded.message.TYPE_ID), decoded.seq, self.time_us % _U32)

    def _fault(self, code: FaultCode, decoded: Decoded) -> list[Message]:
        """The FAULT reply to a refused frame, unless the rate limit holds it back (v2):
        a burst of FAULT_REPLY_BURST, then FAULT_REPLIES_PER_S on average."""
        if self.config.speaks_v2 and not self._faults.take(self.time_us):
            self.faults_suppressed += 1
            return []
        self.faults_sent += 1
        return [self._fault_of(code, decoded)]

    def _brake(self) -> None:
        # Immediate, as protocol §6 says of STOP and the watchdog: setpoints and the drive
        # go to zero at once (a real driver brakes the motor), with no ramp. Version 3:
        # every brake the host has not lifted is STOPPED.
        self.setpoints_rad_s = (0.0, 0.0)
        for wheel in (self.left, self.right):
            wheel.setpoint_rad_s = 0.0
            wheel.speed_rad_s = 0.0
        self.status &= ~_SPEED_LIMITED
        if self.config.speaks_v3:
            self.status |= _STOPPED

    # --- the wiring -----------------------------------------------------------------------
    def _wheel_paths(self) -> tuple[_WheelPath, _WheelPath]:
        """Each MCU wheel's path to the robot: the robot's wiring faults (config) under the
        corrections in force (`wiring`): the swap first, then each wheel's signs."""
        cfg = self.config
        motor_reversed = reversed_channels(cfg.motor_reversed)
        encoder_reversed = reversed_channels(cfg.encoder_reversed)
        paths = []
        for wheel in (0, 1):
            channel = 1 - wheel if self.wiring & WiringFlag.SWAPPED else wheel
            drive = -1 if self.wiring & _MOTOR_FLAGS[wheel] else 1
            count = -1 if self.wiring & _ENCODER_FLAGS[wheel] else 1
            paths.append(
                _WheelPath(
                    physical=1 - channel if cfg.swapped else channel,
                    drive_sign=-drive if motor_reversed[channel] else drive,
                    count_sign=-count if encoder_reversed[channel] else count,
                )
            )
        return paths[0], paths[1]

    def _set_setpoints(self, left_rad_s: float, right_rad_s: float) -> None:
        """The MCU's wheel loops take these setpoints: each drives its physical wheel so
        that its count follows the setpoint; a loop whose drive and count disagree in sign
        runs away, its wheel at full speed against the setpoint."""
        self.setpoints_rad_s = (left_rad_s, right_rad_s)
        wheels = (self.left, self.right)
        limit = self.config.max_wheel_speed_rad_s
        for setpoint, path in zip(self.setpoints_rad_s, self._paths, strict=True):
            if path.drive_sign == path.count_sign:
                # the loop sees counts_per_rev_factor times the wheel's speed in its counts
                target = setpoint * path.count_sign / self.config.counts_per_rev_factor
            else:
                target = -math.copysign(limit, setpoint) * path.count_sign if setpoint else 0.0
            wheels[path.physical].setpoint_rad_s = target

    # --- time -----------------------------------------------------------------------------
    def advance_to(self, mcu_time_us: int) -> list[Message]:
        """Run physics up to `mcu_time_us`; return the frames due on the way: telemetry,
        and (version 3) replies that waited for their limiter."""
        out: list[Message] = []
        while self.time_us < mcu_time_us:
            end_us = min(mcu_time_us, self.next_telemetry_us)
            reply_due_us = self._next_reply_due_us()
            if reply_due_us is not None:
                end_us = min(end_us, max(reply_due_us, self.time_us + 1))
            self._physics_until(end_us)
            out += self._due_replies()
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
        body_moves = not self.on_blocks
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
            None if self.status & _WATCHDOG_TRIPPED else self.last_command_us + self.watchdog_us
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
                self.status |= _WATCHDOG_TRIPPED
                self.watchdog_trips += 1
                trip_us = None
                left_set = right_set = left_speed = right_speed = 0.0
            change = (left_set - left_speed) * lag
            if change > max_change:  # (comparisons, not min/max: two calls a step less)
                change = max_change
            elif change < -max_change:
                change = -max_change
            left_speed += change
            left_angle += left_speed * h
            ground_left = left_speed * (1.0 + (gauss(0.0, slip_std) if slip_std else 0.0))
            change = (right_set - right_speed) * lag
            if change > max_change:
                change = max_change
            elif change < -max_change:
                change = -max_change
            right_speed += change
            right_angle += right_speed * h
            ground_right = right_speed * (1.0 + (gauss(0.0, slip_std) if slip_std else 0.0))
            if body_moves:
                left_m_s = left_radius_m * ground_left
                right_m_s = right_radius_m * ground_right
                v = (left_m_s + right_m_s) / 2.0
                omega = (right_m_s - left_m_s) / separation_m
            else:
                v = omega = 0.0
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
        """Encoder counts as the MCU reports them, left and right: quantised, through the
        wiring and its corrections, wrapped to int32."""
        per_rad = self.config.counts_per_rev * self.config.counts_per_rev_factor / math.tau
        counts = tuple(math.floor(w.angle_rad * per_rad) for w in (self.left, self.right))
        left, right = (
            _wrap_i32(path.count_sign * counts[path.physical] + offset)
            for path, offset in zip(self._paths, self._ticks_offset, strict=True)
        )
        return left, right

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
        self.status &= ~_RX_ERROR
        # an IMU upside down (half a turn about x) reads y and z negated
        up = -1.0 if cfg.imu_flipped else 1.0
        return Telemetry(
            mcu_time_us=self.time_us % _U32,
            ticks_left=ticks_left,
            ticks_right=ticks_right,
            gyro_x_rad_s=gauss(0.0, gyro_std),
            gyro_y_rad_s=up * gauss(0.0, gyro_std),
            gyro_z_rad_s=up
            * (
                (1.0 + cfg.gyro_scale_error) * mean_yaw_rate
                + self.gyro_bias_rad_s
                + gauss(0.0, gyro_std)
            ),
            accel_x_m_s2=forward_accel + gauss(0.0, accel_std),
            accel_y_m_s2=up * (self.pose.v_m_s * self.pose.omega_rad_s + gauss(0.0, accel_std)),
            accel_z_m_s2=up * (GRAVITY_M_S2 + gauss(0.0, accel_std)),
            status=status,
            last_command_seq=self.last_command_seq,
        )


__all__ = ["FirmwareConfig", "FirmwareModel", "MessageId", "ReceivedMessage", "TruePose"]
