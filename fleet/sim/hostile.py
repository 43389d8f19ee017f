"""Hostile input for a running fleet: malformed payloads on every key its processes read.

One catalogue for the flood test and `fleet bench faults`: random bytes, NaN and absurd
magnitudes in a valid-looking state, a payload far over the size cap, the wrong schema,
another robot's state on a robot's key, a command that names no action. `cases` pairs each
with every key an agent or the ground station subscribes to.
"""

from __future__ import annotations

import random
import threading
import time
from typing import Protocol

from fleet.keys import FleetKeys
from fleet.messages import RobotState

# (name, payload, encoding) — the payload kinds, in the order `cases` cycles them
Payload = tuple[str, bytes, str]
Case = tuple[str, bytes, str]  # (key, payload, encoding)


def _valid_state(robot_id: str, stamp_s: float) -> str:
    return RobotState(
        robot_id=robot_id, seq=3, stamp_s=stamp_s, x_m=1.0, y_m=-2.0, theta_rad=0.5,
        bias_x_m=1.1, bias_y_m=-1.9, phase_rad=0.2, radius_m=0.9, v_m_s=0.1, w_rad_s=-0.2,
        mode="running", reason="", front_id=None, target_age_s=0.01, link="connected",
        rejected=0, deadline_misses=0,
    ).model_dump_json()  # fmt: skip


def payloads(rng: random.Random, other_robot: str = "r2") -> list[Payload]:
    """One payload of each hostile kind (the random bytes drawn from `rng`)."""
    good = _valid_state(other_robot, time.time())
    assert '"x_m":1.0' in good
    return [
        ("random_bytes", rng.randbytes(rng.randint(1, 200)), "application/json"),
        ("nan", good.replace('"x_m":1.0', '"x_m":NaN').encode(), "application/json;RobotState"),
        ("huge", good.replace('"x_m":1.0', '"x_m":1e300').encode(), "application/json;RobotState"),
        ("oversize", b"x" * (80 * 1024), "application/json"),
        ("wrong_schema", good.encode(), "application/json;TargetState"),
        ("other_robots_state", good.encode(), "application/json;RobotState"),
        (
            "bad_action",
            b'{"schema_version": 1, "action": "go", "seq": 0, "stamp_s": 0}',
            "application/json",
        ),
    ]


def subscribed_keys(keys: FleetKeys, robots: list[str]) -> list[str]:
    """Every key an agent or the ground station subscribes to, for these robots."""
    per_robot = [k for r in robots for k in (keys.robot_state(r), keys.pose_fix(r))]
    return [keys.mission, keys.status, keys.cmd, keys.target, keys.target_fix, *per_robot]


def cases(rng: random.Random, keys: FleetKeys, robots: list[str]) -> list[Case]:
    """Every payload kind on every subscribed key (another robot's state on robot keys)."""
    other = "zz" if "zz" not in robots else "zz1"
    kinds = payloads(rng, other)
    return [
        (key, payload, enc) for key in subscribed_keys(keys, robots) for _, payload, enc in kinds
    ]


class RawPutter(Protocol):
    def put_raw(self, key: str, payload: bytes, encoding: str = "application/json") -> None: ...


def flood(bus: RawPutter, cases: list[Case], hz: float, stop: threading.Event) -> int:
    """Put the cases over and over at `hz` (no catching up in bursts beyond it) until
    `stop` is set; return how many were put."""
    start_s, sent = time.monotonic(), 0
    while not stop.is_set():
        for key, payload, encoding in cases:
            bus.put_raw(key, payload, encoding)
            sent += 1
        behind_s = start_s + sent / hz - time.monotonic()
        if behind_s > 0:
            stop.wait(behind_s)
    return sent
