"""Scenario models: TOML text validated by pydantic (no I/O here).

A scenario is the formation (ρᵈ, Δϕᵈ, ϕ₁ᵈ), the gains, the target's motion, the robots'
initial poses and the obstacles. `parse_scenario` validates TOML text and raises
`FleetError` with one message naming the file and every bad field; reading files and
the built-in scenarios is `fleet.scenario_files`.
"""

from __future__ import annotations

import math
import tomllib
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    ValidationError,
    model_validator,
)

from fleet import defaults
from fleet.errors import FleetError
from fleet.formation import Dropout, FormationSpec, Obstacles
from fleet.law import Gains
from fleet.starts import start_problems
from fleet.validation_words import describe_validation_error

# Strict: a number must be written as a number (true or "0.1" are refused); ints are fine.
Real = Annotated[float, Strict()]
PositiveFloat = Annotated[float, Strict(), Field(gt=0.0)]
NonNegativeFloat = Annotated[float, Strict(), Field(ge=0.0)]
# what a fleet message can carry (fleet.messages): a scenario must fly as a mission
Coordinate = Annotated[
    float, Strict(), Field(ge=-defaults.MAX_COORDINATE_M, le=defaults.MAX_COORDINATE_M)
]
Speed = Annotated[float, Strict(), Field(ge=-defaults.MAX_SPEED_M_S, le=defaults.MAX_SPEED_M_S)]
Rate = Annotated[float, Strict(), Field(ge=-defaults.MAX_RATE_RAD_S, le=defaults.MAX_RATE_RAD_S)]
Point = tuple[Coordinate, Coordinate]
Velocity = tuple[Speed, Speed]


class _Strict(BaseModel):
    """Unknown fields, NaN and ±inf are errors, not silently accepted."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class FormationConfig(_Strict):
    radii_m: Annotated[list[PositiveFloat], Field(min_length=1)]
    spacings_rad: Annotated[list[Real], Field(min_length=1)]
    phase1_rad: Real
    spacing_law: Literal["paper", "neighbour"] = defaults.SPACING_LAW
    rotation_rad_s: Real = 0.0
    # what the ring does when robots drop out (FormationSpec.for_alive)
    dropout: Dropout = defaults.DROPOUT

    def spec(self) -> FormationSpec:
        """The formation as the control law takes it (scenarios and missions alike)."""
        return FormationSpec(
            np.array(self.radii_m), np.array(self.spacings_rad), self.phase1_rad,
            self.spacing_law, self.rotation_rad_s,
        )  # fmt: skip

    @model_validator(mode="after")
    def _spacings_close_the_ring(self) -> FormationConfig:
        if len(self.spacings_rad) != len(self.radii_m):
            raise ValueError(
                f"spacings_rad has {len(self.spacings_rad)} entries but radii_m has "
                f"{len(self.radii_m)}: one spacing per robot (robot i to i+1, ring-wise)"
            )
        total = sum(self.spacings_rad)
        off = math.remainder(total, 2.0 * math.pi)
        if abs(off) > defaults.SPACING_SUM_TOLERANCE_RAD:
            raise ValueError(
                f"spacings_rad sum to {total:.6f} rad; they must sum to 2π (mod 2π) so the "
                "ring closes"
            )
        shared = _first_shared_slot(self.spec())
        if shared is not None:
            i, j = shared
            raise ValueError(
                f"robots {i + 1} and {j + 1} (ring order) are given one slot: radius "
                f"{self.radii_m[i]:g} m, the same phase; each robot needs a place of its own "
                "(the spacings between them sum to a whole turn)"
            )
        return self


def _first_shared_slot(spec: FormationSpec) -> tuple[int, int] | None:
    """The first two robots (ring indices) whose desired slots coincide, or None.

    Slots on a grid of SHARED_SLOT_TOLERANCE_M, sorted: linear in the robots, as large
    fleets need (a pair closer than the grid that falls on two cells is let through)."""
    slots = spec.places_m()
    cells = np.round(np.column_stack([slots.real, slots.imag]) / defaults.SHARED_SLOT_TOLERANCE_M)
    _, cell, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    cell = cell.ravel()  # each robot's cell
    crowded = np.flatnonzero(counts[cell] > 1)  # robots sharing a cell, in ring order
    if len(crowded) == 0:
        return None
    i = int(crowded[0])
    return i, int(np.flatnonzero(cell == cell[i])[1])


class ControlConfig(_Strict):
    kp: PositiveFloat = defaults.KP
    kphi: PositiveFloat = defaults.KPHI
    krep: NonNegativeFloat = defaults.KREP
    rho0_m: PositiveFloat = defaults.RHO0_M
    bias_m: PositiveFloat = defaults.BIAS_M
    repulsion: Literal["paper", "gradient"] = defaults.REPULSION
    v_max_m_s: PositiveFloat = defaults.V_MAX_M_S
    w_max_rad_s: PositiveFloat = defaults.W_MAX_RAD_S

    def gains(self) -> Gains:
        return Gains(**self.model_dump())


class StaticTarget(_Strict):
    motion: Literal["static"] = "static"
    position_m: Point


class SegmentsTarget(_Strict):
    """A unicycle path: at `speed_m_s` from `heading_rad`, one (duration_s,
    turn_rate_rad_s) pair per segment; holds still after the last."""

    motion: Literal["segments"]
    position_m: Point
    speed_m_s: Annotated[float, Strict(), Field(ge=0.0, le=defaults.MAX_SPEED_M_S)]
    heading_rad: Real
    segments: Annotated[list[tuple[NonNegativeFloat, Rate]], Field(min_length=1)]


class SinusoidTarget(_Strict):
    """v₀(t) = velocity + amplitude·cos(ω t), per axis."""

    motion: Literal["sinusoid"]
    position_m: Point
    velocity_m_s: Velocity
    amplitude_m_s: Velocity
    omega_rad_s: Rate


def _motion_of(value: Any) -> str:
    if isinstance(value, dict):
        return str(value.get("motion", "static"))
    return str(getattr(value, "motion", "static"))


TargetConfig = Annotated[
    Annotated[StaticTarget, Tag("static")]
    | Annotated[SegmentsTarget, Tag("segments")]
    | Annotated[SinusoidTarget, Tag("sinusoid")],
    Discriminator(_motion_of),
]


class RobotConfig(_Strict):
    pose: tuple[Coordinate, Coordinate, Real]  # x m, y m, heading rad
    # a distributed run in real time: this robot's emulated WLAN link (a built-in profile
    # of fleet.sim.link_model; --link-profile sets every robot's)
    link_profile: str | None = None
    # the WLAN cell (and so the router) it starts in, where the fleet spreads over two
    # (`a` holds the ground station's router; `b` a second router meshed with it)
    cell: Literal["a", "b"] = "a"


class ObstacleConfig(_Strict):
    position_m: Point
    radius_m: Annotated[float, Strict(), Field(ge=0.0, le=defaults.MAX_COORDINATE_M)] = 0.0


def obstacle_set(obstacles: list[ObstacleConfig]) -> Obstacles:
    """Obstacles as the control law takes them (scenarios and missions alike)."""
    if not obstacles:
        return Obstacles.none()
    return Obstacles(
        np.array([complex(*o.position_m) for o in obstacles]),
        np.array([o.radius_m for o in obstacles]),
    )


def ring_ids(robots: int) -> list[str]:
    """The ids a scenario's robots get, in ring order: r1 … rN."""
    return [f"r{i + 1}" for i in range(robots)]


def event_applies(t_s: Any, at_s: float) -> Any:
    """Whether an event at `at_s` applies at time `t_s` (from the first step at or after
    it, with room for the rounding of k·dt); `t_s` a float or an array of them."""
    return t_s >= at_s - 1e-9 * max(1.0, at_s)


class EventConfig(_Strict):
    """A robot dropping out of the fleet (`leave`: it stops where it is, as a frozen or
    killed agent's robot does) or coming back (`return`), at a time of the run."""

    at_s: NonNegativeFloat
    robot_id: str
    action: Literal["leave", "return"]


class LinkEventConfig(_Strict):
    """A robot's emulated link changed at a time of the run (a distributed run in real
    time): a new profile, cut (every packet lost, as out of range), healed, or a handover
    to the other WLAN cell (`handover = "b"`: its link to cell a cut, its link to cell b
    opened; its session finds the other router by itself)."""

    at_s: NonNegativeFloat
    robot_id: str
    profile: str | None = None
    cut: Literal[True] | None = None
    heal: Literal[True] | None = None
    handover: Literal["a", "b"] | None = None

    @model_validator(mode="after")
    def _one_change(self) -> LinkEventConfig:
        changes = ("profile", "cut", "heal", "handover")
        given = [name for name in changes if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(
                f"a link event is one of profile = NAME, cut = true, heal = true, "
                f"handover = CELL, not {' and '.join(given) or 'none'}"
            )
        return self

    @property
    def change(self) -> dict[str, object]:
        """The link emulator's command for it."""
        if self.profile is not None:
            return {"robot_id": self.robot_id, "profile": self.profile}
        return {"robot_id": self.robot_id, "cut" if self.cut else "heal": True}


class Scenario(_Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")] | None = None
    description: Annotated[str, Field(max_length=10_000)] = ""  # a paragraph, not a file
    duration_s: PositiveFloat
    dt_s: PositiveFloat
    formation: FormationConfig
    control: ControlConfig = ControlConfig()
    target: TargetConfig
    robots: Annotated[list[RobotConfig], Field(min_length=1)]
    obstacles: list[ObstacleConfig] = []
    events: list[EventConfig] = []
    link_events: list[LinkEventConfig] = []

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        problems = self._event_problems() + self._link_problems()
        if len(self.robots) != len(self.formation.radii_m):
            problems.append(
                f"{len(self.robots)} [[robots]] but formation.radii_m has "
                f"{len(self.formation.radii_m)} entries: one radius per robot"
            )
        steps = self.duration_s / self.dt_s  # inf for 1e308 / 0.01: too many, checked first
        if self.dt_s > self.duration_s:
            problems.append(f"dt_s ({self.dt_s}) is longer than duration_s ({self.duration_s})")
        elif steps > defaults.MAX_STEPS:
            problems.append(
                f"{steps:.3g} steps (duration_s / dt_s); at most {defaults.MAX_STEPS:,} are allowed"
            )
        elif abs(steps - round(steps)) > 1e-6 * steps:
            problems.append(
                f"duration_s ({self.duration_s}) is not a whole number of dt_s ({self.dt_s}) steps"
            )
        problems += start_problems(self.initial_poses(), self.control.bias_m, self.obstacle_set())
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _event_problems(self) -> list[str]:
        ids = ring_ids(len(self.robots))
        out_of: set[str] = set()
        problems = []
        for event in sorted(self.events, key=lambda e: e.at_s):
            where = f"events: {event.action} of {event.robot_id} at {event.at_s:g} s"
            if event.robot_id not in ids:
                problems.append(f"{where}: no such robot (the robots are r1 … r{len(ids)})")
            elif event.at_s > self.duration_s:
                problems.append(f"{where}: after the end of the run ({self.duration_s:g} s)")
            elif event.action == "leave" and event.robot_id in out_of:
                problems.append(f"{where}: it has already left")
            elif event.action == "return" and event.robot_id not in out_of:
                problems.append(f"{where}: it has not left")
            else:
                (out_of.add if event.action == "leave" else out_of.discard)(event.robot_id)
                if len(out_of) == len(ids):
                    problems.append(f"{where}: no robot would be left")
        return problems

    def _link_problems(self) -> list[str]:
        from fleet.sim.link_model import PROFILES

        ids = ring_ids(len(self.robots))
        problems = []
        named = [(f"robots[{k}]", r.link_profile) for k, r in enumerate(self.robots)]
        named += [(f"link_events at {e.at_s:g} s", e.profile) for e in self.link_events]
        for where, profile in named:
            if profile is not None and profile not in PROFILES:
                problems.append(f"{where}: link profile {profile!r} is not one of "
                                f"{', '.join(PROFILES)}")  # fmt: skip
        cell = {robot_id: robot.cell for robot_id, robot in zip(ids, self.robots, strict=True)}
        for event in sorted(self.link_events, key=lambda e: e.at_s):
            where = f"link_events at {event.at_s:g} s"
            if event.robot_id not in ids:
                problems.append(f"{where}: no such robot {event.robot_id!r} (r1 … r{len(ids)})")
            elif event.at_s > self.duration_s:
                problems.append(f"{where}: after the end of the run ({self.duration_s:g} s)")
            elif event.handover is not None:
                if event.handover == cell[event.robot_id]:
                    problems.append(f"{where}: {event.robot_id} is in cell {event.handover} "
                                    "already")  # fmt: skip
                cell[event.robot_id] = event.handover
        return problems

    @property
    def cells(self) -> bool:
        """Whether the fleet spreads over two WLAN cells (two meshed routers)."""
        return any(r.cell == "b" for r in self.robots) or any(
            e.handover is not None for e in self.link_events
        )

    def handovers(self) -> set[str]:
        """The robots that move between cells (each has a link to either)."""
        ids = ring_ids(len(self.robots))
        return {e.robot_id for e in self.link_events if e.handover is not None} & set(ids)

    @property
    def emulates_links(self) -> bool:
        """Whether the scenario asks for emulated links (a real-time distributed run's)."""
        return bool(self.link_events) or self.cells or any(r.link_profile for r in self.robots)

    def alive(self, t_s: np.ndarray) -> np.ndarray:
        """(T, n) flags: which robots are in the fleet at each time (events apply from the
        first step at or after their `at_s`)."""
        ids = ring_ids(len(self.robots))
        flags = np.ones((len(t_s), len(ids)), dtype=bool)
        for event in sorted(self.events, key=lambda e: e.at_s):
            since = event_applies(t_s, event.at_s)
            flags[since, ids.index(event.robot_id)] = event.action == "return"
        return flags

    @property
    def steps(self) -> int:
        return round(self.duration_s / self.dt_s)

    def formation_spec(self) -> FormationSpec:
        return self.formation.spec()

    def gains(self) -> Gains:
        return self.control.gains()

    def obstacle_set(self) -> Obstacles:
        return obstacle_set(self.obstacles)

    def initial_poses(self) -> np.ndarray:
        """(n, 3) array of x m, y m, θ rad."""
        return np.array([r.pose for r in self.robots], dtype=np.float64)


ModelT = TypeVar("ModelT", bound=BaseModel)


def read_toml(text: str, source: str) -> dict[str, Any]:
    """TOML text as a dict; one FleetError naming `source` if it is not TOML, or nested
    deeper than the parser can follow."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise FleetError(f"{source}: not valid TOML: {err}") from None
    except RecursionError:
        raise FleetError(f"{source}: not valid TOML: nested too deeply") from None


def parse_toml_model(model: type[ModelT], text: str, source: str, what: str) -> ModelT:
    """Validate TOML text as `model`: one FleetError naming `source` and every bad field
    (scenarios, missions and robot configurations all read this way)."""
    data = read_toml(text, source)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise FleetError(f"{source}: invalid {what}\n{describe_validation_error(err)}") from None
    except FleetError as err:  # raised by a validator that checks ids
        raise FleetError(f"{source}: invalid {what}: {err}") from None


def parse_scenario(text: str, source: str, default_name: str) -> Scenario:
    """Validate TOML text; `source` names the file in error messages."""
    scenario = parse_toml_model(Scenario, text, source, "scenario")
    if scenario.name is None:
        scenario = scenario.model_copy(update={"name": default_name})
    return scenario
