"""The robot's side of the serial protocol, each implementation: latency, watchdog, idle, size.

`fleet bench firmware [--json] [--seconds S] [--commands N] [--impl python,hosted,avr]
[--no-build]` runs, one after the other, each implementation of the motor controller behind
its pty: `python` (the Python model, `PtyFirmwareServer`, served from a thread of this
process), `hosted` (the hosted C build, `zf-firmware --trace`) and `avr` (the AVR binary in
the simavr harness, `zf-avr-sim --trace --report-stack`). A host of the bench's own speaks
frames to it (as `tests/firmware/raw_host.py` does) and keeps every telemetry frame; the
C builds are made first (`make -C firmware hosted avr sim`, incremental) unless --no-build.
It prints a table, or with --json one object: `implementations`, a list of one object per
implementation with the keys of `KEYS`; `notes`, per implementation, what a figure is there
or why it is null; `settings`, the run's parameters. A figure that has no meaning for an
implementation is null.

The run, per implementation (all three keep their MCU clock on the wall clock, so an MCU
second takes a wall second; the default run takes about 45 s):

1. HELLO, CONFIGURE (watchdog 200 ms, telemetry 50 Hz), commands of 8 rad/s for 0.4 s
   (every 40 ms), for the wheels to ramp there; then SET_WHEEL_SPEEDS (both wheels)
   alternating 12 and 4 rad/s, each pair of legs one length drawn from 40..45 ms
   (seeded): the wheels' ramp (40 rad/s², 0.2 rad/s a wheel-loop tick) swings about
   8 rad/s and reaches neither setpoint, so every command turns the duty round, and the
   arrivals fall at every phase of the 5 ms wheel loop. For --seconds (10) and at least
   --commands (200) commands: the 50 Hz window.
2. CONFIGURE (200 ms, 196 Hz) and the same commands for max(1, 0.3 × --seconds) s: the
   196 Hz window (196 Hz: the most 115200 baud carries, protocol §6).
3. CONFIGURE (100 ms, 196 Hz), 5 watchdog trials: one command of 8 rad/s, 170 ms silent.
4. STOP.

Definitions (times on the MCU's own clock, which for avr is the simulated one):

- `cmd_to_pwm_p50_us`, `cmd_to_pwm_p99_us`, command-to-PWM latency: from the arrival of a
  SET_WHEEL_SPEEDS frame's last byte (its 0x00 delimiter) at the MCU to the first change
  of the motor duty it causes, over the 50 Hz window's alternating commands, p50 and p99
  (nearest rank), µs. The core applies a setpoint in its 200 Hz wheel loop (core/fw.c,
  control()), so the figure is mostly the wait for the loop's next tick: 0..5 ms, plus
  the loop's own work; a tick whose duty happens to come out unchanged counts to the next.
  avr: the harness's trace, in AVR cycles (1/16 µs). The delimiter's arrival is the cycle
  at which the firmware's receive interrupt read it out of UDR0 (simavr makes each byte
  readable at the line rate, 85 µs a byte); a duty change is a write to OCR1A/B, Timer1's
  control or the direction pins that changes the duty the TB6612FNG applies. The byte
  comes by interrupt, maybe while a tick that has not seen it is still writing its duties,
  so "caused" is: the first change of either wheel's |duty| the new setpoint's way (up
  after 12, down after 4) before the next command arrives. hosted: the hosted layer's
  trace, hal_time_us() when hal_uart_read returns the delimiter and when a hal_motor_drive
  call changes a duty. One thread reads the delimiter, handles the frame, then runs the
  wheel loop, so the first change after the delimiter, either way, is the command's.
  python: the model has no PWM; its "duty" is the setpoint, applied when the model handles
  the frame. Its server advances the model to the moment it read the bytes and handles
  them at once, so read → applied is 0 by construction; what is measured is from the
  host's write() of the frame (the earliest the bytes are on the model's side of the pty)
  to the model's handling (`ReceivedMessage.mcu_time_us`), both on the model's clock (the
  server's clock is this process's time.monotonic): the pty and the server thread's
  wake-up, the model's reaction time.
- `watchdog_err_ms`, watchdog trip error: trip time − the last command's arrival −
  watchdog_ms, the worst of the 5 trials, ms (protocol §6 allows 0..2). avr, hosted: the
  trace; the trip is the first change of a duty to 0 (the brake) after the command's
  duty. python: from telemetry at 196 Hz: the trip is the first TELEMETRY sampled after
  the command was handled that shows WATCHDOG_TRIPPED, so the figure is an upper bound,
  late by up to one telemetry period (5.1 ms); the arrival is the host's write(), as above.
- `telemetry_jitter_p99_us`: p99 of |mcu_time_us difference between consecutive TELEMETRY
  − the configured period (20,000 µs)| over the 50 Hz window (commands included). python:
  the model stamps each frame with the time it was due, so this is 0 by construction.
- `mcu_idle_fraction` {"50hz", "max_hz"}: avr: the share of simulated cycles the AVR spent
  asleep (SLEEP until an interrupt) over the 50 Hz window and over the 196 Hz window, both
  with the windows' wheel commands (about 24 a second), from the harness's idle lines
  (cycles asleep of all cycles, every 100 ms). hosted, python: null (a Linux process has
  no such figure; the hosted build's CPU share is not the MCU's).
- `flash_bytes`, `flash_percent`: avr: .text + .data of firmware/build/avr/zf-firmware.elf
  (`avr-size -C`'s Program), and its share of the ATmega328P's 32768 bytes. `ram_bytes`,
  `ram_percent`: avr: .data + .bss + .noinit (`avr-size -C`'s Data) plus the stack's
  high-water mark (the harness's --report-stack, `stack_high_water_bytes`, read at the
  end of this run), and its share of 2048 bytes. Null for the others (no flash, no RAM
  budget: a Linux process).
- `sim_realtime_factor`: simulated seconds per wall second while it runs. avr: the
  harness's trace, over the whole run (it paces itself to the wall clock, so 1.0 unless
  the machine cannot keep up; what the simulation costs is in the notes: CPU seconds per
  simulated second). hosted, python: 1.0, since their MCU clock is the wall clock.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import itertools
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

IMPLS = ("python", "hosted", "avr")
KEYS = (
    "impl",
    "cmd_to_pwm_p50_us",
    "cmd_to_pwm_p99_us",
    "watchdog_err_ms",
    "telemetry_jitter_p99_us",
    "mcu_idle_fraction",
    "flash_bytes",
    "ram_bytes",
    "flash_percent",
    "ram_percent",
    "sim_realtime_factor",
)
FLASH_TOTAL_BYTES = 32768  # the ATmega328P's
RAM_TOTAL_BYTES = 2048
LOW_RAD_S, MID_RAD_S, HIGH_RAD_S = 4.0, 8.0, 12.0
LEG_S = (0.040, 0.045)
WARMUP_S = 0.4
WATCHDOG_MS = 200
JITTER_HZ = 50
MAX_HZ = 196  # max_telemetry_hz at 115200 baud (protocol §6)
TRIAL_WATCHDOG_MS = 100
TRIALS = 5
TRIAL_SILENCE_S = 0.17
SEED = 1
HANDSHAKE_TIMEOUT_S = 15.0
U32 = 1 << 32


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--seconds", type=float, default=10.0,
        help="MCU seconds of the 50 Hz window (jitter, idle share, the latency's commands); "
        "the 196 Hz window lasts 0.3 times as long, at least 1 s (default 10)",
    )  # fmt: skip
    parser.add_argument(
        "--commands", type=int, default=200,
        help="at least this many wheel commands in the 50 Hz window (default 200)",
    )  # fmt: skip
    parser.add_argument(
        "--impl", default=",".join(IMPLS),
        help=f"which implementations, comma-separated (default {','.join(IMPLS)})",
    )  # fmt: skip
    parser.add_argument(
        "--no-build", action="store_true", help="run the C builds as they are: no make first"
    )
    parser.add_argument(
        "--keep-traces", type=Path, metavar="DIR",
        help="keep the C builds' traces (hosted.trace, avr.trace) and logs in DIR",
    )  # fmt: skip


# --- the host ------------------------------------------------------------------------------
@dataclass
class _Sent:
    message: Any
    seq: int
    wall_s: float  # time.monotonic() just before the write
    zero: int  # its delimiter's index among every 0x00 byte written to the device
    index: int  # its index among the frames sent


class _Host:
    """Speaks frames over the pty; keeps every frame it sent (with the time and its
    delimiter's index) and every telemetry frame it received."""

    def __init__(self, path: str) -> None:
        import serial

        from firmware_bridge.codec import StreamDecoder
        from fleet import defaults

        self.version = defaults.SERIAL_PROTOCOL_VERSION  # the session's, once handshaken
        # a version-2 MCU answers a newer HELLO with its own version: then the host asks
        # for that one (protocol §5); version 1 has no handshake and is not benchmarked
        self.versions = tuple(v for v in defaults.SERIAL_SUPPORTED_PROTOCOL_VERSIONS if v >= 2)
        self.port = serial.Serial(path, defaults.SERIAL_BAUDRATE, timeout=0)
        self.decoder = StreamDecoder(self.version, accept_versions=self.versions)
        self.sent: list[_Sent] = []
        self.telemetry: list[Any] = []
        self.others: list[Any] = []
        self.zeros = 0
        self.seq = 0
        self._write(b"\x00")  # the host's partial frame, if any, ends here (protocol §2)

    def close(self) -> None:
        self.port.close()

    def _write(self, data: bytes) -> float:
        at = time.monotonic()
        self.port.write(data)
        self.zeros += data.count(0)
        return at

    def send(self, message: Any, seq: int | None = None) -> _Sent:
        from firmware_bridge.codec import encode

        if seq is None:
            seq, self.seq = self.seq, (self.seq + 1) & 0xFF
        at = self._write(encode(message, seq))
        sent = _Sent(message, seq, at, self.zeros - 1, len(self.sent))
        self.sent.append(sent)
        return sent

    def pump(self, duration_s: float = 0.0) -> None:
        """Read for `duration_s` (at least once)."""
        from firmware_bridge.messages import Telemetry

        end = time.monotonic() + duration_s
        while True:
            data = self.port.read(4096)
            for decoded in self.decoder.feed(data) if data else ():
                kept = self.telemetry if isinstance(decoded.message, Telemetry) else self.others
                kept.append(decoded.message)
            left = end - time.monotonic()
            if left <= 0:
                return
            if not data:
                time.sleep(min(left, 0.0005))

    def pump_until(self, at_s: float) -> None:
        self.pump(max(0.0, at_s - time.monotonic()))

    def handshake(self) -> None:
        from firmware_bridge.codec import StreamDecoder
        from firmware_bridge.messages import Hello, HelloReply
        from fleet.errors import FleetError

        end = time.monotonic() + HANDSHAKE_TIMEOUT_S
        while time.monotonic() < end:
            mark = len(self.others)
            self.send(Hello(self.version), seq=0)
            self.seq = 1
            stop = time.monotonic() + 0.2
            while time.monotonic() < stop:
                self.pump(0.01)
                replies = [m for m in self.others[mark:] if isinstance(m, HelloReply)]
                if not replies:
                    continue
                if replies[0].protocol_version == self.version:
                    return
                if replies[0].protocol_version not in self.versions:
                    break
                self.version = replies[0].protocol_version  # ask again, for that one
                self.decoder = StreamDecoder(self.version, accept_versions=self.versions)
                break
        raise FleetError(f"no HELLO_REPLY of versions {self.versions} in {HANDSHAKE_TIMEOUT_S:g} s")


# --- the implementations -------------------------------------------------------------------
class _FirstCallClock:
    """time.monotonic, remembering its first reading: the python server's MCU clock starts
    there (FirmwareServer.serve), so a host time converts to the model's MCU time."""

    def __init__(self) -> None:
        self.first: float | None = None

    def __call__(self) -> float:
        now = time.monotonic()
        if self.first is None:
            self.first = now
        return now


class _PythonDevice:
    def __init__(self) -> None:
        from firmware_bridge.sim_firmware.config import FirmwareConfig
        from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer

        self.clock = _FirstCallClock()
        self.server = PtyFirmwareServer(FirmwareConfig(), seed=SEED, clock=self.clock)
        self.start_us = self.server.model.time_us
        self.server.start()
        self.path = self.server.device_path

    def mcu_us(self, wall_s: float) -> float:
        assert self.clock.first is not None
        return self.start_us + (wall_s - self.clock.first) * 1e6

    def stop(self) -> list[Any]:
        """Stop serving; the messages the model received, with their MCU times."""
        self.server.stop()
        return self.server.received()


class _CDevice:
    def __init__(self, impl: str, folder: Path) -> None:
        from firmware_bridge import firmware_process as fp

        self.impl = impl
        self.trace_path = folder / f"{impl}.trace"
        self.trace_path.unlink(missing_ok=True)  # the harness appends
        extra = ["--trace", str(self.trace_path)] + (["--report-stack"] if impl == "avr" else [])
        self.process = fp.FirmwareProcess(
            impl, fp.RobotOptions(seed=SEED), folder / f"{impl}-truth.jsonl", extra=tuple(extra)
        )
        self.path = self.process.device_path

    def stop(self) -> str:
        """SIGTERM, and what it printed on stdout after its pty line (the stack report)."""
        from fleet.errors import FleetError

        proc = self.process.process
        out = ""
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(10)
        if proc.poll() is not None and proc.stdout is not None:
            out = proc.stdout.read().decode(errors="replace")
        said = self.process.stop()
        if proc.returncode != 0 or "runtime error" in said or "AddressSanitizer" in said:
            raise FleetError(f"the {self.impl} firmware exited {proc.returncode}: {said}")
        return out


# --- reading the traces ---------------------------------------------------------------------
@dataclass
class _Trace:
    rx0: list[float] = field(default_factory=list)  # each delimiter's arrival, µs
    duty_t: list[float] = field(default_factory=list)
    duty: list[tuple[float, float]] = field(default_factory=list)
    idle: list[tuple[float, int, int]] = field(default_factory=list)  # t, asleep, cycles
    end: tuple[float, float, float, int, int, float] | None = None


def _read_trace(path: Path) -> _Trace:
    trace = _Trace()
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "rx" and int(parts[2], 16) == 0:
            trace.rx0.append(float(parts[1]))
        elif parts[0] == "duty":
            trace.duty_t.append(float(parts[1]))
            trace.duty.append((float(parts[2]), float(parts[3])))
        elif parts[0] == "idle":
            trace.idle.append((float(parts[1]), int(parts[2]), int(parts[3])))
        elif parts[0] == "end":
            t, wall, cpu, asleep, cycles, lag = parts[1:7]
            trace.end = (float(t), float(wall), float(cpu), int(asleep), int(cycles), float(lag))
    return trace


def _first_change(trace: _Trace, start_us: float, end_us: float, direction: int) -> float | None:
    """When, after `start_us` and before `end_us`, either |duty| first moves in `direction`
    (+1 up, -1 down, 0 either way)."""
    i = bisect.bisect_right(trace.duty_t, start_us)
    prev = trace.duty[i - 1] if i > 0 else (0.0, 0.0)
    for t, now in zip(trace.duty_t[i:], trace.duty[i:], strict=True):
        if t >= end_us:
            return None
        moved = [abs(now[c]) - abs(prev[c]) for c in (0, 1)]
        if any(m * direction > 0 if direction else m != 0 for m in moved):
            return t
        prev = now
    return None


def _brake_after(trace: _Trace, start_us: float, end_us: float) -> float | None:
    """The brake between `start_us` and `end_us`: the first duty write of the run of writes
    that follows the last time both wheels were driven and ends with both at 0 (a duty
    that only passes through 0, the wheel loop reversing, is not a brake)."""
    i = bisect.bisect_right(trace.duty_t, start_us)
    j = bisect.bisect_left(trace.duty_t, end_us)
    driven = [k for k in range(i, j) if trace.duty[k][0] != 0.0 and trace.duty[k][1] != 0.0]
    if not driven or driven[-1] + 1 >= j or trace.duty[j - 1] != (0.0, 0.0):
        return None
    return trace.duty_t[driven[-1] + 1]


def _idle_share(trace: _Trace, start_us: float, end_us: float) -> float | None:
    inside = [s for s in trace.idle if start_us <= s[0] <= end_us]
    if len(inside) < 2 or inside[-1][2] == inside[0][2]:
        return None
    return (inside[-1][1] - inside[0][1]) / (inside[-1][2] - inside[0][2])


# --- one implementation's run ---------------------------------------------------------------
@dataclass
class _Command:
    sent: _Sent
    previous_rad_s: float
    target_rad_s: float


@dataclass
class _Run:
    commands: list[_Command] = field(default_factory=list)  # the 50 Hz window's alternation
    trials: list[_Sent] = field(default_factory=list)
    configure: dict[str, _Sent] = field(default_factory=dict)  # "50hz", "max_hz", "watchdog"
    alternation_start: _Sent | None = None
    telemetry_50hz: list[Any] = field(default_factory=list)


def _alternate(
    host: _Host, seconds: float, at_least: int, rng: random.Random, previous: float
) -> tuple[list[_Command], float]:
    from firmware_bridge.messages import SetWheelSpeeds

    commands: list[_Command] = []
    start = at = time.monotonic()
    leg = LEG_S[0]
    while len(commands) < at_least or at - start < seconds or len(commands) % 2:
        host.pump_until(at)
        if len(commands) % 2 == 0:
            leg = rng.uniform(*LEG_S)
        target = HIGH_RAD_S if len(commands) % 2 == 0 else LOW_RAD_S
        commands.append(_Command(host.send(SetWheelSpeeds(target, target)), previous, target))
        previous = target
        at += leg
    host.pump_until(at)
    return commands, previous


def _drive(host: _Host, args: argparse.Namespace, progress: Callable[[str], None]) -> _Run:
    from firmware_bridge.messages import Configure, SetWheelSpeeds, Stop

    rng = random.Random(SEED)
    run = _Run()
    host.handshake()
    progress(f"50 Hz window, {args.seconds:g} s")
    run.configure["50hz"] = host.send(Configure(WATCHDOG_MS, JITTER_HZ))
    mark = len(host.telemetry)
    for _ in range(round(WARMUP_S / LEG_S[0])):  # fed well within the watchdog
        host.send(SetWheelSpeeds(MID_RAD_S, MID_RAD_S))
        host.pump(LEG_S[0])
    run.commands, previous = _alternate(host, args.seconds, args.commands, rng, MID_RAD_S)
    run.alternation_start = run.commands[0].sent
    run.telemetry_50hz = host.telemetry[mark:]
    max_s = max(1.0, 0.3 * args.seconds)
    progress(f"{MAX_HZ} Hz window, {max_s:g} s")
    run.configure["max_hz"] = host.send(Configure(WATCHDOG_MS, MAX_HZ))
    _alternate(host, max_s, 0, rng, previous)
    progress(f"{TRIALS} watchdog trials")
    run.configure["watchdog"] = host.send(Configure(TRIAL_WATCHDOG_MS, MAX_HZ))
    host.pump(TRIAL_SILENCE_S)
    for _ in range(TRIALS):
        run.trials.append(host.send(SetWheelSpeeds(MID_RAD_S, MID_RAD_S)))
        host.pump(TRIAL_SILENCE_S)
    host.send(Stop())
    host.pump(0.3)  # every byte delivered and traced before the process stops
    return run


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def _jitter_p99(telemetry: list[Any], hz: int) -> float | None:
    period_us = (1_000_000 + hz // 2) // hz  # as the core computes it
    # the first two may be of the old rate (sampled before the CONFIGURE took effect)
    stamps = [t.mcu_time_us for t in telemetry[2:]]
    deviations = [abs((b - a) % U32 - period_us) for a, b in itertools.pairwise(stamps)]
    return float(_percentile(deviations, 99)) if deviations else None


def _next_after(host: _Host, sent: _Sent) -> _Sent | None:
    return host.sent[sent.index + 1] if sent.index + 1 < len(host.sent) else None


def _empty(impl: str) -> dict[str, Any]:
    return {key: None for key in KEYS} | {"impl": impl}


def _drive_device(
    device: Any, args: argparse.Namespace, progress: Callable[[str], None]
) -> tuple[_Host, _Run, Any]:
    """Drive `device` (a _CDevice or _PythonDevice) through the bench's run; the host, the
    run, and what the device's stop() returns. The device is stopped whatever happens."""
    try:
        host = _Host(device.path)
        try:
            run = _drive(host, args, progress)
        finally:
            host.close()
    finally:
        stopped = device.stop()
    return host, run, stopped


def _measure_c(
    impl: str, folder: Path, args: argparse.Namespace, progress: Callable[[str], None]
) -> tuple[dict[str, Any], dict[str, str]]:
    from fleet.errors import FleetError

    device = _CDevice(impl, folder)
    host, run, stdout = _drive_device(device, args, progress)
    trace = _read_trace(device.trace_path)
    if len(trace.rx0) != host.zeros:
        raise FleetError(
            f"the {impl} trace has {len(trace.rx0)} delimiters, the host wrote {host.zeros}"
        )

    def arrival(sent: _Sent | None) -> float:
        return math.inf if sent is None else trace.rx0[sent.zero]

    result, notes = _empty(impl), {}
    latencies, missed = [], 0
    for c in run.commands:
        at = arrival(c.sent)
        # hosted: one thread reads the delimiter, handles the frame and then runs the wheel
        # loop, so every duty write after the delimiter is the command's; avr: the byte
        # arrives by interrupt, maybe while a wheel-loop tick that has not seen it is still
        # writing, so only a change the new setpoint's way counts
        up = 1 if c.target_rad_s > c.previous_rad_s else -1
        direction = up if impl == "avr" else 0
        changed = _first_change(trace, at, arrival(_next_after(host, c.sent)), direction)
        if changed is None:
            missed += 1
        else:
            latencies.append(changed - at)
    if latencies:
        result["cmd_to_pwm_p50_us"] = round(_percentile(latencies, 50), 1)
        result["cmd_to_pwm_p99_us"] = round(_percentile(latencies, 99), 1)
    where = (
        "the AVR's cycles: the delimiter read from UDR0 to the register write that turned the "
        "duty (OCR1A/B or a direction pin)"
        if impl == "avr"
        else "hal_time_us(): the delimiter read by hal_uart_read to the hal_motor_drive that "
        "turned the duty"
    )
    late = sum(latency > 6000 for latency in latencies)
    notes["cmd_to_pwm"] = (
        f"{len(latencies)} commands, {where}; the core applies a setpoint in its 200 Hz "
        "wheel loop, so this is mostly the wait for its next tick (0..5 ms)"
        + (
            f"; {late} took over 6 ms: the first tick that ran with them left the duty as "
            "it was, and the change came a tick later"
            if late
            else ""
        )
        + (f"; {missed} commands showed no change before the next one" if missed else "")
    )
    errors = []
    for trial in run.trials:
        at = arrival(trial)
        braked = _brake_after(trace, at, arrival(_next_after(host, trial)))
        if braked is not None:
            errors.append((braked - at) / 1000 - TRIAL_WATCHDOG_MS)
    if errors:
        result["watchdog_err_ms"] = round(max(errors), 3)
    notes["watchdog"] = (
        f"worst of {len(errors)} trials (watchdog {TRIAL_WATCHDOG_MS} ms): from the command's "
        f"delimiter to the brake's first duty write, in the trace; all: "
        + ", ".join(f"{e:.3f}" for e in errors)
        + " ms"
    )
    result["telemetry_jitter_p99_us"] = _jitter_p99(run.telemetry_50hz, JITTER_HZ)
    notes["jitter"] = (
        f"{len(run.telemetry_50hz)} frames at {JITTER_HZ} Hz; the core stamps a frame when its "
        "main loop finds it due, after the wake-up and any wheel-loop work"
    )
    if impl == "hosted":
        result["sim_realtime_factor"] = 1.0
        notes["sim_realtime_factor"] = "1.0: the hosted MCU clock is the monotonic clock"
        notes["mcu_idle_fraction"] = (
            "null: a Linux process has no such figure (its CPU share is not the MCU's)"
        )
        notes["flash_ram"] = "null: a Linux process has no flash or RAM budget"
        return result, notes

    # avr: the idle share, the sizes, the speed against real time
    assert run.alternation_start is not None
    start_50 = arrival(run.alternation_start)
    end_50, start_max = arrival(run.configure["max_hz"]), arrival(run.configure["max_hz"])
    end_max = arrival(run.configure["watchdog"])
    result["mcu_idle_fraction"] = {
        "50hz": _round(_idle_share(trace, start_50, end_50), 4),
        "max_hz": _round(_idle_share(trace, start_max + 50_000, end_max), 4),
    }
    notes["mcu_idle_fraction"] = (
        f"simulated cycles asleep over the {JITTER_HZ} Hz window "
        f"({(end_50 - start_50) / 1e6:.1f} s) and the {MAX_HZ} Hz window "
        f"({(end_max - start_max) / 1e6:.1f} s), about 24 wheel commands a second in both"
    )
    from firmware_bridge import firmware_process as fp

    flash, static = _avr_size(fp.AVR_ELF)
    stack = re.search(r"^stack_high_water_bytes (\d+)$", stdout, re.MULTILINE)
    if stack is None:
        raise FleetError(f"the harness reported no stack high-water mark: {stdout!r}")
    ram = static + int(stack.group(1))
    result["flash_bytes"] = flash
    result["flash_percent"] = round(100 * flash / FLASH_TOTAL_BYTES, 2)
    result["ram_bytes"] = ram
    result["ram_percent"] = round(100 * ram / RAM_TOTAL_BYTES, 2)
    notes["flash_ram"] = (
        f"avr-size -C: program {flash} B (.text + .data); RAM {static} B static (.data + "
        f".bss + .noinit) + {stack.group(1)} B stack high-water (--report-stack, this run)"
    )
    if trace.end is not None:
        t_us, wall_s, cpu_s, _, _, lag_ms = trace.end
        result["sim_realtime_factor"] = round(t_us / 1e6 / wall_s, 4)
        notes["sim_realtime_factor"] = (
            f"{t_us / 1e6:.2f} simulated s in {wall_s:.2f} wall s (the harness paces itself "
            f"to the wall clock); it cost {cpu_s / (t_us / 1e6):.2f} CPU s per simulated s"
            + (f"; {lag_ms:.1f} ms of lag dropped" if lag_ms else "")
        )
    return result, notes


def _round(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)


def _avr_size(elf: Path) -> tuple[int, int]:
    """(flash, static RAM) bytes: avr-size -C's Program and Data."""
    from fleet.errors import FleetError

    if shutil.which("avr-size") is None:
        raise FleetError("avr-size not found: apt-get install --no-install-recommends binutils-avr")
    out = subprocess.run(
        ["avr-size", "-C", "--mcu=atmega328p", str(elf)], capture_output=True, text=True,
        check=True,
    ).stdout  # fmt: skip
    program = re.search(r"Program:\s+(\d+) bytes", out)
    data = re.search(r"Data:\s+(\d+) bytes", out)
    if program is None or data is None:
        raise FleetError(f"cannot read avr-size's output: {out!r}")
    return int(program.group(1)), int(data.group(1))


def _measure_python(
    folder: Path, args: argparse.Namespace, progress: Callable[[str], None]
) -> tuple[dict[str, Any], dict[str, str]]:
    from firmware_bridge.messages import StatusFlag
    from fleet.errors import FleetError

    del folder
    device = _PythonDevice()
    host, run, received = _drive_device(device, args, progress)
    # the model received every frame sent, in order (the line is clean: no noise)
    if len(received) != len(host.sent) or any(
        type(r.message) is not type(s.message) for r, s in zip(received, host.sent, strict=True)
    ):
        raise FleetError(
            f"the python model received {len(received)} frames, the host sent {len(host.sent)}"
        )
    handled = {id(s): r.mcu_time_us for s, r in zip(host.sent, received, strict=True)}
    result, notes = _empty("python"), {}
    latencies = [handled[id(c.sent)] - device.mcu_us(c.sent.wall_s) for c in run.commands]
    result["cmd_to_pwm_p50_us"] = round(_percentile(latencies, 50), 1)
    result["cmd_to_pwm_p99_us"] = round(_percentile(latencies, 99), 1)
    notes["cmd_to_pwm"] = (
        f"{len(latencies)} commands: no PWM; from the host's write() of the frame to the "
        "model's handling, at which the setpoint is applied (read → applied is 0 by "
        "construction: the server handles the bytes at the time it reads them), on the "
        "model's clock: the pty and the server thread's wake-up"
    )
    errors = []
    telemetry = host.telemetry
    for trial in run.trials:
        applied = handled[id(trial)]
        nxt = _next_after(host, trial)
        until = handled[id(nxt)] if nxt is not None else math.inf
        trips = [
            t.mcu_time_us
            for t in telemetry
            if applied < t.mcu_time_us < until and t.status & StatusFlag.WATCHDOG_TRIPPED
        ]
        if trips:
            errors.append((trips[0] - device.mcu_us(trial.wall_s)) / 1000 - TRIAL_WATCHDOG_MS)
    if errors:
        result["watchdog_err_ms"] = round(max(errors), 3)
    notes["watchdog"] = (
        f"worst of {len(errors)} trials (watchdog {TRIAL_WATCHDOG_MS} ms), from telemetry at "
        f"{MAX_HZ} Hz: an upper bound, late by up to one period "
        f"({1e3 / MAX_HZ:.1f} ms); all: " + ", ".join(f"{e:.3f}" for e in errors) + " ms"
    )
    result["telemetry_jitter_p99_us"] = _jitter_p99(run.telemetry_50hz, JITTER_HZ)
    notes["jitter"] = (
        f"{len(run.telemetry_50hz)} frames at {JITTER_HZ} Hz; 0 by construction: the model "
        "stamps each frame with the time it was due, however late its thread runs"
    )
    result["sim_realtime_factor"] = 1.0
    notes["sim_realtime_factor"] = "1.0: the model's MCU clock is the wall clock"
    notes["mcu_idle_fraction"] = "null: a Python thread has no MCU to idle"
    notes["flash_ram"] = "null: a Python process has no flash or RAM budget"
    return result, notes


# --- the command ----------------------------------------------------------------------------
def measure(args: argparse.Namespace, progress: Callable[[str], None]) -> dict[str, Any]:
    """The JSON object `run` prints: implementations, notes, settings."""
    from firmware_bridge import firmware_process as fp
    from fleet.errors import FleetError

    impls = [name.strip() for name in args.impl.split(",") if name.strip()]
    unknown = sorted(set(impls) - set(IMPLS))
    if unknown or not impls:
        raise FleetError(f"--impl takes some of {', '.join(IMPLS)}, not {args.impl!r}")
    if not args.seconds > 0 or args.commands < 1:
        raise FleetError("--seconds must be positive and --commands at least 1")
    c_impls = [impl for impl in impls if impl != "python"]
    if c_impls and not args.no_build:
        why = fp.toolchain_missing()
        if why is not None:
            raise FleetError(f"the C firmware needs its toolchain: {why} (or --impl python)")
        targets = {"hosted": ("hosted",), "avr": ("avr", "sim")}
        fp.build(*[t for impl in c_impls for t in targets[impl]])
    for impl in c_impls:
        why = fp.missing(impl)
        if why is not None:
            raise FleetError(f"the {impl} firmware cannot run: {why}")
    results, notes = [], {}
    with tempfile.TemporaryDirectory(prefix="zf-bench-firmware-") as tmp:
        if args.keep_traces is not None:
            args.keep_traces.mkdir(parents=True, exist_ok=True)
            tmp = str(args.keep_traces)
        for impl in impls:

            def say(what: str, impl: str = impl) -> None:
                progress(f"{impl}: {what}")

            folder = Path(tmp)
            if impl == "python":
                result, note = _measure_python(folder, args, say)
            else:
                result, note = _measure_c(impl, folder, args, say)
            results.append(result)
            notes[impl] = note
    return {
        "implementations": results,
        "notes": notes,
        "settings": {
            "window_50hz_s": args.seconds,
            "window_max_hz_s": max(1.0, 0.3 * args.seconds),
            "max_hz": MAX_HZ,
            "min_commands": args.commands,
            "setpoints_rad_s": [LOW_RAD_S, HIGH_RAD_S],
            "leg_ms": [LEG_S[0] * 1e3, LEG_S[1] * 1e3],
            "watchdog_ms_in_trials": TRIAL_WATCHDOG_MS,
            "watchdog_trials": TRIALS,
            "flash_total_bytes": FLASH_TOTAL_BYTES,
            "ram_total_bytes": RAM_TOTAL_BYTES,
        },
    }


def run(args: argparse.Namespace) -> int:
    def progress(what: str) -> None:
        print(what, file=sys.stderr, flush=True)

    results = measure(args, progress)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    _print_table(results)
    return 0


def _fmt(value: Any, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def _print_table(results: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    rows = results["implementations"]
    s = results["settings"]
    table = Table(
        title=f"fleet bench firmware: {s['window_50hz_s']:g} s at 50 Hz, "
        f"{s['window_max_hz_s']:g} s at {s['max_hz']} Hz, {s['watchdog_trials']} watchdog trials"
    )
    table.add_column("figure")
    for row in rows:
        table.add_column(row["impl"], justify="right")

    def idle(row: dict[str, Any], which: str) -> str:
        return _fmt((row["mcu_idle_fraction"] or {}).get(which), ".3f")

    def sized(row: dict[str, Any], size: str, percent: str) -> str:
        if row[size] is None:
            return "—"
        return f"{row[size]:,} ({row[percent]:.1f} %)"

    lines: list[tuple[str, Callable[[dict[str, Any]], str]]] = [
        ("command → PWM p50 (µs)", lambda r: _fmt(r["cmd_to_pwm_p50_us"], ",.0f")),
        ("command → PWM p99 (µs)", lambda r: _fmt(r["cmd_to_pwm_p99_us"], ",.0f")),
        ("watchdog trip error, worst (ms)", lambda r: _fmt(r["watchdog_err_ms"], ".3f")),
        ("telemetry jitter p99 at 50 Hz (µs)",
         lambda r: _fmt(r["telemetry_jitter_p99_us"], ",.0f")),
        ("MCU idle share at 50 Hz", lambda r: idle(r, "50hz")),
        (f"MCU idle share at {s['max_hz']} Hz", lambda r: idle(r, "max_hz")),
        (f"flash, bytes (of {s['flash_total_bytes']:,})",
         lambda r: sized(r, "flash_bytes", "flash_percent")),
        (f"RAM + stack, bytes (of {s['ram_total_bytes']:,})",
         lambda r: sized(r, "ram_bytes", "ram_percent")),
        ("simulated s per wall s", lambda r: _fmt(r["sim_realtime_factor"], ".3f")),
    ]  # fmt: skip
    for label, cell in lines:
        table.add_row(label, *(cell(row) for row in rows))
    console = Console()
    console.print(table)
    titles = {
        "cmd_to_pwm": "command → PWM",
        "watchdog": "watchdog",
        "jitter": "jitter",
        "mcu_idle_fraction": "idle share",
        "flash_ram": "flash, RAM",
        "sim_realtime_factor": "simulated/wall",
    }
    for impl, notes in results["notes"].items():
        console.print(f"[bold]{impl}[/bold]")
        for key, title in titles.items():
            if key in notes:
                console.print(f"  {title}: {notes[key]}", highlight=False)
