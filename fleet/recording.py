"""Fleet recordings in MCAP: one channel per fleet key, JSON messages with their JSON Schema.

`McapRecorder` is what `ground-station record` writes with: every valid message on the
fleet's keys, `json` message encoding, the `jsonschema` schema generated from the
message's pydantic model, zstd chunks flushed about once a second (a recorder that is
killed loses at most about a second). Next to them, `record_encoded` writes messages
already encoded elsewhere, with their own schema: the live view's channels (the scene,
the plot rows), byte for byte as the view served them. `read_recording` gives the fleet
messages back, typed, for summaries and plots; a file opens in Foxglove as it is.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from fleet.extras import require

try:
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader, make_reader
    from mcap.records import Channel, Message, Schema
    from mcap.writer import CompressionType, Writer
except ImportError:  # an extra: a robot does not record
    require("mcap", "recording")
    raise

from pydantic import ValidationError

from fleet.errors import FleetError
from fleet.keys import FleetKeys
from fleet.messages import (
    ENCODING_PREFIX,
    MESSAGE_TYPES,
    FleetMessage,
    MessageRejectedError,
    check_robot_key,
    decode,
)
from fleet.validation_words import describe_validation_error

_MODELS: dict[str, type[FleetMessage]] = {model.__name__: model for model in MESSAGE_TYPES}
FLUSH_PERIOD_S = 1.0


def model_for_encoding(encoding: str) -> type[FleetMessage] | None:
    """The message model an `application/json;<Name>` encoding names, or None."""
    prefix, _, name = encoding.partition(";")
    if prefix != ENCODING_PREFIX:
        return None
    return _MODELS.get(name)


@dataclass(frozen=True, slots=True)
class EncodedSchema:
    """A schema as MCAP stores it: `protobuf` (a FileDescriptorSet), `jsonschema`, …"""

    name: str
    encoding: str
    data: bytes


class McapRecorder:
    """Writes fleet messages to an MCAP file; thread-safe `record`, `close` to finish."""

    def __init__(
        self, path: Path, keys: FleetKeys | None = None, flush_period_s: float = FLUSH_PERIOD_S
    ) -> None:
        try:
            self._stream: IO[bytes] = path.open("wb")
        except OSError as err:
            raise FleetError(f"cannot write recording {path}: {err.strerror or err}") from None
        self.path = path
        self._keys = keys
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="zenoh-fleet")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = defaultdict(int)
        self._lock = threading.Lock()
        self._flush_period_s = flush_period_s
        self._last_flush_s = time.monotonic()
        self.recorded = 0
        self.rejected = 0
        self._last_log_ns = 0
        self._closed = False

    def _channel(self, key: str, model: type[FleetMessage]) -> int:
        channel = self._channels.get(key)
        if channel is None:
            schema = self._schemas.get(model.__name__)
            if schema is None:
                schema = self._schemas[model.__name__] = self._writer.register_schema(
                    name=model.__name__, encoding="jsonschema",
                    data=json.dumps(model.model_json_schema()).encode(),
                )  # fmt: skip
            channel = self._channels[key] = self._writer.register_channel(
                topic=key, message_encoding="json", schema_id=schema
            )
        return channel

    def record_encoded(
        self, topic: str, schema: EncodedSchema, message_encoding: str, payload: bytes,
        log_time_ns: int,
    ) -> None:  # fmt: skip
        """Record a message encoded elsewhere (a view channel), as it is."""
        with self._lock:
            if self._closed:
                return
            channel = self._channels.get(topic)
            if channel is None:
                schema_id = self._schemas.get(schema.name)
                if schema_id is None:
                    schema_id = self._schemas[schema.name] = self._writer.register_schema(
                        name=schema.name, encoding=schema.encoding, data=schema.data
                    )
                channel = self._channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding=message_encoding, schema_id=schema_id
                )
            self._sequence[topic] += 1
            self._writer.add_message(
                channel_id=channel, log_time=log_time_ns, data=payload, publish_time=log_time_ns,
                sequence=self._sequence[topic],
            )  # fmt: skip
            self.recorded += 1
            self._flush_if_due()

    def check(self, key: str, payload: bytes, encoding: str) -> FleetMessage:
        """The sample decoded, if it is a valid fleet message on its key; raises
        `MessageRejectedError` (not counted: `record` counts) if not."""
        model = model_for_encoding(encoding)
        if model is None:
            raise MessageRejectedError("schema", f"unknown encoding {encoding!r}")
        message = decode(model, payload, encoding)
        if self._keys is not None:
            check_robot_key(message, key, self._keys)
        return message

    def record(
        self, key: str, payload: bytes, encoding: str, log_time_ns: int | None = None,
        at_stamp: bool = False, checked: FleetMessage | None = None,
    ) -> bool:  # fmt: skip
        """Record one sample if it is a valid fleet message; False (counted) if not. It is
        logged at `log_time_ns`, or with `at_stamp` at its own `stamp_s` (one without a
        stamp: at the last log time), or else now (UNIX time). `checked`: the sample as
        `check` decoded it already (it is not decoded again)."""
        message = checked
        if message is None:
            try:
                message = self.check(key, payload, encoding)
            except MessageRejectedError:
                with self._lock:
                    self.rejected += 1
                return False
        model = type(message)
        stamp = getattr(message, "stamp_s", None)
        if log_time_ns is not None:
            now_ns = log_time_ns
        elif at_stamp:
            now_ns = round(stamp * 1e9) if stamp is not None else self._last_log_ns
        else:
            now_ns = time.time_ns()
        with self._lock:
            self._last_log_ns = now_ns
            if self._closed:
                return False
            channel = self._channel(key, model)
            self._sequence[key] += 1
            self._writer.add_message(
                channel_id=channel, log_time=now_ns, data=payload,
                publish_time=round(stamp * 1e9) if stamp is not None else now_ns,
                sequence=self._sequence[key],
            )  # fmt: skip
            self.recorded += 1
            self._flush_if_due()
        return True

    def _flush_if_due(self) -> None:
        if time.monotonic() - self._last_flush_s >= self._flush_period_s:
            self._writer.flush()
            self._last_flush_s = time.monotonic()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._stream.close()


@dataclass(frozen=True, slots=True)
class Recorded:
    topic: str
    log_time_ns: int
    message: FleetMessage


def read_recording(path: Path) -> dict[str, list[Recorded]]:
    """Every message of a recording, typed, grouped by schema name (in file order).

    A recording whose recorder was killed, or that was cut short or damaged, is read from
    the start up to where its bytes run out or stop making sense: a chunk whose CRC or
    compression is wrong ends the reading there (a killed recorder's file keeps what was
    flushed, at most FLUSH_PERIOD_S before its end). A message that is not a valid
    instance of its schema is skipped. Either is said on stderr, once per file; the rest
    is kept.
    """
    skipped: list[str] = []
    try:
        with path.open("rb") as stream:
            try:
                reader = make_reader(stream, validate_crcs=True)
                out, stopped = _messages(reader.iter_messages(log_time_order=False), skipped)
            except Exception:  # no footer (never finished, cut short) or damaged: from the start
                stream.seek(0)
                skipped.clear()
                reader = NonSeekingReader(stream, validate_crcs=True)
                out, stopped = _messages(
                    reader.iter_messages(log_time_order=False), skipped, tolerate_end=True
                )
    except OSError as err:
        raise FleetError(f"cannot read recording {path}: {err.strerror or err}") from None
    except Exception as err:  # a foreign file
        if isinstance(err, FleetError):
            raise
        raise FleetError(f"{path}: not a readable fleet recording: {_reason(err)}") from None
    if stopped is not None:
        read, why = stopped
        print(f"{path}: damaged or cut short after its first {read} messages ({why}): "
              "read those", file=sys.stderr)  # fmt: skip
    if skipped:
        print(f"{path}: {len(skipped)} damaged message(s) skipped, the first {skipped[0]}",
              file=sys.stderr)  # fmt: skip
    return out


def _reason(err: BaseException) -> str:
    return str(err) or type(err).__name__


def _messages(
    records: Iterator[tuple[Schema | None, Channel, Message]], skipped: list[str],
    tolerate_end: bool = False,
) -> tuple[dict[str, list[Recorded]], tuple[int, str] | None]:  # fmt: skip
    """The typed messages, and where and why the records stopped before the file's end
    (None: they did not): the messages read before (of every channel), the reader's error.
    `tolerate_end`: an error of the reader's (bytes that run out, a chunk that does not
    decompress or fails its CRC) ends the reading (a reader from the start), unless it came
    before any message; else it is raised, for the caller to read again from the start."""
    out: dict[str, list[Recorded]] = defaultdict(list)
    read = 0
    while True:
        try:
            schema, channel, message = next(records)
        except StopIteration:
            return dict(out), None
        except Exception as err:  # the reader's (mcap, zstd, struct, …), not this loop's
            if not tolerate_end or (read == 0 and not isinstance(err, EndOfFile)):
                raise  # with nothing read: a foreign or wholly damaged file
            return dict(out), (read, _reason(err))
        read += 1
        if schema is None or schema.name not in _MODELS:
            continue
        model = _MODELS[schema.name]
        try:
            decoded = model.model_validate_json(message.data)
        except ValidationError as err:
            why = describe_validation_error(err).strip().splitlines()[0].strip()
            skipped.append(f"{schema.name} on {channel.topic}: {why}")
            continue
        out[schema.name].append(Recorded(channel.topic, message.log_time, decoded))


def schemas_of(path: Path) -> dict[str, tuple[str, Any]]:
    """topic → (schema encoding, schema) of every channel in a recording: a JSON Schema
    parsed, any other (a protobuf FileDescriptorSet) as its bytes."""
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None:
        raise FleetError(f"{path}: no summary section (was the recording finished?)")
    out: dict[str, tuple[str, Any]] = {}
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        data = json.loads(schema.data) if schema.encoding == "jsonschema" else schema.data
        out[channel.topic] = (schema.encoding, data)
    return out
