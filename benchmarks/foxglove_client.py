"""A headless Foxglove client: the `foxglove.sdk.v1` protocol over `websockets`.

It subscribes to every advertised channel, decodes each message (protobuf from the
advertised FileDescriptorSet, JSON as JSON) and calls services; with `keep=False` it only
counts what it read (the view benchmark's viewer). Runs its own asyncio loop in a thread,
so a test or a benchmark drives it with plain calls. Benchmark and test code only: it
needs `websockets` and `protobuf`, which the dev group has.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SUBPROTOCOL = "foxglove.sdk.v1"
_RESUBSCRIBE_S = 0.05  # after an "Unknown channel ID" status, before subscribing again


@dataclass
class Received:
    topic: str
    log_time_ns: int
    payload: bytes
    decoded: Any
    received_s: float  # monotonic, when the client read it


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: str
    message_class: Any = None


@dataclass
class ViewClient:
    url: str
    ssl: Any = None  # an ssl.SSLContext for wss://
    channels: dict[int, Channel] = field(default_factory=dict)
    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    received: list[Received] = field(default_factory=list)
    server_info: dict[str, Any] | None = None
    paused: threading.Event = field(default_factory=threading.Event)
    keep: bool = True  # False: count messages and bytes, keep and decode nothing
    bytes_read: int = 0  # every frame's length, text and binary
    messages_read: int = 0
    resubscribed: int = 0  # subscriptions the server refused as unknown and got again

    def __post_init__(self) -> None:
        self._lock = threading.Condition()
        self._loop = asyncio.new_event_loop()
        self._replies: dict[int, tuple[str, bytes]] = {}
        self._call_ids = iter(range(1, 1 << 30))
        self._ws: Any = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._connect(), self._loop).result(10)
        self._reader = asyncio.run_coroutine_threadsafe(self._read(), self._loop)

    async def _connect(self) -> None:
        self._ws = await websockets.connect(
            self.url, subprotocols=[SUBPROTOCOL], max_size=None, ssl=self.ssl
        )

    async def _read(self) -> None:
        try:
            async for frame in self._ws:
                while self.paused.is_set():  # a stuck viewer: the server's buffer fills
                    await asyncio.sleep(0.05)
                self.bytes_read += len(frame)
                if isinstance(frame, str):
                    await self._on_text(json.loads(frame))
                else:
                    self._on_binary(frame)
        except websockets.ConnectionClosed:
            pass
        except BaseException as err:
            self._error = err
            raise

    async def _on_text(self, message: dict[str, Any]) -> None:
        op = message["op"]
        if op == "serverInfo":
            with self._lock:
                self.server_info = message
                self._lock.notify_all()
        elif op == "advertise":
            subscriptions = []
            with self._lock:
                for c in message["channels"]:
                    channel = Channel(
                        c["id"], c["topic"], c["encoding"], c.get("schemaName", ""),
                        c.get("schemaEncoding", ""), c.get("schema", ""),
                    )  # fmt: skip
                    if channel.encoding == "protobuf":
                        channel.message_class = _protobuf_class(channel)
                    self.channels[channel.id] = channel
                    subscriptions.append({"id": channel.id, "channelId": channel.id})
                self._lock.notify_all()
            await self._ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        elif op == "advertiseServices":
            with self._lock:
                for service in message["services"]:
                    self.services[service["name"]] = service
                self._lock.notify_all()
        elif op == "status":
            # The SDK's server can advertise a channel made while this client is connected
            # (a robot that joins) and then refuse its subscription as unknown: a race in
            # the server, which says so with a status. Subscribe again once it knows it.
            unknown = re.fullmatch(r"Unknown channel ID: (\d+)", message.get("message", ""))
            if unknown is not None and int(unknown.group(1)) in self.channels:
                self.resubscribed += 1
                await asyncio.sleep(_RESUBSCRIBE_S)
                channel_id = int(unknown.group(1))
                subscription = {"id": channel_id, "channelId": channel_id}
                await self._ws.send(
                    json.dumps({"op": "subscribe", "subscriptions": [subscription]})
                )
        elif op == "serviceCallFailure":
            with self._lock:
                self._replies[message["callId"]] = ("failure", message["message"].encode())
                self._lock.notify_all()

    def _on_binary(self, frame: bytes) -> None:
        op = frame[0]
        if op == 0x01:  # message data: subscription id, log time, payload
            self.messages_read += 1
            if not self.keep:
                return
            subscription, log_time_ns = struct.unpack_from("<IQ", frame, 1)
            payload = bytes(frame[13:])
            with self._lock:
                channel = self.channels[subscription]  # subscription id = channel id
            if channel.message_class is not None:
                decoded: Any = channel.message_class.FromString(payload)
            else:
                decoded = json.loads(payload)
            with self._lock:
                self.received.append(
                    Received(channel.topic, log_time_ns, payload, decoded, time.monotonic())
                )
                self._lock.notify_all()
        elif op == 0x03:  # service call response
            _service, call, length = struct.unpack_from("<III", frame, 1)
            with self._lock:
                self._replies[call] = ("ok", bytes(frame[13 + length :]))
                self._lock.notify_all()

    # --- for tests ---------------------------------------------------------------------------
    def wait_for(self, condition: Any, timeout_s: float = 20.0) -> Any:
        """Wait until `condition(self)` is truthy (checked as data arrives)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                if self._error is not None:
                    raise self._error
                value = condition(self)
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"condition not met within {timeout_s} s")
                self._lock.wait(min(left, 0.2))

    def messages(self, topic: str) -> list[Received]:
        with self._lock:
            return [m for m in self.received if m.topic == topic]

    def topics(self) -> set[str]:
        with self._lock:
            return {c.topic for c in self.channels.values()}

    def call(
        self, service: str, request: dict[str, Any], timeout_s: float = 10.0
    ) -> tuple[str, bytes]:
        """Call a service; ("ok", response bytes) or ("failure", message)."""
        self.wait_for(lambda c: service in c.services, timeout_s)
        service_id = self.services[service]["id"]
        call_id = next(self._call_ids)
        encoding = b"json"
        frame = struct.pack("<BIII", 0x02, service_id, call_id, len(encoding)) + encoding
        frame += json.dumps(request).encode()
        asyncio.run_coroutine_threadsafe(self._ws.send(frame), self._loop).result(timeout_s)
        return self.wait_for(lambda c: c._replies.get(call_id), timeout_s)

    def close(self) -> None:
        """Close the connection (a stuck viewer reads again first, to take the server's
        close frame; a server already gone leaves nothing to wait for)."""
        self.paused.clear()
        if not self._thread.is_alive():
            return  # closed already

        async def shut() -> None:
            try:
                await asyncio.wait_for(self._ws.close(), 5)
            except TimeoutError:
                self._ws.transport.abort()

        try:
            asyncio.run_coroutine_threadsafe(shut(), self._loop).result(10)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5)

    def __enter__(self) -> ViewClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _protobuf_class(channel: Channel) -> Any:
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel.schema))
    pool = descriptor_pool.DescriptorPool()
    for proto in files.file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel.schema_name))
