"""Hypothesis strategies for protocol messages, built from the message field table."""

from __future__ import annotations

from hypothesis import strategies as st

from firmware_bridge.messages import ALL_MESSAGES, Hello, HelloReply
from fleet import defaults

_BY_CODE = {
    "B": st.integers(0, 0xFF),
    "H": st.integers(0, 0xFFFF),
    "I": st.integers(0, 0xFFFFFFFF),
    "i": st.integers(-(2**31), 2**31 - 1),
    "f": st.floats(width=32, allow_nan=False, allow_infinity=False),
    "8s": st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=8),
}


def message_of(cls: type) -> st.SearchStrategy:
    fields = [_BY_CODE[f.code] for f in cls.FIELDS]
    if cls in (Hello, HelloReply):
        # the decoder under test speaks this host's version
        fields[0] = st.just(defaults.SERIAL_PROTOCOL_VERSION)
    return st.builds(cls, *fields)


any_message = st.one_of(*[message_of(cls) for cls in ALL_MESSAGES])
seqs = st.integers(0, 255)
