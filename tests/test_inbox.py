"""How the exchange waits: busy or blocking, it delivers every sample, times out on time, and a
busy-waiting service stops using a core once its runs stop (track_service/transport/inbox.py)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from track_service.transport.inbox import BusyServer, Inbox
from track_service.transport.zenoh_config import build_config, open_session

pytestmark = pytest.mark.integration


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    s = open_session(build_config())
    yield s
    s.close()


@pytest.mark.parametrize("busy_wait", [True, False], ids=["busy", "blocking"])
def test_an_inbox_delivers_in_order_and_gives_up_at_its_deadline(
    session: zenoh.Session, busy_wait: bool
) -> None:
    inbox = Inbox(session, "test/inbox", busy_wait)
    try:
        for k in range(3):
            session.put("test/inbox", bytes([k]))
        got = [inbox.get(time.perf_counter() + 2.0) for _ in range(3)]
        assert [s.payload.to_bytes() for s in got if s is not None] == [b"\x00", b"\x01", b"\x02"]
        t0 = time.perf_counter()
        assert inbox.get(t0 + 0.05) is None
        assert time.perf_counter() - t0 >= 0.05  # it waited for its deadline (a hang fails below)
        assert time.perf_counter() - t0 < 10.0
    finally:
        inbox.undeclare()


def _thread_cpu_s(thread: threading.Thread) -> float:
    with open(f"/proc/self/task/{thread.native_id}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])  # utime + stime
    import os

    return ticks / os.sysconf("SC_CLK_TCK")


def test_a_busy_server_answers_each_sample_survives_a_failing_one_and_then_sleeps(
    session: zenoh.Session,
) -> None:
    handled: list[bytes] = []

    def handle(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        handled.append(data)
        if data == b"bad":
            raise RuntimeError("a request the handler chokes on")

    server = BusyServer(session, "test/serve", handle, busy_wait_s=0.05)
    try:
        for data in (b"a", b"bad", b"b"):
            session.put("test/serve", data)
        deadline = time.monotonic() + 2.0
        while len(handled) < 3 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert handled == [b"a", b"bad", b"b"]  # the failure did not stop the thread
        # busy for 0.05 s after the last sample, then blocked: no CPU used while nothing comes
        time.sleep(0.2)
        idle_from = _thread_cpu_s(server._thread)
        time.sleep(0.5)
        assert _thread_cpu_s(server._thread) - idle_from <= 0.02
        session.put("test/serve", b"c")  # and it wakes for the next one
        deadline = time.monotonic() + 2.0
        while len(handled) < 4 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert handled[-1] == b"c"
    finally:
        server.undeclare()
    assert not server._thread.is_alive()


def test_a_busy_server_stops_while_busy_waiting(session: zenoh.Session) -> None:
    server = BusyServer(session, "test/stop", lambda sample: None, busy_wait_s=60.0)
    session.put("test/stop", b"x")
    time.sleep(0.05)  # now busy-waiting for a minute
    t0 = time.perf_counter()
    server.undeclare()
    # undeclare stops it while busy (well before its minute: a bound, not a timing)
    assert not server._thread.is_alive() and time.perf_counter() - t0 < 10.0


def test_components_default_to_the_low_latency_transport_unless_configured(tmp_path) -> None:
    import json

    config = build_config(connect=["tcp/127.0.0.1:7447"])
    assert json.loads(config.get_json("transport/unicast/lowlatency")) is True
    assert json.loads(config.get_json("transport/unicast/qos/enabled")) is False
    mine = tmp_path / "zenoh.json5"
    mine.write_text("{ scouting: { multicast: { enabled: false } } }")
    config = build_config(config_file=mine)  # a file's transport is the file's (here Zenoh's)
    assert json.loads(config.get_json("transport/unicast/lowlatency")) is False
    assert json.loads(config.get_json("transport/unicast/qos/enabled")) is True
