"""Round-trip measurements behind the transport choice (docs/protocol.md, "Why pub/sub").

    python -m track_service.transport.exchange_bench [shared|twosess|twoproc] [-n 3000] [--rounds 3]

`patterns`: get/queryable vs pub/sub ping-pong with the protocol's payload sizes (304-B request,
2288-B reply), no decoding; pub/sub with both sides blocking, and busy-waiting as the exchange
between processes does (track_service/transport/inbox.py). `service`: the real TrackClient/TrackService
exchange with a model that returns a precomputed result, i.e. transport + serialisation +
checks, no physics.
Medians and percentiles are in µs; the first 10 % of each series is warm-up and is dropped.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np
import zenoh

from track_service.result import ARRAY_FIELDS, ContactResult
from track_service.transport import protocol as p
from track_service.transport.client import TrackClient
from track_service.transport.inbox import DEFAULT_BUSY_WAIT_S, BusyServer, Inbox, on_delivering_thread
from track_service.transport.service import TrackService
from track_service.transport.zenoh_config import build_config, has_matching, open_session

REQUEST = bytes(p.HEADER_SIZE + p.FIXED_BODY_SIZE[p.Kind.CONTACT_REQUEST])
REPLY = bytes(p.HEADER_SIZE + p.FIXED_BODY_SIZE[p.Kind.CONTACT_REPLY])
BLOCK = zenoh.CongestionControl.BLOCK


class ConstantModel:
    """Returns one precomputed result (with the step asked): measures everything but physics."""

    def __init__(self, config: Any) -> None:
        rng = np.random.default_rng(0)
        self._arrays = {name: rng.standard_normal(shape) for name, shape in ARRAY_FIELDS.items()}
        self._arrays["in_contact"] = np.ones((4, 2), dtype=bool)

    def evaluate(
        self, step: int, time_s: float, end_time_s: float, displacement: Any, velocity: Any
    ) -> ContactResult:
        return ContactResult(step=step, time_s=time_s, end_time_s=end_time_s, **self._arrays)


def _serve_patterns(session: zenoh.Session, busy_wait: bool) -> list[Any]:
    """The far side; `busy_wait` when it runs in a process of its own (as the service does)."""

    def on_query(query: zenoh.Query) -> None:
        with query:
            query.payload.to_bytes()  # type: ignore[union-attr]
            query.reply("bench/queryable", REPLY)

    pubs = {
        wait: session.declare_publisher(f"bench/reply/{wait}", congestion_control=BLOCK, express=True)
        for wait in ("blocking", "busy")
    }

    def on_request(sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        pubs[str(sample.key_expr).rsplit("/", 1)[1]].put(REPLY)

    return [
        session.declare_queryable("bench/queryable", on_query, complete=True),
        *pubs.values(),
        session.declare_subscriber("bench/request/blocking", on_delivering_thread(on_request)),
        # the far side of the busy-waiting pattern waits as the track service does
        *([BusyServer(session, "bench/request/busy", on_request, DEFAULT_BUSY_WAIT_S)] if busy_wait else []),
        session.liveliness().declare_token("bench/alive"),
        TrackService(
            session, None, model_factory=ConstantModel, busy_wait_s=DEFAULT_BUSY_WAIT_S if busy_wait else 0.0
        ),
    ]


def _wait_alive(session: zenoh.Session) -> None:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get("bench/alive", timeout=1.0)):
            return
        time.sleep(0.05)
    raise RuntimeError("benchmark server did not come up")


def _get_queryable(session: zenoh.Session, n: int) -> list[float]:
    querier = session.declare_querier("bench/queryable", timeout=2.0, express=True)
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        replies = list(querier.get(payload=REQUEST))
        replies[0].ok.payload.to_bytes()
        out.append((time.perf_counter_ns() - t0) / 1e3)
    querier.undeclare()
    return out


def _pub_sub(session: zenoh.Session, n: int, busy_wait: bool) -> list[float]:
    """Ping-pong as TrackClient and TrackService do it: busy-waiting on both sides, or blocking
    on both (replies through the client's queue, requests answered on Zenoh's thread)."""
    wait = "busy" if busy_wait else "blocking"
    inbox = Inbox(session, f"bench/reply/{wait}", busy_wait)
    pub = session.declare_publisher(f"bench/request/{wait}", congestion_control=BLOCK, express=True)
    deadline = time.monotonic() + 5
    while not has_matching(pub) and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)  # let the far side learn of our reply subscriber
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        pub.put(REQUEST)
        sample = inbox.get(time.perf_counter() + 2.0)
        if sample is None:
            raise RuntimeError("pub/sub reply lost")
        sample.payload.to_bytes()
        out.append((time.perf_counter_ns() - t0) / 1e3)
    inbox.undeclare()
    pub.undeclare()
    return out


def _service(session: zenoh.Session, n: int, busy_wait: bool) -> list[float]:
    zeros = np.zeros((4, 4))
    with TrackClient(session, "bench-run", timeout_s=2.0, busy_wait=busy_wait) as client:
        client.wait_until_alive(10.0)
        client.configure({})
        out = []
        for step in range(n):
            t0 = time.perf_counter_ns()
            client.contact(step, step * 1000, (step + 1) * 1000, zeros, zeros)
            out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def summarise(label: str, samples: list[float]) -> dict[str, Any]:
    xs = samples[len(samples) // 10 :]
    q = statistics.quantiles(xs, n=20)
    return {"path": label, "median_us": statistics.median(xs), "p5_us": q[0], "p95_us": q[-1]}


def measure(
    client: zenoh.Session, place: str, n: int, rounds: int, other_process: bool = False
) -> list[dict[str, Any]]:
    """Alternate the methods `rounds` times: on 2 cores runs are bimodal (scheduling). Busy-waiting
    only between processes (in one, the two waiting threads would contend for the GIL)."""
    _wait_alive(client)
    out = []
    for _ in range(rounds):
        out.append(summarise(f"{place}: get/queryable", _get_queryable(client, n)))
        out.append(summarise(f"{place}: pub/sub, blocking", _pub_sub(client, n, False)))
        if other_process:
            out.append(summarise(f"{place}: pub/sub", _pub_sub(client, n, True)))
        out.append(summarise(f"{place}: TrackClient.contact", _service(client, n, other_process)))
    return out


def run(mode: str, n: int, rounds: int, port: int) -> list[dict[str, Any]]:
    endpoint = f"tcp/127.0.0.1:{port}"
    if mode == "shared":
        with open_session(build_config()) as session:
            keep = _serve_patterns(session, False)
            try:
                return measure(session, "one shared session", n, rounds)
            finally:
                keep[-1].close()
    if mode == "twosess":
        with open_session(build_config([endpoint])) as server:
            keep = _serve_patterns(server, False)
            try:
                with open_session(build_config(connect=[endpoint])) as client:
                    return measure(client, "two sessions, one process", n, rounds)
            finally:
                keep[-1].close()
    if mode == "twoproc":
        cmd = [sys.executable, "-m", "track_service.transport.exchange_bench", "serve", "--port", str(port)]
        process = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            process.stdout.readline()  # type: ignore[union-attr]  # "ready"
            with open_session(build_config(connect=[endpoint])) as client:
                return measure(client, "two processes", n, rounds, other_process=True)
        finally:
            process.stdin.close()  # type: ignore[union-attr]
            process.wait(10)
    raise ValueError(f"unknown mode {mode!r}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=["shared", "twosess", "twoproc", "serve"])
    parser.add_argument("-n", type=int, default=3000, help="exchanges per series")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--port", type=int, default=17447)
    args = parser.parse_args()
    if args.mode == "serve":  # the far end of "twoproc"; runs until stdin closes
        with open_session(build_config([f"tcp/127.0.0.1:{args.port}"])) as session:
            keep = _serve_patterns(session, True)
            print("ready", flush=True)
            sys.stdin.read()
            keep[-1].close()
        return
    for row in run(args.mode, args.n, args.rounds, args.port):
        print(
            f"{row['path']:48s} median {row['median_us']:7.1f} µs"
            f"   p5 {row['p5_us']:7.1f}   p95 {row['p95_us']:7.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
