"""`railcosim run --live`: the run served to Foxglove over its WebSocket protocol while it records.

The engine that writes the MCAP file (in the recorder process) hands every message it writes,
already encoded as JSON, to the same topics on a foxglove-sdk WebSocket server: the app connects
with Open connection → Foxglove WebSocket → ws://HOST:PORT and sees the run as it happens.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

DEFAULT_LIVE_PORT = 8765


class LiveSink:
    """A foxglove-sdk WebSocket server with one JSON channel per recorded topic.

    `start()` after the channels known at the start are added: a client that connects then is
    advertised all of them at once (a client connecting while they were being added could see
    only some in its first advertisement)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        import foxglove

        self._foxglove = foxglove
        self._host, self.port = host, port
        self._server: Any = None
        self._channels: dict[int, Any] = {}

    def start(self) -> None:
        self._server = self._foxglove.start_server(name="railcosim", host=self._host,
                                                   port=self.port)
        self.port = self._server.port

    def add_channel(self, channel_id: int, topic: str, schema: Mapping[str, Any]) -> None:
        # a dict schema is a JSON channel whose schema name is its title (foxglove.* well-known)
        self._channels[channel_id] = self._foxglove.Channel(topic, schema=dict(schema))

    def log(self, time_ns: int, messages: Sequence[tuple[int, bytes]]) -> None:
        for channel_id, data in messages:
            channel = self._channels.get(channel_id)
            if channel is not None:
                channel.log(data, log_time=time_ns)

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
