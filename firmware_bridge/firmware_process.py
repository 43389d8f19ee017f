"""The reference C firmware as a process of its own behind a pseudo-terminal: the hosted
build (the portable core on Linux with the simulated robot), or the real AVR binary in the
simavr harness. Either prints `pty: /dev/pts/N` once ready; the host opens that device
with `SerialLink`, exactly as it opens a USB adapter, and the true pose comes from the
process's `--truth-out` file. SIGUSR2 moves its robot between blocks and floor, which it
confirms with a line `placement: blocks` or `placement: floor` (`FirmwareProcess.place`).

`firmware/` builds them (`make -C firmware hosted avr sim`); `build()` runs that make, which
rebuilds only what changed, and `missing()` says what is not there and how to get it.
"""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from fleet.errors import FleetError

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
# where the builds go: firmware/build, or the folder ZF_FIRMWARE_BUILD names (a build kept
# outside the checkout)
BUILD_DIR = Path(os.environ.get("ZF_FIRMWARE_BUILD") or FIRMWARE_DIR / "build").resolve()
HOSTED_BINARY = BUILD_DIR / "hosted" / "zf-firmware"
AVR_ELF = BUILD_DIR / "avr" / "zf-firmware.elf"
SIM_HARNESS = BUILD_DIR / "sim" / "zf-avr-sim"
TOOLCHAIN_PACKAGES = "gcc-avr avr-libc simavr libsimavr-dev"
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0

IMPLEMENTATIONS = ("hosted", "avr")  # the C firmware's two ways of running here
PLACE_SIGNAL = signal.SIGUSR2  # moves the robot between blocks and floor
PLACEMENT_PREFIX = "placement: "  # the process's report of the move: blocks or floor


def toolchain_missing() -> str | None:
    """What the AVR build and its simulation lack on this machine, or None."""
    lacking = [tool for tool in ("make", "cc", "avr-gcc", "avr-size") if shutil.which(tool) is None]
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        lacking.append("the simavr headers")
    if not lacking:
        return None
    return (f"{', '.join(lacking)} not found: install them with apt-get install -y "
            f"--no-install-recommends {TOOLCHAIN_PACKAGES}")  # fmt: skip


def build(*targets: str) -> None:
    """`make -C firmware TARGETS` (hosted, avr, sim, test) into BUILD_DIR; FleetError with
    its output."""
    done = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={BUILD_DIR}", *targets],
        capture_output=True, text=True,
        check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise FleetError(
            f"make -C firmware {' '.join(targets)} failed:\n{done.stdout}{done.stderr}"
        )


def missing(impl: str, elf: Path | None = None) -> str | None:
    """Why `impl` cannot run (a binary not built), with how to build it; None if it can."""
    needs = {"hosted": [HOSTED_BINARY], "avr": [elf or AVR_ELF, SIM_HARNESS]}[impl]
    absent = [str(path) for path in needs if not path.exists()]
    if not absent:
        return None
    how = "make -C firmware hosted" if impl == "hosted" else "make -C firmware avr sim"
    return f"{', '.join(absent)} not built: run `{how}`"


@dataclass(frozen=True)
class RobotOptions:
    """The simulated robot around the firmware, as both processes take it."""

    seed: int = 1
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    on_blocks: bool = False
    motor_reversed: tuple[str, ...] = ()  # "L", "R"
    encoder_reversed: tuple[str, ...] = ()
    swapped: bool = False
    imu_flipped: bool = False  # the IMU upside down: its y and z negated
    # the encoders' true counts per revolution over the firmware's counts_per_rev (> 0)
    counts_per_rev_factor: float = 1.0

    def argv(self) -> list[str]:
        args = ["--seed", str(self.seed), "--pose", ",".join(repr(v) for v in self.pose)]
        args += ["--on-blocks"] if self.on_blocks else []
        args += [a for wheel in self.motor_reversed for a in ("--motor-reversed", wheel)]
        args += [a for wheel in self.encoder_reversed for a in ("--encoder-reversed", wheel)]
        args += ["--swapped"] if self.swapped else []
        args += ["--imu-flipped"] if self.imu_flipped else []
        if self.counts_per_rev_factor != 1.0:
            args += ["--counts-per-rev-factor", repr(self.counts_per_rev_factor)]
        return args


class FirmwareProcess:
    """One firmware process: started, its pty known, its true pose readable, its robot
    moved between blocks and floor, stopped."""

    def __init__(
        self, impl: str, robot: RobotOptions, truth_path: Path, elf: Path | None = None,
        extra: tuple[str, ...] = (),
    ) -> None:  # fmt: skip
        why = missing(impl, elf)
        if why is not None:
            raise FleetError(f"the {impl} firmware cannot run: {why}")
        self.impl = impl
        self.truth_path = truth_path
        truth_path.parent.mkdir(parents=True, exist_ok=True)
        truth_path.write_text("")
        if impl == "hosted":
            argv = [str(HOSTED_BINARY)]
        else:
            argv = [str(SIM_HARNESS), "--elf", str(elf or AVR_ELF)]
        argv += [*robot.argv(), "--truth-out", str(truth_path), *extra]
        self.log_path = truth_path.with_suffix(".log")  # what it says on stderr
        self.on_blocks = robot.on_blocks  # where the robot stands, as the process last said
        self._stdout_pending = b""  # read from its stdout, not yet a whole line
        self._stdout_closed = False
        self._stdout_kept: list[str] = []  # lines read that were no placement report
        self._place_lock = threading.Lock()
        with self.log_path.open("wb") as log:
            self.process = subprocess.Popen(
                argv, stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL,
                start_new_session=True,
            )  # fmt: skip
        self.device_path = self._wait_for_pty()
        self._truth_offset = 0
        self._truth: dict[str, float] | None = None
        self.last_words = ""

    def _read_line(self, timeout_s: float) -> str | None:
        """The next line the process printed on stdout, stripped; None if no whole line
        came within timeout_s (0: only what is there already) or stdout closed. Read from
        the pipe itself, so that nothing waits unseen in a buffer."""
        assert self.process.stdout is not None
        if self.process.stdout.closed:  # stopped
            return None
        fd = self.process.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as selector:
            selector.register(fd, selectors.EVENT_READ)
            while b"\n" not in self._stdout_pending:
                if self._stdout_closed:
                    return None
                if not selector.select(max(0.0, deadline - time.monotonic())):
                    return None
                chunk = os.read(fd, 4096)
                self._stdout_pending += chunk
                self._stdout_closed = not chunk
        line, _, self._stdout_pending = self._stdout_pending.partition(b"\n")
        return line.decode(errors="replace").strip()

    def _wait_for_pty(self) -> str:
        line = self._read_line(READY_TIMEOUT_S)
        if line is None and not self._stdout_closed:
            self.stop()
            raise FleetError(f"the {self.impl} firmware printed no pty in {READY_TIMEOUT_S:g} s")
        if line is None or not line.startswith("pty: "):
            said = self.stop()
            raise FleetError(f"the {self.impl} firmware did not start: {line or said}")
        return line.removeprefix("pty: ")

    def _take_line(self, line: str) -> bool:
        """Note a placement report (True), or keep any other line for `last_words`."""
        if not line.startswith(PLACEMENT_PREFIX):
            self._stdout_kept.append(line)
            return False
        self.on_blocks = line.removeprefix(PLACEMENT_PREFIX) == "blocks"
        return True

    def place(self, on_blocks: bool, timeout_s: float = 5.0) -> None:
        """Lift the robot onto blocks (True) or set it down on the floor (False) while the
        firmware runs: the process is signalled (PLACE_SIGNAL) and this waits for its
        report of the move. Nothing to do if it stands so already; FleetError if it does
        not report the move within timeout_s."""
        with self._place_lock:
            while (line := self._read_line(0.0)) is not None:  # reports not yet read
                self._take_line(line)
            if self.on_blocks == on_blocks:
                return
            where = "on blocks" if on_blocks else "on the floor"
            if not self.alive():
                raise FleetError(f"the {self.impl} firmware has stopped: cannot put it {where}")
            with contextlib.suppress(ProcessLookupError):  # it just ended: said below
                os.kill(self.process.pid, PLACE_SIGNAL)
            deadline = time.monotonic() + timeout_s
            while True:
                line = self._read_line(max(0.0, deadline - time.monotonic()))
                if line is None:
                    raise FleetError(
                        f"the {self.impl} firmware did not report being put {where} within "
                        f"{timeout_s:g} s{'' if self.alive() else ' (it stopped)'}"
                    )
                if self._take_line(line):
                    break
            if self.on_blocks != on_blocks:  # someone else signalled it meanwhile
                raise FleetError(f"the {self.impl} firmware reported {line!r}, not {where}")

    def truth(self) -> dict[str, float] | None:
        """The newest true pose the process wrote (t_s, x_m, y_m, theta_rad, v_m_s, omega_rad_s)."""
        with self.truth_path.open("rb") as f:
            f.seek(self._truth_offset)
            chunk = f.read()
        complete = chunk[: chunk.rfind(b"\n") + 1]
        self._truth_offset += len(complete)
        lines = complete.splitlines()
        if lines:
            self._truth = json.loads(lines[-1])
        return self._truth

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self) -> str:
        """SIGTERM, then SIGKILL if it lingers; returns the end of what it said on stderr."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(STOP_TIMEOUT_S)
        if self.process.stdout is not None and not self.process.stdout.closed:
            # what it printed after its pty line (the harness's --report-stack figures),
            # without its placement reports
            rest = (self._stdout_pending + self.process.stdout.read()).decode(errors="replace")
            self._stdout_pending = b""
            lines = [*self._stdout_kept, *rest.splitlines()]
            self._stdout_kept = []
            self.last_words = "".join(
                line + "\n" for line in lines if not line.startswith(PLACEMENT_PREFIX)
            )
            self.process.stdout.close()
        return self.log_path.read_text(errors="replace")[-2000:].strip()
