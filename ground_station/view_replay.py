"""`ground-station view RUN.mcap`: a recording's view channels played into a live view.

The frames the view recorded (`/fleet/scene`, `/tf`, `/fleet/log`, the errors rows) are
logged again on a live server with their recorded schemas, log times and bytes, paced by
their log times (`speed` × real time), so a recording can be shown without the app's file
loader. Playback starts when a viewer has subscribed (the protocol has no history: what
is logged before would be lost), and runs once.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Context, Schema
from mcap.reader import make_reader

from fleet import defaults
from fleet.errors import FleetError
from ground_station.view import stop_server
from ground_station.view_frames import ERRORS_TOPIC, LOG_TOPIC, SCENE_TOPIC, TF_TOPIC

_ERRORS_PREFIX, _, _ERRORS_SUFFIX = ERRORS_TOPIC.partition("{robot_id}")


def is_view_topic(topic: str) -> bool:
    return topic in (SCENE_TOPIC, TF_TOPIC, LOG_TOPIC) or (
        topic.startswith(_ERRORS_PREFIX) and topic.endswith(_ERRORS_SUFFIX)
    )


@dataclass(frozen=True, slots=True)
class _Frame:
    topic: str
    schema: Schema
    message_encoding: str
    log_time_ns: int
    data: bytes


def view_messages(path: Path) -> Iterator[_Frame]:
    """The view channels' messages of a recording, in log-time order."""
    try:
        stream = path.open("rb")
    except OSError as err:
        raise FleetError(f"cannot read recording {path}: {err.strerror or err}") from None
    with stream:
        try:
            reader = make_reader(stream)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if schema is None or not is_view_topic(channel.topic):
                    continue
                yield _Frame(
                    channel.topic,
                    Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                    channel.message_encoding, message.log_time, message.data,
                )  # fmt: skip
        except FleetError:
            raise
        except Exception as err:
            raise FleetError(f"{path}: not a readable recording: {err}") from None


# Playback starts once a viewer's subscriptions have come in: the first, and no other for
# this long (a viewer subscribes to its panels' topics one message after another).
SUBSCRIPTIONS_SETTLE_S = 0.5


class _Subscriptions(foxglove.ServerListener):
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.count = 0
        self.last_s = math.inf

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.count += 1
            self.last_s = time.monotonic()

    def settled(self) -> bool:
        with self.lock:
            return self.count > 0 and time.monotonic() - self.last_s >= SUBSCRIPTIONS_SETTLE_S


class Replay:
    """A recording's view served live; `play(stop)` once a viewer is there, `close()`."""

    def __init__(
        self, path: Path, host: str = defaults.VIEW_HOST, port: int = defaults.VIEW_PORT,
        speed: float = 1.0, backlog_messages: int = defaults.VIEW_BACKLOG_MESSAGES,
    ) -> None:  # fmt: skip
        if not speed > 0:
            raise FleetError(f"replay speed must be positive, got {speed}")
        self.path = path
        self.speed = speed
        self.context = Context()
        self.channels: dict[str, foxglove.Channel] = {}
        # a first pass advertises every channel before a viewer comes; playing streams the
        # file again, so a long recording is never held in memory
        self.messages = 0
        for frame in view_messages(path):
            self.messages += 1
            if frame.topic not in self.channels:
                self.channels[frame.topic] = foxglove.Channel(
                    frame.topic, schema=frame.schema, message_encoding=frame.message_encoding,
                    context=self.context,
                )  # fmt: skip
        if not self.messages:
            raise FleetError(
                f"{path} holds no view channels (recorded where the view extra was not "
                "installed?): open it in Foxglove's file loader instead"
            )
        self.listener = _Subscriptions()
        self.server = foxglove.start_server(
            name=f"zenoh-fleet replay {path.name}", host=host, port=port, context=self.context,
            server_listener=self.listener, message_backlog_size=backlog_messages,
        )  # fmt: skip
        self.played = 0

    def play(self, stop: threading.Event, first_viewer_timeout_s: float | None = None) -> bool:
        """Wait for a viewer, then log every frame at its pace; False if stopped first (or
        no viewer came within `first_viewer_timeout_s`)."""
        deadline_s = math.inf
        if first_viewer_timeout_s is not None:
            deadline_s = time.monotonic() + first_viewer_timeout_s
        while not (stop.wait(0.05) or self.listener.settled()):
            if time.monotonic() > deadline_s:
                return False
        if stop.is_set():
            return False
        start_wall_s = time.monotonic()
        start_log_ns = None
        for frame in view_messages(self.path):
            if start_log_ns is None:
                start_log_ns = frame.log_time_ns
            due_s = start_wall_s + (frame.log_time_ns - start_log_ns) * 1e-9 / self.speed
            delay_s = due_s - time.monotonic()
            if delay_s > 0 and stop.wait(delay_s):
                return False
            if stop.is_set():
                return False
            self.channels[frame.topic].log(frame.data, log_time=frame.log_time_ns)
            self.played += 1
        return True

    def close(self) -> None:
        stop_server(self.server)
