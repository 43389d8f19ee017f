"""The ring scenario `fleet bench agent` runs: n robots 2π/n apart in phase about a static
target, on radii that cycle so that neighbours in phase sit on different circles."""

from __future__ import annotations

import math

from fleet.errors import FleetError
from fleet.scenario import Scenario

RING_RADII_M = (1.0, 1.8, 2.6)  # neighbours in phase sit on different circles
START_ARC_M = 1.5  # between neighbouring robots at the start
START_RADIUS_MIN_M = 4.0
LOCKSTEP_BUILTIN = {5: "paper-case-1"}


def ring_scenario(
    robots: int, duration_s: float = 60.0, radii_m: tuple[float, ...] = RING_RADII_M
) -> Scenario:
    """`robots` robots evenly spaced in phase (2π/n) about a static target, their radii
    cycling through `radii_m` (1.0, 1.8 and 2.6 m); they start on a circle around the
    formation, 1.5 m apart, no obstacles."""
    if robots < 1:
        raise FleetError("a ring scenario needs at least one robot")
    start_radius_m = max(START_RADIUS_MIN_M, START_ARC_M * robots / (2.0 * math.pi))
    poses = []
    for k in range(robots):
        bearing = 2.0 * math.pi * (k + 0.5) / robots
        x_m, y_m = start_radius_m * math.cos(bearing), start_radius_m * math.sin(bearing)
        poses.append({"pose": [x_m, y_m, math.remainder(bearing + math.pi / 2.0, math.tau)]})
    data = {
        "name": f"ring-{robots}",
        "description": f"{robots} robots, static target, no obstacles (fleet bench agent)",
        "duration_s": duration_s,
        "dt_s": 0.01,
        "formation": {
            "radii_m": [radii_m[k % len(radii_m)] for k in range(robots)],
            "spacings_rad": [2.0 * math.pi / robots] * robots,
            "phase1_rad": 0.0,
        },
        "target": {"motion": "static", "position_m": [0.0, 0.0]},
        "robots": poses,
    }
    from pydantic import ValidationError

    from fleet.scenario import describe_validation_error as describe

    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise FleetError(f"ring scenario of {robots} robots: {describe(err)}") from None
