"""Motor controllers that are the reference C firmware in a process of its own: the real
AVR binary in simavr (`sim-avr://OPTIONS`) or the hosted build (`sim-hosted://OPTIONS`),
opened through the same `SerialLink` as a robot's USB adapter. Real time only: the firmware
follows the wall clock.

OPTIONS are `name=value` pairs joined by `&`, as for the other simulated controllers:
`seed`, `initial_pose=x,y,theta`, `record=PATH` (the commands this host sent, as JSON
lines, when the controller closes: the firmware keeps no log), `on_blocks=true`, the
wiring faults `motor_reversed=L|R|LR`, `encoder_reversed=L|R|LR`, `swapped=true`,
`imu_flipped=true` (the IMU upside down) and `counts_per_rev_factor=F` (encoders that give
F times the counts per revolution the firmware believes, F > 0), and for `sim-avr`
`elf=PATH` (default: the build's `firmware/build/avr/zf-firmware.elf`). `place()` moves
the running robot between blocks and floor.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from firmware_bridge.firmware_process import FirmwareProcess, RobotOptions
from firmware_bridge.messages import SetWheelSpeeds, Stop
from firmware_bridge.motor import SerialMotorController, TrueState, url_options, write_record
from firmware_bridge.sim_firmware.model import ReceivedMessage
from fleet.errors import FleetError
from fleet.output import output_file

SCHEMES = {"sim-avr": "avr", "sim-hosted": "hosted"}  # URL scheme → implementation
_FLAGS = ("on_blocks", "swapped", "imu_flipped")
_WHEELS = ("motor_reversed", "encoder_reversed")
_KNOWN = ("seed", "initial_pose", "record", *_FLAGS, *_WHEELS, "counts_per_rev_factor")


def _true(url: str, name: str, text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise FleetError(f"motor controller {url!r}: {name}={text!r} is not true or false")


def _counts_per_rev_factor(url: str, text: str | None) -> float:
    if text is None:
        return 1.0
    try:
        factor = float(text)
    except ValueError:
        factor = math.nan
    if not (math.isfinite(factor) and factor > 0):
        raise FleetError(
            f"motor controller {url!r}: counts_per_rev_factor={text!r} is not a positive "
            "finite number"
        )
    return factor


def parse_process_url(url: str) -> tuple[str, RobotOptions, Path | None, Path | None]:
    """(implementation, robot, record path, ELF path) of a `sim-avr://` or `sim-hosted://`
    URL; FleetError naming what is wrong."""
    scheme = url.partition("://")[0]
    if scheme not in SCHEMES:
        raise FleetError(f"{url!r} is not a firmware process ({', '.join(SCHEMES)})")
    impl = SCHEMES[scheme]
    options = url_options(url)
    known = (*_KNOWN, "elf") if impl == "avr" else _KNOWN
    unknown = [name for name in options if name not in known]
    if unknown:
        raise FleetError(
            f"motor controller {url!r}: unknown option {', '.join(map(repr, unknown))} "
            f"(known: {', '.join(known)})"
        )
    try:
        seed = int(options.get("seed", "1"))
        pose_parts = [float(v) for v in options.get("initial_pose", "0,0,0").split(",")]
    except ValueError:
        raise FleetError(
            f"motor controller {url!r}: seed is an integer, initial_pose x,y,theta"
        ) from None
    if len(pose_parts) != 3 or not all(math.isfinite(v) for v in pose_parts):
        raise FleetError(f"motor controller {url!r}: initial_pose is x,y,theta, each finite")
    wheels = {}
    for name in _WHEELS:
        text = options.get(name, "")
        if set(text) - {"L", "R"}:
            raise FleetError(f"motor controller {url!r}: {name}={text!r} is L, R or LR")
        wheels[name] = tuple(sorted(set(text)))
    flags = {name: _true(url, name, options.get(name, "false")) for name in _FLAGS}
    robot = RobotOptions(
        seed=seed, pose=(pose_parts[0], pose_parts[1], pose_parts[2]),
        motor_reversed=wheels["motor_reversed"], encoder_reversed=wheels["encoder_reversed"],
        on_blocks=flags["on_blocks"], swapped=flags["swapped"], imu_flipped=flags["imu_flipped"],
        counts_per_rev_factor=_counts_per_rev_factor(url, options.get("counts_per_rev_factor")),
    )  # fmt: skip
    record = Path(options["record"]) if options.get("record") else None
    if record is not None:
        output_file(record, f"motor controller {url!r}: record=")
    elf = Path(options["elf"]) if options.get("elf") else None
    return impl, robot, record, elf


class ProcessMotorController(SerialMotorController):
    """A firmware process, started here, and the real `SerialLink` to its pty."""

    def __init__(self, url: str, wiring: int = 0) -> None:
        impl, robot, record, elf = parse_process_url(url)
        self._folder = tempfile.TemporaryDirectory(prefix=f"zf-{impl}-")
        self._process = FirmwareProcess(impl, robot, Path(self._folder.name) / "truth.jsonl", elf)
        self._record = record
        self._sent: list[ReceivedMessage] = []
        super().__init__(self._process.device_path, wiring=wiring)

    def set_wheel_speeds(self, left_rad_s: float, right_rad_s: float) -> int:
        seq = super().set_wheel_speeds(left_rad_s, right_rad_s)
        if self._record is not None:  # as sent: clamped to the firmware's limit
            limit = self.max_wheel_speed_rad_s
            speeds = [max(-limit, min(limit, v)) for v in (left_rad_s, right_rad_s)]
            self._sent.append(ReceivedMessage(self._host_us(), seq, SetWheelSpeeds(*speeds)))
        return seq

    def stop(self) -> int:
        seq = super().stop()
        if self._record is not None:
            self._sent.append(ReceivedMessage(self._host_us(), seq, Stop()))
        return seq

    @staticmethod
    def _host_us() -> int:
        return int(time.monotonic() * 1e6)

    def truth(self) -> TrueState | None:
        pose = self._process.truth()
        if pose is None:
            return None
        return TrueState(pose["x_m"], pose["y_m"], pose["theta_rad"], pose["v_m_s"],
                         pose["omega_rad_s"])  # fmt: skip

    def place(self, on_blocks: bool) -> None:
        """Simulation: the robot lifted onto blocks, or set down on the floor (the process
        confirms the move before this returns)."""
        self._process.place(on_blocks)

    def close(self) -> None:
        super().close()
        self._process.stop()
        self._folder.cleanup()
        if self._record is not None:
            write_record(self._record, self._sent)
