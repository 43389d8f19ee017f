"""Every parameter of the simulated motor controller, declared once.

`CONFIG_PARAMETERS` has one `FirmwareParameter` per `FirmwareConfig` field, in field order,
with the same name and default (read from `fleet.defaults`); `SEED` is the model's noise
seed, which is not part of the config. From this table come:

- `FirmwareConfig`'s validation (`config_problems`, called from its `__post_init__`);
- the `fleet firmware-sim` flags, `--wheel-radius-m` for `wheel_radius_m` (`add_arguments`);
- string options as a URL query gives them, `wheel_radius_error=0.01&initial_pose=1,2,0.5`
  (`parse_option`, which `config.firmware_config_from_options` uses; a `seed` option is
  the model's: `parse_seed`);
- the options table of docs/firmware-bridge.md (`render_options_table`; a test compares).
  Rewrite it after a change with
  `uv run python -m firmware_bridge.sim_firmware.parameters docs/firmware-bridge.md`.

Values the serial handshake cannot carry exactly are refused, never rounded: CONFIGURE and
HELLO_REPLY hold the watchdog in whole milliseconds and the telemetry rate in whole Hz.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from firmware_bridge.messages import TELEMETRY_HZ_RANGE, WATCHDOG_MS_RANGE
from fleet import defaults, doc_sections
from fleet.errors import FleetError

ParameterValue = bool | int | float | str | tuple[float, ...] | tuple[int, ...]

ERROR_PREFIX = "simulated firmware: "
_U8_MAX = 0xFF
_U32_MAX = 0xFFFF_FFFF
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _finite(value: object) -> float | None:
    """`value` as a float if it is a finite int or float (not a bool), else None."""
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def _parse_float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError("not a number") from None


def _parse_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError("not an integer") from None


def format_value(value: ParameterValue) -> str:
    """A value as an option takes it: floats exactly (repr), tuples comma-separated,
    booleans as true and false."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(format_value(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)


class Kind(Protocol):
    """How a parameter's value is written and which values it may take."""

    @property
    def allowed(self) -> str:
        """The values it takes, as the docs and --help say it."""
        ...

    @property
    def metavar(self) -> str:
        """How --help writes a value."""
        ...

    def parse(self, text: str) -> ParameterValue:
        """The value a string stands for; ValueError (saying why) if it stands for none."""
        ...

    def accepts(self, value: object) -> bool: ...


@dataclass(frozen=True, slots=True)
class Real:
    """A finite number, above `lo` (or at it, if `lo_inclusive`) and below `hi`."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_inclusive: bool = False
    metavar: str = "X"

    @property
    def allowed(self) -> str:
        lo = f"{'≥' if self.lo_inclusive else '>'} {self.lo:g}"
        if math.isinf(self.hi):
            return f"finite, {lo}" if math.isfinite(self.lo) else "finite"
        return f"finite, {lo} and < {self.hi:g}"

    def parse(self, text: str) -> float:
        return _parse_float(text)

    def accepts(self, value: object) -> bool:
        x = _finite(value)
        if x is None:
            return False
        return (x >= self.lo if self.lo_inclusive else x > self.lo) and x < self.hi


POSITIVE = Real(0.0)
# A wheel or a wheelbase of a robot this model stands for: from a millimetre to 10 m (past
# those the kinematics overflow or divide by next to nothing)
ROBOT_LENGTH_M = Real(0.001, 10.0)
NON_NEGATIVE = Real(0.0, lo_inclusive=True)
FRACTION = Real(-1.0, 1.0)  # a relative error: |e| < 1


@dataclass(frozen=True, slots=True)
class Integer:
    """An integer in lo..hi (inclusive; None: unbounded); `span` writes the range where
    digits would not read well."""

    lo: int | None = None
    hi: int | None = None
    span: str = ""
    metavar: str = "N"

    @property
    def allowed(self) -> str:
        if self.span:
            return f"integer, {self.span}"
        if self.lo is not None and self.hi is not None:
            return f"integer, {self.lo}..{self.hi}"
        if self.lo is not None:
            return f"integer, ≥ {self.lo}"
        return "integer" if self.hi is None else f"integer, ≤ {self.hi}"

    def parse(self, text: str) -> int:
        return _parse_int(text)

    def accepts(self, value: object) -> bool:
        if not isinstance(value, int) or isinstance(value, bool):
            return False
        return (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)


@dataclass(frozen=True, slots=True)
class WholeNumber:
    """A number with no fractional part in lo..hi, kept as a float (a rate in whole Hz)."""

    lo: int
    hi: int
    metavar: str = "N"

    @property
    def allowed(self) -> str:
        return f"a whole number, {self.lo}..{self.hi} (the handshake carries no fraction)"

    def parse(self, text: str) -> float:
        return _parse_float(text)

    def accepts(self, value: object) -> bool:
        x = _finite(value)
        return x is not None and x.is_integer() and self.lo <= x <= self.hi


@dataclass(frozen=True, slots=True)
class WholeMilliseconds:
    """Seconds that are a whole number of milliseconds in lo_ms..hi_ms."""

    lo_ms: int
    hi_ms: int
    metavar: str = "X"

    @property
    def allowed(self) -> str:
        lo_s, hi_s = self.lo_ms / 1000, self.hi_ms / 1000
        return f"{lo_s:g}..{hi_s:g} in whole milliseconds (the handshake carries ms)"

    def parse(self, text: str) -> float:
        return _parse_float(text)

    def accepts(self, value: object) -> bool:
        x = _finite(value)
        if x is None:
            return False
        ms = round(x * 1000)
        return ms / 1000 == x and self.lo_ms <= ms <= self.hi_ms


@dataclass(frozen=True, slots=True)
class Reals:
    """`count` finite numbers, written comma-separated."""

    count: int

    @property
    def metavar(self) -> str:
        return ",".join(["X"] * self.count)

    @property
    def allowed(self) -> str:
        return f"{self.count} finite numbers, comma-separated"

    def parse(self, text: str) -> tuple[float, ...]:
        parts = text.split(",")
        if len(parts) != self.count:
            raise ValueError(f"not {self.count} comma-separated numbers")
        return tuple(_parse_float(p) for p in parts)

    def accepts(self, value: object) -> bool:
        return (
            isinstance(value, tuple)
            and len(value) == self.count
            and all(_finite(v) is not None for v in value)
        )


@dataclass(frozen=True, slots=True)
class Integers:
    """`count` integers in lo..hi, written comma-separated."""

    count: int
    lo: int
    hi: int
    span: str = ""

    @property
    def metavar(self) -> str:
        return ",".join(["N"] * self.count)

    @property
    def allowed(self) -> str:
        each = self.span or f"{self.lo}..{self.hi}"
        return f"{self.count} integers, comma-separated, each {each}"

    def parse(self, text: str) -> tuple[int, ...]:
        parts = text.split(",")
        if len(parts) != self.count:
            raise ValueError(f"not {self.count} comma-separated integers")
        return tuple(_parse_int(p) for p in parts)

    def accepts(self, value: object) -> bool:
        return (
            isinstance(value, tuple)
            and len(value) == self.count
            and all(_is_int(v) and self.lo <= v <= self.hi for v in value)
        )


@dataclass(frozen=True, slots=True)
class Ascii:
    """Printable ASCII, 0..max_chars characters (a fixed-size field of the handshake; an
    empty one is all NUL bytes, which protocol version 3 settles as valid)."""

    max_chars: int
    metavar: str = "NAME"

    @property
    def allowed(self) -> str:
        return f"printable ASCII, 0..{self.max_chars} characters"

    def parse(self, text: str) -> str:
        return text

    def accepts(self, value: object) -> bool:
        return (
            isinstance(value, str)
            and len(value) <= self.max_chars
            and value.isascii()
            and value.isprintable()
        )


@dataclass(frozen=True, slots=True)
class Choice:
    """One of a few words."""

    choices: tuple[str, ...]
    metavar: str = "WORD"

    @property
    def allowed(self) -> str:
        return "one of " + ", ".join(self.choices)

    def parse(self, text: str) -> str:
        return text

    def accepts(self, value: object) -> bool:
        return isinstance(value, str) and value in self.choices


@dataclass(frozen=True, slots=True)
class Flag:
    """true or false."""

    metavar: str = "BOOL"

    @property
    def allowed(self) -> str:
        return "true or false"

    def parse(self, text: str) -> bool:
        words = {"true": True, "false": False}
        if text not in words:
            raise ValueError("not true or false")
        return words[text]

    def accepts(self, value: object) -> bool:
        return isinstance(value, bool)


# The motor and encoder channels a wiring fault may concern: L (channel 0, the one the
# firmware calls left), R (channel 1), both, or none.
CHANNELS = ("none", "L", "R", "LR")


@dataclass(frozen=True, slots=True)
class FirmwareParameter:
    """One parameter: its name (a `FirmwareConfig` field, a URL option, and `--name-with-
    dashes` on the command line), unit, default, the values it takes, and what it means."""

    name: str
    unit: str
    default: ParameterValue
    kind: Kind
    help: str

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def problem(self, value: object) -> str | None:
        """None if `value` is allowed, else what is wrong, naming the parameter."""
        if self.kind.accepts(value):
            return None
        return f"{self.name}={value!r}: must be {self.kind.allowed}"

    def parse(self, text: str) -> ParameterValue:
        """The checked value of `text`; FleetError naming the parameter if there is none."""
        try:
            value = self.kind.parse(text)
        except ValueError as err:
            raise FleetError(f"{ERROR_PREFIX}{self.name}={text!r}: {err}") from None
        problem = self.problem(value)
        if problem is not None:
            raise FleetError(ERROR_PREFIX + problem)
        return value


CONFIG_PARAMETERS: tuple[FirmwareParameter, ...] = (
    FirmwareParameter(
        "wheel_radius_m", "m", defaults.WHEEL_RADIUS_M, ROBOT_LENGTH_M, "nominal wheel radius"
    ),
    FirmwareParameter(
        "wheel_separation_m",
        "m",
        defaults.WHEEL_SEPARATION_M,
        ROBOT_LENGTH_M,
        "nominal distance between the wheels",
    ),
    FirmwareParameter(
        "counts_per_rev",
        "counts",
        defaults.ENCODER_COUNTS_PER_REV,
        Integer(1, _U32_MAX, "1..2³²−1"),
        "encoder counts per wheel revolution",
    ),
    FirmwareParameter(
        "max_wheel_speed_rad_s",
        "rad/s",
        defaults.MAX_WHEEL_SPEED_RAD_S,
        POSITIVE,
        "setpoints are clamped to ± this (SPEED_LIMITED)",
    ),
    FirmwareParameter(
        "max_wheel_accel_rad_s2",
        "rad/s²",
        defaults.MAX_WHEEL_ACCEL_RAD_S2,
        POSITIVE,
        "wheel acceleration limit",
    ),
    FirmwareParameter(
        "wheel_time_constant_s",
        "s",
        defaults.SIM_WHEEL_TIME_CONSTANT_S,
        POSITIVE,
        "first-order lag of the wheel speed loop",
    ),
    FirmwareParameter(
        "wheel_radius_mismatch",
        "-",
        defaults.SIM_WHEEL_RADIUS_MISMATCH,
        FRACTION,
        "left/right radius difference m, as a fraction: left r·(1+m/2), right r·(1−m/2)",
    ),
    FirmwareParameter(
        "wheel_radius_error",
        "-",
        defaults.SIM_WHEEL_RADIUS_ERROR,
        FRACTION,
        "mean wheel radius off nominal, as a fraction",
    ),
    FirmwareParameter(
        "wheel_separation_error",
        "-",
        defaults.SIM_WHEEL_SEPARATION_ERROR,
        FRACTION,
        "true separation off nominal, as a fraction",
    ),
    FirmwareParameter(
        "wheel_slip_std",
        "-",
        defaults.SIM_WHEEL_SLIP_STD,
        NON_NEGATIVE,
        "relative ground-speed noise per physics step, invisible to the encoders (0: none)",
    ),
    FirmwareParameter(
        "motor_reversed",
        "-",
        "none",
        Choice(CHANNELS, "CHANNELS"),
        "wiring fault: the motor on this channel (L: the firmware's left) turns backwards for "
        "a positive duty; the host corrects it with SET_WIRING (version 3)",
    ),
    FirmwareParameter(
        "encoder_reversed",
        "-",
        "none",
        Choice(CHANNELS, "CHANNELS"),
        "wiring fault: the encoder on this channel counts down while its wheel drives forward",
    ),
    FirmwareParameter(
        "swapped",
        "-",
        False,
        Flag(),
        "wiring fault: the left channel's motor and encoder are the right wheel's, and the "
        "other way round",
    ),
    FirmwareParameter(
        "imu_flipped",
        "-",
        False,
        Flag(),
        "wiring fault: the IMU is mounted upside down (turned half a turn about x): gyro y and "
        "z and accel y and z read negated, accel z about −9.81 at rest",
    ),
    FirmwareParameter(
        "counts_per_rev_factor",
        "-",
        1.0,
        Real(0.0, 100.0),
        "wiring fault: the encoders really give this many times counts_per_rev counts a "
        "revolution (2: x4 counted where the firmware assumes x2); the wheel loop then turns "
        "each wheel at setpoint/factor while its counts show the setpoint",
    ),
    FirmwareParameter(
        "on_blocks",
        "-",
        False,
        Flag(),
        "the robot stands on blocks: the wheels turn and count, the body stays where it is",
    ),
    FirmwareParameter(
        "gyro_noise_density_rad_s_sqrt_hz",
        "rad/s/√Hz",
        defaults.SIM_GYRO_NOISE_DENSITY_RAD_S_SQRT_HZ,
        NON_NEGATIVE,
        "gyro white-noise density",
    ),
    FirmwareParameter(
        "gyro_bias_std_rad_s",
        "rad/s",
        defaults.SIM_GYRO_BIAS_STD_RAD_S,
        NON_NEGATIVE,
        "spread of the zero-rate offset drawn at start-up",
    ),
    FirmwareParameter(
        "gyro_bias_walk_rad_s_sqrt_s",
        "rad/s/√s",
        defaults.SIM_GYRO_BIAS_WALK_RAD_S_SQRT_S,
        NON_NEGATIVE,
        "random walk of the gyro bias",
    ),
    FirmwareParameter(
        "gyro_scale_error",
        "-",
        defaults.SIM_GYRO_SCALE_ERROR,
        FRACTION,
        "gyro scale-factor error, as a fraction",
    ),
    FirmwareParameter(
        "accel_noise_density_m_s2_sqrt_hz",
        "m/s²/√Hz",
        defaults.SIM_ACCEL_NOISE_DENSITY_M_S2_SQRT_HZ,
        NON_NEGATIVE,
        "accelerometer white-noise density",
    ),
    FirmwareParameter(
        "watchdog_s",
        "s",
        defaults.WATCHDOG_S,
        WholeMilliseconds(*WATCHDOG_MS_RANGE),
        "wheels stop after this long without a valid command",
    ),
    FirmwareParameter(
        "telemetry_hz",
        "Hz",
        defaults.TELEMETRY_HZ,
        WholeNumber(*TELEMETRY_HZ_RANGE),
        "telemetry rate; in version 3 one above what the baud rate carries is clamped to it "
        "at boot (and HELLO_REPLY says so), in versions 1 and 2 refused",
    ),
    FirmwareParameter(
        "protocol_version",
        "-",
        defaults.SERIAL_PROTOCOL_VERSION,
        Integer(0, _U8_MAX),
        "protocol version to speak: 3 (and 2 to a host that asks for it), 2 or 1 to act as a "
        "version-2 or version-1 firmware, or any other to see a host refuse it",
    ),
    FirmwareParameter(
        "baudrate",
        "baud",
        defaults.SERIAL_BAUDRATE,
        Integer(1200, 12_000_000),
        "UART rate the MCU runs at; bounds the telemetry rate it accepts (version 2 and 3)",
    ),
    FirmwareParameter(
        "boot_count",
        "-",
        defaults.SIM_BOOT_COUNT,
        Integer(0, _U32_MAX),
        "power-ups so far, reported in STATS (a restarted MCU reports one more)",
    ),
    FirmwareParameter(
        "firmware_name",
        "-",
        defaults.SIM_FIRMWARE_NAME,
        Ascii(8),
        "name in the handshake",
    ),
    FirmwareParameter(
        "firmware_major", "-", 1, Integer(0, _U8_MAX), "firmware version in the handshake, major"
    ),
    FirmwareParameter(
        "firmware_minor", "-", 0, Integer(0, _U8_MAX), "firmware version in the handshake, minor"
    ),
    FirmwareParameter("physics_step_s", "s", 0.001, Real(0.0, 1.0), "longest physics step"),
    FirmwareParameter(
        "initial_pose",
        "m, m, rad",
        (0.0, 0.0, 0.0),
        Reals(3),
        "true start pose x, y, θ in the world frame",
    ),
    FirmwareParameter(
        "initial_time_us",
        "µs",
        0,
        Integer(0, _U32_MAX, "0..2³²−1"),
        "MCU clock at start (it wraps at 2³² µs)",
    ),
    FirmwareParameter(
        "initial_ticks",
        "counts",
        (0, 0),
        Integers(2, _I32_MIN, _I32_MAX, "−2³¹..2³¹−1"),
        "left, right encoder counters at start (they wrap as int32)",
    ),
    FirmwareParameter(
        "received_log_max",
        "messages",
        defaults.SIM_RECEIVED_LOG_MAX,
        Integer(1),
        "the model keeps this many received messages (the newest)",
    ),
    FirmwareParameter(
        "frame_fault_rate",
        "-",
        defaults.SIM_FRAME_FAULT_RATE,
        Real(0.0, 1.0, lo_inclusive=True),
        "chance that a frame on the wire, either way, is damaged: a bit flipped, dropped, "
        "or garbage bytes before it (equally likely)",
    ),
)
SEED = FirmwareParameter(
    "seed",
    "-",
    defaults.SIM_SEED,
    Integer(),
    "noise seed of the model (not part of FirmwareConfig)",
)
PARAMETERS: tuple[FirmwareParameter, ...] = (SEED, *CONFIG_PARAMETERS)
BY_NAME: Mapping[str, FirmwareParameter] = {p.name: p for p in PARAMETERS}
CONFIG_NAMES = frozenset(p.name for p in CONFIG_PARAMETERS)


def config_problems(values: Mapping[str, Any]) -> list[str]:
    """What is wrong with these config values, one entry per bad parameter."""
    return [
        problem for p in CONFIG_PARAMETERS if (problem := p.problem(values[p.name])) is not None
    ]


def parse_option(name: str, text: str) -> ParameterValue:
    """The value of one option (any parameter, seed included); FleetError if unknown or bad."""
    parameter = BY_NAME.get(name)
    if parameter is None:
        raise FleetError(f"simulated firmware: unknown option {name!r} ({known_options()})")
    return parameter.parse(text)


def parse_seed(text: str) -> int:
    """The model's noise seed from an option's text; FleetError if it is not an integer."""
    seed = SEED.parse(text)
    assert isinstance(seed, int)
    return seed


def known_options() -> str:
    return "known: " + ", ".join(p.name for p in CONFIG_PARAMETERS)


# --- the command line ---------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per parameter, seed included. Values stay strings, so that the command line
    goes through `options_from_arguments` and `firmware_config_from_options` as a URL does;
    a flag not given is absent from the namespace and keeps its default."""
    for p in PARAMETERS:
        default = format_value(p.default)
        unit = "" if p.unit == "-" else f" [{p.unit}]"
        help_text = f"{p.help}; {p.kind.allowed}{unit} (default: {default})"
        parser.add_argument(
            p.flag,
            dest=p.name,
            metavar=p.kind.metavar,
            default=argparse.SUPPRESS,
            help=help_text.replace("%", "%%"),
        )


def options_from_arguments(args: argparse.Namespace) -> dict[str, str]:
    """The parameter flags given on the command line (seed included), name → text."""
    return {p.name: getattr(args, p.name) for p in PARAMETERS if hasattr(args, p.name)}


# --- the document -------------------------------------------------------------------------
BEGIN = (
    "<!-- BEGIN GENERATED: firmware-sim options (firmware_bridge/sim_firmware/parameters.py) -->"
)
END = "<!-- END GENERATED: firmware-sim options -->"


def render_options_table() -> str:
    """The Markdown table of every parameter, as docs/firmware-bridge.md shows it."""
    lines = [
        "| flag / URL option | unit | default | allowed | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for p in PARAMETERS:
        lines.append(
            f"| `{p.flag}` / `{p.name}` | {p.unit} | `{format_value(p.default)}` "
            f"| {p.kind.allowed} | {p.help} |"
        )
    return "\n".join(lines) + "\n"


def generated_section(document: str) -> str:
    """The text between this module's markers in `document`."""
    return doc_sections.generated_section(document, BEGIN, END)


def rewrite(path: Path) -> None:
    doc_sections.replace_section(path, BEGIN, END, render_options_table())


if __name__ == "__main__":
    rewrite(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/firmware-bridge.md"))
