"""Frame encoder and incremental stream decoder for the serial protocol. Pure: no I/O.

A frame on the wire is COBS(type · seq · payload · crc16_le) followed by 0x00, where the
CRC-16/CCITT-FALSE covers type, seq and payload. The decoder takes arbitrary chunks,
yields only frames that passed every check, counts each rejection by kind and never
raises on any input.
"""

from __future__ import annotations

import binascii
import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from firmware_bridge.cobs import cobs_encode
from firmware_bridge.crc import CRC16_INIT
from firmware_bridge.messages import (
    BY_TYPE_ID,
    Hello,
    HelloReply,
    Message,
    SetWheelSpeeds,
    types_of_version,
)
from fleet import defaults

HEADER_BYTES = 2  # type, seq
CRC_BYTES = 2
MAX_PAYLOAD_BYTES = max(cls.STRUCT.size for cls in BY_TYPE_ID.values())
MAX_RAW_FRAME_BYTES = HEADER_BYTES + MAX_PAYLOAD_BYTES + CRC_BYTES
# COBS adds one byte per started 254; anything longer between delimiters is garbage.
MAX_STUFFED_FRAME_BYTES = MAX_RAW_FRAME_BYTES + 1 + MAX_RAW_FRAME_BYTES // 254
# The in-place COBS decoding in StreamDecoder relies on frames shorter than one 254-byte run.
assert MAX_STUFFED_FRAME_BYTES < 255
REJECTION_KINDS = ("bad_crc", "bad_length", "unknown_type", "stuffing", "oversize", "version")
_F32_MAX = 3.4028234663852886e38


class Decoded(NamedTuple):
    """One checked frame: its sequence byte, its message, and how many frames the decoder
    rejected (checks 1-7, protocol §2) since the last frame that passed before it."""

    seq: int
    message: Message
    rejected_before: int = 0


_FIELD_GETTERS: dict[type, Callable[[Any], tuple[Any, ...]]] = {}


def _fields_of(cls: type[Message]) -> Callable[[Any], tuple[Any, ...]]:
    """A message's wire fields as a tuple, in its layout's order (one C call a frame)."""
    getter = _FIELD_GETTERS.get(cls)
    if getter is None:
        names = [f.name for f in cls.FIELDS]
        if len(names) == 1:
            one = operator.attrgetter(names[0])
            getter = lambda message: (one(message),)  # noqa: E731
        elif names:
            getter = operator.attrgetter(*names)
        else:
            getter = lambda message: ()  # noqa: E731
        _FIELD_GETTERS[cls] = getter
    return getter


def encode(message: Message, seq: int) -> bytes:
    """One complete wire frame (stuffed, delimited) for `message` with sequence byte `seq`.

    Raises ValueError for a message that cannot be represented (a field out of its type's
    range, a non-finite wheel speed): such a message never reaches the wire.
    """
    cls = type(message)
    if isinstance(message, SetWheelSpeeds):
        for value in (message.left_rad_s, message.right_rad_s):
            if not math.isfinite(value) or abs(value) > _F32_MAX:
                raise ValueError(f"wheel speed {value!r} rad/s is not a finite float32")
    if isinstance(message, HelloReply):
        fields: tuple[Any, ...] = message.wire_fields()
    else:
        fields = _fields_of(cls)(message)
    try:
        body = struct.pack("<BB", int(cls.TYPE_ID), seq) + cls.STRUCT.pack(*fields)
    except (struct.error, UnicodeEncodeError, OverflowError) as err:
        raise ValueError(f"cannot encode {message!r} with seq {seq!r}: {err}") from err
    crc = binascii.crc_hqx(body, CRC16_INIT)
    return cobs_encode(body + crc.to_bytes(2, "little")) + b"\x00"


@dataclass
class DecoderStats:
    """Counts of what the decoder saw."""

    frames: int = 0
    bytes_in: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECTION_KINDS, 0))

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


class StreamDecoder:
    """Feed byte chunks, get checked messages; resynchronises at every 0x00 delimiter.

    It knows the message types of `protocol_version` in that version's layouts (a newer
    type is an unknown type; `use_version` switches, as a session's version is settled)
    and takes a HELLO or HELLO_REPLY only of a version in `accept_versions` (default: that
    version alone). Checks run in the order protocol §2 gives: size, stuffing, length,
    CRC, type, payload length, version.
    """

    def __init__(
        self,
        protocol_version: int = defaults.SERIAL_PROTOCOL_VERSION,
        accept_versions: tuple[int, ...] | None = None,
    ) -> None:
        self.protocol_version = protocol_version
        self.accept_versions = accept_versions or (protocol_version,)
        self._types = types_of_version(protocol_version)
        self.stats = DecoderStats()
        # The last handshake message refused for speaking another protocol version, so that
        # the caller can say which version the peer speaks.
        self.last_version_mismatch: Hello | HelloReply | None = None
        self.hellos_of_other_versions = 0  # HELLOs refused for their version (an MCU answers each)
        self._rejected_since_frame = 0  # frames rejected since the last that passed
        self._pending = bytearray()
        self._discarding = False

    def _reject(self, kind: str) -> None:
        self.stats.rejected[kind] += 1
        self._rejected_since_frame += 1

    def use_version(self, protocol_version: int) -> None:
        """Check types and layouts of `protocol_version` from the next frame on (a session
        of that version has begun); the versions a handshake may name stay as they are."""
        self.protocol_version = protocol_version
        self._types = types_of_version(protocol_version)

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Decoded]:
        """Decode whatever complete frames `chunk` finishes; keep the rest for later."""
        data = chunk if type(chunk) is bytes else bytes(chunk)
        self.stats.bytes_in += len(data)
        if 0 not in data:
            # Fast path (a serial reader often gets a few bytes at a time): no delimiter, so
            # nothing completes; just keep the bytes, unless this frame is already too long.
            if not self._discarding:
                pending = self._pending
                pending += data
                if len(pending) > MAX_STUFFED_FRAME_BYTES:
                    self._reject("oversize")
                    pending.clear()
                    self._discarding = True
            return []
        out: list[Decoded] = []
        parts = data.split(b"\x00")
        first = parts[0]
        if self._pending or self._discarding:
            self._accumulate(first)
            if not self._discarding:
                self._frame(bytes(self._pending), out)
            self._pending.clear()
            self._discarding = False
        elif first:
            self._frame(first, out)
        frame = self._frame
        for part in parts[1:-1]:
            if part:
                frame(part, out)
        tail = parts[-1]
        if tail:
            self._accumulate(tail)
        return out

    def discard_partial(self) -> None:
        """Drop a frame begun but not finished (the sender went away mid-frame)."""
        self._pending.clear()
        self._discarding = False

    def _accumulate(self, data: bytes) -> None:
        if self._discarding:
            return
        self._pending += data
        if len(self._pending) > MAX_STUFFED_FRAME_BYTES:
            self._reject("oversize")
            self._pending.clear()
            self._discarding = True

    def _frame(self, stuffed: bytes, out: list[Decoded]) -> None:
        n = len(stuffed)
        if n > MAX_STUFFED_FRAME_BYTES:
            self._reject("oversize")
            return
        # COBS decode in place: each code byte becomes the zero it stands for, then the
        # leading one is dropped. Valid for frames under 255 bytes (no 0xFF run codes), which
        # is all of them here; the stream split guarantees no zero bytes inside `stuffed`.
        buf = bytearray(stuffed)
        i = 0
        while i < n:
            code = buf[i]
            buf[i] = 0
            i += code
        if i != n:
            self._reject("stuffing")
            return
        size = n - 1
        if size < HEADER_BYTES + CRC_BYTES:
            self._reject("bad_length")
            return
        if binascii.crc_hqx(memoryview(buf)[1:-2], CRC16_INIT) != buf[-2] | (buf[-1] << 8):
            self._reject("bad_crc")
            return
        cls = self._types.get(buf[1])
        if cls is None:
            self._reject("unknown_type")
            return
        layout = cls.STRUCT
        if size - (HEADER_BYTES + CRC_BYTES) != layout.size:
            self._reject("bad_length")
            return
        fields = layout.unpack_from(buf, 1 + HEADER_BYTES)
        if cls is HelloReply:
            message: Message = HelloReply.from_wire(fields)
        else:
            message = cls(*fields)
        if cls is HelloReply or cls is Hello:
            assert isinstance(message, Hello | HelloReply)
            if message.protocol_version not in self.accept_versions:
                self._reject("version")
                self.last_version_mismatch = message
                self.hellos_of_other_versions += cls is Hello
                return
        self.stats.frames += 1
        out.append(Decoded(buf[2], message, self._rejected_since_frame))
        self._rejected_since_frame = 0
