"""Line noise on the simulated serial link: frames damaged at a given rate, both ways.

Each frame the simulated firmware sends, and each chunk of bytes it receives, is with
probability `rate` damaged in one of three ways, equally likely: one bit flipped, the
whole of it dropped, or a few garbage bytes put before it. The protocol's CRC and COBS
framing must catch all three (a flipped delimiter merges two frames, garbage joins the
frame it precedes): the host keeps the good frames. Seeded, so a lockstep run is the same
every time.
"""

from __future__ import annotations

import random
from collections import Counter

KINDS = ("bit_flip", "dropped", "garbage")
_GARBAGE_MAX_BYTES = 16


class LineNoise:
    def __init__(self, rate: float, seed: int) -> None:
        if not 0.0 <= rate < 1.0:
            raise ValueError(f"frame fault rate must be in [0, 1), got {rate}")
        self.rate = rate
        self._rng = random.Random(f"line-noise-{seed}")
        self.damaged: Counter[str] = Counter()

    def apply(self, data: bytes) -> bytes:
        """`data` as the other end gets it."""
        if not self.rate or not data or self._rng.random() >= self.rate:
            return data
        kind = KINDS[self._rng.randrange(len(KINDS))]
        self.damaged[kind] += 1
        if kind == "dropped":
            return b""
        if kind == "bit_flip":
            bit = self._rng.randrange(len(data) * 8)
            damaged = bytearray(data)
            damaged[bit // 8] ^= 1 << (bit % 8)
            return bytes(damaged)
        garbage = bytes(
            self._rng.randrange(256) for _ in range(self._rng.randint(1, _GARBAGE_MAX_BYTES))
        )
        return garbage + data
