"""Whether a session has its router: lost and regained, with times, for what an operator
reads (an agent's log, the monitor's title). No Zenoh here: `FleetBus.watch_router`
tells it of the changes."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

# how a regained router is said (`ROUTER_BACK HH:MM:SS UTC, N s after it was lost`): what
# benches count reconnects by in agents' logs
ROUTER_BACK = "router back at"


def utc(wall_s: float) -> str:
    """A wall time as HH:MM:SS.mmm UTC."""
    return time.strftime("%H:%M:%S", time.gmtime(wall_s)) + f".{int(wall_s * 1e3) % 1000:03d} UTC"


class RouterLink:
    """The link to the router as the session reports it; `say(text)` is told of each
    change (from Zenoh's thread: it must only hand the text on)."""

    def __init__(
        self, where: str, say: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:  # fmt: skip
        self.where = where  # the router's endpoints, as configured
        self._say = say
        self._clock = clock
        self._lock = threading.Lock()
        self.lost_at_s: float | None = None  # wall time the router went; None: linked

    def changed(self, linked: bool) -> None:
        now_s = self._clock()
        with self._lock:
            lost_at_s = self.lost_at_s
            if linked == (lost_at_s is None):
                return  # no change (a second transport, a repeated event)
            self.lost_at_s = None if linked else now_s
        if self._say is None:
            return
        if linked:
            assert lost_at_s is not None
            self._say(f"{ROUTER_BACK} {utc(now_s)}, {now_s - lost_at_s:.1f} s after it was lost")
        else:
            self._say(f"router lost at {utc(now_s)} ({self.where})")

    def note(self) -> str | None:
        """What to show while the router is gone: `no router at …: last heard 3.9 s ago`."""
        lost_at_s = self.lost_at_s
        if lost_at_s is None:
            return None
        return f"no router at {self.where}: last heard {self._clock() - lost_at_s:.1f} s ago"
