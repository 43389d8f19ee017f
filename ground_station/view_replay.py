"""`ground-station view RUN.mcap`: a recording's view channels played into a live view.

The frames the view recorded (`/fleet/scene`, `/tf`, `/fleet/log`, the errors rows) are
logged again on a live server with their recorded schemas, log times and bytes, paced by
their log times (`speed` × real time), so a recording can be shown without the app's file
loader. Playback starts when a viewer has subscribed (the protocol has no history: what
is logged before would be lost), and runs once.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import foxglove
from foxglove import Context, Schema
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC

from fleet import defaults
from fleet.errors import FleetError
from ground_station.view import ViewTls, start_server, stop_server, ws_url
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


def _open(path: Path) -> BinaryIO:
    try:
        return path.open("rb")
    except OSError as err:
        raise FleetError(f"cannot read recording {path}: {err.strerror or err}") from None


# what reading a file's summary raises when the file has none to find (its end is missing)
_NO_SUMMARY = (McapError, struct.error, ValueError, OSError)  # OSError: shorter than an end


def _summary_reader(stream: BinaryIO) -> tuple[McapReader, Summary] | None:
    """A reader of the file with its MCAP summary (read once: the reader keeps it), found
    through the footer; None for a file cut short (a recorder killed mid-run never wrote
    its end), the stream back at its start."""
    try:
        reader = make_reader(stream)
        summary = reader.get_summary()
    except _NO_SUMMARY:
        summary = None
    if summary is None:
        stream.seek(0)
        return None
    return reader, summary


def _records(stream: BinaryIO) -> Iterator[tuple[Any, Any, Any]]:
    """A recording's messages in log-time order; one without its summary in file order,
    up to its last whole record."""
    found = _summary_reader(stream)
    if found is not None:
        return found[0].iter_messages(log_time_order=True)
    return NonSeekingReader(stream).iter_messages(log_time_order=False)  # never all in memory


def view_messages(path: Path) -> Iterator[_Frame]:
    """The view channels' messages of a recording, in log-time order (file order for a
    recording cut short)."""
    with _open(path) as stream:
        try:
            for schema, channel, message in _records(stream):
                if schema is None or not is_view_topic(channel.topic):
                    continue
                yield _Frame(
                    channel.topic,
                    Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                    channel.message_encoding, message.log_time, message.data,
                )  # fmt: skip
        except (EndOfFile, struct.error):
            return  # cut short inside its last record: everything before it was played
        except FleetError:
            raise
        except Exception as err:
            raise FleetError(f"{path}: not a readable recording: {err}") from None


@dataclass(frozen=True, slots=True)
class ViewChannels:
    """A recording's view channels (topic → schema, message encoding) and their messages."""

    channels: dict[str, tuple[Schema, str]]
    messages: int
    from_summary: bool  # False: the file had no summary and was read through


def view_channels(path: Path) -> ViewChannels:
    """The view channels of a recording: from its MCAP summary (a recording closed
    cleanly has one, so nothing else is read), else by reading it through (a recorder
    killed mid-run leaves chunks but no summary)."""
    if path.is_file():
        with path.open("rb") as stream:
            head = stream.read(len(MCAP0_MAGIC))
        if not head:
            raise FleetError(f"{path} is empty: not a recording")
        if head != MCAP0_MAGIC:
            raise FleetError(f"{path} is not an MCAP file: not a recording")
    with _open(path) as stream:
        found = _summary_reader(stream)
    summary = found[1] if found is not None else None
    if summary is not None and summary.statistics is not None:
        counts = summary.statistics.channel_message_counts
        channels: dict[str, tuple[Schema, str]] = {}
        messages = 0
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None or not is_view_topic(channel.topic):
                continue
            messages += counts.get(channel_id, 0)
            if channel.topic not in channels:
                channels[channel.topic] = (
                    Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                    channel.message_encoding,
                )
        return ViewChannels(channels, messages, from_summary=True)
    channels, messages = {}, 0
    for frame in view_messages(path):
        messages += 1
        channels.setdefault(frame.topic, (frame.schema, frame.message_encoding))
    return ViewChannels(channels, messages, from_summary=False)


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
        tls: ViewTls | None = None,
    ) -> None:  # fmt: skip
        if not speed > 0:
            raise FleetError(f"replay speed must be positive, got {speed}")
        self.path = path
        self.speed = speed
        self.context = Context()
        # every channel advertised before a viewer comes (from the file's summary); playing
        # streams the file, so a long recording is never held in memory
        found = view_channels(path)
        self.messages = found.messages
        self.channels: dict[str, foxglove.Channel] = {
            topic: foxglove.Channel(
                topic, schema=schema, message_encoding=encoding, context=self.context
            )
            for topic, (schema, encoding) in found.channels.items()
        }
        self.from_summary = found.from_summary
        if not self.messages and not found.from_summary:
            raise FleetError(
                f"{path} has no summary and no view frames before it ends: its recorder "
                "was stopped before it wrote any (killed?)"
            )
        if not self.messages:
            raise FleetError(
                f"{path} holds no view channels (recorded where the view extra was not "
                "installed?): open it in Foxglove's file loader instead"
            )
        self.listener = _Subscriptions()
        self.server = start_server(
            host, port, name=f"zenoh-fleet replay {path.name}", context=self.context,
            server_listener=self.listener, message_backlog_size=backlog_messages,
            tls_cert=tls.cert_pem if tls else None, tls_key=tls.key_pem if tls else None,
        )  # fmt: skip
        self.url = ws_url(host, self.server.port, tls is not None)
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
