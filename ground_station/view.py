"""The live Foxglove view (`ground-station view`): the fleet's Zenoh keys in, a Foxglove
WebSocket server out, with the operator's commands as Foxglove services.

The fleet's streams (states, truths, the target) are kept in Zenoh rings and drained by the
view's own loop, which at `view_hz` freezes a `Picture` and logs it (`ViewFrames`) on one
SDK `Context` served live, and into a recording when one is attached (`recorder`, next to
the raw fleet keys): the same bytes at the same log times. Nothing the view does waits
for a viewer: a slow viewer loses its own frames (the SDK's per-client backlog).

Services (`estop`, `clear`, `start`, `stop`; request `{"robot_id": ID}` or `{}` for every
robot) publish the same `Command` as `ground-station estop` and friends, from the server's
thread, whatever the view's loop is doing. They are offered only on a loopback address or
over TLS (`tls_cert`/`tls_key`): never open on a network without it. `clear`, `start` and
`stop` also need the operator secret in the request (`"secret"`): TLS proves the view to
the viewer, not the viewer to the view. `estop` is open to every viewer, and repeated
until every live robot shows it (`fleet.estop_delivery`), unless a newer order comes.
"""

from __future__ import annotations

import ipaddress
import itertools
import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import foxglove
from foxglove import Capability, Context, MessageSchema, Schema, Service, ServiceSchema

from fleet import defaults
from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.estop_delivery import deliver_estop
from fleet.keys import ID_PATTERN, check_id
from fleet.messages import FleetStatus, Mission, RobotState, SimTruth, TargetState
from fleet.pacing import Pacer
from fleet.recording import McapRecorder
from ground_station.commands import send_command
from ground_station.latch import refuse_start_if_latched
from ground_station.operator_secret import PLACEHOLDER, OperatorSecret
from ground_station.view_frames import ViewFrames
from ground_station.view_model import FleetPicture, Picture

_log = logging.getLogger(__name__)

ACTIONS = ("estop", "clear", "start", "stop")
STOP_WAIT_S = 2.0  # for the server to close its connections at exit

_REQUEST_SCHEMA = {
    "title": "FleetAction",
    "type": "object",
    "properties": {
        "robot_id": {"type": ["string", "null"], "pattern": f"^{ID_PATTERN}$"},
        # the operator secret: clear, start and stop need it, estop does not
        "secret": {"type": "string"},
    },
    "additionalProperties": False,
}
_RESPONSE_SCHEMA = {
    "title": "FleetActionSent",
    "type": "object",
    "properties": {"action": {"type": "string"}, "robot_id": {"type": ["string", "null"]}},
}


def _json_schema(schema: dict[str, Any]) -> MessageSchema:
    data = json.dumps(schema).encode()
    return MessageSchema(
        encoding="json", schema=Schema(name=schema["title"], encoding="jsonschema", data=data)
    )


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def ws_url(host: str, port: int, tls: bool = False) -> str:
    """Where a viewer connects (an IPv6 address in brackets)."""
    shown = f"[{host}]" if ":" in host else host
    return f"{'wss' if tls else 'ws'}://{shown}:{port}"


def app_url(url: str) -> str:
    """The Foxglove app's link that opens a connection to `url` (the SDK's own
    `app_url()` leaves an IPv6 address unbracketed)."""
    return f"https://app.foxglove.dev?ds=foxglove-websocket&ds.url={quote(url, safe='')}"


def services_allowed(host: str, tls: bool) -> bool:
    """The operator's services: on loopback, or over TLS; never open on a network."""
    return is_loopback(host) or tls


def parse_listen(text: str, flag: str = "--view-listen") -> tuple[str, int]:
    """`HOST:PORT` (`[::1]:PORT` for IPv6) → (host, port); port 0 takes a free one."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise FleetError(f"{flag} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765")
    host = host.strip("[]")
    try:
        number = int(port)
    except ValueError:
        raise FleetError(f"{flag} {text!r}: the port is not a number") from None
    if not 0 <= number <= 65535:
        raise FleetError(f"{flag} {text!r}: the port must be 0…65535")
    return host, number


@dataclass(frozen=True)
class ViewTls:
    cert_pem: bytes
    key_pem: bytes  # PKCS#8

    @classmethod
    def load(cls, cert: Path, key: Path) -> ViewTls:
        try:
            return cls(cert.read_bytes(), key.read_bytes())
        except OSError as err:
            raise FleetError(f"view TLS: {err}") from None


class FleetView:
    """Feeds the Foxglove channels from the fleet; `run(stop)` in a thread, then `close()`."""

    def __init__(
        self,
        bus: FleetBus,
        *,
        host: str = defaults.VIEW_HOST,
        port: int = defaults.VIEW_PORT,
        view_hz: float = defaults.VIEW_HZ,
        tls: ViewTls | None = None,
        serve: bool = True,
        recorder: McapRecorder | None = None,
        backlog_messages: int = defaults.VIEW_BACKLOG_MESSAGES,
        operator_secret: OperatorSecret | None = None,
    ) -> None:
        if not view_hz > 0:
            raise FleetError(f"view rate must be positive, got {view_hz}")
        self.bus = bus
        self.view_hz = view_hz
        self.operator_secret = operator_secret  # None: clear, start and stop refused
        self.picture = FleetPicture()
        self.context = Context()
        self.recorder = recorder
        self.frames = ViewFrames(self.context, recorder)
        self._seq = itertools.count(1)
        self._estop_cancel = threading.Event()  # set: no e-stop is being repeated
        self._estop_thread: threading.Thread | None = None
        keys = bus.keys
        self._states = bus.subscribe_queue(keys.robot_states, RobotState, 4096)
        self._truths = bus.subscribe_queue(keys.truths, SimTruth, 4096)
        self._targets = bus.subscribe_queue(keys.target, TargetState, 256)
        self._rejected_here = 0  # mission and status messages the view refused
        self._reject_lock = threading.Lock()
        bus.subscribe(keys.mission, Mission, self.picture.on_mission, self._on_reject)
        bus.subscribe(keys.status, FleetStatus, self.picture.on_status, self._on_reject)
        # asked for in the background: a view starts at once, answered or not
        threading.Thread(target=self._ask_fleet, name="view-query", daemon=True).start()
        self.server = None
        self.services_offered = serve and services_allowed(host, tls is not None)
        if serve:
            services = [self._service(action) for action in ACTIONS]
            self.server = start_server(
                host, port, name=f"zenoh-fleet {keys.fleet_id}",
                context=self.context,
                capabilities=[Capability.Services] if self.services_offered else [],
                supported_encodings=["json"],
                services=services if self.services_offered else None,
                tls_cert=tls.cert_pem if tls else None, tls_key=tls.key_pem if tls else None,
                message_backlog_size=backlog_messages,
            )  # fmt: skip
            self.tls = tls is not None
            self.host = host

    def _on_reject(self, key: str, kind: str, why: str) -> None:
        with self._reject_lock:  # callbacks of two subscriptions, on Zenoh's threads
            self._rejected_here += 1

    @property
    def rejected(self) -> int:
        """Malformed messages the view itself dropped (not its process's other parts')."""
        queues = (self._states, self._truths, self._targets)
        return self._rejected_here + sum(queue.rejected for queue in queues)

    def _ask_fleet(self) -> None:
        """The mission and the fleet status, which are published only on change."""
        keys = self.bus.keys
        for key, model, store in (
            (keys.mission, Mission, self.picture.on_mission),
            (keys.status, FleetStatus, self.picture.on_status),
        ):
            try:
                answers, _ = self.bus.query(key, model, timeout_s=1.0)
            except Exception as err:  # the session closed under it: nothing to show then
                _log.debug("view: no %s by query: %s", model.__name__, err)
                continue
            if answers:
                store(key, answers[0])  # type: ignore[operator]

    @property
    def url(self) -> str:
        assert self.server is not None
        return ws_url(self.host, self.server.port, self.tls)

    # --- services -------------------------------------------------------------------------
    def _service(self, action: str) -> Service:
        def handle(request: foxglove.ServiceRequest) -> bytes:
            body: dict[str, Any] = {}
            if request.payload.strip():
                try:
                    body = json.loads(request.payload)
                except ValueError:
                    raise FleetError("the request is not JSON") from None
                if not isinstance(body, dict) or set(body) - {"robot_id", "secret"}:
                    raise FleetError(
                        'expected {"robot_id": ID} or {} for every robot, and "secret"'
                    )
            if action != "estop":
                self._check_secret(action, body.get("secret"))
            robot_id = body.get("robot_id")
            if robot_id is not None:
                if not isinstance(robot_id, str):
                    raise FleetError("robot_id must be a string or null")
                check_id(robot_id)
            if action == "start":
                refuse_start_if_latched(*self.picture.states_and_status(), robot_id)
            # an e-stop still being repeated stops, and has stopped before a newer order
            # goes out (its loop checks every few ms): none can follow a clear
            self._estop_cancel.set()
            if self._estop_thread is not None:
                self._estop_thread.join(timeout=1.0)
            if action == "estop":
                self._estop_cancel = threading.Event()
                self._estop_thread = threading.Thread(
                    target=self._deliver_estop, args=(robot_id, self._estop_cancel),
                    name="view-estop", daemon=True,
                )  # fmt: skip
                self._estop_thread.start()
            else:
                send_command(self.bus, action, robot_id, next(self._seq))
            _log.info("view: %s sent to %s", action, robot_id or "every robot")
            return json.dumps({"action": action, "robot_id": robot_id}).encode()

        schema = ServiceSchema(
            name="fleet.Action",
            request=_json_schema(_REQUEST_SCHEMA),
            response=_json_schema(_RESPONSE_SCHEMA),
        )
        return Service(action, schema=schema, handler=handle)

    def _deliver_estop(self, robot_id: str | None, cancel: threading.Event) -> None:
        """The e-stop sent at once and repeated until every live robot shows it, as
        `ground-station estop` does (`fleet.estop_delivery`), off the viewer's thread."""
        try:
            delivery = deliver_estop(self.bus, robot_id, cancelled=cancel.is_set)
        except Exception as err:  # the view closing under it: said, never a traceback
            _log.warning("view: estop: %s", err)
            return
        if delivery.missing:
            _log.warning("view: %s", delivery.report(defaults.ESTOP_CONFIRM_S))

    def _check_secret(self, action: str, given: object) -> None:
        """FleetError (the viewer's refusal) unless `given` is the operator secret."""
        secret = self.operator_secret
        if secret is None:
            raise FleetError(f"{action} refused: this view has no operator secret")
        if secret.admits(given):
            return
        where = f"it is in the ground station's {secret.path.name}"
        if given is None:
            sent, why = "no secret", 'needs the operator secret: send "secret" with the request'
        elif given == PLACEHOLDER:
            sent, why = "the placeholder", f"needs the operator secret pasted over {PLACEHOLDER}"
        else:
            sent, why = "a wrong secret", "refused: not the operator secret"
        _log.warning("view: %s refused: %s", action, sent)
        raise FleetError(f"{action} {why} ({where})")

    # --- the loop -------------------------------------------------------------------------
    def _drain(self) -> None:
        # a frame shows the present: of each key only the newest valid sample is parsed
        for key, state in self._states.drain_newest():
            self.picture.on_state(key, state)
        for key, truth in self._truths.drain_newest():
            self.picture.on_truth(key, truth)
        for key, target in self._targets.drain_newest():
            self.picture.on_target(key, target)

    def frame(self, wall_s: float | None = None) -> Picture | None:
        """Take what arrived and log one frame on every channel (and the events); nothing
        until the fleet's clock is known (a first state or target)."""
        self._drain()
        picture = self.picture.picture(time.time() if wall_s is None else wall_s, self.rejected)
        if picture is not None:
            self.frames.log(picture)
        return picture

    def run(self, stop: threading.Event) -> None:
        pacer = Pacer()
        while pacer.wait(1.0 / self.view_hz, stop):
            try:
                self.frame()
            except Exception:  # a bad frame must not end the view (nor the e-stop service)
                _log.exception("view: frame failed")

    def close(self) -> None:
        """Stop serving (the recorder, if any, is its owner's to close)."""
        server, self.server = self.server, None
        if server is not None:
            stop_server(server)


def start_server(host: str, port: int, **options: Any) -> Any:
    """`foxglove.start_server` on `host:port`; FleetError if it cannot serve there (the
    port taken, an address this machine does not have, a certificate that is not PEM)."""
    try:
        return foxglove.start_server(host=host, port=port, **options)
    except RuntimeError as err:  # the SDK's FoxgloveError
        raise FleetError(f"cannot serve the view on {host}:{port}: {err}") from None


def stop_server(server: Any) -> None:
    """`server.stop()`, given `STOP_WAIT_S`. The SDK's `stop()` waits for every client's
    connection to close, and one whose viewer stopped reading never does (foxglove-sdk
    0.30.3: still waiting after 15 s): the process then goes on without it (its sockets
    close when it exits)."""
    stopped = threading.Event()

    def stop() -> None:
        server.stop()
        stopped.set()

    threading.Thread(target=stop, name="view-stop", daemon=True).start()
    if not stopped.wait(STOP_WAIT_S):
        _log.warning("view: a viewer that does not read held the server; left behind")


def start_view_thread(view: FleetView, stop: threading.Event) -> threading.Thread:
    thread = threading.Thread(target=view.run, args=(stop,), name="view", daemon=True)
    thread.start()
    return thread
