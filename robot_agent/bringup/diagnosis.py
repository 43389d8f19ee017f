"""What the bring-up check's measurements mean: pure judgement, no I/O.

The check measures (`check.py`); this module turns the measurements into findings, each
passed or failed with what it means and the fix, into the wiring faults they name, and
into the corrections that undo the faults the protocol can correct (SET_WIRING) or the
robot config can (an IMU mounted upside down).

Wheels are the host's: "left" is the wheel the firmware calls left, as corrected by the
corrections in force while it was measured. How each fault shows (docs/bring-up.md):

- on blocks a wheel commanded alone counts backwards and runs away: its drive and its
  count disagree in sign, its motor's leads or its encoder's channels reversed. Either
  correction steadies the loop; the check applies the motor's and lets the floor decide:
  if the wheel then turns backwards while counting forwards (the straight drive turns
  the robot), the encoder was the reversed one;
- left and right exchanged looks right on blocks (each channel drives and counts the
  same wheel); on the floor the turn in place goes the other way. An IMU upside down
  turns the gyro's sign too: the accelerometer's z (−9.8 m/s² instead of +9.8) tells it;
- encoders of a different counts per revolution look right on blocks (the loop follows
  the counts); on the floor the robot drives that factor short or long, and the gyro
  sees the turn that factor smaller or larger.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_bridge.messages import WiringFlag

WHEELS = ("left", "right")
_MOTOR = (WiringFlag.LEFT_MOTOR_REVERSED, WiringFlag.RIGHT_MOTOR_REVERSED)
_ENCODER = (WiringFlag.LEFT_ENCODER_REVERSED, WiringFlag.RIGHT_ENCODER_REVERSED)

RATE_TOLERANCE = 0.10  # a wheel within 10 % of its setpoint on blocks
STILL_FRACTION = 0.10  # the other wheel below 10 % of it
GYRO_TOLERANCE = 0.05  # the gyro's turn within 5 % of the encoders'
DISTANCE_TOLERANCE = 0.05  # the distance driven within 5 % of the encoders'
TELEMETRY_RATE_TOLERANCE = 0.05
# the straight drive's and the turn's scale agree this well when one count is off (each
# carries a calibration error of a few per cent besides)
SCALE_AGREEMENT = 0.10
PING_P99_LIMIT_S = 0.004  # above it, on a USB adapter: its latency timer
GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class Finding:
    """One line of the check's table."""

    phase: str  # "link", "blocks", "floor"
    name: str
    passed: bool
    measured: str
    expected: str
    meaning: str = ""  # what a failure means
    fix: str = ""  # and what to do about it


@dataclass(frozen=True)
class LinkFacts:
    url: str
    protocol_version: int
    firmware: str  # "name major.minor"
    counts_per_rev: int
    telemetry_hz: float  # as the handshake announced it
    telemetry_hz_achieved: float
    ping_p50_s: float
    ping_p99_s: float
    frames: int
    lost_frames: int
    rejected_frames: int
    usb_serial: str | None = None  # "ttyUSB0" when the device is a USB serial adapter
    latency_timer_ms: int | None = None  # its latency timer, if it has one


@dataclass(frozen=True)
class WheelTest:
    """Both wheels' encoder rates (rad/s) while `commanded` (rad/s) was held."""

    commanded: tuple[float, float]
    rates_rad_s: tuple[float, float]


@dataclass(frozen=True)
class BlocksFacts:
    accel_z_m_s2: float  # at rest
    alone: tuple[WheelTest, WheelTest]  # each wheel commanded alone, left then right
    both: WheelTest | None  # both together (None: not run, a wheel failed alone)
    watchdog_s: float  # as the handshake announced it
    stopped_after_s: float | None  # last command → both wheels braking (None: never)
    stop_bound_s: float  # the bound the check allows: the watchdog, and frames to see it
    still_after_s: float | None = None  # last command → both wheels still


@dataclass(frozen=True)
class FloorFacts:
    straight_encoder_m: float  # the straight drive as the encoders measured it
    straight_measured_m: float  # as the operator or the pose fix measured it (forward)
    straight_gyro_rad: float  # the gyro's turn during the straight drive (bias removed)
    turn_encoder_rad: float  # the turn in place as the encoders measured it
    turn_gyro_rad: float  # as the gyro measured it (bias removed)
    accel_z_m_s2: float  # at rest on the floor


@dataclass
class Diagnosis:
    findings: list[Finding] = field(default_factory=list)
    faults: list[str] = field(default_factory=list)  # the wiring faults named
    wiring: int = 0  # the corrections that make the robot right (in force + found)
    upside_down: bool = False  # the IMU's z axis points down (as corrected)
    floor_possible: bool = True  # False: a fault the floor phase must not drive with

    @property
    def passed(self) -> bool:
        return all(f.passed for f in self.findings)

    def add(self, finding: Finding) -> None:
        self.findings.append(finding)


def runs_away(test: WheelTest, wheel: int) -> bool:
    """Whether `wheel`, commanded alone, counted backwards near its setpoint's size or
    faster, the other still: its loop's drive and count disagree in sign."""
    setpoint = test.commanded[wheel]
    own, other = test.rates_rad_s[wheel], test.rates_rad_s[1 - wheel]
    return (
        own * setpoint < 0
        and abs(own) > abs(setpoint) * (1 - RATE_TOLERANCE)
        and abs(other) <= STILL_FRACTION * abs(setpoint)
    )


def steadied(alone: tuple[WheelTest, WheelTest], wiring: int) -> int:
    """`wiring` with the motor of each wheel that ran away corrected: either correction
    steadies its loop, and the floor phase tells which one is right."""
    for wheel, test in enumerate(alone):
        if runs_away(test, wheel):
            wiring ^= _MOTOR[wheel]
    return int(wiring)


def swap_sides(flags: int) -> int:
    """The per-wheel corrections of `flags` moved to the other wheel (and SWAPPED kept):
    what keeps each channel's signs when the swap correction is toggled."""
    out = flags & WiringFlag.SWAPPED
    for wheel in (0, 1):
        for bits in (_MOTOR, _ENCODER):
            if flags & bits[wheel]:
                out |= bits[1 - wheel]
    return int(out)


# --- the link -------------------------------------------------------------------------------
def judge_link(facts: LinkFacts, diagnosis: Diagnosis) -> None:
    add = diagnosis.add
    add(Finding(
        "link", "handshake", True,
        f"protocol {facts.protocol_version}, {facts.firmware}, "
        f"{facts.counts_per_rev} counts/rev", "a version-2 or 3 firmware",
    ))  # fmt: skip
    achieved, announced = facts.telemetry_hz_achieved, facts.telemetry_hz
    add(Finding(
        "link", "telemetry rate", abs(achieved - announced) <= TELEMETRY_RATE_TOLERANCE * announced,
        f"{achieved:.1f} Hz", f"{announced:g} Hz ± 5 %",
        "the MCU sends telemetry slower than it announced: its loop overruns, or the link "
        "drops frames", "see the lost and rejected frames; a slower telemetry_hz",
    ))  # fmt: skip
    ping_ok = facts.ping_p99_s <= PING_P99_LIMIT_S
    fix = "a direct UART or an MCU with native USB (/dev/ttyACM*)"
    meaning = "commands and telemetry wait in the serial path"
    if not ping_ok and facts.usb_serial is not None:
        timer = (
            f" (it reads {facts.latency_timer_ms} ms)" if facts.latency_timer_ms is not None else ""
        )
        meaning = f"the USB serial adapter {facts.usb_serial} holds bytes for its latency timer"
        fix = (
            f"set the FTDI latency timer to 1 ms{timer}: echo 1 | sudo tee "
            f"/sys/bus/usb-serial/devices/{facts.usb_serial}/latency_timer, and a udev rule "
            'ATTR{latency_timer}="1" to keep it (docs/deploy.md, USB serial latency)'
        )
    add(Finding(
        "link", "PING round trip", ping_ok,
        f"p50 {facts.ping_p50_s * 1e3:.2f} ms, p99 {facts.ping_p99_s * 1e3:.2f} ms",
        f"p99 ≤ {PING_P99_LIMIT_S * 1e3:g} ms", meaning, fix,
    ))  # fmt: skip
    lost = facts.lost_frames + facts.rejected_frames
    add(Finding(
        "link", "lost frames", lost <= max(1, facts.frames // 1000),
        f"{facts.lost_frames} missing, {facts.rejected_frames} rejected of {facts.frames}",
        "at most 0.1 %", "the serial line loses or damages frames",
        "a shorter or shielded cable, a common ground, a lower baud rate",
    ))  # fmt: skip


# --- on blocks ------------------------------------------------------------------------------
def judge_blocks(facts: BlocksFacts, in_force: int, diagnosis: Diagnosis) -> None:
    """The blocks phase; sets `diagnosis.wiring` to the corrections the floor phase should
    drive with (in force, plus the provisional ones for wheels that ran away)."""
    add = diagnosis.add
    up = facts.accel_z_m_s2
    diagnosis.upside_down = up < 0.0
    level = abs(abs(up) - GRAVITY_M_S2) < 0.2 * GRAVITY_M_S2
    add(Finding(
        "blocks", "IMU level and upright", level and up > 0.0,
        f"accel z {up:+.2f} m/s²", "+9.8 m/s² ± 20 %",
        "the IMU is mounted upside down (its z axis points down)" if level and up < 0 else
        "the accelerometer does not read gravity: not level, or not working",
        "check --apply sets [imu] mounted_upside_down, or mount it the right way up"
        if level and up < 0 else "level the robot; check the IMU's wiring (I2C)",
    ))  # fmt: skip
    if level and up < 0:
        diagnosis.faults.append("imu_flipped")
    for wheel, test in enumerate(facts.alone):
        name, other = WHEELS[wheel], WHEELS[1 - wheel]
        setpoint = test.commanded[wheel]
        own, others = test.rates_rad_s[wheel], test.rates_rad_s[1 - wheel]
        at_rate = abs(own - setpoint) <= RATE_TOLERANCE * abs(setpoint)
        still = abs(others) <= STILL_FRACTION * abs(setpoint)
        measured = f"{name} {own:+.2f}, {other} {others:+.2f} rad/s"
        expected = f"{name} {setpoint:+.2f} ± 10 %, {other} still"
        if at_rate and still:
            add(Finding("blocks", f"{name} wheel alone", True, measured, expected))
            continue
        if runs_away(test, wheel):
            diagnosis.faults.append(f"{name}_motor_or_encoder_reversed")
            add(Finding(
                "blocks", f"{name} wheel alone", False, measured, expected,
                f"the {name} wheel counts backwards and runs away: its motor's leads or its "
                f"encoder's channels are reversed (the floor phase tells which)",
                f"{name}_motor_reversed or {name}_encoder_reversed in [wiring] (check --apply "
                "writes the one the floor shows), or swap that motor's two leads",
            ))  # fmt: skip
            continue
        diagnosis.floor_possible = False  # not a fault the floor phase can drive with
        if abs(own) < STILL_FRACTION * abs(setpoint) and not still:
            diagnosis.faults.append(f"{name}_encoder_on_{other}_wheel")
            add(Finding(
                "blocks", f"{name} wheel alone", False, measured, expected,
                f"the {other} encoder counts while the {name} motor drives: a motor and an "
                "encoder of different wheels share a channel", "swap the encoder connectors",
            ))  # fmt: skip
        elif abs(own) < STILL_FRACTION * abs(setpoint):
            diagnosis.faults.append(f"{name}_no_counts")
            add(Finding(
                "blocks", f"{name} wheel alone", False, measured, expected,
                f"the {name} encoder does not count: the wheel does not turn (motor, driver, "
                "supply) or its encoder is not connected", "check the motor and encoder wiring",
            ))  # fmt: skip
        else:
            diagnosis.faults.append(f"{name}_off_setpoint")
            add(Finding(
                "blocks", f"{name} wheel alone", False, measured, expected,
                f"the {name} wheel does not follow its setpoint", "the motor supply, the "
                "driver, or the firmware's wheel-loop gains",
            ))  # fmt: skip
    if facts.both is not None:
        rates, commanded = facts.both.rates_rad_s, facts.both.commanded
        ok = all(
            abs(r - c) <= RATE_TOLERANCE * abs(c) for r, c in zip(rates, commanded, strict=True)
        )
        add(Finding(
            "blocks", "both wheels", ok,
            f"left {rates[0]:+.2f}, right {rates[1]:+.2f} rad/s",
            f"{commanded[0]:+.2f}, {commanded[1]:+.2f} ± 10 %",
            "the wheels do not follow their setpoints together: the supply sags",
            "the battery and the motor driver's supply",
        ))  # fmt: skip
    bound = facts.stop_bound_s
    stopped = facts.stopped_after_s
    add(Finding(
        "blocks", "watchdog", stopped is not None and stopped <= bound,
        "never stopped" if stopped is None else
        f"braking {stopped:.3f} s after the last command"
        + ("" if facts.still_after_s is None else f", still after {facts.still_after_s:.2f} s"),
        f"≤ {bound:.3f} s (watchdog {facts.watchdog_s:g} s)",
        "the wheels do not stop when commands stop: the firmware's watchdog is not working",
        "do not run this robot: reflash the firmware and check its watchdog",
    ))  # fmt: skip
    if stopped is None or stopped > bound:
        diagnosis.floor_possible = False
    diagnosis.wiring = steadied(facts.alone, in_force)


# --- on the floor ---------------------------------------------------------------------------
def _nice_factor(ratio: float) -> str:
    for factor in (0.25, 0.5, 2.0, 4.0):
        if abs(ratio / factor - 1.0) < SCALE_AGREEMENT:
            return f"{factor:g}"
    return f"{ratio:.3f}"


def _resolve(diagnosis: Diagnosis, reversed_part: str, wheel: int | None = None) -> None:
    """The blocks phase's "motor or encoder reversed" of `wheel` (every wheel: None) as
    the floor phase settled it: `reversed_part` ("motor" or "encoder")."""
    for index, name in enumerate(WHEELS):
        ambiguous = f"{name}_motor_or_encoder_reversed"
        if ambiguous in diagnosis.faults and wheel in (None, index):
            diagnosis.faults[diagnosis.faults.index(ambiguous)] = f"{name}_{reversed_part}_reversed"


def judge_floor(facts: FloorFacts, blocks_faults: list[str], diagnosis: Diagnosis) -> bool:
    """The floor phase, driven with `diagnosis.wiring` (as `judge_blocks` left it). True
    if a wheel turned the wrong way: corrected in `diagnosis.wiring`, the turn in place
    meant nothing, and the phase should be driven again with the correction."""
    add = diagnosis.add
    up = -1.0 if facts.accel_z_m_s2 < 0.0 else 1.0
    straight_m = facts.straight_encoder_m
    straight_turn = up * facts.straight_gyro_rad
    measured = facts.straight_measured_m
    # a straight drive that turned the robot in place: one wheel turns backwards while it
    # counts forwards (a wheel of arc length straight_m turns the robot 2·straight_m / b)
    spun = abs(measured) < 0.5 * abs(straight_m) and abs(straight_turn) > 0.5
    backwards = measured < -0.5 * abs(straight_m)
    wiring = diagnosis.wiring
    straight = f"forward {measured:+.3f} m, turned {math.degrees(straight_turn):+.0f}°"
    straight_expected = f"forward {straight_m:.3f} m ± 5 %, no turn"
    if spun or backwards:
        ambiguous = tuple(
            w for w, n in enumerate(WHEELS) if f"{n}_motor_or_encoder_reversed" in blocks_faults
        )
        if backwards:
            wheels: tuple[int, ...] = (0, 1)
        elif len(ambiguous) == 1:
            # the wheel whose motor the blocks phase corrected: its encoder was the reversed
            # one (which way the robot spun is the physical wheel's side: a swap as well
            # turns it the other way, and the drive again shows the swap)
            wheels = ambiguous
        else:
            wheels = (0,) if straight_turn > 0 else (1,)  # CCW: the left wheel went back
        names = []
        for wheel in wheels:
            name = WHEELS[wheel]
            if f"{name}_motor_or_encoder_reversed" in blocks_faults:
                _resolve(diagnosis, "encoder", wheel)
                names.append(f"{name}_encoder_reversed")
            else:
                names.append(f"{name}_motor_and_encoder_reversed")
            wiring ^= _MOTOR[wheel] | _ENCODER[wheel]
        diagnosis.faults.extend(n for n in names if n not in diagnosis.faults)
        _resolve(diagnosis, "motor")
        which = " and ".join(WHEELS[w] for w in wheels)
        add(Finding(
            "floor", "straight drive", False, straight, straight_expected,
            f"the {which} wheel{'s turn' if len(wheels) > 1 else ' turns'} backwards while "
            "counting forwards: "
            + ", ".join(n.replace("_", " ") for n in names),
            "check --apply corrects it in [wiring]; or swap the motor's leads and the "
            "encoder's channels",
        ))  # fmt: skip
        diagnosis.wiring = wiring
        return True  # the turn in place means nothing with a wheel going the wrong way
    _resolve(diagnosis, "motor")
    distance_ratio = measured / straight_m if straight_m else math.nan
    turn_ratio = (
        up * facts.turn_gyro_rad / facts.turn_encoder_rad if facts.turn_encoder_rad else math.nan
    )
    swapped = turn_ratio < 0
    distance_ok = abs(distance_ratio - 1.0) <= DISTANCE_TOLERANCE
    add(Finding(
        "floor", "straight drive", distance_ok, straight, straight_expected,
        "" if distance_ok else
        f"the robot drives {distance_ratio:.3f} times what its encoders count",
        "" if distance_ok else
        "the encoders' counts per revolution (firmware) or [wheels] wheel_radius_m",
    ))  # fmt: skip
    size = abs(turn_ratio)
    size_ok = abs(size - 1.0) <= GYRO_TOLERANCE
    turn = (
        f"gyro {math.degrees(up * facts.turn_gyro_rad):+.1f}°, "
        f"encoders {math.degrees(facts.turn_encoder_rad):+.1f}°"
    )
    imu = " (the IMU's upside-down mounting taken into account)" if up < 0 else ""
    add(Finding(
        "floor", "turn direction", not swapped, turn, "the gyro's turn of the encoders' sign",
        f"the robot turns the other way than its encoders count{imu}: the left and right "
        "wheels are exchanged (each channel's motor and encoder are the other wheel's)",
        "check --apply sets [wiring] swapped; or exchange the left and right connectors",
    ))  # fmt: skip
    if swapped:
        diagnosis.faults.append("swapped")
        wiring = swap_sides(wiring) ^ WiringFlag.SWAPPED
    size_expected = "the gyro's turn within 5 % of the encoders'"
    if not distance_ok and abs(size / distance_ratio - 1.0) <= SCALE_AGREEMENT:
        # both short (or long) by one factor: the distance carries the wheel radius's
        # error as well, the turn the separation's and the gyro's: their mean is the count's
        factor = 1.0 / math.sqrt(size * distance_ratio)
        wheel_scale = (
            "counts_per_rev" if _nice_factor(factor) != f"{factor:.3f}" else "wheel_radius"
        )
        diagnosis.faults.append(wheel_scale)
        add(Finding(
            "floor", "turn size", False, turn, size_expected,
            f"the gyro sees {size:.3f} of the turn the encoders count, as the "
            f"straight drive: the encoders give {_nice_factor(factor)} times the counts per "
            "revolution the firmware assumes"
            + ("" if wheel_scale == "counts_per_rev" else ", or the wheel radius is off"),
            f"set the firmware's counts per revolution to {_nice_factor(factor)} times "
            "ENCODER_COUNTS_PER_REV and reflash (firmware/README.md)"
            if wheel_scale == "counts_per_rev" else
            f"[wheels] wheel_radius_m times {1 / factor:.3f}, or the firmware's counts per "
            "revolution",
        ))  # fmt: skip
    else:
        add(Finding(
            "floor", "turn size", size_ok, turn, size_expected,
            "" if size_ok else "the gyro's scale or the wheel separation is off by more than 5 %",
            "" if size_ok else "robot-agent calibrate",
        ))  # fmt: skip
        if not size_ok:
            diagnosis.faults.append("gyro_scale_or_separation")
    diagnosis.wiring = wiring
    return False
