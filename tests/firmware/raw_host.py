"""A host that speaks frames, not `SerialLink`: for the conformance suite, which judges
what the robot's side does with each frame, bad ones included. It keeps every decoded
frame with its arrival time, and the codec's rejections of the device's bytes."""

from __future__ import annotations

import binascii
import time
from collections.abc import Callable

import serial

from firmware_bridge.cobs import cobs_encode
from firmware_bridge.codec import Decoded, StreamDecoder, encode
from firmware_bridge.messages import GetStats, Hello, HelloReply, Message, Stats, Telemetry
from fleet import defaults

VERSION = defaults.SERIAL_PROTOCOL_VERSION


def raw_frame(type_id: int, seq: int, payload: bytes) -> bytes:
    """A frame built by hand (what the codec refuses to encode, a NaN say), well formed."""
    body = bytes([type_id, seq]) + payload
    crc = binascii.crc_hqx(body, 0xFFFF)
    return cobs_encode(body + crc.to_bytes(2, "little")) + b"\x00"


class RawHost:
    def __init__(self, path: str) -> None:
        self.port = serial.Serial(path, 115200, timeout=0)
        self.decoder = StreamDecoder(VERSION, accept_versions=(1, 2, 3))
        self.frames: list[tuple[float, Decoded]] = []
        self.seq = 0
        self.port.write(b"\x00")

    def close(self) -> None:
        self.port.close()

    def send_bytes(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def send(self, message: Message, seq: int | None = None) -> int:
        """Encode and send; returns the seq used (the host's own counter by default)."""
        if seq is None:
            seq, self.seq = self.seq, (self.seq + 1) & 0xFF
        self.send_bytes(encode(message, seq))
        return seq

    def pump(self, duration_s: float = 0.0) -> None:
        """Read for `duration_s` (at least once)."""
        end = time.monotonic() + duration_s
        while True:
            data = self.port.read(4096)
            if data:
                now = time.monotonic()
                self.frames += [(now, d) for d in self.decoder.feed(data)]
            if time.monotonic() >= end:
                return
            if not data:
                time.sleep(0.001)

    def of(self, kind: type, since: int = 0) -> list:
        return [d.message for _, d in self.frames[since:] if isinstance(d.message, kind)]

    def wait(self, kind: type, timeout_s: float = 3.0, since: int | None = None,
             where: Callable[[object], bool] = lambda m: True) -> object:  # fmt: skip
        """The first `kind` message (after frame `since`, default: from now) for which
        `where` holds; AssertionError if none comes within `timeout_s`."""
        start = len(self.frames) if since is None else since
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump()
            found = [m for m in self.of(kind, start) if where(m)]
            if found:
                return found[0]
        raise AssertionError(f"no {kind.__name__} within {timeout_s:g} s")

    def mark(self) -> int:
        self.pump()
        return len(self.frames)

    def handshake(self) -> HelloReply:
        mark = self.mark()
        self.send(Hello(VERSION), seq=0)
        self.seq = 1
        reply = self.wait(HelloReply, since=mark)
        assert isinstance(reply, HelloReply)
        return reply

    def stats(self) -> Stats:
        """Ask for STATS and wait for the answer."""
        mark = self.mark()
        self.send(GetStats())
        found = self.wait(Stats, since=mark)
        assert isinstance(found, Stats)
        return found

    def telemetry(self, timeout_s: float = 3.0, since: int | None = None,
                  where: Callable[[Telemetry], bool] = lambda t: True) -> Telemetry:  # fmt: skip
        found = self.wait(Telemetry, timeout_s, since, where)  # type: ignore[arg-type]
        assert isinstance(found, Telemetry)
        return found
