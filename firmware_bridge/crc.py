"""CRC-16/CCITT-FALSE, the frame check of the serial protocol.

Parameters (Rocksoft model): width 16, poly 0x1021, init 0xFFFF, refin false, refout
false, xorout 0x0000, check 0x29B1 (the CRC of the ASCII bytes "123456789").
`binascii.crc_hqx` computes exactly this CRC in C when seeded with 0xFFFF.
"""

from __future__ import annotations

import binascii

CRC16_POLY = 0x1021
CRC16_INIT = 0xFFFF
CRC16_CHECK = 0x29B1


def crc16_ccitt_false(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of `data`."""
    return binascii.crc_hqx(data, CRC16_INIT)


def crc16_ccitt_false_bitwise(data: bytes | bytearray | memoryview) -> int:
    """The same CRC written out bit by bit: the reference a firmware author can port."""
    crc = CRC16_INIT
    for byte in bytes(data):
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC16_POLY) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc
