"""The fleet's messages: one pydantic model per message, JSON on the wire.

Every message carries `schema_version` (an integer constant) and `session_id` (drawn
once when the sending process starts, so a receiver can tell a restarted sender from a
replay). Payloads are JSON put with Zenoh encoding `application/json;<Name>`. Receivers
validate every field they know strictly (numbers are numbers, NaN and ±inf refused,
magnitudes bounded) and ignore fields they do not know, so a newer sender can add
fields. A payload above `defaults.MESSAGE_MAX_BYTES` is dropped before it is parsed.
No I/O here: `encode` and `decode` work on bytes.
"""

from __future__ import annotations

import functools
import math
import secrets
from collections.abc import Mapping
from types import MappingProxyType
from typing import Annotated, Any, ClassVar, Literal, Protocol, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fleet import defaults
from fleet.keys import ID_PATTERN, FleetKeys
from fleet.scenario import (
    ControlConfig,
    FormationConfig,
    ObstacleConfig,
    TargetConfig,
    obstacle_set,
)
from fleet.starts import start_problems
from fleet.validation_words import describe_validation_error

SCHEMA_VERSION = 1
ENCODING_PREFIX = "application/json"

# Bounds that no real fleet reaches: a value beyond them is corrupted or hostile.
MAX_COORDINATE_M = defaults.MAX_COORDINATE_M
MAX_SPEED_M_S = defaults.MAX_SPEED_M_S
MAX_RATE_RAD_S = defaults.MAX_RATE_RAD_S
MAX_TIME_S = defaults.MAX_TIME_S

RobotId = Annotated[str, Field(pattern=f"^{ID_PATTERN}$")]
SessionId = Annotated[str, Field(pattern="^[0-9a-f]{16}$")]
Coordinate_m = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Speed_m_s = Annotated[float, Field(ge=-MAX_SPEED_M_S, le=MAX_SPEED_M_S)]
Rate_rad_s = Annotated[float, Field(ge=-MAX_RATE_RAD_S, le=MAX_RATE_RAD_S)]
Angle_rad = Annotated[float, Field(ge=-100.0, le=100.0)]
Stamp_s = Annotated[float, Field(ge=0.0, le=MAX_TIME_S)]
Age_s = Annotated[float, Field(ge=0.0)] | None
Seq = Annotated[int, Field(ge=0)]
Std = Annotated[float, Field(gt=0.0, le=MAX_COORDINATE_M)]

# A session id for this process: every message it sends carries it.
PROCESS_SESSION_ID = secrets.token_hex(8)


class FleetMessage(BaseModel):
    """Fields every message has; strict validation, unknown fields ignored."""

    model_config = ConfigDict(strict=True, extra="ignore", allow_inf_nan=False, frozen=True)
    schema_version: Literal[1] = SCHEMA_VERSION
    session_id: SessionId = PROCESS_SESSION_ID
    key_template: ClassVar[str] = ""  # where it is published (fleet.keys spells the key)

    @classmethod
    def encoding(cls) -> str:
        return f"{ENCODING_PREFIX};{cls.__name__}"


Mode = Literal["idle", "waiting", "running", "stopped", "estop", "fault"]
FleetState = Literal["idle", "running", "stopped", "estop"]


class _Moving(Protocol):
    """What a robot's bias point is moved on from: a state, or its roster entry."""

    stamp_s: float
    bias_x_m: float | None
    bias_y_m: float | None
    theta_rad: float | None
    v_m_s: float
    w_rad_s: float


def moved_bias_point(
    heard: _Moving, t_s: float, bias_m: float, horizon_s: float
) -> tuple[float, float] | None:
    """Where a robot's bias point is at `t_s`, moved on by the command it was executing
    for at most `horizon_s` (a state heard late, through a stalled link, is where the
    robot was, not where it is); None while the robot does not know where it is. The
    bias point b = p + d·u(θ) (Eq. 3) moves at ḃ = v·u(θ) + d·ω·u⊥(θ)."""
    if heard.bias_x_m is None or heard.bias_y_m is None:
        return None
    age_s = min(max(t_s - heard.stamp_s, 0.0), horizon_s)
    if heard.theta_rad is None or age_s == 0.0:
        return (heard.bias_x_m, heard.bias_y_m)
    cos_t, sin_t = math.cos(heard.theta_rad), math.sin(heard.theta_rad)
    turn_m_s = bias_m * heard.w_rad_s
    return (
        heard.bias_x_m + (heard.v_m_s * cos_t - turn_m_s * sin_t) * age_s,
        heard.bias_y_m + (heard.v_m_s * sin_t + turn_m_s * cos_t) * age_s,
    )


class RobotState(FleetMessage):
    """What an agent reports each tick: its estimate, its command, its health."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/robot/{robot_id}/state"
    robot_id: RobotId
    seq: Seq
    stamp_s: Stamp_s  # the sender's clock: UNIX time, or simulated time in lockstep
    # estimated axle centre (EKF) and bias point (Eq. 3); null while the pose is unknown
    x_m: Coordinate_m | None
    y_m: Coordinate_m | None
    theta_rad: Angle_rad | None
    bias_x_m: Coordinate_m | None
    bias_y_m: Coordinate_m | None
    phase_rad: Angle_rad | None  # about the target the robot used; None without a target
    radius_m: Annotated[float, Field(ge=0.0, le=MAX_COORDINATE_M)] | None
    v_m_s: Speed_m_s  # commanded
    w_rad_s: Rate_rad_s
    mode: Mode
    reason: Annotated[str, Field(max_length=200)]  # why not running; empty when running
    front_id: RobotId | None  # the robot it follows in the ring
    target_age_s: Age_s
    link: Annotated[str, Field(max_length=32)]  # the motor controller link's state
    rejected: Seq  # malformed messages dropped
    deadline_misses: Seq
    mission_id: Annotated[str, Field(max_length=64)] | None = None
    sim_tick: Seq | None = None  # the lockstep tick this state belongs to
    # the robots it hears at full rate (fleet.roster); None: every robot, without a roster
    full_rate_ids: Annotated[list[RobotId], Field(max_length=1000)] | None = None

    def bias_at(self, t_s: float, bias_m: float, horizon_s: float) -> tuple[float, float] | None:
        """Where this robot's bias point is at `t_s` (`moved_bias_point`)."""
        return moved_bias_point(self, t_s, bias_m, horizon_s)


class TargetState(FleetMessage):
    """The target's position and velocity (Eq. 2) as the ground station knows it."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/ground/target"
    seq: Seq
    stamp_s: Stamp_s
    x_m: Coordinate_m
    y_m: Coordinate_m
    vx_m_s: Speed_m_s
    vy_m_s: Speed_m_s
    source: Literal["model", "relay"]
    sim_tick: Seq | None = None

    def position_at(self, t_s: float) -> tuple[float, float]:
        """Where the target is at `t_s`: this state moved on by its velocity (Eq. 2)."""
        age_s = t_s - self.stamp_s
        return (self.x_m + self.vx_m_s * age_s, self.y_m + self.vy_m_s * age_s)


Rate_hz = Annotated[float, Field(gt=0.0, le=defaults.MAX_RATE_HZ)]
Timeout_s = Annotated[float, Field(gt=0.0, le=3600.0)]


class _Runtime(BaseModel):
    """How the fleet runs a mission: rates and timeouts."""

    loop_hz: Rate_hz = defaults.LOOP_HZ
    target_hz: Rate_hz = defaults.TARGET_HZ
    target_timeout_s: Timeout_s = defaults.TARGET_TIMEOUT_S
    state_timeout_s: Timeout_s = defaults.STATE_TIMEOUT_S

    @model_validator(mode="after")
    def _timeouts_outlast_a_period(self) -> _Runtime:
        # shorter, every robot would find each target or neighbour stale before the next
        if not self.target_timeout_s > 1.0 / self.target_hz:
            raise ValueError(
                f"target_timeout_s ({self.target_timeout_s:g}) must be longer than one "
                f"target period (1/target_hz = {1.0 / self.target_hz:g} s)"
            )
        if not self.state_timeout_s > 1.0 / self.loop_hz:
            raise ValueError(
                f"state_timeout_s ({self.state_timeout_s:g}) must be longer than one loop "
                f"period (1/loop_hz = {1.0 / self.loop_hz:g} s)"
            )
        return self


class RuntimeSettings(_Runtime):
    """A mission file's [runtime] table; the `Mission` message carries the same fields flat."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True)


def ring_problem(ring: list[str], radii_m: list[float]) -> str | None:
    """Why a ring cannot fly this formation (a robot twice, a radius per robot), or None."""
    if len(set(ring)) != len(ring):
        return "ring names a robot twice"
    if len(ring) != len(radii_m):
        return (
            f"ring has {len(ring)} robots but formation.radii_m has {len(radii_m)} entries: "
            "one radius per robot"
        )
    return None


@functools.lru_cache(maxsize=64)
def _ring_slots(ring: tuple[str, ...]) -> Mapping[str, int]:
    return MappingProxyType({robot_id: k for k, robot_id in enumerate(ring)})


class Mission(_Runtime, FleetMessage):
    """What the fleet is to do: the ring, the formation, the gains, the obstacles."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/ground/mission"
    mission_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")]
    ring: Annotated[list[RobotId], Field(min_length=1, max_length=1000)]  # robot 1 first
    formation: FormationConfig
    control: ControlConfig
    obstacles: Annotated[list[ObstacleConfig], Field(max_length=1000)] = []
    initial_poses: dict[RobotId, tuple[float, float, float]] | None = None  # simulation only
    target: TargetConfig | None = None  # the motion model the ground station publishes
    t0_s: Stamp_s  # when the formation's time starts, so rotating phases agree
    # and the runtime settings: loop_hz, target_hz, target_timeout_s, state_timeout_s

    @property
    def ring_slot(self) -> Mapping[str, int]:
        """Each ring robot's place in the ring by id (0 for robot 1); not sent. Built once
        per ring (not cached on the instance: `model_copy` would carry a stale one)."""
        return _ring_slots(tuple(self.ring))

    @model_validator(mode="after")
    def _usable_start(self) -> Mission:
        problem = ring_problem(self.ring, list(self.formation.radii_m))
        if problem is not None:
            raise ValueError(problem)
        if self.initial_poses:
            ids = list(self.initial_poses)
            poses = [self.initial_poses[robot_id] for robot_id in ids]
            obstacles = obstacle_set(self.obstacles)
            problems = start_problems(poses, self.control.bias_m, obstacles, names=ids)
            if problems:
                raise ValueError("initial_poses: " + "; ".join(problems))
        return self


class Command(FleetMessage):
    """An operator's command to one robot or to all (robot_id null)."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/ground/cmd"
    seq: Seq
    stamp_s: Stamp_s
    action: Literal["start", "stop", "estop", "clear"]
    robot_id: RobotId | None = None


class FleetStatus(FleetMessage):
    """What the fleet has been told, so a (re)joining agent starts in the fleet's state."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/ground/status"
    seq: Seq
    stamp_s: Stamp_s
    state: FleetState
    robots: dict[RobotId, FleetState] = {}  # robots told otherwise than the fleet
    mission_id: Annotated[str, Field(max_length=64)] | None = None
    # how often the ground station publishes the roster (None: it does not, and every
    # agent hears every robot's full state instead)
    roster_hz: Rate_hz | None = None

    def state_of(self, robot_id: str) -> FleetState:
        return self.robots.get(robot_id, self.state)


class RosterEntry(BaseModel):
    """One agent as the roster lists it: from its newest state the ground station heard."""

    model_config = ConfigDict(strict=True, extra="ignore", allow_inf_nan=False, frozen=True)
    robot_id: RobotId
    session_id: SessionId  # two entries of one robot id: two agents, two robots
    seq: Seq
    stamp_s: Stamp_s  # the state's own stamp (the robot's clock)
    bias_x_m: Coordinate_m | None
    bias_y_m: Coordinate_m | None
    theta_rad: Angle_rad | None
    v_m_s: Speed_m_s
    w_rad_s: Rate_rad_s
    mode: Mode
    sim_tick: Seq | None = None

    @classmethod
    def of(cls, state: RobotState) -> RosterEntry:
        return cls(
            robot_id=state.robot_id, session_id=state.session_id, seq=state.seq,
            stamp_s=state.stamp_s, bias_x_m=state.bias_x_m, bias_y_m=state.bias_y_m,
            theta_rad=state.theta_rad, v_m_s=state.v_m_s, w_rad_s=state.w_rad_s,
            mode=state.mode, sim_tick=state.sim_tick,
        )  # fmt: skip

    def bias_at(self, t_s: float, bias_m: float, horizon_s: float) -> tuple[float, float] | None:
        """Where this robot's bias point is at `t_s` (`moved_bias_point`)."""
        return moved_bias_point(self, t_s, bias_m, horizon_s)


class FleetRoster(FleetMessage):
    """Every agent the ground station hears, at `FleetStatus.roster_hz`: what each agent
    judges the ring's members alive by and picks the robots it hears at full rate from."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/ground/roster"
    seq: Seq
    stamp_s: Stamp_s
    robots: Annotated[list[RosterEntry], Field(max_length=1000)] = []
    sim_tick: Seq | None = None  # in lockstep: built from the states of the tick before


class PoseFix(FleetMessage):
    """An absolute pose of one robot from motion capture or UWB."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/robot/{robot_id}/pose_fix"
    seq: Seq = 0
    stamp_s: Stamp_s
    x_m: Coordinate_m
    y_m: Coordinate_m
    theta_rad: Angle_rad
    std_xy_m: Std
    std_theta_rad: Annotated[float, Field(gt=0.0, le=10.0)]


class PositionFix(FleetMessage):
    """A position of the target from a tracker (motion capture, GNSS)."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/ground/target_fix"
    seq: Seq = 0
    stamp_s: Stamp_s
    x_m: Coordinate_m
    y_m: Coordinate_m
    std_m: Std


class SimTruth(FleetMessage):
    """Simulation only: a simulated robot's true pose and speeds, from its firmware model."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/sim/truth/{robot_id}"
    robot_id: RobotId
    stamp_s: Stamp_s
    x_m: Coordinate_m
    y_m: Coordinate_m
    theta_rad: Angle_rad
    v_m_s: Speed_m_s
    w_rad_s: Rate_rad_s
    sim_tick: Seq | None = None


class SimClock(FleetMessage):
    """Simulation only: the lockstep clock. Tick k is at t_s = t0_s + k·period_s."""

    key_template: ClassVar[str] = "fleet/{fleet_id}/sim/clock"
    tick: Seq
    t_s: Stamp_s
    period_s: Annotated[float, Field(gt=0.0, le=defaults.MAX_PERIOD_S)]
    # who reported tick k − 1: each participant waits for their tick k − 1 messages
    reported: Annotated[list[RobotId], Field(max_length=1000)] = []
    # the stamp of the motion-capture fixes sent just before this tick, if any
    pose_fix_stamp_s: Stamp_s | None = None


MESSAGE_TYPES: tuple[type[FleetMessage], ...] = (
    RobotState,
    TargetState,
    Mission,
    Command,
    FleetStatus,
    FleetRoster,
    PoseFix,
    PositionFix,
    SimTruth,
    SimClock,
)

M = TypeVar("M", bound=FleetMessage)


class MessageRejectedError(ValueError):
    """A payload that is not a valid message of the expected type; `kind` says why."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


def encode(message: FleetMessage) -> bytes:
    return message.model_dump_json().encode()


@functools.cache
def robot_scoped(model: type[FleetMessage]) -> bool:
    """A message that names its robot and goes on that robot's own key (a state, a truth):
    the two must agree. Cached: pydantic's `model_fields` costs microseconds a lookup,
    and every message received asks."""
    return "{robot_id}" in model.key_template and "robot_id" in model.model_fields


def check_robot_key(message: FleetMessage, key: str, keys: FleetKeys) -> None:
    """Raise MessageRejectedError (`key_mismatch`) if a state or truth names a robot other
    than the one of the key it came on (a command's robot_id only says whom it is for)."""
    if robot_scoped(type(message)) and getattr(message, "robot_id", None) != keys.robot_of(key):
        raise MessageRejectedError("key_mismatch", f"robot_id differs from {key}")


def decode(
    model: type[M], payload: bytes, encoding: str | None = None,
    max_bytes: int = defaults.MESSAGE_MAX_BYTES,
) -> M:  # fmt: skip
    """Validate a payload as `model`; raise MessageRejectedError (never anything else)."""
    if len(payload) > max_bytes:
        raise MessageRejectedError("oversize", f"{len(payload)} bytes > {max_bytes}")
    if encoding is not None and encoding.startswith(ENCODING_PREFIX + ";"):
        name = encoding.split(";", 1)[1]
        if name != model.__name__:
            raise MessageRejectedError(
                "schema", f"encoding names {name!r}, expected {model.__name__}"
            )
    try:
        return model.model_validate_json(payload)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        kind = "json" if first["type"] == "json_invalid" else "invalid"
        said = describe_validation_error(err).splitlines()[0].strip()  # the first bad field
        raise MessageRejectedError(kind, said) from None
    except (ValueError, TypeError, RecursionError) as err:
        raise MessageRejectedError("json", str(err)[:200]) from None


def schema_catalogue() -> dict[str, Any]:
    """Every message with its key template and JSON Schema (what `fleet schema` prints)."""
    return {
        model.__name__: {"key": model.key_template, "schema": model.model_json_schema()}
        for model in MESSAGE_TYPES
    }
