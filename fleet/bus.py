"""The fleet's Zenoh edge: one session, typed publish and subscribe, counted rejections.

This is the module that imports zenoh for the agents, the ground station and the
simulation tools; everything else sees plain Python objects. Subscriber callbacks
validate the payload (size cap first, then the model) and hand a valid message to the
caller's callback, which must only store it and return. A malformed payload is dropped
and counted by kind in `rejected`; it never raises into Zenoh or reaches the caller.
"""

from __future__ import annotations

import collections
import contextlib
import json
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, Generic, TypeVar

import zenoh

from fleet import defaults
from fleet.errors import FleetError, StoppedEarly
from fleet.freshness import Freshness
from fleet.keys import FleetKeys
from fleet.messages import (
    Command,
    FleetMessage,
    MessageRejectedError,
    check_robot_key,
    decode,
    encode,
)
from fleet.zenoh_config import certificate_of, router_endpoints, sibling_config, to_zenoh
from fleet.zenoh_errors import connect_error, listen_error

M = TypeVar("M", bound=FleetMessage)
_OPEN_POLL_S = 0.1  # how often a session waiting for its router looks for a stop
_SAY_WAITING_AFTER_S = 1.0


def close_session(session: Any) -> None:
    """Close a Zenoh session; if Zenoh gives up (its close timeout), say so on stderr.

    Zenoh gives up closing a session whose peer is unreachable (a link cut as the process
    ends, a router's client gone silent): what it would have said goodbye to is gone
    already, and a process that did its work must not fail for that."""
    try:
        session.close()
    except zenoh.ZError as err:
        print(f"the Zenoh session did not close cleanly: {err}", file=sys.stderr, flush=True)


class FleetBus:
    """A Zenoh session bound to one fleet. Close it (or use `with`)."""

    def __init__(self, config: dict[str, Any] | str, fleet_id: str) -> None:
        self.keys = FleetKeys(fleet_id)
        self._config = config
        self._zconfig = to_zenoh(config)
        self._session: Any = None
        self._lock = threading.Lock()
        self.rejected: collections.Counter[str] = collections.Counter()
        # every sample that reached validation, and its payload bytes: what the fleet's
        # traffic costs this session (the benchmarks' received messages and bytes)
        self.received = 0
        self.received_bytes = 0
        self._handles: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._freshness: Freshness | None = None

    def guard(self, freshness: Freshness) -> None:
        """From now on, drop (and count) replayed and stale messages on every subscription."""
        self._freshness = freshness

    def open(
        self, stop: threading.Event | None = None, timeout_s: float | None = None,
        who: str | None = None,
    ) -> FleetBus:  # fmt: skip
        """Open the session; with the default profiles this waits for the router: until
        it answers, `stop` is set (StoppedEarly), or `timeout_s` has passed (FleetError).

        zenoh.open blocks in native code, where no signal handler of this thread can
        run: it runs in a thread of its own while this one waits in short slices, so a
        Ctrl-C or a SIGTERM is heard (a session abandoned that way is left to the
        process's exit). `who` names the command in a line on stderr once the wait has
        lasted a second."""
        done = threading.Event()
        outcome: list[Any] = []

        def open_session() -> None:
            try:
                outcome.append(zenoh.open(self._zconfig))
            except Exception as err:
                outcome.append(err)
            finally:
                done.set()

        threading.Thread(target=open_session, name="zenoh-open", daemon=True).start()
        started_s = time.monotonic()
        said = who is None
        where = self.router_endpoints()
        while not done.wait(_OPEN_POLL_S):
            waited_s = time.monotonic() - started_s
            if stop is not None and stop.is_set():
                raise StoppedEarly(f"stopped while waiting for the router at {where}")
            if timeout_s is not None and waited_s >= timeout_s:
                raise FleetError(f"no router answered at {where} in {timeout_s:g} s")
            if not said and waited_s >= _SAY_WAITING_AFTER_S:
                # one write a line: the agents of an agent host share stderr
                sys.stderr.write(f"{who}: waiting for the router at {where}\n")
                said = True
        if isinstance(outcome[0], Exception):
            raise FleetError(self._open_error(outcome[0])) from None
        self._session = outcome[0]
        return self

    def _open_error(self, err: Exception) -> str:
        """Zenoh's refusal to open, naming the endpoint (a hosted router's listen one)."""
        config = self._config
        if isinstance(config, dict) and config.get("mode") == "router":
            return listen_error(err, config["listen"]["endpoints"], hosted=True)
        return connect_error(err, self.router_endpoints().split(", "))

    def sibling(self) -> FleetBus:
        """A second session like this one (the same router, the same identity), listening
        nowhere: to see what this one sends as others do, through the router. Not open."""
        return FleetBus(sibling_config(self._config), self.keys.fleet_id)

    def watch_router(self, callback: Callable[[bool], None]) -> None:
        """`callback(True)` when the session links to a router again, `callback(False)` when
        it loses it (from Zenoh's thread: it must only store and return)."""

        def handle(event: Any) -> None:
            if event.transport.whatami == zenoh.WhatAmI.ROUTER:
                callback(event.kind == zenoh.SampleKind.PUT)

        self._handles.append(self.session.info.declare_transport_events_listener(handle))

    def router_endpoints(self) -> str:
        """Where the session looks for its router, as its configuration says."""
        return router_endpoints(self._config)

    def has_router(self) -> bool:
        """The session is linked to a router now."""
        return bool(self.session.info.routers_zid())

    def is_client(self) -> bool:
        """A client of a router (every profile's session is)."""
        return bool(json.loads(self._zconfig.get_json("mode")) == "client")

    def certificate(self) -> str | None:
        """The certificate this session presents (secure profile), as configured."""
        return certificate_of(self._config)

    def __enter__(self) -> FleetBus:
        return self.open() if self._session is None else self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:  # fmt: skip
        self.close()

    def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        for handle in self._handles:
            # already gone with a lost router: nothing to undeclare
            with contextlib.suppress(Exception):
                handle.undeclare()
        self._handles.clear()
        close_session(session)

    def forget(self, handle: Any) -> None:
        """Undeclare one subscription of this session's before the session closes."""
        if handle in self._handles:
            self._handles.remove(handle)
        with contextlib.suppress(Exception):  # already gone with a lost router
            handle.undeclare()

    @property
    def session(self) -> Any:
        if self._session is None:
            raise FleetError("the Zenoh session is not open")
        return self._session

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def rejected_by_kind(self) -> dict[str, int]:
        """A copy of `rejected`, taken while no callback is counting."""
        with self._lock:
            return dict(self.rejected)

    def count_rejection(self, kind: str) -> None:
        """Count a malformed or refused message of this kind in `rejected`."""
        with self._lock:
            self.rejected[kind] += 1

    # --- data -----------------------------------------------------------------------------
    def declare_stream(self, key: str, model: type[FleetMessage], realtime: bool = False) -> None:
        """Declare a publisher for a key this process puts on every tick (cheaper than a
        session put); declared early, so the router knows its subscribers by the first put.

        `realtime`: a stream of a fleet in real time (states, truths, the target), where
        each message replaces the last. Under congestion an old one is dropped rather than
        held, so a subscriber whose link is gone never makes the router wait on it; and
        Zenoh may carry its messages in one batch with others bound for the same link, so
        every receiver and the router wake once a batch rather than once a message (the
        live view's Zenoh ingest of 50 robots went from a fifth of a core to a twentieth),
        at a batching delay far inside a 20 ms period. Otherwise (the lockstep clock, and
        every stream of a lockstep fleet: each message is a tick's input) nothing is
        dropped, a full queue blocks as a session put does, and each message goes out at
        once (express), since there its latency is the simulation's speed. Real-time
        streams are sent best effort, the others reliably.
        """
        if key not in self._publishers:
            congestion = zenoh.CongestionControl.DROP if realtime else zenoh.CongestionControl.BLOCK
            # best effort: over a link that has a best-effort lane (a mixed udp or quic
            # link's datagrams) a lost one is not sent again behind the next tick's
            reliability = zenoh.Reliability.BEST_EFFORT if realtime else zenoh.Reliability.RELIABLE
            publisher = self.session.declare_publisher(
                key, encoding=zenoh.Encoding(model.encoding()),
                congestion_control=congestion, express=not realtime, reliability=reliability,
            )  # fmt: skip
            self._publishers[key] = publisher
            self._handles.append(publisher)

    def publish(self, key: str, message: FleetMessage) -> None:
        """Put a message (JSON, encoding application/json;<Name>). Never drops it locally.

        Keys declared with `declare_stream` go through their publisher; every other message
        (commands, missions, status: often from a short-lived process) is a session put,
        which reaches the router even before it has announced any subscriber.
        """
        publisher = self._publishers.get(key)
        if publisher is not None:
            publisher.put(encode(message))
            return
        command = isinstance(message, Command)
        self.session.put(
            key, encode(message), encoding=zenoh.Encoding(message.encoding()),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH if command else zenoh.Priority.DATA,
        )  # fmt: skip

    def put_raw(
        self, key: str, payload: bytes, encoding: str = "application/json", block: bool = False
    ) -> None:
        """Put bytes as they are (tests and fuzzers: a malformed payload on a fleet key).

        Zenoh's default for a put: under congestion it is dropped (a flood is not held up
        by what it floods); `block` holds it until it is queued, as `publish` does, for a
        test that counts what arrives."""
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self.session.put(
            key, payload, encoding=zenoh.Encoding(encoding), congestion_control=congestion
        )

    def subscribe(
        self,
        pattern: str,
        model: type[M],
        callback: Callable[[str, M], None],
        on_reject: Callable[[str, str, str], None] | None = None,
        skip_key: str | None = None,
    ) -> None:
        """Call `callback(key, message)` for every valid message on `pattern`; samples on
        `skip_key` (the subscriber's own key, say) are ignored before they are parsed.

        A message on a robot's own key (a state, a truth) whose `robot_id` disagrees with
        the robot id in its key is rejected as `key_mismatch`; a command's `robot_id`
        only says whom it is for.
        """

        def handle(sample: Any) -> None:
            key = str(sample.key_expr)
            if key == skip_key:
                return
            try:
                message = self.validate(model, key, sample)
            except MessageRejectedError as err:
                self.count_rejection(err.kind)
                if on_reject is not None:
                    on_reject(key, err.kind, str(err))
                return
            callback(key, message)

        self._handles.append(self.session.declare_subscriber(pattern, handle))

    def validate(self, model: type[M], key: str, sample: Any, fresh: bool = True) -> M:
        """A sample as `model`, or MessageRejectedError (counted by the caller). With
        `fresh` (and a guard), replayed and stale ones are rejected too, and the guard
        remembers it: a second subscription of this process's to the same key must not
        ask again (it would be told the sample is a replay)."""
        payload = sample.payload.to_bytes()
        self.received += 1  # (a lost count under a race is a benchmark's, never a message)
        self.received_bytes += len(payload)
        message = decode(model, payload, str(sample.encoding))
        check_robot_key(message, key, self.keys)
        if fresh and self._freshness is not None:
            with self._lock:  # callbacks and the loop's drains validate from several threads
                why = self._freshness.check(key, message)
            if why is not None:
                raise MessageRejectedError(why, f"{why} message on {key}")
        return message

    def subscribe_queue(
        self, pattern: str, model: type[M], capacity: int = 1024, skip_key: str | None = None,
        remote_only: bool = False, fresh: bool = True,
    ) -> MessageQueue[M]:  # fmt: skip
        """Samples on `pattern` kept in a ring of the newest `capacity` (no Python thread is
        woken per sample); `MessageQueue.drain()` validates them in the caller's thread.
        `remote_only`: none of this session's own puts (an agent hears every robot's state
        but its own, so one on its own key is another agent's). `fresh=False`: an
        onlooker's queue, not checked for replays (another subscription of this session's
        to the same keys is, and one check a sample is all the guard can take)."""
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        subscriber = self.session.declare_subscriber(
            pattern, zenoh.handlers.RingChannel(capacity), allowed_origin=origin
        )
        self._handles.append(subscriber)
        return MessageQueue(self, subscriber, model, skip_key, fresh)

    def subscribe_raw_queue(self, pattern: str, capacity: int = 65536) -> RawQueue:
        """Every sample on `pattern`, unvalidated, kept in a ring until drained."""
        subscriber = self.session.declare_subscriber(pattern, zenoh.handlers.RingChannel(capacity))
        self._handles.append(subscriber)
        return RawQueue(subscriber)

    def subscribe_raw(self, pattern: str, callback: Callable[[str, bytes, str], None]) -> None:
        """Every sample on `pattern` as (key, payload, encoding), unvalidated (the recorder)."""

        def handle(sample: Any) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))

        self._handles.append(self.session.declare_subscriber(pattern, handle))

    # --- presence -------------------------------------------------------------------------
    def declare_token(self, key: str) -> Any:
        token = self.session.liveliness().declare_token(key)
        self._handles.append(token)
        return token

    def watch_liveliness(self, pattern: str, callback: Callable[[str, bool], None]) -> None:
        """`callback(key, alive)` for tokens present now (history) and every change after."""

        def handle(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._handles.append(
            self.session.liveliness().declare_subscriber(pattern, handle, history=True)
        )

    # --- queries ----------------------------------------------------------------------------
    def serve(self, key: str, answer: Callable[[bytes | None], FleetMessage | str | None]) -> None:
        """A queryable on `key`: `answer(query_payload)` returns a message to reply with,
        a string to reply as an error, or None for no reply."""

        def handle(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else None
            try:
                reply = answer(payload)
            except Exception as err:  # never raise into zenoh; the asker gets the reason
                reply = f"internal error: {err}"
            if isinstance(reply, FleetMessage):
                query.reply(key, encode(reply), encoding=zenoh.Encoding(reply.encoding()))
            elif isinstance(reply, str):
                query.reply_err(reply.encode())

        self._handles.append(self.session.declare_queryable(key, handle))

    def query(
        self, key: str, model: type[M], timeout_s: float = defaults.QUERY_TIMEOUT_S,
        payload: bytes | None = None,
    ) -> tuple[list[M], list[str]]:  # fmt: skip
        """Ask the queryables on `key`: (valid replies, error texts and rejections)."""
        answers: list[M] = []
        errors: list[str] = []
        replies = self.session.get(key, payload=payload, timeout=timeout_s)
        for reply in replies:
            if reply.ok is None:
                errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
                continue
            try:
                answers.append(decode(model, reply.ok.payload.to_bytes(), str(reply.ok.encoding)))
            except MessageRejectedError as err:
                self.count_rejection(err.kind)
                errors.append(str(err))
        return answers, errors

    def liveliness_present(self, pattern: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the tokens on `pattern` present now."""
        return [
            str(reply.ok.key_expr)
            for reply in self.session.liveliness().get(pattern, timeout=timeout_s)
            if reply.ok is not None
        ]


class MessageQueue(Generic[M]):
    """The newest samples of one subscription, validated when drained."""

    def __init__(
        self, bus: FleetBus, subscriber: Any, model: type[M], skip_key: str | None,
        fresh: bool = True,
    ) -> None:  # fmt: skip
        self._bus = bus
        self._subscriber = subscriber
        self._model = model
        self._skip_key = skip_key
        self._fresh = fresh
        self.rejected = 0  # this queue's own, also counted in the bus's `rejected`

    def _reject(self, err: MessageRejectedError) -> None:
        self.rejected += 1
        self._bus.count_rejection(err.kind)

    def close(self) -> None:
        """Undeclare the subscription: nothing more arrives (what had is dropped)."""
        self._bus.forget(self._subscriber)

    def drain(self) -> list[tuple[str, M]]:
        """Every sample that arrived since the last drain, valid ones only, oldest first."""
        out: list[tuple[str, M]] = []
        while True:
            sample = self._subscriber.try_recv()
            if sample is None:
                return out
            key = str(sample.key_expr)
            if key == self._skip_key:
                continue
            try:
                message = self._bus.validate(self._model, key, sample, self._fresh)
            except MessageRejectedError as err:
                self._reject(err)
                continue
            out.append((key, message))

    def drain_newest(self) -> list[tuple[str, M]]:
        """The newest valid sample of each key since the last drain; the older ones are
        dropped unparsed (a reader that wants only the present, as the live view). A
        newest sample that is malformed is counted, and the one before it is taken."""
        samples = []
        while (sample := self._subscriber.try_recv()) is not None:
            samples.append(sample)
        newest: dict[str, M] = {}
        for sample in reversed(samples):
            key = str(sample.key_expr)
            if key in newest or key == self._skip_key:
                continue
            try:
                newest[key] = self._bus.validate(self._model, key, sample, self._fresh)
            except MessageRejectedError as err:
                self._reject(err)
        return list(newest.items())[::-1]


class RawQueue:
    """The newest samples of one subscription as (key, payload, encoding)."""

    def __init__(self, subscriber: Any) -> None:
        self._subscriber = subscriber

    def drain(self) -> list[tuple[str, bytes, str]]:
        out = []
        while (sample := self._subscriber.try_recv()) is not None:
            out.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))
        return out
