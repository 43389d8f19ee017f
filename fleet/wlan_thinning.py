"""What a router sends robots over a WLAN: their per-tick streams thinned, by Zenoh's own
downsampling on the router's WLAN-facing interfaces.

Every robot publishes its state every tick (50 Hz) and the ground station the target at
the mission's rate; a robot on a slow link does not need either that often, since an agent
extrapolates a neighbour and the target by their stamps and velocities. A router given its
WLAN interfaces passes each robot's state, and the target, at most `hz` times a second on
each link through those interfaces (`downsampling`, egress), and everything else as it
comes; its other interfaces (the loopback to the ground station, the recorder and the view
on the laptop) still get every state.

Zenoh keeps one clock per rule and link: a rule for `robot/*/state` would let through
`hz` states a second of all the robots together, the first to come each time, and starve
the rest. So there is one rule per robot, and the router needs the fleet's robot ids.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fleet.errors import FleetError
from fleet.keys import FleetKeys, check_id


@dataclass(frozen=True)
class WlanThinning:
    """Thin the per-tick streams to at most `hz` on these interfaces' links."""

    interfaces: tuple[str, ...]
    fleet_id: str
    robot_ids: tuple[str, ...]
    hz: float

    def __post_init__(self) -> None:
        if not self.interfaces or not all(self.interfaces):
            raise FleetError("thinned WLAN links need the router's WLAN interfaces (wlan0, …)")
        if not self.robot_ids:
            raise FleetError("thinned WLAN links need the fleet's robot ids (--robots r1,…)")
        for robot_id in self.robot_ids:
            check_id(robot_id)
        if isinstance(self.hz, bool) or not math.isfinite(self.hz) or self.hz <= 0:
            raise FleetError(
                f"the WLAN streams' rate must be a positive number of Hz, not {self.hz!r}"
            )

    def downsampling(self) -> list[dict[str, Any]]:
        """The router's `downsampling` configuration."""
        keys = FleetKeys(self.fleet_id)
        patterns = [keys.robot_state(robot_id) for robot_id in self.robot_ids] + [keys.target]
        return [{
            "id": "wlan",
            "interfaces": list(self.interfaces),
            "flows": ["egress"],
            "messages": ["put"],
            "rules": [{"key_expr": key, "freq": self.hz} for key in patterns],
        }]  # fmt: skip


def wlan_thinning(
    interfaces: Sequence[str] | None, fleet_id: str | None, robot_ids: Sequence[str] | None,
    hz: float,
) -> WlanThinning | None:  # fmt: skip
    """The thinning a router's options ask for (None: no WLAN interfaces given)."""
    if not interfaces:
        return None
    if not fleet_id:
        raise FleetError("thinned WLAN links (--wlan-interface) need --fleet-id ID")
    return WlanThinning(tuple(interfaces), fleet_id, tuple(robot_ids or ()), hz)
