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

import contextlib
import os
from pathlib import Path

from foxglove import Context
from mcap.reader import make_reader

from fleet import defaults
from fleet.errors import FleetError
from fleet.messages import (
    ENCODING_PREFIX,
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
    frames = ViewFrames(Context(), recorder, wall_clock=None)
    picture = FleetPicture()
    period_ns = round(1e9 / view_hz)
    next_ns: int | None = None
    last_ns = 0
    try:
        with path.open("rb") as stream:
            for schema, channel, message in make_reader(stream).iter_messages(log_time_order=True):
                if schema is None:
                    continue
                encoding = f"{ENCODING_PREFIX};{schema.name}"
                model = model_for_encoding(encoding)
                if model is None:
                    continue  # not a fleet message: not ours to copy
                if next_ns is None:
                    next_ns = message.log_time
                while message.log_time >= next_ns:  # the frames due before this message
                    frame = picture.picture(next_ns / 1e9)
                    if frame is not None:
                        frames.log(frame)
                    next_ns += period_ns
                recorder.record(channel.topic, message.data, encoding, message.log_time)
                _feed(picture, channel.topic, model, message.data)
                last_ns = message.log_time
        last = picture.picture(last_ns / 1e9)  # the end as it was: after every message
        if last is not None:
            frames.log(last)
    except BaseException:
        recorder.close()
        partial.unlink(missing_ok=True)
        raise
    recorder.close()
    os.replace(partial, path)
    return frames.count


def _feed(picture: FleetPicture, key: str, model: type, data: bytes) -> None:
    handlers = {
        RobotState: picture.on_state,
        SimTruth: picture.on_truth,
        TargetState: picture.on_target,
        Mission: picture.on_mission,
        FleetStatus: picture.on_status,
    }
    handler = handlers.get(model)
    if handler is None:
        return
    # the recorder wrote only valid messages; a foreign one is simply not drawn
    with contextlib.suppress(ValueError, MessageRejectedError):
        handler(key, model.model_validate_json(data))  # type: ignore[attr-defined]
