"""A `Picture` as Foxglove messages: the 3-D scene, frame transforms, plot rows, log lines.

Pure: builds the SDK's typed (protobuf) messages and plain JSON dicts, logs nothing. The
fleet frame is `world` (x east, y north, z up, metres); every robot has a frame of its own
from its estimated pose (`<id>`) and, in simulation, one from its true pose
(`<id>/truth`), so the localization error shows as the gap between the two.
"""

from __future__ import annotations

import functools
import math
from typing import Any

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from fleet.messages import Mission
from ground_station.view_model import Level, Picture, RobotPicture, finite

FRAME = "world"
TARGET_FRAME = "target"  # at the target, moved on to the frame's time (Eq. 2)
CIRCLE_POINTS = 48
# Dynamic entities live this long unless republished: a robot left out of the picture
# (silent longer than `OUT_SHOWN_S`) disappears instead of freezing where it was.
ENTITY_LIFETIME_S = 1.0
# What does not move (obstacles) is republished about once a second and lives three times
# that: a mission without one of them lets it fade instead of leaving it drawn forever.
STATIC_LIFETIME_S = 3.0
BODY_M = (0.16, 0.13, 0.08)  # drawn robot body, length × width × height
TARGET_DIAMETER_M = 0.12

_BIAS_SIZE = Vector3(x=0.04, y=0.04, z=0.04)
_RGBA = {
    "running": (0.18, 0.75, 0.30, 1.0),
    "waiting": (0.95, 0.70, 0.10, 1.0),
    "idle": (0.45, 0.55, 0.75, 1.0),
    "stopped": (0.25, 0.45, 0.95, 1.0),
    "estop": (0.90, 0.12, 0.12, 1.0),
    "fault": (0.80, 0.10, 0.80, 1.0),
    "out": (0.55, 0.55, 0.55, 0.5),
}
_LEVELS = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}

# The Plot panel's rows, one channel per robot (`/fleet/robot/<id>/errors`).
_NUMBER_OR_NULL = {"type": ["number", "null"]}
ERRORS_SCHEMA: dict[str, Any] = {
    "title": "RobotErrors",
    "type": "object",
    "properties": {
        "robot_id": {"type": "string"},
        "mode": {"type": "string"},
        "radius_err_m": _NUMBER_OR_NULL,
        "spacing_err_rad": _NUMBER_OR_NULL,
        "phase_err_rad": _NUMBER_OR_NULL,
        "v_m_s": _NUMBER_OR_NULL,
        "w_rad_s": _NUMBER_OR_NULL,
        "state_age_s": {"type": "number"},
        "target_age_s": _NUMBER_OR_NULL,
        "rejected": {"type": "integer"},
    },
    "required": ["robot_id", "mode", "state_age_s", "rejected"],
    "additionalProperties": False,
}


def stamp(t_s: float) -> Timestamp:
    sec = math.floor(t_s)
    return Timestamp(sec=max(sec, 0), nsec=min(int((t_s - sec) * 1e9), 999_999_999))


@functools.lru_cache(maxsize=256)
def _color(mode: str) -> Color:
    """A mode's colour, built once."""
    r, g, b, a = _rgba(mode)
    return Color(r=r, g=g, b=b, a=a)


def _yaw(yaw_rad: float) -> Quaternion:
    """A turn about z (up) by yaw_rad."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw_rad), w=math.cos(0.5 * yaw_rad))


def _pose(x_m: float, y_m: float, z_m: float = 0.0, yaw_rad: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x_m, y=y_m, z=z_m), orientation=_yaw(yaw_rad))


@functools.lru_cache(maxsize=1 << 17)  # every trail point of a thousand robots
def _point(x_m: float, y_m: float) -> Point3:
    return Point3(x=x_m, y=y_m, z=0.0)


# Lines are the bulk of a frame's points. The trails, the ring and the target's path change
# whenever they are drawn, so they are built each time; circles do not (`_circle`).
def _line(
    points: tuple[tuple[float, float], ...], rgba: tuple[float, float, float, float],
    thickness_m: float, loop: bool = False,
) -> LinePrimitive:  # fmt: skip
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop if loop else LinePrimitiveLineType.LineStrip,
        pose=_pose(0.0, 0.0),
        thickness=thickness_m,
        points=[_point(x, y) for x, y in points],
        color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
    )


def _rgba(mode: str, alpha: float | None = None) -> tuple[float, float, float, float]:
    """A mode's colour (an unknown mode: the fault colour), with `alpha` if given."""
    r, g, b, a = _RGBA.get(mode, _RGBA["fault"])
    return (r, g, b, a if alpha is None else alpha)


def _entity(
    entity_id: str, t_s: float, lifetime_s: float | None, frame_id: str = FRAME,
    **primitives: Any,
) -> SceneEntity:  # fmt: skip
    """An entity in `frame_id`; one in a moving frame (a robot's, the target's) moves with
    it (`frame_locked`)."""
    lifetime = None
    if lifetime_s is not None:
        lifetime = Duration(sec=int(lifetime_s), nsec=int((lifetime_s % 1.0) * 1e9))
    return SceneEntity(
        timestamp=stamp(t_s), frame_id=frame_id, id=entity_id, lifetime=lifetime,
        frame_locked=frame_id != FRAME, **primitives,
    )  # fmt: skip


@functools.lru_cache(maxsize=4096)
def _robot_body(mode: str, label: str) -> tuple[CubePrimitive, ArrowPrimitive, TextPrimitive]:
    """A robot's body, heading and label in its own frame: built once per mode and label,
    moved by the robot's frame transform (`/tf`), not rebuilt every frame."""
    body = CubePrimitive(
        pose=_pose(0.0, 0.0, BODY_M[2] / 2), size=Vector3(x=BODY_M[0], y=BODY_M[1], z=BODY_M[2]),
        color=_color(mode),
    )  # fmt: skip
    heading = ArrowPrimitive(
        pose=_pose(0.0, 0.0, BODY_M[2]), shaft_length=0.12, shaft_diameter=0.015,
        head_length=0.05, head_diameter=0.04, color=_color(mode),
    )  # fmt: skip
    text = TextPrimitive(
        pose=_pose(0.0, 0.0, BODY_M[2] + 0.12), billboard=True, font_size=14.0,
        scale_invariant=True, color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=label,
    )  # fmt: skip
    return body, heading, text


def has_frame(robot: RobotPicture) -> bool:
    """Its pose is known, so it has a frame of its own to be drawn in (`/tf`)."""
    state = robot.state
    return finite(state.x_m, state.y_m, state.theta_rad)


def _robot_entities(
    robot: RobotPicture, t_s: float, lines: bool, bodies: bool
) -> list[SceneEntity]:
    state, mode = robot.state, robot.row.mode
    out: list[SceneEntity] = []
    if bodies and has_frame(robot):
        body, heading, text = _robot_body(mode, f"{state.robot_id} {mode}")
        entity = _entity(
            f"robot/{state.robot_id}", t_s, ENTITY_LIFETIME_S, frame_id=state.robot_id,
            cubes=[body], arrows=[heading], texts=[text],
        )  # fmt: skip
        out.append(entity)
    if finite(state.bias_x_m, state.bias_y_m):
        bx, by = float(state.bias_x_m), float(state.bias_y_m)  # type: ignore[arg-type]
        point = SpherePrimitive(pose=_pose(bx, by, 0.02), size=_BIAS_SIZE, color=_color(mode))
        out.append(_entity(f"bias/{state.robot_id}", t_s, ENTITY_LIFETIME_S, spheres=[point]))
    if lines and len(robot.trail_xy_m) >= 2:
        trail = _line(robot.trail_xy_m, _rgba(mode, 0.5), 0.01)
        out.append(_entity(f"trail/{state.robot_id}", t_s, ENTITY_LIFETIME_S, lines=[trail]))
    return out


@functools.lru_cache(maxsize=4096)
def _circle(radius_m: float, rgba: tuple[float, float, float, float]) -> LinePrimitive:
    """A circle about the origin of the target's frame: built once per radius and colour."""
    points = tuple(
        (radius_m * math.cos(math.tau * k / CIRCLE_POINTS),
         radius_m * math.sin(math.tau * k / CIRCLE_POINTS))
        for k in range(CIRCLE_POINTS)
    )  # fmt: skip
    return _line(points, rgba, 0.008, loop=True)


_TARGET = SpherePrimitive(
    pose=_pose(0.0, 0.0, TARGET_DIAMETER_M / 2),
    size=Vector3(x=TARGET_DIAMETER_M, y=TARGET_DIAMETER_M, z=TARGET_DIAMETER_M),
    color=Color(r=1.0, g=0.35, b=0.0, a=1.0),
)


def scene_update(picture: Picture, lines: bool = True, bodies: bool = True) -> SceneUpdate:
    """What moves in the world's frame: bias points and the ring; with `bodies` what moves
    with a frame of its own (each robot's body, heading and label, the target); with
    `lines` the trails, desired circles and the target's path.

    Bodies are moved by `/tf` (every frame) and change only with a robot's mode; lines are
    most of a frame's points (a hundred per trail, 48 per circle) and change slowly (a
    trail gains a point every 5 cm; a circle moves with the target's frame). So the view
    sends both a few times a second rather than every frame (their lifetime outlasts the
    gap), and bodies at once when one would look different."""
    t_s = picture.now_s
    entities: list[SceneEntity] = []
    for robot in picture.robots:
        entities.extend(_robot_entities(robot, t_s, lines, bodies))
        if lines and picture.target_xy_m is not None and robot.desired_radius_m is not None:
            circle = _circle(robot.desired_radius_m, _rgba(robot.row.mode, 0.35))
            entity = _entity(
                f"circle/{robot.state.robot_id}", t_s, ENTITY_LIFETIME_S, frame_id=TARGET_FRAME,
                lines=[circle],
            )  # fmt: skip
            entities.append(entity)
    if picture.target_xy_m is not None and bodies:
        entities.append(
            _entity("target", t_s, ENTITY_LIFETIME_S, frame_id=TARGET_FRAME, spheres=[_TARGET])
        )
    if lines and picture.target_xy_m is not None and len(picture.target_path_xy_m) >= 2:
        path = _line(picture.target_path_xy_m, (1.0, 0.35, 0.0, 0.5), 0.01)
        entities.append(_entity("target_path", t_s, ENTITY_LIFETIME_S, lines=[path]))
    if picture.mission is not None:
        ring_xy = []
        drawn = {robot.state.robot_id: robot for robot in picture.robots}
        for robot_id in picture.mission.ring:
            robot = drawn.get(robot_id)
            if robot is None or robot.row.mode == "out":
                continue
            if finite(robot.state.bias_x_m, robot.state.bias_y_m):
                ring_xy.append((float(robot.state.bias_x_m), float(robot.state.bias_y_m)))  # type: ignore[arg-type]
        if len(ring_xy) >= 2:
            ring = _line(tuple(ring_xy), (0.8, 0.8, 0.8, 0.6), 0.006, loop=len(ring_xy) > 2)
            entities.append(_entity("ring", t_s, ENTITY_LIFETIME_S, lines=[ring]))
    return SceneUpdate(entities=entities)


def static_update(mission: Mission, t_s: float) -> SceneUpdate:
    """What does not move: obstacles and their ρ₀ zones, republished by the view about once
    a second (the protocol has no latching for late viewers), each living three seconds."""
    rho0_m = mission.control.rho0_m
    entities = []
    for k, obstacle in enumerate(mission.obstacles):
        x, y = obstacle.position_m
        r = obstacle.radius_m
        body = CylinderPrimitive(
            pose=_pose(x, y, 0.15), size=Vector3(x=2 * r, y=2 * r, z=0.3),
            bottom_scale=1.0, top_scale=1.0, color=Color(r=0.35, g=0.30, b=0.28, a=1.0),
        )  # fmt: skip
        zone = CylinderPrimitive(
            pose=_pose(x, y, 0.005), size=Vector3(x=2 * (r + rho0_m), y=2 * (r + rho0_m), z=0.01),
            bottom_scale=1.0, top_scale=1.0, color=Color(r=0.9, g=0.3, b=0.2, a=0.15),
        )  # fmt: skip
        entities.append(_entity(f"obstacle/{k}", t_s, STATIC_LIFETIME_S, cylinders=[body, zone]))
    return SceneUpdate(entities=entities)


def frame_transforms(picture: Picture) -> FrameTransforms:
    """`world` → `<id>` (estimated pose), `world` → `<id>/truth` (simulation) and
    `world` → `target`."""
    transforms = []
    when = stamp(picture.now_s)
    if picture.target_xy_m is not None:
        tx, ty = picture.target_xy_m
        transforms.append(
            FrameTransform(
                timestamp=when, parent_frame_id=FRAME, child_frame_id=TARGET_FRAME,
                translation=Vector3(x=tx, y=ty, z=0.0), rotation=_yaw(0.0),
            )
        )  # fmt: skip
    for robot in picture.robots:
        state, truth = robot.state, robot.truth
        poses = []
        if has_frame(robot):
            poses.append((state.robot_id, state.x_m, state.y_m, state.theta_rad))
        if truth is not None:
            poses.append((f"{truth.robot_id}/truth", truth.x_m, truth.y_m, truth.theta_rad))
        for child, x, y, theta in poses:
            transform = FrameTransform(
                timestamp=when, parent_frame_id=FRAME, child_frame_id=child,
                translation=Vector3(x=float(x), y=float(y), z=0.0),  # type: ignore[arg-type]
                rotation=_yaw(float(theta)),  # type: ignore[arg-type]
            )  # fmt: skip
            transforms.append(transform)
    return FrameTransforms(transforms=transforms)


def _number(value: float | None) -> float | None:
    """JSON has no NaN (browsers refuse it): unknown is null."""
    return float(value) if value is not None and math.isfinite(value) else None


def errors_row(robot: RobotPicture) -> dict[str, Any]:
    """One robot's plot row (`ERRORS_SCHEMA`)."""
    row, state = robot.row, robot.state
    return {
        "robot_id": row.robot_id,
        "mode": row.mode,
        "radius_err_m": _number(row.radius_err_m),
        "spacing_err_rad": _number(row.spacing_err_rad),
        "phase_err_rad": _number(row.phase_err_rad),
        "v_m_s": _number(state.v_m_s),
        "w_rad_s": _number(state.w_rad_s),
        "state_age_s": _number(row.age_s) or 0.0,
        "target_age_s": _number(state.target_age_s),
        "rejected": row.rejected,
    }


def log_line(level: Level, text: str, t_s: float) -> Log:
    return Log(timestamp=stamp(t_s), level=_LEVELS[level], message=text, name="fleet")
