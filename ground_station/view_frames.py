"""The view's channels and frames: a `Picture` logged on every topic, the same bytes to
every sink.

`ViewFrames.log(picture)` writes one frame: `/fleet/scene` and `/tf` (the SDK's typed
protobuf schemas), one `/fleet/robot/<id>/errors` row per robot (JSON, for the Plot panel)
and the events since the last frame on `/fleet/log`, all at one log time (the fleet's
time, increasing from frame to frame). Each message is encoded once; the bytes go to the
SDK `Context` (a live server's sink) and to an MCAP recorder when there is one. The live
view (`view`) and the in-process simulator's recording (`sim_recording`) write with it,
so both open alike.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove import Context, Schema
from foxglove.messages import FrameTransforms, Log, SceneUpdate

from fleet.recording import EncodedSchema, McapRecorder
from ground_station import view_scene
from ground_station.view_model import Picture, events

SCENE_TOPIC = "/fleet/scene"
TF_TOPIC = "/tf"
LOG_TOPIC = "/fleet/log"
ERRORS_TOPIC = "/fleet/robot/{robot_id}/errors"
# Obstacles again after this much wall time or log time, whichever comes first: a late
# live viewer, or a recording played from its middle, has them within a second.
STATIC_PERIOD_S = 1.0
# trails, desired circles, the target's path, and what /tf moves (bodies, the target):
# sent this often (their lifetime is 1 s), bodies also at once when one would look different
LINES_PERIOD_S = 0.25
_ERROR_CHANNELS_MAX = 1000
# one encoder for every JSON row (json.dumps with options builds one per call); NaN refused
_JSON = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def _typed(message_type: Any) -> EncodedSchema:
    schema = message_type.get_schema()
    return EncodedSchema(schema.name, schema.encoding, schema.data)


ERRORS_ENCODED = EncodedSchema(
    "RobotErrors", "jsonschema", json.dumps(view_scene.ERRORS_SCHEMA).encode()
)


class ViewChannel:
    """One of the view's topics: a message encoded once goes to every sink of the view's
    context (the live server) and to the recorder, the same bytes at the same log time."""

    def __init__(
        self, topic: str, schema: EncodedSchema, context: Context, recorder: McapRecorder | None
    ) -> None:
        self.topic = topic
        self.schema = schema
        self.message_encoding = "json" if schema.encoding == "jsonschema" else schema.encoding
        self.recorder = recorder
        self.channel = foxglove.Channel(
            topic, schema=Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
            message_encoding=self.message_encoding, context=context,
        )  # fmt: skip

    def log(self, message: Any, log_ns: int) -> None:
        payload = _JSON.encode(message).encode() if isinstance(message, dict) else message.encode()
        self.channel.log(payload, log_time=log_ns)
        if self.recorder is not None:
            self.recorder.record_encoded(
                self.topic, self.schema, self.message_encoding, payload, log_ns
            )


class ViewFrames:
    """Logs pictures as frames on the view's channels."""

    def __init__(
        self, context: Context, recorder: McapRecorder | None = None,
        wall_clock: Callable[[], float] | None = time.monotonic,
    ) -> None:  # fmt: skip
        """`wall_clock` None: obstacles by log time alone (frames drawn from a file: the
        same file gives the same frames)."""
        self.wall_clock = wall_clock
        self.context = context
        self.recorder = recorder
        self.scene = ViewChannel(SCENE_TOPIC, _typed(SceneUpdate), context, recorder)
        self.tf = ViewChannel(TF_TOPIC, _typed(FrameTransforms), context, recorder)
        self.log_channel = ViewChannel(LOG_TOPIC, _typed(Log), context, recorder)
        self.errors: dict[str, ViewChannel] = {}
        self.count = 0
        self.last_log_ns = -1
        self._static_wall_s = -float("inf")
        self._static_log_ns = -1
        self._lines_log_ns = -1
        self._lines_robots: frozenset[str] = frozenset()
        self._bodies_shown: object = None
        self._static_mission: object = None
        self._last_picture: Picture | None = None

    def _errors_channel(self, robot_id: str) -> ViewChannel | None:
        channel = self.errors.get(robot_id)
        if channel is None and len(self.errors) < _ERROR_CHANNELS_MAX:
            topic = ERRORS_TOPIC.format(robot_id=robot_id)
            channel = ViewChannel(topic, ERRORS_ENCODED, self.context, self.recorder)
            self.errors[robot_id] = channel
        return channel

    def log(self, picture: Picture) -> None:
        """One frame: every channel, at one log time."""
        log_ns = max(int(picture.now_s * 1e9), self.last_log_ns + 1)
        self.last_log_ns = log_ns
        t_s = log_ns / 1e9
        wall_s = self.wall_clock() if self.wall_clock is not None else -float("inf")
        due = (
            (self.wall_clock is not None and wall_s - self._static_wall_s >= STATIC_PERIOD_S)
            or log_ns - self._static_log_ns >= STATIC_PERIOD_S * 1e9
            or picture.mission is not self._static_mission  # a new mission: at once
        )
        if picture.mission is not None and picture.mission is not self._static_mission:
            # every ring robot's plot channel now, before its first row: the SDK's server
            # (0.30.3) can refuse a viewer's subscription to a channel made while that
            # viewer is connected, and a mission usually comes before any viewer does
            for robot_id in picture.mission.ring:
                self._errors_channel(robot_id)
        if picture.mission is not None and due:
            self._static_wall_s, self._static_log_ns = wall_s, log_ns
            self._static_mission = picture.mission
            self.scene.log(view_scene.static_update(picture.mission, t_s), log_ns)
        robots = frozenset(robot.row.robot_id for robot in picture.robots)
        lines = (
            log_ns - self._lines_log_ns >= LINES_PERIOD_S * 1e9
            or not robots <= self._lines_robots  # a robot new in the picture: at once
        )
        if lines:
            self._lines_log_ns, self._lines_robots = log_ns, robots
        # what the bodies show: each robot's mode (colour, label) and whether it has a frame
        shown = (
            picture.target_xy_m is not None,
            tuple((r.row.robot_id, r.row.mode, view_scene.has_frame(r)) for r in picture.robots),
        )
        bodies = lines or shown != self._bodies_shown
        if bodies:
            self._bodies_shown = shown
        self.scene.log(view_scene.scene_update(picture, lines, bodies), log_ns)
        self.tf.log(view_scene.frame_transforms(picture), log_ns)
        for robot in picture.robots:
            channel = self._errors_channel(robot.row.robot_id)
            if channel is not None:
                channel.log(view_scene.errors_row(robot), log_ns)
        for level, text in events(self._last_picture, picture):
            self.log_channel.log(view_scene.log_line(level, text, t_s), log_ns)
        self._last_picture = picture
        self.count += 1
