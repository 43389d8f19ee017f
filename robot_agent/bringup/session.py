"""A bring-up session: the robot's motor controller driven by hand-made motions, its
telemetry kept, its encoder odometry followed.

The check and the calibration both drive a robot through the same motor-controller URL
the agent uses, with the same wiring corrections, and read only what the agent reads:
telemetry (ticks, gyro, accelerometer, status) and the handshake. Commands go out every
`command_period_s`, well inside the firmware's watchdog. The clock is the caller's: the
wall clock for a real robot (or a simulated one in a thread or process of its own), a
stepped clock for a `loopback://` robot, whose time then passes only as the session
sleeps, so a calibration of ten 4 m squares takes seconds.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from firmware_bridge.messages import HelloReply, Telemetry
from firmware_bridge.motor import MotorController
from fleet.diff_drive import DiffDriveGeometry, wheel_speeds
from fleet.errors import FleetError
from robot_agent.odometry import DeadReckoning, TickOdometry, WheelGeometry, wrap_delta_i32

COMMAND_PERIOD_S = 0.02


class BenchClock(Protocol):
    def now_s(self) -> float: ...
    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """The machine's monotonic clock; sleeping sleeps."""

    def now_s(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))


class SteppedClock:
    """Simulated time: it passes only when the session sleeps."""

    def __init__(self) -> None:
        self._now_s = 0.0

    def now_s(self) -> float:
        return self._now_s

    def sleep(self, seconds: float) -> None:
        self._now_s += max(0.0, seconds)


@dataclass(frozen=True, slots=True)
class Frame:
    """One telemetry frame and the session's clock when it was taken in."""

    telemetry: Telemetry
    host_s: float


def wheel_rates_rad_s(frames: list[Frame], counts_per_rev: int) -> tuple[float, float]:
    """Each wheel's mean rate over these frames, as its encoder counts it, rad/s."""
    if len(frames) < 2:
        raise ValueError("a wheel rate needs two telemetry frames")
    first, last = frames[0].telemetry, frames[-1].telemetry
    dt_s = ((last.mcu_time_us - first.mcu_time_us) % (1 << 32)) * 1e-6
    if dt_s <= 0.0:
        raise ValueError("the telemetry frames span no MCU time")
    per_count = math.tau / counts_per_rev
    return (
        wrap_delta_i32(last.ticks_left, first.ticks_left) * per_count / dt_s,
        wrap_delta_i32(last.ticks_right, first.ticks_right) * per_count / dt_s,
    )


class DriveSession:
    """An opened motor controller, its telemetry and its encoder dead reckoning."""

    def __init__(
        self, motor: MotorController, clock: BenchClock, geometry: DiffDriveGeometry,
        command_period_s: float = COMMAND_PERIOD_S,
    ) -> None:  # fmt: skip
        self.motor = motor
        self.clock = clock
        self.drive = geometry
        self.command_period_s = command_period_s
        self.frames: list[Frame] = []
        self._incoming: list[Frame] = []
        self._lock = threading.Lock()
        self.firmware: HelloReply | None = None
        self.odometry: TickOdometry | None = None
        self.pose = DeadReckoning()
        self.travelled_m = 0.0  # path length the encoders say, since `reset_pose`
        self.turned_rad = 0.0  # heading change they say, unwrapped, since `reset_pose`
        self.gyro_angle_rad = 0.0  # ∫ gyro z dt since `reset_pose`, as read
        self.integrated_s = 0.0  # the MCU time those integrals span
        self.commands = 0
        self.last_command_s = -math.inf  # the session's clock when the last command went out

    # --- opening and closing --------------------------------------------------------------
    def open(self) -> HelloReply:
        self.motor.on_telemetry = self._on_telemetry
        self.firmware = firmware = self.motor.open()
        self.reopen_odometry()
        self.motor.stop()
        return firmware

    def reopen_odometry(self) -> None:
        """The encoder odometry anew, with `drive` as it is now (a corrected geometry);
        the next frame is its baseline."""
        firmware = self.firmware
        assert firmware is not None, "open the session first"
        geometry = WheelGeometry.of(self.drive, firmware.counts_per_rev)
        self.odometry = TickOdometry(
            geometry, firmware.telemetry_hz, firmware.max_wheel_speed_rad_s
        )

    def close(self) -> None:
        try:
            self.motor.stop()
        except FleetError:
            pass  # a link already down: the firmware's watchdog has stopped the wheels
        finally:
            self.motor.close()

    def _on_telemetry(self, telemetry: Telemetry, _arrived_s: float) -> None:
        # from the link's reader thread: kept, and taken in by the session's own thread
        with self._lock:
            self._incoming.append(Frame(telemetry, self.clock.now_s()))

    # --- time and telemetry ---------------------------------------------------------------
    @property
    def counts_per_rev(self) -> int:
        assert self.firmware is not None, "open the session first"
        return self.firmware.counts_per_rev

    @property
    def watchdog_s(self) -> float:
        assert self.firmware is not None, "open the session first"
        return self.firmware.watchdog_ms / 1000.0

    def _take_in(self) -> None:
        self.motor.poll()
        with self._lock:
            new, self._incoming = self._incoming, []
        odometry = self.odometry
        for frame in new:
            self.frames.append(frame)
            if odometry is None:
                continue
            sample = odometry.update(
                frame.telemetry.mcu_time_us, frame.telemetry.ticks_left,
                frame.telemetry.ticks_right,
            )  # fmt: skip
            if sample is None:
                continue
            self.pose.update(sample)
            self.travelled_m += abs(sample.v_m_s) * sample.dt_s
            self.turned_rad += sample.omega_rad_s * sample.dt_s
            if math.isfinite(frame.telemetry.gyro_z_rad_s):
                self.gyro_angle_rad += frame.telemetry.gyro_z_rad_s * sample.dt_s
                self.integrated_s += sample.dt_s

    def mark(self) -> int:
        """A place in the telemetry: `since(mark)` is what came after it."""
        self._take_in()
        return len(self.frames)

    def since(self, mark: int) -> list[Frame]:
        self._take_in()
        return self.frames[mark:]

    def reset_pose(self) -> None:
        """The encoder dead reckoning starts again from (0, 0, 0): the start frame."""
        self._take_in()
        self.pose = DeadReckoning()
        self.travelled_m = self.turned_rad = self.gyro_angle_rad = self.integrated_s = 0.0

    def wait_frames(self, count: int, timeout_s: float = 2.0) -> None:
        """Until `count` more telemetry frames have come in (the wheels as they are)."""
        start = self.mark()
        deadline = self.clock.now_s() + timeout_s
        while len(self.since(start)) < count and self.clock.now_s() < deadline:
            self.clock.sleep(self.command_period_s)

    # --- motions ---------------------------------------------------------------------------
    def hold(self, seconds: float, left_rad_s: float, right_rad_s: float) -> list[Frame]:
        """Command these wheel speeds for `seconds`; the telemetry meanwhile."""
        start = self.mark()
        end_s = self.clock.now_s() + seconds
        while self.clock.now_s() < end_s:
            self.command(left_rad_s, right_rad_s)
            self.clock.sleep(self.command_period_s)
        return self.since(start)

    def idle(self, seconds: float) -> list[Frame]:
        """Send nothing for `seconds` (the watchdog may trip); the telemetry meanwhile."""
        start = self.mark()
        end_s = self.clock.now_s() + seconds
        while self.clock.now_s() < end_s:
            self.clock.sleep(self.command_period_s)
            self._take_in()
        return self.since(start)

    def stand_still(self, seconds: float) -> list[Frame]:
        """STOP, then stand for `seconds`; the telemetry while standing."""
        self.motor.stop()
        return self.idle(seconds)

    def command(self, left_rad_s: float, right_rad_s: float) -> None:
        self.motor.set_wheel_speeds(left_rad_s, right_rad_s)
        self.last_command_s = self.clock.now_s()
        self.commands += 1
        self._take_in()

    def command_body(self, v_m_s: float, w_rad_s: float) -> None:
        limit = self.motor.max_wheel_speed_rad_s
        self.command(*wheel_speeds(v_m_s, w_rad_s, self.drive, limit))

    def drive_until(
        self, body_velocity: Callable[[], tuple[float, float] | None], timeout_s: float
    ) -> bool:
        """Command `body_velocity()` (v m/s, ω rad/s) every period until it returns None;
        False if `timeout_s` passed first. The wheels are stopped either way."""
        end_s = self.clock.now_s() + timeout_s
        try:
            while self.clock.now_s() < end_s:
                self._take_in()
                wanted = body_velocity()
                if wanted is None:
                    return True
                self.command_body(*wanted)
                self.clock.sleep(self.command_period_s)
            return False
        finally:
            self.motor.stop()

    def _finish(self, what: str, velocity: Callable[[], tuple[float, float] | None],
                 nominal_s: float) -> None:  # fmt: skip
        """Drive `velocity` to its end; FleetError if it takes more than MOTION_SLACK
        times `nominal_s` (a robot held back, or wheels that do not count)."""
        timeout_s = MOTION_SLACK * nominal_s + 1.0
        if not self.drive_until(velocity, timeout_s):
            raise FleetError(
                f"{what} did not finish in {timeout_s:.1f} s (the wheels stopped): is the "
                "robot held back, or are its encoders not counting?"
            )

    def drive_straight(self, distance_m: float, speed_m_s: float) -> None:
        """Forward (or back, for a negative distance) by `distance_m` as the encoders
        measure it, holding the encoders' heading; slows down over the last part."""
        start_x, start_y, start_th = self.pose.x_m, self.pose.y_m, self.pose.theta_rad
        sign = 1.0 if distance_m >= 0 else -1.0

        def velocity() -> tuple[float, float] | None:
            dx, dy = self.pose.x_m - start_x, self.pose.y_m - start_y
            along_m = dx * math.cos(start_th) + dy * math.sin(start_th)
            left_m = abs(distance_m) - sign * along_m
            if left_m <= _ARRIVED_M:
                return None
            heading_err = math.remainder(self.pose.theta_rad - start_th, math.tau)
            v = sign * max(_CREEP_M_S, min(speed_m_s, _SLOW_GAIN_PER_S * left_m))
            return v, -_HEADING_GAIN_PER_S * heading_err

        self._finish(f"the drive of {distance_m:g} m", velocity, abs(distance_m) / speed_m_s)

    def turn(self, angle_rad: float, rate_rad_s: float) -> None:
        """Turn in place by `angle_rad` (counter-clockwise positive) as the encoders
        measure it."""
        target_rad = self.turned_rad + angle_rad
        sign = 1.0 if angle_rad >= 0 else -1.0

        def velocity() -> tuple[float, float] | None:
            left_rad = sign * (target_rad - self.turned_rad)
            if left_rad <= _ARRIVED_RAD:
                return None
            return 0.0, sign * max(_CREEP_RAD_S, min(rate_rad_s, _SLOW_GAIN_PER_S * left_rad))

        what = f"the turn of {math.degrees(angle_rad):g}°"
        self._finish(what, velocity, abs(angle_rad) / rate_rad_s)


MOTION_SLACK = 10.0  # a motion may take this many times its time at full speed
# how the motions steer on the encoders: close enough, and slow enough near the end that
# the wheels' lag does not carry the robot past it
_ARRIVED_M = 0.001
_ARRIVED_RAD = math.radians(0.1)
_CREEP_M_S = 0.03
_CREEP_RAD_S = 0.15
_SLOW_GAIN_PER_S = 3.0
_HEADING_GAIN_PER_S = 2.0
