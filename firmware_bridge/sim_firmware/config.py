"""A simulated robot's configuration: `FirmwareConfig`, and building one from the string
options a motor-controller URL or the `fleet firmware-sim` flags give.

Each field's unit, allowed values and meaning are declared once, in
`firmware_bridge.sim_firmware.parameters`, which this module checks them against; the
model (`firmware_bridge.sim_firmware.model`) runs a robot so configured.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from firmware_bridge.messages import TELEMETRY_HZ_RANGE, WiringFlag, max_telemetry_hz
from firmware_bridge.sim_firmware.parameters import (
    CONFIG_NAMES,
    ERROR_PREFIX,
    config_problems,
    known_options,
    parse_option,
)
from fleet import defaults
from fleet.diff_drive import DiffDriveGeometry
from fleet.errors import FleetError


def reversed_channels(channels: str) -> tuple[bool, bool]:
    """Which of channels L and R a wiring-fault option ("none", "L", "R", "LR") names."""
    named = "" if channels == "none" else channels
    return "L" in named, "R" in named


@dataclass(frozen=True)
class FirmwareConfig:
    """Everything that makes one simulated robot: nominal geometry, its true errors, sensors.

    Each field's unit, allowed values and meaning are declared once, in
    `firmware_bridge.sim_firmware.parameters` (which the command line and docs use too).
    """

    wheel_radius_m: float = defaults.WHEEL_RADIUS_M
    wheel_separation_m: float = defaults.WHEEL_SEPARATION_M
    counts_per_rev: int = defaults.ENCODER_COUNTS_PER_REV
    max_wheel_speed_rad_s: float = defaults.MAX_WHEEL_SPEED_RAD_S
    max_wheel_accel_rad_s2: float = defaults.MAX_WHEEL_ACCEL_RAD_S2
    wheel_time_constant_s: float = defaults.SIM_WHEEL_TIME_CONSTANT_S
    wheel_radius_mismatch: float = defaults.SIM_WHEEL_RADIUS_MISMATCH
    wheel_radius_error: float = defaults.SIM_WHEEL_RADIUS_ERROR
    wheel_separation_error: float = defaults.SIM_WHEEL_SEPARATION_ERROR
    wheel_slip_std: float = defaults.SIM_WHEEL_SLIP_STD
    # Wiring faults of the robot as built (channel L is the one the firmware calls left):
    # "none", "L", "R" or "LR"; the host corrects them with SET_WIRING (version 3).
    motor_reversed: str = "none"
    encoder_reversed: str = "none"
    swapped: bool = False
    imu_flipped: bool = False
    counts_per_rev_factor: float = 1.0
    on_blocks: bool = False
    gyro_noise_density_rad_s_sqrt_hz: float = defaults.SIM_GYRO_NOISE_DENSITY_RAD_S_SQRT_HZ
    gyro_bias_std_rad_s: float = defaults.SIM_GYRO_BIAS_STD_RAD_S
    gyro_bias_walk_rad_s_sqrt_s: float = defaults.SIM_GYRO_BIAS_WALK_RAD_S_SQRT_S
    gyro_scale_error: float = defaults.SIM_GYRO_SCALE_ERROR
    accel_noise_density_m_s2_sqrt_hz: float = defaults.SIM_ACCEL_NOISE_DENSITY_M_S2_SQRT_HZ
    watchdog_s: float = defaults.WATCHDOG_S
    telemetry_hz: float = defaults.TELEMETRY_HZ
    protocol_version: int = defaults.SERIAL_PROTOCOL_VERSION
    # the UART rate the MCU runs at, which bounds the telemetry rate (version 2)
    baudrate: int = defaults.SERIAL_BAUDRATE
    # power-ups so far, this one included (an MCU keeps it in non-volatile memory)
    boot_count: int = defaults.SIM_BOOT_COUNT
    firmware_name: str = defaults.SIM_FIRMWARE_NAME
    firmware_major: int = 1
    firmware_minor: int = 0
    physics_step_s: float = 0.001
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Start values of the wrapping counters, so tests can cross the wrap quickly.
    initial_time_us: int = 0
    initial_ticks: tuple[int, int] = (0, 0)
    # How many received messages `FirmwareModel.received` keeps (the newest), so that a
    # long-running `fleet firmware-sim` does not grow; tests may set it large.
    received_log_max: int = defaults.SIM_RECEIVED_LOG_MAX
    # line noise on the serial stream, both ways (`line_noise.LineNoise`)
    frame_fault_rate: float = defaults.SIM_FRAME_FAULT_RATE

    def __post_init__(self) -> None:
        # Every field is checked against its declaration in `parameters.CONFIG_PARAMETERS`.
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        problems = config_problems(values)
        # version 3 clamps a default the link cannot carry at boot; before it, refused here
        clamps = self.speaks_v3
        if not problems and not clamps and self.telemetry_hz > self.max_telemetry_hz:
            problems.append(
                f"telemetry_hz={self.telemetry_hz:g} is more than {self.baudrate} baud carries "
                f"(at most {self.max_telemetry_hz} Hz)"
            )
        if problems:
            raise FleetError(f"simulated firmware: {'; '.join(problems)}")

    @property
    def speaks_v2(self) -> bool:
        """Whether it follows version 2's rules (handshake required, STATS, rate limits)."""
        return self.protocol_version >= 2

    @property
    def speaks_v3(self) -> bool:
        """Whether it follows version 3's rules (sessions of version 2 or 3, seq rules,
        SET_WIRING and CONFIGURE_REPLY, limiters that never lose a reply)."""
        return self.protocol_version >= 3

    @property
    def session_versions(self) -> tuple[int, ...]:
        """The versions a HELLO may ask for to open a session: 2 and 3 for a version-3 MCU,
        its own alone otherwise (a version-1 MCU has no sessions, but takes its HELLO)."""
        return (2, 3) if self.protocol_version == 3 else (self.protocol_version,)

    @property
    def max_telemetry_hz(self) -> int:
        """The fastest telemetry rate this MCU accepts: its UART's capacity from version 2
        on, the CONFIGURE range's top in version 1 (which knew no bound by the link)."""
        return max_telemetry_hz(self.baudrate) if self.speaks_v2 else TELEMETRY_HZ_RANGE[1]

    @property
    def boot_telemetry_hz(self) -> int:
        """The telemetry rate in force at boot: `telemetry_hz`, clamped in version 3 to
        what the link carries (protocol §7)."""
        rate = int(self.telemetry_hz)
        return min(rate, self.max_telemetry_hz) if self.speaks_v3 else rate

    @property
    def wiring_correction(self) -> int:
        """The SET_WIRING flags that correct this robot's wiring faults (0 for a robot
        wired as the firmware expects)."""
        motor_reversed = reversed_channels(self.motor_reversed)
        encoder_reversed = reversed_channels(self.encoder_reversed)
        flags = WiringFlag.SWAPPED if self.swapped else WiringFlag(0)
        for wheel, (motor, encoder) in enumerate(
            ((WiringFlag.LEFT_MOTOR_REVERSED, WiringFlag.LEFT_ENCODER_REVERSED),
             (WiringFlag.RIGHT_MOTOR_REVERSED, WiringFlag.RIGHT_ENCODER_REVERSED))
        ):  # fmt: skip
            channel = 1 - wheel if self.swapped else wheel  # the channel the wheel is on
            if motor_reversed[channel]:
                flags |= motor
            if encoder_reversed[channel]:
                flags |= encoder
        return int(flags)

    @property
    def watchdog_ms(self) -> int:
        """The watchdog as the handshake carries it (exact: `watchdog_s` is whole ms)."""
        return round(self.watchdog_s * 1000)

    @property
    def true_geometry(self) -> DiffDriveGeometry:
        """The robot as it really is: mean radius r·(1 + a), left and right wheels that
        multiply it by (1 + m/2) and (1 − m/2), separation L·(1 + e)."""
        return DiffDriveGeometry(
            wheel_radius_m=self.wheel_radius_m * (1.0 + self.wheel_radius_error),
            wheel_separation_m=self.wheel_separation_m * (1.0 + self.wheel_separation_error),
            left_wheel_radius_multiplier=1.0 + self.wheel_radius_mismatch / 2.0,
            right_wheel_radius_multiplier=1.0 - self.wheel_radius_mismatch / 2.0,
        )

    @property
    def true_left_radius_m(self) -> float:
        return self.true_geometry.left_radius_m

    @property
    def true_right_radius_m(self) -> float:
        return self.true_geometry.right_radius_m

    @property
    def true_separation_m(self) -> float:
        return self.true_geometry.wheel_separation_m

    def noiseless(self) -> FirmwareConfig:
        """The same robot with perfect sensors and no systematic error."""
        return dataclasses.replace(
            self,
            wheel_radius_mismatch=0.0,
            wheel_radius_error=0.0,
            wheel_separation_error=0.0,
            wheel_slip_std=0.0,
            gyro_noise_density_rad_s_sqrt_hz=0.0,
            gyro_bias_std_rad_s=0.0,
            gyro_bias_walk_rad_s_sqrt_s=0.0,
            gyro_scale_error=0.0,
            accel_noise_density_m_s2_sqrt_hz=0.0,
        )


def firmware_config_from_options(options: Mapping[str, str]) -> FirmwareConfig:
    """A `FirmwareConfig` from string options, as a URL query gives them (name → text).

    Options not given keep their defaults. `seed` is not accepted: it belongs to
    `FirmwareModel`, not to the config; take it out first and parse it with
    `parse_seed(text)`. Raises FleetError naming every unknown option, or else
    every value that does not parse or is out of range.
    """
    unknown = sorted(set(options) - CONFIG_NAMES)
    if unknown:
        why = "; seed is FirmwareModel's: parse it with parse_seed" if "seed" in unknown else ""
        raise FleetError(
            f"simulated firmware: unknown option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(map(repr, unknown))} ({known_options()}){why}"
        )
    values: dict[str, Any] = {}
    problems: list[str] = []
    for name, text in options.items():
        try:
            values[name] = parse_option(name, text)
        except FleetError as err:
            problems.append(str(err).removeprefix(ERROR_PREFIX))
    if problems:
        raise FleetError(ERROR_PREFIX + "; ".join(problems))
    return FirmwareConfig(**values)
