"""What in a valid scenario or mission keeps its formation from settling (no I/O here).

Such a file is allowed to run (the repulsion may be what is studied), but the commands
that run it say so first (`fleet sim`, `ground-station run`, `mission push`), one
sentence per finding:

- two robots whose places are closer than ρ₀ repel each other there (Eq. 24 acts on every
  robot within ρ₀), so the law's equilibrium is off their places;
- an obstacle within ρ₀ of a robot's place does the same (judged where the places stand
  still: a static target and a formation that does not rotate);
- simulator steps so long that a robot can cross the whole repulsion distance in one, or
  turn through more than half a radian.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fleet.scenario import (
    ControlConfig,
    FormationConfig,
    ObstacleConfig,
    Scenario,
    StaticTarget,
    TargetConfig,
)

SHOWN = 3  # a crowded formation of hundreds of robots: the first few say enough
_ROWS = 256  # pairwise gaps are computed this many robots at a time (memory)
STEP_TURN_MAX_RAD = 0.5  # paper-case-1 settles with steps of 0.3 s (0.45 rad), not of 0.5 s


def _crowded_places(places: np.ndarray, control: ControlConfig) -> list[str]:
    pairs: list[tuple[int, int, float]] = []
    count = 0
    for start in range(0, len(places), _ROWS):
        rows = places[start : start + _ROWS]
        gaps_m = np.abs(rows[:, None] - places[None, :])
        index = np.arange(start, start + len(rows))
        later = index[:, None] < np.arange(len(places))[None, :]  # each pair once
        close_i, close_j = np.nonzero((gaps_m < control.rho0_m) & later)
        count += len(close_i)
        for i, j in zip(close_i, close_j, strict=True):
            if len(pairs) < SHOWN:
                pairs.append((int(index[i]), int(j), float(gaps_m[i, j])))
    warnings = [
        f"robots {i + 1} and {j + 1} (ring order) have places {gap:.3g} m apart, inside "
        f"the repulsion distance rho0_m = {control.rho0_m:g} m: they repel each other "
        "there, so the formation may not settle"
        for i, j, gap in pairs
    ]
    if count > len(pairs):
        warnings.append(f"and {count - len(pairs)} more pairs of places closer than rho0_m")
    return warnings


def _obstacles_at_places(
    places: np.ndarray, control: ControlConfig, target: StaticTarget,
    obstacles: Sequence[ObstacleConfig],
) -> list[str]:  # fmt: skip
    at_m = places + complex(*target.position_m)
    found = []
    for k, obstacle in enumerate(obstacles):
        surface_m = np.abs(at_m - complex(*obstacle.position_m)) - obstacle.radius_m
        for i in np.flatnonzero(surface_m < control.rho0_m):
            found.append(
                f"obstacle {k + 1} is {max(float(surface_m[i]), 0.0):.3g} m from robot "
                f"{i + 1}'s place, inside rho0_m = {control.rho0_m:g} m: it repels the robot "
                "there, so the formation may not settle"
            )
    return found[:SHOWN] + (
        [f"and {len(found) - SHOWN} more places within rho0_m of an obstacle"]
        if len(found) > SHOWN else []
    )  # fmt: skip


def formation_warnings(
    formation: FormationConfig, control: ControlConfig, target: TargetConfig | None = None,
    obstacles: Sequence[ObstacleConfig] = (),
) -> list[str]:  # fmt: skip
    """Places that repel each other, or that an obstacle repels (a static target and a
    formation that does not rotate only); empty if none."""
    if control.krep == 0.0:
        return []
    places = formation.spec().places_m()
    warnings = _crowded_places(places, control)
    if isinstance(target, StaticTarget) and formation.rotation_rad_s == 0.0 and obstacles:
        warnings += _obstacles_at_places(places, control, target, obstacles)
    return warnings


def scenario_warnings(scenario: Scenario) -> list[str]:
    """`formation_warnings`, and the in-process simulator's step against the robots' speeds."""
    control, dt_s = scenario.control, scenario.dt_s
    warnings = formation_warnings(scenario.formation, control, scenario.target, scenario.obstacles)
    step_m = control.v_max_m_s * dt_s
    if control.krep > 0.0 and step_m > control.rho0_m:
        warnings.append(
            f"dt_s = {dt_s:g} s: at v_max_m_s a step moves a robot up to {step_m:.3g} m, "
            f"more than rho0_m = {control.rho0_m:g} m, so it can step over a repulsion zone"
        )
    turn_rad = control.w_max_rad_s * dt_s
    if turn_rad > STEP_TURN_MAX_RAD:
        warnings.append(
            f"dt_s = {dt_s:g} s: at w_max_rad_s a step turns a robot up to {turn_rad:.3g} rad, "
            f"more than {STEP_TURN_MAX_RAD:g}: the simulated law may not settle"
        )
    return warnings
