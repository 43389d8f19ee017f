"""The simavr harness (firmware/sim/, `make -C firmware sim`) proven part by part with a
self-test firmware (firmware/sim/selftest/selftest.c), before the real firmware exists:
the UART bridge on a real pty, the TB6612FNG's duty and direction reaching the robot
model, the quadrature encoders, the MPU-6050 on I2C, the stack report, the exit paths
and the pacing of simulated time to the wall clock.

Needs avr-gcc (with avr-libc) and simavr's headers and library; without them the tests
skip, unless CI=true, where they fail."""

from __future__ import annotations

import json
import math
import os
import random
import re
import select
import signal
import subprocess
import time
from pathlib import Path

import pytest
import serial
from firmware_toolchain import require_toolchain

from firmware_bridge import firmware_process as fp

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
SELFTEST_SRC = FIRMWARE / "sim" / "selftest" / "selftest.c"
AVR_CFLAGS = [
    "-std=gnu99",
    "-Os",
    "-g",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-mmcu=atmega328p",
    "-DF_CPU=16000000UL",
]
RAMEND = 0x8FF
DUTY_LSB = 1.0 / 255.0


@pytest.fixture(scope="module")
def tools() -> None:
    require_toolchain()


@pytest.fixture(scope="module")
def harness(tools) -> Path:
    fp.build("sim")
    assert fp.SIM_HARNESS.exists()
    return fp.SIM_HARNESS


def _build_selftest(out: Path, *defines: str) -> Path:
    r = subprocess.run(
        ["avr-gcc", *AVR_CFLAGS, *defines, "-o", str(out), str(SELFTEST_SRC)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, f"selftest build failed:\n{r.stderr}"
    return out


@pytest.fixture(scope="module")
def selftest(tools, tmp_path_factory) -> Path:
    return _build_selftest(tmp_path_factory.mktemp("selftest") / "selftest.elf")


@pytest.fixture(scope="module")
def selftest_busy(tools, tmp_path_factory) -> Path:
    return _build_selftest(
        tmp_path_factory.mktemp("selftest_busy") / "selftest_busy.elf", "-DSELFTEST_BUSY"
    )


class Sim:
    """One harness process running an ELF, with its pty opened by pyserial."""

    def __init__(self, harness: Path, elf: Path, workdir: Path, *args: str) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.truth_path = workdir / "truth.jsonl"
        self.stderr_path = workdir / "stderr.txt"
        self._stderr = self.stderr_path.open("w")
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [str(harness), "--elf", str(elf), "--truth-out", str(self.truth_path), *args],
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )
        ready, _, _ = select.select([self.proc.stdout], [], [], 10.0)
        assert ready, "the harness printed no pty line within 10 s"
        self.first_line = self.proc.stdout.readline()
        m = re.fullmatch(r"pty: (/dev/pts/\d+)\n", self.first_line)
        assert m, f"unexpected first line {self.first_line!r}; stderr: {self.stderr()}"
        self.pty = m.group(1)
        self.port = serial.Serial(self.pty, 115200, timeout=0.1)
        self._buf = b""
        self.lowest_sp: int | None = None
        self.sync()

    def stderr(self) -> str:
        return self.stderr_path.read_text()  # the harness writes it unbuffered

    def readline(self, timeout: float = 3.0) -> bytes:
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buf:
            assert time.monotonic() < deadline, f"no line from the AVR (got {self._buf!r})"
            self._buf += self.port.read(self.port.in_waiting or 1)
        line, self._buf = self._buf.split(b"\n", 1)
        return line

    def expect(self, pattern: str, timeout: float = 3.0) -> re.Match:
        """Read lines until one matches (earlier ones, e.g. a boot line cut short when
        pyserial flushed its input on opening, are skipped)."""
        deadline = time.monotonic() + timeout
        while True:
            line = self.readline(max(0.05, deadline - time.monotonic())).decode("latin-1")
            m = re.fullmatch(pattern, line)
            if m:
                return m

    def cmd(self, text: str, pattern: str) -> re.Match:
        self.port.write(text.encode() + b"\n")
        return self.expect(pattern)

    def sync(self) -> None:
        self.cmd("T", r"T \d+ \d+")

    def millis(self) -> tuple[int, float]:
        m = self.cmd("T", r"T (\d+) (\d+)")
        return int(m.group(1)), time.monotonic()

    def counts(self) -> tuple[int, int]:
        m = self.cmd("C", r"C (-?\d+) (-?\d+) (\d+)")
        assert int(m.group(3)) == 0, "the selftest saw encoder transitions that skipped a state"
        return int(m.group(1)), int(m.group(2))

    def imu(self, fs: int) -> list[int]:
        m = self.cmd(f"I {fs}", r"I (\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+)")
        return [int(g) for g in m.groups()]

    def motors(self, left: int, right: int) -> None:
        self.cmd(f"M {left} {right}", r"M OK")

    def truth(self) -> list[dict]:
        lines = self.truth_path.read_text().splitlines()
        return [json.loads(line) for line in lines if line.endswith("}")]

    def last_truth(self) -> dict:
        return self.truth()[-1]

    def stop(self, sig: int = signal.SIGTERM) -> tuple[int, str]:
        self.port.close()
        self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=5)
        self._stderr.close()
        return self.proc.returncode, out

    def kill(self) -> None:
        if not self.port.closed:
            self.port.close()
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if not self._stderr.closed:
            self._stderr.close()


@pytest.fixture(scope="module")
def sim(harness, selftest, tmp_path_factory):
    s = Sim(harness, selftest, tmp_path_factory.mktemp("sim"), "--report-stack", "--seed", "7")
    yield s
    s.kill()


def _settle(sim: Sim) -> dict:
    """Brake and wait until the wheels have stopped; the truth line after that."""
    sim.motors(0, 0)
    time.sleep(0.5)
    t = sim.last_truth()
    assert max(abs(w) for w in t["wheel_rad_s"]) < 0.05
    return t


def _assert_counts_match(sim: Sim) -> tuple[int, int]:
    fw = sim.counts()
    model = sim.last_truth()["enc_counts"]
    assert abs(fw[0] - model[0]) <= 2 and abs(fw[1] - model[1]) <= 2, (fw, model)
    return fw


# ---- the main session (one harness, the tests in order, SIGTERM last) ----


def test_uart_echoes_2000_bytes_sent_at_once_none_lost(sim):
    data = bytes(random.Random(5).randrange(256) for _ in range(2000))
    sim.cmd("E 2000", r"E 2000")
    t0 = time.monotonic()
    sim.port.write(data)  # all at once: far faster than 115200 baud, queued by the harness
    back = b""
    while len(back) < len(data) and time.monotonic() < t0 + 5:
        back += sim.port.read(len(data) - len(back))
    assert back == data
    rate = len(data) / (time.monotonic() - t0)
    assert 7000 < rate < 12000, f"{rate:.0f} bytes/s is not 115200 baud's 10.7 k (10/11 of it)"
    overruns = int(sim.cmd("T", r"T \d+ (\d+)").group(1))
    assert overruns == 0


def test_uart_polled_by_the_firmware_runs_at_line_rate(sim):
    """simavr sleeps on each poll of the UART's status unless the harness turns that off."""
    data = bytes(random.Random(6).randrange(256) for _ in range(1000))
    sim.cmd("P 1000", r"P 1000")
    t0 = time.monotonic()
    sim.port.write(data)
    back = b""
    while len(back) < len(data) and time.monotonic() < t0 + 5:
        back += sim.port.read(len(data) - len(back))
    assert back == data
    rate = len(data) / (time.monotonic() - t0)
    assert rate > 7000, f"{rate:.0f} bytes/s is not 115200 baud's 10.7 k"
    sim.sync()


def test_forward_duty_and_direction_reach_the_model(sim):
    start = _settle(sim)
    c0 = _assert_counts_match(sim)
    sim.motors(200, 200)
    time.sleep(0.4)
    t = sim.last_truth()
    assert t["duty"] == pytest.approx([200 * DUTY_LSB] * 2, abs=1e-3)
    assert t["wheel_rad_s"][0] > 15 and t["wheel_rad_s"][1] > 15
    assert t["v_m_s"] > 0.4 and abs(t["omega_rad_s"]) < 1e-6
    end = _settle(sim)
    assert end["x_m"] - start["x_m"] > 0.15
    assert (
        abs(end["y_m"] - start["y_m"]) < 1e-6 and abs(end["theta_rad"] - start["theta_rad"]) < 1e-6
    )
    c1 = _assert_counts_match(sim)
    assert c1[0] - c0[0] > 1000 and c1[1] - c0[1] > 1000


def test_opposite_duties_turn_and_the_gyro_tracks_it(sim):
    start = _settle(sim)
    c0 = _assert_counts_match(sim)
    rest = sim.imu(3)
    assert rest[0] == 0x68  # WHO_AM_I
    assert abs(rest[7] / 16.4) < 3.0  # deg/s: bias and noise only
    sim.motors(-150, 150)
    time.sleep(0.5)  # ten time constants: a steady turn
    t = sim.last_truth()
    assert t["duty"] == pytest.approx([-150 * DUTY_LSB, 150 * DUTY_LSB], abs=1e-3)
    assert t["omega_rad_s"] > 4 and abs(t["v_m_s"]) < 1e-6
    who, _ax, _ay, _az, _temp, _gx, _gy, gz = sim.imu(3)  # +-2000 deg/s: 16.4 LSB per deg/s
    assert who == 0x68
    gz_rad_s = math.radians(gz / 16.4)
    assert gz_rad_s == pytest.approx(sim.last_truth()["omega_rad_s"], abs=0.05)
    end = _settle(sim)
    turned = math.remainder(end["theta_rad"] - start["theta_rad"], 2 * math.pi)
    assert abs(turned) > 0.5
    assert abs(end["x_m"] - start["x_m"]) < 1e-3 and abs(end["y_m"] - start["y_m"]) < 1e-3
    c1 = _assert_counts_match(sim)
    assert c1[0] - c0[0] < -500 and c1[1] - c0[1] > 500  # left backwards, right forwards


def test_backward_duty_counts_down(sim):
    start = _settle(sim)
    c0 = _assert_counts_match(sim)
    sim.motors(-200, -200)
    time.sleep(0.3)
    t = sim.last_truth()
    assert t["duty"] == pytest.approx([-200 * DUTY_LSB] * 2, abs=1e-3)
    assert t["v_m_s"] < -0.3
    end = _settle(sim)
    dist = math.hypot(end["x_m"] - start["x_m"], end["y_m"] - start["y_m"])
    heading = math.atan2(end["y_m"] - start["y_m"], end["x_m"] - start["x_m"])
    assert dist > 0.1
    assert abs(math.remainder(heading - (start["theta_rad"] + math.pi), 2 * math.pi)) < 0.01
    c1 = _assert_counts_match(sim)
    assert c1[0] - c0[0] < -500 and c1[1] - c0[1] < -500


def test_standby_and_brake_give_zero_duty(sim):
    sim.motors(200, -200)
    sim.cmd("Y 0", r"Y OK")  # STBY low: the driver's outputs are off
    time.sleep(0.05)
    assert sim.last_truth()["duty"] == [0.0, 0.0]
    sim.cmd("Y 1", r"Y OK")
    time.sleep(0.05)
    assert sim.last_truth()["duty"] == pytest.approx([200 * DUTY_LSB, -200 * DUTY_LSB], abs=1e-3)
    _settle(sim)
    assert sim.last_truth()["duty"] == [0.0, 0.0]


def test_imu_full_scales(sim):
    _settle(sim)
    for fs, lsb_per_g in ((0, 16384), (1, 8192), (2, 4096), (3, 2048)):
        _who, ax, ay, az, temp, *_ = sim.imu(fs)
        assert az == pytest.approx(lsb_per_g, rel=0.03), fs  # 1 g up, at rest
        assert abs(ax) < 0.03 * lsb_per_g and abs(ay) < 0.03 * lsb_per_g
        assert temp / 340 + 36.53 == pytest.approx(25, abs=1)


def test_simulated_time_follows_the_wall_clock(sim):
    ms0, w0 = sim.millis()
    time.sleep(2.0)
    ms1, w1 = sim.millis()
    wall_ms = (w1 - w0) * 1000
    assert ms1 - ms0 == pytest.approx(wall_ms, rel=0.10)
    # never ahead of real time: the AVR started after the harness process did
    assert ms1 <= (w1 - sim.started) * 1000 + 2
    truth_t = sim.last_truth()["t_s"]
    assert truth_t * 1000 <= (time.monotonic() - sim.started) * 1000 + 2


def test_stack_depth_probe(sim):
    sim.lowest_sp = int(sim.cmd("K 40", r"K (\d+)").group(1))
    assert RAMEND - sim.lowest_sp > 40 * 16  # forty frames of at least a 16-byte pad


def test_watchdog_reset_reboots_and_is_reported(sim):
    sim.cmd("W", r"W OK")
    sim.expect(r"BOOT 08", timeout=3)  # MCUSR: WDRF
    assert "avr reset (watchdog)" in sim.stderr()
    sim.sync()
    sim.cmd("H", r"H OK")  # sleep with interrupts off: only the watchdog wakes it
    sim.expect(r"BOOT 08", timeout=3)
    err = sim.stderr()
    assert re.search(r"avr halted at pc 0x[0-9a-f]+", err)
    assert err.count("avr reset (watchdog)") == 2
    sim.sync()


def test_sigterm_exits_0_reports_the_stack_and_leaves_nothing(sim, selftest):
    children = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _ppid(p) == sim.proc.pid]
    assert children == []
    rc, out = sim.stop(signal.SIGTERM)
    assert rc == 0, sim.stderr()
    lines = out.splitlines()
    assert sim.first_line.startswith("pty: ")
    assert len(lines) == 2, out  # after the pty line: exactly the two report lines
    high = int(re.fullmatch(r"stack_high_water_bytes (\d+)", lines[0]).group(1))
    static = int(re.fullmatch(r"ram_static_bytes (\d+)", lines[1]).group(1))
    assert static == _avr_size_static(selftest)
    assert sim.lowest_sp is not None, "test_stack_depth_probe did not run first"
    assert high >= RAMEND - sim.lowest_sp  # the K probe's depth, kept across the resets
    assert high < RAMEND + 1 - 0x100 - static
    assert "warning" not in sim.stderr()
    assert not Path(sim.pty).exists()  # the pty is gone with the harness
    with pytest.raises(ProcessLookupError):
        os.kill(sim.proc.pid, 0)


def _ppid(proc_dir: Path) -> int | None:
    try:
        stat = (proc_dir / "stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])


def _avr_size_static(elf: Path) -> int:
    out = subprocess.run(
        ["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    sizes = dict(re.findall(r"^(\.\w+)\s+(\d+)", out, re.M))
    return sum(int(sizes.get(s, 0)) for s in (".data", ".bss", ".noinit"))


# ---- other runs ----


def test_on_blocks_with_wiring_faults_and_a_duration(harness, selftest, tmp_path):
    """On blocks the wheels turn and the body stays at --pose; the wiring faults act as
    robot_model.h says; --duration-s ends the run by itself with exit 0."""
    sim = Sim(
        harness,
        selftest,
        tmp_path,
        "--on-blocks",
        "--pose",
        "1.5,-0.5,0.3",
        "--swapped",
        "--motor-reversed",
        "L",
        "--encoder-reversed",
        "R",
        "--duration-s",
        "2.0",
    )
    try:
        sim.motors(200, 0)  # channel 0: reversed, and wired to the right wheel
        time.sleep(0.25)
        t = sim.last_truth()
        assert t["wheel_rad_s"][1] < -10 and abs(t["wheel_rad_s"][0]) < 1e-6
        sim.motors(0, 200)  # channel 1: the left wheel, forwards; its encoder reversed
        time.sleep(0.25)
        t = sim.last_truth()
        assert t["wheel_rad_s"][0] > 10
        sim.motors(0, 0)
        time.sleep(0.35)
        fw = _assert_counts_match(sim)
        assert fw[0] < -200 and fw[1] < -200
        for line in sim.truth():
            assert (line["x_m"], line["y_m"], line["theta_rad"]) == (1.5, -0.5, 0.3)
            assert line["v_m_s"] == 0.0 and line["omega_rad_s"] == 0.0
        sim.port.close()
        assert sim.proc.wait(timeout=5) == 0
        assert sim.last_truth()["t_s"] == pytest.approx(2.0, abs=0.011)
    finally:
        sim.kill()


def test_busy_firmware_is_paced_too(harness, selftest_busy, tmp_path):
    sim = Sim(harness, selftest_busy, tmp_path)
    try:
        ms0, w0 = sim.millis()
        time.sleep(1.0)
        ms1, w1 = sim.millis()
        assert ms1 - ms0 == pytest.approx((w1 - w0) * 1000, rel=0.10)
        assert ms1 <= (w1 - sim.started) * 1000 + 2
        rc, _ = sim.stop(signal.SIGINT)
        assert rc == 0
    finally:
        sim.kill()


def test_a_crash_exits_3_with_the_pc_and_the_eeprom_persists(harness, selftest, tmp_path):
    eeprom = tmp_path / "eeprom.bin"
    sim = Sim(harness, selftest, tmp_path / "run1", "--eeprom", str(eeprom))
    try:
        first = int(sim.cmd("R", r"R (\d+)").group(1))
        sim.cmd("X", r"X OK")  # a store outside RAM
        assert sim.proc.wait(timeout=5) == 3
        assert re.search(r"^avr crashed at pc 0x[0-9a-f]{4}$", sim.stderr(), re.M)
    finally:
        sim.kill()
    assert eeprom.stat().st_size == 1024  # the ATmega328P's EEPROM, saved at the crash too
    again = Sim(harness, selftest, tmp_path / "run2", "--eeprom", str(eeprom))
    try:
        assert int(again.cmd("R", r"R (\d+)").group(1)) == (first + 1) % 256
        assert again.stop()[0] == 0
    finally:
        again.kill()


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "--elf PATH is required"),
        (["--elf", "/nonexistent/fw.elf"], "cannot read the ELF"),
        (["--elf", str(SELFTEST_SRC)], "is not an AVR ELF file"),
        (["--elf", "X", "--pose", "1,2"], "--pose takes X,Y,THETA"),
        (["--elf", "X", "--motor-reversed", "Q"], "takes L or R"),
        (["--elf", "X", "--duration-s", "-1"], "--duration-s must be positive"),
        (["--elf", "X", "--bogus"], "unknown option"),
    ],
)
def test_bad_options_exit_2_with_one_line(harness, args, message):
    r = subprocess.run([str(harness), *args], capture_output=True, text=True, timeout=5)
    assert r.returncode == 2
    assert r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and message in r.stderr, r.stderr
