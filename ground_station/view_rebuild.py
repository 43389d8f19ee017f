"""A recording's view channels built after the fact, from its own fleet keys.

A lockstep simulation's recorder (`ground-station record --sim-time`, without `--view`)
records only the fleet's keys while the fleet runs, so drawing never takes CPU from the
agents in a run as fast as they go; when it closes, `add_view_frames` reads the file back
in log-time order, feeds each state, truth, target, mission and status to a `FleetPicture`
as the live view would have had them, and writes the view's frames (`ViewFrames`) at
`view_hz` of the fleet's time next to the original messages. The same recording gives
the same frames (obstacles are republished by log time alone). The file is written
beside the recording and replaces it only when complete.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from foxglove import Context
from mcap.reader import make_reader

from fleet import defaults
from fleet.errors import FleetError
from fleet.messages import (
    ENCODING_PREFIX,
    FleetMessage,
    FleetStatus,
    MessageRejectedError,
    Mission,
    RobotState,
    SimTruth,
    TargetState,
)
from fleet.recording import McapRecorder, model_for_encoding
from ground_station.view_frames import ViewFrames
from ground_station.view_model import FleetPicture
from ground_station.view_replay import is_view_topic


class FrameDrawer:
    """The view's frames at `view_hz` of the fleet's time, drawn from fleet messages taken
    in log-time order, as the live view would have had them: `before(t)` draws the frames
    due before a message logged at t, `feed` hands it over, `finish()` draws the end."""

    def __init__(self, recorder: McapRecorder, view_hz: float) -> None:
        self.frames = ViewFrames(Context(), recorder, wall_clock=None)
        self.picture = FleetPicture()
        self.period_ns = round(1e9 / view_hz)
        self.next_ns: int | None = None
        self.last_ns = 0
        self._handlers: dict[type, Callable[[str, Any], None]] = {
            RobotState: self.picture.on_state,
            SimTruth: self.picture.on_truth,
            TargetState: self.picture.on_target,
            Mission: self.picture.on_mission,
            FleetStatus: self.picture.on_status,
        }

    def before(self, log_ns: int) -> None:
        if self.next_ns is None:
            self.next_ns = log_ns
        while log_ns >= self.next_ns:
            frame = self.picture.picture(self.next_ns / 1e9)
            if frame is not None:
                self.frames.log(frame)
            self.next_ns += self.period_ns
        self.last_ns = log_ns

    def feed(self, key: str, message: FleetMessage) -> None:
        handler = self._handlers.get(type(message))
        if handler is not None:
            handler(key, message)

    def finish(self) -> int:
        """The end as it was, after every message; the frames drawn."""
        last = self.picture.picture(self.last_ns / 1e9)
        if last is not None:
            self.frames.log(last)
        return self.frames.count


def add_view_frames(path: Path, view_hz: float = defaults.VIEW_HZ) -> int:
    """Rewrite the recording at `path` with the view's frames added; the frames written.
    A recording that has view channels already is left as it is (0)."""
    try:
        with path.open("rb") as stream:
            summary = make_reader(stream).get_summary()
    except Exception as err:  # a foreign or unfinished file
        raise FleetError(f"{path}: not a finished recording: {err}") from None
    if summary is not None and any(is_view_topic(c.topic) for c in summary.channels.values()):
        return 0
    partial = path.with_name(path.name + ".partial")
    partial.unlink(missing_ok=True)  # one a killed rebuild left behind
    recorder = McapRecorder(partial)
    drawer = FrameDrawer(recorder, view_hz)
    try:
        with path.open("rb") as stream:
            for schema, channel, message in make_reader(stream).iter_messages(log_time_order=True):
                if schema is None:
                    continue
                encoding = f"{ENCODING_PREFIX};{schema.name}"
                if model_for_encoding(encoding) is None:
                    continue  # not a fleet message: not ours to copy
                drawer.before(message.log_time)
                try:  # decoded once: for the copy and for the picture
                    checked = recorder.check(channel.topic, message.data, encoding)
                except MessageRejectedError:
                    checked = None  # the copy counts it; a foreign one is simply not drawn
                recorder.record(
                    channel.topic, message.data, encoding, message.log_time, checked=checked
                )
                if checked is not None:
                    drawer.feed(channel.topic, checked)
        count = drawer.finish()
    except BaseException:
        recorder.close()
        partial.unlink(missing_ok=True)
        raise
    recorder.close()
    os.replace(partial, path)
    return count
