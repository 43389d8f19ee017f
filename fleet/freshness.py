"""Replayed and stale messages: what a receiver drops before a message reaches its user.

Every sender draws a `session_id` when it starts and numbers what it sends on a key
(`seq`). A receiver keeps, per key and session, the newest seq it accepted: a message
whose seq is not newer is a replay; a new session id is a restarted sender (or another
one, such as a second operator's command-line call) and is accepted. Several senders may
share a key (commands), so each session is remembered on its own. With a stamp window,
a message stamped more than `window_s` from the receiver's clock is stale (the fleet's
clocks are synchronised: docs/deploy.md). An e-stop is never dropped for its seq or its
stamp.

Pure: the clock is handed in, nothing is sent or received here.
"""

from __future__ import annotations

import collections
from collections.abc import Callable

from fleet.messages import Command, FleetMessage

KEYS_MAX = 4096  # (key, session) pairs remembered: a flood of made-up ones cannot grow memory


class Freshness:
    """Decides, per key, whether a message is new enough to use."""

    def __init__(
        self, window_s: float | None, now_s: Callable[[], float], keys_max: int = KEYS_MAX
    ) -> None:
        if window_s is not None and not window_s > 0:
            raise ValueError(f"stamp window must be positive, got {window_s}")
        self.window_s = window_s
        self.now_s = now_s
        self.keys_max = keys_max
        self._newest: collections.OrderedDict[tuple[str, str], int] = collections.OrderedDict()

    def check(self, key: str, message: FleetMessage) -> str | None:
        """None if the message may be used (and it is remembered as the newest on `key`);
        otherwise why not: `replay` or `stale`."""
        if isinstance(message, Command) and message.action == "estop":
            return None
        stamp_s = getattr(message, "stamp_s", None)
        window_s = self.window_s
        if (
            window_s is not None
            and stamp_s is not None
            and not abs(self.now_s() - stamp_s) <= window_s
        ):
            return "stale"
        seq = getattr(message, "seq", None)
        if seq is None:
            return None
        sender = (key, message.session_id)
        newest = self._newest.get(sender)
        if newest is not None and seq <= newest:
            return "replay"
        self._newest[sender] = seq
        self._newest.move_to_end(sender)
        if len(self._newest) > self.keys_max:
            self._newest.popitem(last=False)
        return None
