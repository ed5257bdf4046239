"""pytest plugin: an in-process Zenoh network with a running track service, for integration tests.

Registered through the `pytest11` entry point, so with railcosim installed any test can ask for
the fixtures:

    def test_my_controller(railcosim_network):
        client = railcosim_network.client("my-run", {"speed_mps": 20.0, "track": {}, "contact": {}})
        result = client.contact(0, 0, 1_000_000, displacement, velocity)

Everything runs in one Zenoh session inside the test process (no sockets, no scouting), so tests
are fast, isolated and stop by themselves.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import pytest


@dataclass
class ZenohTestNetwork:
    """A Zenoh session shared by a `TrackService` (serving any run id) and the test's clients."""

    session: Any
    service: Any
    timeout_s: float = 5.0
    _clients: list[Any] = field(default_factory=list)

    def client(self, run_id: str, config: Mapping[str, Any] | None = None) -> Any:
        """A `TrackClient` for `run_id`, waited until the service is alive, configured if asked."""
        from track_service.transport.client import TrackClient

        client = TrackClient(self.session, run_id, self.timeout_s)
        self._clients.append(client)
        client.wait_until_alive(self.timeout_s)
        if config is not None:
            client.configure(config)
        return client

    def close(self) -> None:
        for client in self._clients:
            client.close()
        self.service.close()
        self.session.close()


@pytest.fixture
def railcosim_network() -> Iterator[ZenohTestNetwork]:
    """An in-process Zenoh network with a track service; closed after the test."""
    from track_service.transport.service import TrackService
    from track_service.transport.zenoh_config import build_config, open_session

    session = open_session(build_config(listen=[], connect=[]))
    network = ZenohTestNetwork(session, TrackService(session, None))
    try:
        yield network
    finally:
        network.close()
