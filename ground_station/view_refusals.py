"""Channels the SDK's server refused to a viewer, made again so that the viewer gets them.

foxglove-sdk 0.30.3 advertises a channel made while a viewer is connected before it enters
the channel in that viewer's table (`ConnectedClient::advertise_channels` sends, then
inserts), so a viewer that subscribes at once is now and then told "Unknown channel ID"
and, as the Foxglove app does, never asks again. The server says so on the Python logger
`foxglove.websocket.connected_client` ("… attempted to subscribe to unknown channel: N").
`RefusedChannels` is a logging handler that notes those ids; it only queues them, since
the server logs from its own thread and holds that table meanwhile. The view's loop then
closes each such channel and makes it again (`ViewFrames.reopen`): every viewer gets an
unadvertise and a new advertise, and subscribes anew. An id the view no longer has (a
viewer asking for a channel already made again) is ignored.
"""

from __future__ import annotations

import logging
import queue
import re

SDK_LOGGER = "foxglove.websocket.connected_client"
_REFUSED = re.compile(r"attempted to subscribe to unknown channel: (\d+)")


class RefusedChannels(logging.Handler):
    """Attach it while a server runs (`attach`/`detach`); `take()` the ids refused since."""

    def __init__(self) -> None:
        super().__init__(level=logging.ERROR)
        self._ids: queue.SimpleQueue[int] = queue.SimpleQueue()

    def emit(self, record: logging.LogRecord) -> None:
        match = _REFUSED.search(str(record.msg))
        if match is None and record.args:
            match = _REFUSED.search(record.getMessage())
        if match is not None:
            self._ids.put(int(match.group(1)))

    def take(self) -> set[int]:
        ids: set[int] = set()
        while True:
            try:
                ids.add(self._ids.get_nowait())
            except queue.Empty:
                return ids

    def attach(self) -> RefusedChannels:
        logging.getLogger(SDK_LOGGER).addHandler(self)
        return self

    def detach(self) -> None:
        logging.getLogger(SDK_LOGGER).removeHandler(self)
