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
    """A foxglove-sdk WebSocket server with one JSON channel per recorded topic."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        import foxglove

        self._foxglove = foxglove
        self._server = foxglove.start_server(name="railcosim", host=host, port=port)
        self.port = self._server.port
        self._channels: dict[int, Any] = {}

    def add_channel(self, channel_id: int, topic: str, schema: Mapping[str, Any]) -> None:
        # a dict schema is a JSON channel whose schema name is its title (foxglove.* well-known)
        self._channels[channel_id] = self._foxglove.Channel(topic, schema=dict(schema))

    def log(self, time_ns: int, messages: Sequence[tuple[int, bytes]]) -> None:
        for channel_id, data in messages:
            channel = self._channels.get(channel_id)
            if channel is not None:
                channel.log(data, log_time=time_ns)

    def close(self) -> None:
        self._server.stop()
