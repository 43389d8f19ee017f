"""The serial part of `fleet bench faults`: a device that goes away, and hostile frames.

`measure(out, repeats, gone_s, fuzz_frames)` returns
- `reconnect_s`: for each repeat, a `SerialLink` (the agent's defaults) to the simulated
  firmware on a pty whose device vanishes for `gone_s`, then a new MCU (one boot later)
  appears on the same path: from its appearance to the link connected again;
- `fuzz_cases`, `fuzz_crashes`, `bad_wheel_commands`, `wheel_setpoints`: `fuzz_frames`
  hostile frames (random bytes; valid frames with one bit flipped; wheel commands with a
  valid CRC around random float32 bits, NaN, ±∞ and 1e38 among them; truncated
  frames) fed to a handshaken firmware model and to the host's decoder, time passing
  between them; an exception is a crash, and after every frame both wheel setpoints must
  be finite and within the firmware's limit.
"""

from __future__ import annotations

import math
import random
import time
from pathlib import Path
from typing import Any

from firmware_bridge.cobs import cobs_encode
from firmware_bridge.codec import StreamDecoder, encode
from firmware_bridge.crc import crc16_ccitt_false
from firmware_bridge.link import LinkState, SerialLink
from firmware_bridge.messages import Hello, MessageId
from firmware_bridge.protocol_doc import VECTORS
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.model import FirmwareModel
from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer
from fleet import defaults
from fleet.errors import FleetError

_TIMEOUT_S = 10.0


def reconnect_times(out: Path, repeats: int, gone_s: float) -> list[float]:
    out.mkdir(parents=True, exist_ok=True)
    link_path = str(out / "mcu")
    server = PtyFirmwareServer(FirmwareConfig(), seed=1, link_path=link_path)
    server.start()
    link = SerialLink(link_path)
    times: list[float] = []
    try:
        link.open()
        for k in range(repeats):
            server.stop()  # unplugged
            if not link.wait_state(LinkState.DISCONNECTED, _TIMEOUT_S):
                raise FleetError("the serial link did not notice its device was gone")
            time.sleep(gone_s)  # the fault's length, chosen: the link backs off meanwhile
            config = FirmwareConfig(boot_count=k + 2)
            back_s = time.monotonic()  # the device path appears as the server is made
            server = PtyFirmwareServer(config, seed=k + 2, link_path=link_path)
            server.start()
            if not link.wait_state(LinkState.CONNECTED, _TIMEOUT_S):
                raise FleetError(f"the serial link did not reconnect within {_TIMEOUT_S:g} s")
            times.append(time.monotonic() - back_s)
    finally:
        link.close()
        server.stop()
    return times


def _framed(body: bytes) -> bytes:
    return cobs_encode(body + crc16_ccitt_false(body).to_bytes(2, "little")) + b"\x00"


def hostile_frame(rng: random.Random, k: int, valid: list[bytes]) -> bytes:
    """The k-th hostile frame: the four kinds in turn."""
    kind = k % 4
    if kind == 0:
        return rng.randbytes(rng.randint(1, 60))
    if kind == 1:
        frame = bytearray(rng.choice(valid))
        frame[rng.randrange(len(frame) - 1)] ^= 1 << rng.randrange(8)
        return bytes(frame)
    if kind == 2:
        # NaN, +inf, -inf, 1e38 in either wheel's slot, or random float32 bits
        special = rng.choice([b"\x00\x00\xc0\x7f", b"\x00\x00\x80\x7f", b"\x00\x00\x80\xff",
                              b"\x99\x76\x96\x7e"])  # fmt: skip
        wheels = [rng.randbytes(4), special if rng.random() < 0.5 else rng.randbytes(4)]
        rng.shuffle(wheels)
        payload = wheels[0] + wheels[1]
        return _framed(bytes([int(MessageId.SET_WHEEL_SPEEDS), k & 0xFF]) + payload)
    frame = rng.choice(valid)
    return frame[: rng.randrange(1, len(frame) - 1)] + b"\x00"


def fuzz(frames: int, seed: int = defaults.SIM_SEED) -> dict[str, int]:
    rng = random.Random(seed)
    model = FirmwareModel(FirmwareConfig(), seed)
    model.receive(encode(Hello(defaults.SERIAL_PROTOCOL_VERSION), 0))
    host = StreamDecoder(
        defaults.SERIAL_PROTOCOL_VERSION, defaults.SERIAL_SUPPORTED_PROTOCOL_VERSIONS
    )
    valid = [encode(message, seq) for seq, message in VECTORS]
    limit = model.config.max_wheel_speed_rad_s
    crashes = bad = checked = 0
    for k in range(frames):
        # a delimiter first, so each hostile frame is judged on its own, not glued to the
        # remains of the last one
        data = b"\x00" + hostile_frame(rng, k, valid)
        try:
            model.receive(data)
            host.feed(data)
            model.advance_to(model.time_us + 1000)
        except Exception:  # any exception is what the fuzzing looks for: count it
            crashes += 1
        for value in (model.left.setpoint_rad_s, model.right.setpoint_rad_s):
            checked += 1
            bad += not (math.isfinite(value) and abs(value) <= limit)
    return {"fuzz_cases": frames, "fuzz_crashes": crashes, "bad_wheel_commands": bad,
            "wheel_setpoints": checked, "rejected": model.decoder.stats.rejected_total,
            "accepted": model.decoder.stats.frames,
            "faults_sent": model.faults_sent}  # fmt: skip


def measure(out: Path, repeats: int, gone_s: float, fuzz_frames: int) -> dict[str, Any]:
    return {"reconnect_s": reconnect_times(out, repeats, gone_s), **fuzz(fuzz_frames)}
