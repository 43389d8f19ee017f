"""`--pose-fix`: the end of a motion measured by motion capture or UWB over Zenoh.

The robot's own `PoseFix` key (the one the agent fuses, docs/messages.md) is read while
the robot stands still: the mean of the fixes that arrive over `settle_s` after it
stopped, so one fix's noise does not decide a calibration.
"""

from __future__ import annotations

import math
import time

from fleet.bus import FleetBus, MessageQueue
from fleet.errors import FleetError
from fleet.messages import PoseFix
from robot_agent.bringup.operator import RelativePose, relative_pose


class PoseFixMeasure:
    def __init__(
        self, bus: FleetBus, robot_id: str, settle_s: float = 0.5, min_fixes: int = 3,
        timeout_s: float = 5.0,
    ) -> None:  # fmt: skip
        self.key = bus.keys.pose_fix(robot_id)
        self._queue: MessageQueue[PoseFix] = bus.subscribe_queue(self.key, PoseFix, 256)
        self.settle_s = settle_s
        self.min_fixes = min_fixes
        self.timeout_s = timeout_s
        self._start: RelativePose | None = None

    def pose(self) -> RelativePose:
        """The mean of the fixes that arrive from now on, over `settle_s` (at least
        `min_fixes` of them, waiting up to `timeout_s`)."""
        self._queue.drain()  # older fixes may be from before the robot stopped
        fixes: list[PoseFix] = []
        started_s = time.monotonic()
        while True:
            fixes += [fix for _, fix in self._queue.drain()]
            waited_s = time.monotonic() - started_s
            if waited_s >= self.settle_s and len(fixes) >= self.min_fixes:
                break
            if waited_s >= self.timeout_s:
                raise FleetError(
                    f"--pose-fix: {len(fixes)} pose fix(es) on {self.key} in "
                    f"{self.timeout_s:g} s, {self.min_fixes} needed: is the motion capture "
                    "publishing?"
                )
            time.sleep(0.02)
        heading = math.atan2(
            sum(math.sin(f.theta_rad) for f in fixes), sum(math.cos(f.theta_rad) for f in fixes)
        )
        n = len(fixes)
        return sum(f.x_m for f in fixes) / n, sum(f.y_m for f in fixes) / n, heading

    def start(self) -> None:
        self._start = self.pose()

    def end(self) -> RelativePose:
        if self._start is None:
            raise FleetError("--pose-fix: no start was measured")
        return relative_pose(self._start, self.pose())

    def end_distance(self) -> float:
        return self.end()[0]

    def end_heading(self) -> float:
        return self.end()[2]
