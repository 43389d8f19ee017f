"""Missions: mission TOML files, a scenario as a mission, and the formation a mission means.

A mission file is a scenario without the simulation-only parts, plus the ring:

    mission_id = "lab-demo"
    ring = ["r1", "r2", "r3"]            # robot 1 first (it anchors the phase)
    [formation]  …                       # exactly as in a scenario
    [control]    …
    [target]     …                       # optional: the motion model the ground station publishes
    [[obstacles]] …
    [runtime]                            # optional
    loop_hz = 50.0
    target_hz = 50.0
    target_timeout_s = 0.5
    state_timeout_s = 0.5

A scenario file (or a built-in scenario's name) is also a mission: its robots become
`r1` … `rN` in ring order, with their initial poses. No I/O beyond reading the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fleet import defaults
from fleet.errors import FleetError
from fleet.keys import check_id
from fleet.messages import Mission, RobotId, RuntimeSettings, encode, ring_problem
from fleet.scenario import (
    ControlConfig,
    FormationConfig,
    ObstacleConfig,
    Scenario,
    TargetConfig,
    describe_validation_error,
    parse_toml_model,
    read_toml,
    ring_ids,
)
from fleet.scenario_files import load_scenario


class MissionFile(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
    mission_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")]
    ring: Annotated[list[RobotId], Field(min_length=1)]
    formation: FormationConfig
    control: ControlConfig = ControlConfig()
    target: TargetConfig | None = None
    obstacles: list[ObstacleConfig] = []
    runtime: RuntimeSettings = RuntimeSettings()

    @model_validator(mode="after")
    def _consistent(self) -> MissionFile:
        for robot in self.ring:
            check_id(robot)
        problem = ring_problem(self.ring, list(self.formation.radii_m))
        if problem is not None:
            raise ValueError(problem)
        return self


def mission_from_scenario(scenario: Scenario, t0_s: float, **runtime: float) -> Mission:
    ring = ring_ids(len(scenario.robots))
    return Mission(
        mission_id=scenario.name or "scenario",
        ring=ring,
        formation=scenario.formation,
        control=scenario.control,
        obstacles=scenario.obstacles,
        initial_poses={rid: robot.pose for rid, robot in zip(ring, scenario.robots, strict=True)},
        target=scenario.target,
        t0_s=t0_s,
        **runtime,
    )


def parse_mission_file(text: str, source: str, t0_s: float) -> Mission:
    parsed = parse_toml_model(MissionFile, text, source, "mission")
    try:
        return _mission_of(parsed, t0_s)
    except ValidationError as err:
        raise FleetError(f"{source}: invalid mission\n{describe_validation_error(err)}") from None


def _mission_of(parsed: MissionFile, t0_s: float) -> Mission:
    return Mission(
        mission_id=parsed.mission_id,
        ring=parsed.ring,
        formation=parsed.formation,
        control=parsed.control,
        obstacles=parsed.obstacles,
        target=parsed.target,
        t0_s=t0_s,
        **parsed.runtime.model_dump(),
    )


def load_mission(name_or_path: str | Path, t0_s: float) -> Mission:
    """A mission file (TOML, or a Mission message as JSON), a scenario file, or a built-in
    scenario by name; its formation time starts at `t0_s`. FleetError if it could not be
    sent: every agent drops a message above the size cap unread."""
    mission = _read_mission(name_or_path, t0_s)
    size = len(encode(mission))
    if size > defaults.MESSAGE_MAX_BYTES:
        raise FleetError(
            f"{name_or_path}: the mission is {size:,} bytes as a message, above the "
            f"{defaults.MESSAGE_MAX_BYTES:,} every agent accepts (fewer obstacles?)"
        )
    return mission


def _read_mission(name_or_path: str | Path, t0_s: float) -> Mission:
    path = Path(name_or_path)
    if path.suffix == ".json" and path.exists():
        from fleet.messages import MessageRejectedError, decode

        try:
            mission = decode(Mission, path.read_bytes(), max_bytes=16 * 1024 * 1024)
        except (OSError, MessageRejectedError) as err:
            raise FleetError(f"{path}: not a valid mission: {err}") from None
        return mission.model_copy(update={"t0_s": t0_s})
    if path.exists():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise FleetError(f"{path}: cannot read: {err}") from None
        data = read_toml(text, str(path))
        if {"ring", "mission_id", "runtime"} & data.keys():  # what only a mission has
            return parse_mission_file(text, str(path), t0_s)
    scenario = load_scenario(name_or_path)
    try:
        return mission_from_scenario(scenario, t0_s)
    except ValidationError as err:
        raise FleetError(
            f"{name_or_path}: cannot fly as a mission\n{describe_validation_error(err)}"
        ) from None


# --- what a mission means for one robot's control law -------------------------------------
def obstacle_arrays(mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """(k, 2) obstacle centres and (k,) radii, m."""
    if not mission.obstacles:
        return np.zeros((0, 2)), np.zeros(0)
    return (
        np.array([o.position_m for o in mission.obstacles], dtype=np.float64),
        np.array([o.radius_m for o in mission.obstacles], dtype=np.float64),
    )
