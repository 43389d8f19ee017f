"""The seam between an agent and its wheels: one `MotorController` protocol, three backends.

An agent receives a `MotorController` from `open_motor_controller(url)` and never knows
which one it has. The URL grammar (documented in docs/firmware-bridge.md):

- a pyserial URL or device path — `/dev/ttyUSB0`, `/dev/serial/by-id/…`,
  `socket://host:port` — the real serial link (`SerialLink`) to a motor controller;
- `sim-pty://OPTIONS` — the simulated firmware on a real pseudo-terminal in this
  process, opened through the same `SerialLink`: the real serial path, real time only;
- `loopback://OPTIONS` — the firmware model in this process, fed the same encoded bytes
  through an in-memory pipe (codec exercised, no OS device), clocked by the caller's
  clock: what replaces serial in most tests and in large simulated fleets;
- `sim-avr://OPTIONS`, `sim-hosted://OPTIONS` — the reference C firmware in a process of
  its own (the real AVR binary in simavr, or the hosted build), behind a pty, through the
  same `SerialLink` (`firmware_bridge.process_motor`).

OPTIONS are `name=value` pairs joined by `&`: `seed` (the model's random seed),
`record=PATH` (write the firmware's record of every received command to PATH as JSON
lines when the controller closes), and every simulated-firmware parameter by its name
(`initial_pose=x,y,theta`, `wheel_radius_error=0.01`, …).
"""

from __future__ import annotations

import dataclasses
import json
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

from firmware_bridge.codec import StreamDecoder, encode
from firmware_bridge.link import (
    LinkDownError,
    LinkState,
    SerialLink,
    checked_wiring,
    limited_wheel_speeds,
    validate_hello_reply,
    wheel_speed_limit_rad_s,
)
from firmware_bridge.messages import (
    ConfigureReply,
    GetStats,
    Hello,
    HelloReply,
    Message,
    Ping,
    Pong,
    SetWheelSpeeds,
    SetWiring,
    Stats,
    Stop,
    Telemetry,
    wiring_names,
)
from firmware_bridge.sim_firmware.config import FirmwareConfig, firmware_config_from_options
from firmware_bridge.sim_firmware.line_noise import LineNoise
from firmware_bridge.sim_firmware.model import FirmwareModel, ReceivedMessage
from firmware_bridge.sim_firmware.parameters import CONFIG_PARAMETERS
from fleet import defaults
from fleet.errors import FleetError
from fleet.output import output_file

TelemetryCallback = Callable[[Telemetry, float], None]
StateCallback = Callable[[LinkState], None]
Clock = Callable[[], float]


@dataclass(frozen=True, slots=True)
class TrueState:
    """A simulated robot's true pose and speeds (None from real hardware)."""

    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    w_rad_s: float


@runtime_checkable
class MotorController(Protocol):
    """What an agent needs from its motor controller."""

    firmware: HelloReply | None  # the handshake's facts, once open
    mcu_stats: Stats | None  # the newest STATS of a version-2/3 firmware (counters, boots)
    on_telemetry: TelemetryCallback | None
    on_state_change: StateCallback | None

    def open(self) -> HelloReply: ...
    def set_wheel_speeds(self, left_rad_s: float, right_rad_s: float) -> int: ...
    def stop(self) -> int: ...
    def ping(self, timeout_s: float = 1.0) -> float:
        """The round trip of a PING to the MCU and its PONG back, s (FleetError if none)."""
        ...

    def set_wiring(self, wiring: int, timeout_s: float = 1.0) -> object:
        """New wiring corrections (WiringFlag bits): sent now if connected, and after every
        handshake from then on (FleetError if the firmware refuses them)."""
        ...

    def poll(self) -> None:
        """Let a simulated controller's time catch up with its clock (no-op on hardware)."""
        ...

    @property
    def link_state(self) -> str: ...
    @property
    def max_wheel_speed_rad_s(self) -> float: ...
    def truth(self) -> TrueState | None: ...
    def close(self) -> None: ...

    @property
    def simulated_cpu_s(self) -> float:
        """CPU time the caller's thread has spent standing in for the MCU: the simulated
        firmware's physics and its side of the wire (0 on hardware, and where the firmware
        runs in a thread or process of its own). What a robot's agent would not spend."""
        ...


# --- the real serial link ------------------------------------------------------------------
class SerialMotorController(SerialLink):
    """The serial link as a MotorController: hardware has no truth and needs no polling."""

    def poll(self) -> None:
        return None

    @property
    def link_state(self) -> str:
        return self.state.value

    def truth(self) -> TrueState | None:
        return None

    @property
    def simulated_cpu_s(self) -> float:
        return 0.0


# --- the firmware's record of what it received -----------------------------------------------
def write_record(path: Path, received: list[ReceivedMessage]) -> None:
    """JSON lines, one per message the firmware received: MCU time, seq, type, fields."""
    with path.open("w") as out:
        for item in received:
            line = {"mcu_time_us": item.mcu_time_us, "seq": item.seq}
            line["type"] = type(item.message).__name__
            if isinstance(item.message, SetWheelSpeeds):
                line["left_rad_s"] = item.message.left_rad_s
                line["right_rad_s"] = item.message.right_rad_s
            out.write(json.dumps(line) + "\n")


def read_record(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _truth_of(model: FirmwareModel) -> TrueState:
    pose = model.pose
    return TrueState(pose.x_m, pose.y_m, pose.theta_rad, pose.v_m_s, pose.omega_rad_s)


# --- the simulated firmware on a pty -----------------------------------------------------------
class SimPtyMotorController(SerialMotorController):
    """A `PtyFirmwareServer` in this process and the real `SerialLink` to its pty."""

    def __init__(
        self, config: FirmwareConfig, seed: int, record: Path | None = None, wiring: int = 0
    ) -> None:
        from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer

        self._server = PtyFirmwareServer(config, seed)
        self._record = record
        self._server.start()
        super().__init__(self._server.address, wiring=wiring)

    def truth(self) -> TrueState | None:
        with self._server.lock:
            return _truth_of(self._server.model)

    def place(self, on_blocks: bool) -> None:
        """Simulation: the robot lifted onto blocks, or set down on the floor."""
        with self._server.lock:
            self._server.model.on_blocks = on_blocks

    def close(self) -> None:
        super().close()
        self._server.stop()
        if self._record is not None:
            write_record(self._record, self._server.received())


# --- the firmware model in-process -------------------------------------------------------------
_HELLO_TRIES = 20  # a handshake lost on a noisy line is tried again, as SerialLink repeats HELLO


class LoopbackMotorController:
    """The firmware model behind an in-memory byte pipe, its MCU clock on `clock` (s)."""

    def __init__(
        self, config: FirmwareConfig, seed: int, clock: Clock = time.monotonic,
        record: Path | None = None, wiring: int = 0,
    ) -> None:  # fmt: skip
        self.model = FirmwareModel(config, seed)
        self.wiring = checked_wiring(wiring)  # the robot's wiring corrections (SET_WIRING)
        self.firmware: HelloReply | None = None
        self.mcu_stats: Stats | None = None
        self._next_stats_s = float("inf")
        self.on_telemetry: TelemetryCallback | None = None
        self.on_state_change: StateCallback | None = None
        self._clock = clock
        self._record = record
        self._t0_s: float | None = None
        self._mcu_t0_us = self.model.time_us
        self._to_host = StreamDecoder(
            defaults.SERIAL_PROTOCOL_VERSION, defaults.SERIAL_SUPPORTED_PROTOCOL_VERSIONS
        )
        self.noise = LineNoise(config.frame_fault_rate, seed)  # the "wire", both ways
        self._tx_seq = 0
        self._mcu_seq = 0
        self._state = LinkState.CLOSED
        self.commands_clamped = 0
        self.commands_refused = 0
        self._simulated_cpu_s = 0.0  # see MotorController.simulated_cpu_s

    @property
    def link_state(self) -> str:
        return self._state.value

    @property
    def max_wheel_speed_rad_s(self) -> float:
        return wheel_speed_limit_rad_s(self.firmware)

    def _set_state(self, state: LinkState) -> None:
        self._state = state
        if self.on_state_change is not None:
            self.on_state_change(state)

    def open(self) -> HelloReply:
        """Handshake as SerialLink does: HELLO of this host's version, and of the
        firmware's own if it answers with an older one (version 2: no session yet)."""
        self._t0_s = self._clock()
        reply = self._hello(defaults.SERIAL_PROTOCOL_VERSION)
        if 2 <= reply.protocol_version < defaults.SERIAL_PROTOCOL_VERSION:
            reply = self._hello(reply.protocol_version)
        validate_hello_reply(reply)
        self.firmware = reply
        self._to_host.use_version(reply.protocol_version)
        self._correct_wiring(reply)
        if reply.protocol_version >= 2:
            self._ask_stats()
        self._set_state(LinkState.CONNECTED)
        return reply

    def _correct_wiring(self, reply: HelloReply) -> None:
        """SET_WIRING after the handshake, as SerialLink does (version 3; an older firmware
        cannot correct wiring, so corrections asked of it are an error)."""
        if reply.protocol_version < 3:
            if self.wiring:
                raise FleetError(
                    f"loopback firmware speaks protocol version {reply.protocol_version}: "
                    f"it cannot correct this robot's wiring ({wiring_names(self.wiring)})"
                )
            return
        for _ in range(_HELLO_TRIES):  # a noisy line may lose it, as SerialLink repeats it
            replies = self._exchange(SetWiring(self.wiring))
            answers = [m for m in replies if isinstance(m, ConfigureReply)]
            if answers:
                break
        if not answers or answers[0].result != 0 or answers[0].wiring != self.wiring:
            raise FleetError(
                f"loopback firmware did not take the wiring corrections "
                f"{wiring_names(self.wiring)}: {answers or 'no reply'}"
            )

    def _hello(self, version: int) -> HelloReply:
        for _ in range(_HELLO_TRIES):  # a noisy line may lose one, as SerialLink repeats it
            self._tx_seq = 0  # every HELLO of a handshake carries seq 0
            replies = self._exchange(Hello(version))
            hello = [m for m in replies if isinstance(m, HelloReply)]
            if hello:
                return hello[0]
        raise FleetError("loopback firmware did not answer HELLO")

    def _ask_stats(self) -> None:
        # As SerialLink does: after the handshake and then every SERIAL_STATS_INTERVAL_S.
        for reply in self._exchange(GetStats()):
            if isinstance(reply, Stats):
                self.mcu_stats = reply
        self._next_stats_s = self._clock() + defaults.SERIAL_STATS_INTERVAL_S

    def _mcu_now_us(self) -> int:
        if self._t0_s is None:
            raise LinkDownError("loopback motor controller is not open")
        return self._mcu_t0_us + round((self._clock() - self._t0_s) * 1e6)

    def _mcu_frames(self, messages: list[Message]) -> list[bytes]:
        """What the firmware sends, encoded by it and through the noisy wire."""
        frames = []
        for message in messages:
            frames.append(self.noise.apply(encode(message, self._mcu_seq)))
            self._mcu_seq = (self._mcu_seq + 1) & 0xFF
        return frames

    def _host_receive(self, frames: list[bytes]) -> list[Message]:
        """The frames decoded on the host side, as they would come off a serial line."""
        out: list[Message] = []
        for frame in frames:
            out.extend(decoded.message for decoded in self._to_host.feed(frame))
        return out

    def _advance(self) -> list[bytes]:
        """The firmware's time caught up with the clock: the frames it sent meanwhile."""
        started_s = time.thread_time()
        frames = self._mcu_frames(self.model.advance_to(self._mcu_now_us()))
        self._simulated_cpu_s += time.thread_time() - started_s
        return frames

    @property
    def simulated_cpu_s(self) -> float:
        return self._simulated_cpu_s

    def _deliver(self, messages: list[Message]) -> None:
        now_s = self._clock()
        for message in messages:
            if isinstance(message, Telemetry) and self.on_telemetry is not None:
                self.on_telemetry(message, now_s)

    def poll(self) -> None:
        if self._state is not LinkState.CONNECTED:
            return
        self._deliver(self._host_receive(self._advance()))
        if self._clock() >= self._next_stats_s:
            self._ask_stats()

    def _exchange(self, message: Message) -> list[Message]:
        """Let time pass to now, then hand one host frame to the firmware; return replies."""
        before = self._host_receive(self._advance())
        frame = encode(message, self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        started_s = time.thread_time()
        replies = self._mcu_frames(self.model.receive(self.noise.apply(frame)))
        self._simulated_cpu_s += time.thread_time() - started_s
        self._deliver(before)
        return self._host_receive(replies)

    def set_wheel_speeds(self, left_rad_s: float, right_rad_s: float) -> int:
        speeds, clamped = limited_wheel_speeds(left_rad_s, right_rad_s, self.max_wheel_speed_rad_s)
        if speeds is None:
            self.commands_refused += 1
            raise FleetError(
                f"refused non-finite wheel speeds {(left_rad_s, right_rad_s)} rad/s; "
                "nothing was sent"
            )
        self.commands_clamped += clamped
        return self._command(SetWheelSpeeds(*speeds))

    def stop(self) -> int:
        return self._command(Stop())

    def set_wiring(self, wiring: int, timeout_s: float = 1.0) -> None:
        """New wiring corrections, sent now if open (as SerialLink.set_wiring)."""
        self.wiring = checked_wiring(wiring)
        if self._state is LinkState.CONNECTED and self.firmware is not None:
            self._correct_wiring(self.firmware)

    def ping(self, timeout_s: float = 1.0) -> float:
        """A PING through the in-memory wire: its round trip on the caller's clock (none
        passes while the model answers, so 0 in simulated time)."""
        if self._state is not LinkState.CONNECTED:
            raise LinkDownError(f"loopback motor controller is {self._state.value}")
        sent_s = self._clock()
        token = self._mcu_now_us() & 0xFFFFFFFF
        for _ in range(_HELLO_TRIES):  # a noisy line may lose either frame
            replies = self._exchange(Ping(token))
            if any(isinstance(m, Pong) and m.token == token for m in replies):
                return self._clock() - sent_s
        raise FleetError(f"loopback firmware: no PONG within {timeout_s} s")

    def _command(self, message: Message) -> int:
        if self._state is not LinkState.CONNECTED:
            raise LinkDownError(f"loopback motor controller is {self._state.value}")
        seq = self._tx_seq
        self._deliver(self._exchange(message))
        return seq

    def truth(self) -> TrueState | None:
        return _truth_of(self.model)

    def place(self, on_blocks: bool) -> None:
        """Simulation: the robot lifted onto blocks, or set down on the floor."""
        self.model.on_blocks = on_blocks

    def close(self) -> None:
        if self._state is LinkState.CLOSED and self._t0_s is None:
            return
        self._t0_s = None
        self._set_state(LinkState.CLOSED)
        if self._record is not None:
            write_record(self._record, list(self.model.received))


# --- the factory -------------------------------------------------------------------------------
SIM_SCHEMES = defaults.SIM_MOTOR_SCHEMES


def url_options(url: str) -> dict[str, str]:
    """A simulated motor controller's OPTIONS: `name=value` pairs after `://`, joined by
    `&`, each value URL-decoded; FleetError for a pair that is not one, or a name twice."""
    options: dict[str, str] = {}
    for pair in filter(None, url.partition("://")[2].split("&")):
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise FleetError(f"motor controller {url!r}: option {pair!r} is not name=value")
        if name in options:
            raise FleetError(f"motor controller {url!r}: option {name!r} given twice")
        options[name] = urllib.parse.unquote(value)
    return options


def parse_sim_url(url: str) -> tuple[str, int, Path | None, FirmwareConfig]:
    """(scheme, seed, record path, firmware config) of a `loopback://` or `sim-pty://` URL."""
    scheme = url.partition("://")[0]
    if scheme not in SIM_SCHEMES:
        raise FleetError(f"{url!r} is not a simulated motor controller ({', '.join(SIM_SCHEMES)})")
    options = url_options(url)
    known = ["seed", "record", *(p.name for p in CONFIG_PARAMETERS)]  # every one a URL takes
    unknown = [name for name in options if name not in known]
    if unknown:
        raise FleetError(
            f"motor controller {url!r}: unknown option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(map(repr, unknown))} (known: {', '.join(known)})"
        )
    seed_text = options.pop("seed", str(defaults.SIM_SEED))
    try:
        seed = int(seed_text)
    except ValueError:
        raise FleetError(
            f"motor controller {url!r}: seed={seed_text!r} is not an integer"
        ) from None
    record_text = options.pop("record", None)
    record = Path(record_text) if record_text else None
    # written when the controller closes: a path it could never write is refused now,
    # not found out at the end of the run with the record lost
    if record is not None:
        output_file(record, f"motor controller {url!r}: record=")
    try:
        config = firmware_config_from_options(options)
    except FleetError as err:
        raise FleetError(f"motor controller {url!r}: {err}") from None
    # a long simulated run keeps every received message, so the record is complete
    if record is not None and "received_log_max" not in options:
        config = _with_full_log(config)
    return scheme, seed, record, config


def _with_full_log(config: FirmwareConfig) -> FirmwareConfig:
    return dataclasses.replace(config, received_log_max=10_000_000)


def check_motor_url(url: str) -> str:
    """`url` if it can name a motor controller, else FleetError saying why: a simulated
    one's options are parsed, a `socket://` one needs HOST:PORT. A device path is not
    looked for: a USB adapter may be plugged in after the agent starts."""
    scheme = url.partition("://")[0] if "://" in url else ""
    if scheme in SIM_SCHEMES:
        parse_sim_url(url)
    elif scheme in defaults.FIRMWARE_PROCESS_SCHEMES:
        from firmware_bridge.process_motor import parse_process_url

        parse_process_url(url)
    elif scheme == "socket":
        host, _, port = url.removeprefix("socket://").partition("/")[0].rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise FleetError(f"motor controller {url!r}: socket:// needs HOST:PORT, port 1-65535")
    return url


def open_motor_controller(
    url: str, clock: Clock = time.monotonic, wiring: int = 0
) -> MotorController:
    """The motor controller a URL names (not yet opened: call `open()`); `wiring` are the
    robot's wiring corrections (WiringFlag bits), sent after every handshake."""
    scheme = url.partition("://")[0] if "://" in url else ""
    if scheme in SIM_SCHEMES:
        scheme, seed, record, config = parse_sim_url(url)
        if scheme == "loopback":
            return LoopbackMotorController(config, seed, clock, record, wiring)
        return SimPtyMotorController(config, seed, record, wiring)
    if scheme in defaults.FIRMWARE_PROCESS_SCHEMES:
        from firmware_bridge.process_motor import ProcessMotorController

        return ProcessMotorController(url, wiring)
    return SerialMotorController(url, wiring=wiring)
