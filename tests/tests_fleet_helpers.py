"""Message factories and doc readers shared by the fleet tests."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from fleet.keys import ID_PATTERN
from fleet.messages import RobotState


def robot_state(robot_id: str = "r1", **overrides: Any) -> RobotState:
    fields: dict[str, Any] = dict(
        robot_id=robot_id, seq=3, stamp_s=12.5, x_m=1.0, y_m=-2.0, theta_rad=0.5,
        bias_x_m=1.1, bias_y_m=-1.9, phase_rad=0.2, radius_m=0.9, v_m_s=0.1, w_rad_s=-0.2,
        mode="running", reason="", front_id=None, target_age_s=0.01, link="connected",
        rejected=0, deadline_misses=0,
    )  # fmt: skip
    fields.update(overrides)
    return RobotState(**fields)


def documented_view_topics() -> list[re.Pattern[str]]:
    """The topics docs/foxglove.md lists in its channel table, `<id>` as any robot id."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "foxglove.md").read_text("utf-8")
    table = text.split("## Channels", 1)[1].split("\n\n", 2)[1]
    topics = re.findall(r"^\| `(/[^`]*)`", table, flags=re.M)
    return [re.compile("^" + re.escape(t).replace(re.escape("<id>"), ID_PATTERN) + "$")
            for t in topics]  # fmt: skip
