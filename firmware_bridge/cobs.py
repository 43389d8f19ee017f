"""Consistent Overhead Byte Stuffing (COBS): frames contain no 0x00, so 0x00 delimits them.

Overhead is one byte per started 254 bytes of data; a receiver that loses sync simply
restarts at the next 0x00.
"""

from __future__ import annotations

DELIMITER = b"\x00"


def cobs_encode(data: bytes | bytearray) -> bytes:
    """Stuff `data` so the result contains no zero byte (the delimiter is not appended)."""
    out = bytearray()
    for block in bytes(data).split(b"\x00"):
        while len(block) >= 254:
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(encoded: bytes | bytearray) -> bytes | None:
    """Unstuff one frame (without its delimiter); None if it is not valid COBS."""
    out = bytearray()
    i = 0
    n = len(encoded)
    while i < n:
        code = encoded[i]
        if code == 0:
            return None
        j = i + code
        if j > n:
            return None
        block = encoded[i + 1 : j]
        if 0 in block:
            return None
        out += block
        if code != 0xFF and j < n:
            out.append(0)
        i = j
    return bytes(out)
