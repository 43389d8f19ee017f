"""The robot's own configuration file (`robot-agent --config robot.toml`), validated.

    robot_id = "r1"
    fleet_id = "lab"
    motor_controller = "/dev/serial/by-id/usb-FTDI_FT232R-if00-port0"   # or loopback://…
    initial_pose = [0.0, 0.0, 0.0]        # x m, y m, θ rad; or "first_pose_fix"

    [wheels]                               # as ros2_control's diff_drive_controller names them
    wheel_radius_m = 0.033
    wheel_separation_m = 0.16
    left_wheel_radius_multiplier = 1.0
    right_wheel_radius_multiplier = 1.0

    [wiring]                               # corrected by the motor controller (protocol v3)
    left_motor_reversed = false            # a positive duty turns the left wheel backwards
    right_encoder_reversed = false         # the right encoder counts down driving forward
    swapped = false                        # the left channels drive and count the right wheel

    [imu]
    gyro_scale = 1.0                       # the gyro's rate over the true rate (calibrated)
    mounted_upside_down = false            # the IMU's z axis points down (its rate negated)

    [timeouts]
    telemetry_timeout_s = 0.25             # no telemetry for this long: the link counts as down

    [estimator]
    still_at_start_s = 1.0                 # stand still first: the EKF learns the gyro bias

    [loop]
    realtime_priority = 50                 # SCHED_FIFO for the control loop (off if absent)

    [zenoh]
    profile = "wlan"                       # local | wlan
    connect = ["tcp/192.168.1.10:7447"]    # the router on the ground station
    # config_file = "zenoh-robot.json5"    # or your own Zenoh configuration

An error names the file and every bad field, like scenario files. A relative
`config_file` or `certs` path is taken from the folder the file is in (a unit started
from anywhere finds them), not from the current one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator

from firmware_bridge.motor import check_motor_url
from fleet import defaults
from fleet.diff_drive import DiffDriveGeometry
from fleet.errors import FleetError
from fleet.keys import check_id
from fleet.scenario import Coordinate, parse_toml_model
from fleet.zenoh_config import check_endpoint

Real = Annotated[float, Strict()]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _within(low: float, high: float) -> Any:
    """A float from `low` (excluded when 0) to `high`: values past these bounds are a
    unit or a typing error (a radius in millimetres, a timeout that never trips)."""
    lower = {"gt": 0.0} if low == 0.0 else {"ge": low}
    return Annotated[float, Strict(), Field(le=high, **lower)]


class WheelsConfig(_Strict):
    wheel_radius_m: _within(0.0, 1.0) = defaults.WHEEL_RADIUS_M
    wheel_separation_m: _within(0.0, 10.0) = defaults.WHEEL_SEPARATION_M
    # ros2_control's multipliers correct a few per cent of calibration error
    left_wheel_radius_multiplier: _within(0.5, 2.0) = 1.0
    right_wheel_radius_multiplier: _within(0.5, 2.0) = 1.0

    def geometry(self) -> DiffDriveGeometry:
        return DiffDriveGeometry(**self.model_dump())


class WiringConfig(_Strict):
    """What the motor controller corrects of the robot's wiring (SET_WIRING, sent after
    every handshake): a mis-wired robot drives right without rewiring or reflashing."""

    left_motor_reversed: Annotated[bool, Strict()] = False
    right_motor_reversed: Annotated[bool, Strict()] = False
    left_encoder_reversed: Annotated[bool, Strict()] = False
    right_encoder_reversed: Annotated[bool, Strict()] = False
    swapped: Annotated[bool, Strict()] = False

    def flags(self) -> int:
        """The WiringFlag bits these settings ask for."""
        from firmware_bridge.messages import WiringFlag

        return sum(int(WiringFlag[name.upper()]) for name, on in self.model_dump().items() if on)

    @classmethod
    def from_flags(cls, flags: int) -> WiringConfig:
        """The settings that ask for these WiringFlag bits (`flags()` undone)."""
        from firmware_bridge.messages import WiringFlag

        return cls(**{name: bool(flags & WiringFlag[name.upper()]) for name in cls.model_fields})


class ImuConfig(_Strict):
    # The gyro's scale factor: the rate it reads over the true rate (a MEMS gyro is off by
    # up to a few per cent); `robot-agent calibrate` measures it against an absolute
    # heading, and the estimator divides every reading by it.
    gyro_scale: _within(0.5, 2.0) = 1.0
    # An IMU board mounted under a deck, upside down (half a turn about x): its z rate is
    # the robot's negated. `robot-agent check` tells it by the accelerometer's z.
    mounted_upside_down: Annotated[bool, Strict()] = False

    @property
    def gyro_z_gain(self) -> float:
        """What a gyro z reading is multiplied by to give the robot's yaw rate."""
        return (-1.0 if self.mounted_upside_down else 1.0) / self.gyro_scale


class TimeoutsConfig(_Strict):
    # no telemetry for this long and the wheels stop: it must be able to trip
    telemetry_timeout_s: _within(0.001, 10.0) = defaults.AGENT_TELEMETRY_TIMEOUT_S
    # a message stamped further than this from the agent's clock is dropped (real time)
    stamp_window_s: _within(0.001, 3600.0) = defaults.STAMP_WINDOW_S


class EstimatorConfig(_Strict):
    # Stand still this long after the motor controller opens, so the EKF learns the gyro's
    # zero-rate offset (several °/s on an uncalibrated MEMS part) before the robot drives.
    still_at_start_s: Annotated[float, Strict(), Field(ge=0.0, le=60.0)] = (
        defaults.AGENT_STILL_AT_START_S
    )


class LoopConfig(_Strict):
    # The control loop's thread under SCHED_FIFO at this priority (1–99; ros2_control's
    # controller manager asks for 50), so other processes never delay a tick; None: the
    # normal scheduler. Needs the rtprio limit (docs/deploy.md); without it the agent says
    # so and runs on the normal scheduler.
    realtime_priority: (
        Annotated[
            int,
            Strict(),
            Field(ge=defaults.REALTIME_PRIORITY_MIN, le=defaults.REALTIME_PRIORITY_MAX),
        ]
        | None
    ) = None


class ZenohConfig(_Strict):
    profile: Literal["local", "wlan", "secure"] = "local"
    connect: list[str] | None = None
    config_file: Path | None = None
    certs: Path | None = None  # the secure profile: ca.pem and this robot's .pem and .key

    @field_validator("connect")
    @classmethod
    def _endpoints(cls, value: list[str] | None) -> list[str] | None:
        try:
            return None if value is None else [check_endpoint(e) for e in value]
        except FleetError as err:
            raise ValueError(str(err)) from None


class RobotAgentConfig(_Strict):
    robot_id: str
    fleet_id: str = defaults.FLEET_ID
    motor_controller: Annotated[str, Field(min_length=1)]
    initial_pose: tuple[Coordinate, Coordinate, Real] | Literal["first_pose_fix"] = (0.0, 0.0, 0.0)
    wheels: WheelsConfig = WheelsConfig()
    wiring: WiringConfig = WiringConfig()
    imu: ImuConfig = ImuConfig()
    timeouts: TimeoutsConfig = TimeoutsConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    loop: LoopConfig = LoopConfig()
    zenoh: ZenohConfig = ZenohConfig()

    @field_validator("robot_id")
    @classmethod
    def _robot_id(cls, value: str) -> str:
        try:
            return check_id(value, "robot id")
        except FleetError as err:
            raise ValueError(str(err)) from None

    @field_validator("fleet_id")
    @classmethod
    def _fleet_id(cls, value: str) -> str:
        try:
            return check_id(value, "fleet id")
        except FleetError as err:
            raise ValueError(str(err)) from None

    @field_validator("motor_controller")
    @classmethod
    def _motor_url(cls, value: str) -> str:
        try:
            return check_motor_url(value)
        except FleetError as err:
            raise ValueError(str(err)) from None


def parse_robot_config(text: str, source: str) -> RobotAgentConfig:
    return parse_toml_model(RobotAgentConfig, text, source, "robot configuration")


def load_robot_config(path: Path) -> RobotAgentConfig:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise FleetError(f"cannot read robot configuration {path}: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise FleetError(f"robot configuration {path} is not UTF-8 text: {err}") from None
    config = parse_robot_config(text, str(path))
    zenoh = config.zenoh
    beside = {
        name: path.parent / value
        for name, value in (("config_file", zenoh.config_file), ("certs", zenoh.certs))
        if value is not None and not value.is_absolute()
    }
    if not beside:
        return config
    return config.model_copy(update={"zenoh": zenoh.model_copy(update=beside)})
