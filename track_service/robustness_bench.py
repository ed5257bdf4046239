"""Robustness of a stand-alone track service against its clients (docs/service-limits.md).

    .venv/bin/python -m track_service.robustness_bench [--sessions 100] [--runs 1000] [--rounds 3]

Starts `python -m track_service` on a free loopback port and measures, from this process:
- the service's RSS at baseline, after `--sessions` client sessions that each send a 10 MB
  message on a run's request key and as a configure payload, and after `--runs` runs (configure,
  5 steps, close) with a wildcard monitor (`railcosim/*/track/**`) subscribed all along, then
  once the service's idle timeout has passed (the runs forgotten);
- a normal run's configure latency and step latency alone and while another client configures
  the most expensive configuration the cost rule allows, in a loop, alternating `--rounds` times;
- the same run's step latency while a flooder sends garbage on its request key.

Prints one JSON object. `--service-arg` passes options to the service (e.g. another
`--idle-timeout`); `--no-limits` omits this version's options (to measure an older service).
Timing lives here, never in the tests.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import psutil
import zenoh

from track_service.launch import service_process
from track_service.transport import keys
from track_service.transport.client import TrackClient, TrackServiceError
from track_service.transport.zenoh_config import build_config, open_session

STEP_NS = 1_000_000
NORMAL: dict[str, Any] = {
    "speed_mps": 30.0,
    "track": {"vertical": {"amplitude_m": 1e-3, "wavelength_m": 20.0}},
}
BIG = 10 * 1024 * 1024


def most_expensive_config(speed_mps: float = 30.0) -> dict[str, Any]:
    """The stochastic configuration with the most bands the cost rule allows (all components,
    default table): the costliest table build a client can ask for."""
    from track_service.physics.validation import check_configure

    def config(bands: int) -> dict[str, Any]:
        return {"speed_mps": speed_mps, "track": {"stochastic": {"spectrum": "german-high", "bands": bands}}}

    lo, hi = 1, 100_000
    while lo < hi:  # the largest accepted
        mid = (lo + hi + 1) // 2
        try:
            check_configure(config(mid))
            lo = mid
        except ValueError:
            hi = mid - 1
    return config(lo)


@contextlib.contextmanager
def _service(args: Sequence[str], path: str | None) -> Iterator[tuple[str, psutil.Process]]:
    env = {**os.environ, "RUST_LOG": "error", **({"PYTHONPATH": path} if path else {})}
    # `-m` puts the working directory first on sys.path: `path` is the tree whose service runs
    with service_process(args, env=env, cwd=path) as (endpoint, proc):
        yield endpoint, psutil.Process(proc.pid)


def _rss_mb(proc: psutil.Process) -> float:
    return float(proc.memory_info().rss) / 1e6


def _steps(client: TrackClient, n: int) -> list[float]:
    """`n` steps of a run just configured; the round trip of each, µs."""
    zero = np.zeros((4, 4))
    out = []
    for step in range(n):
        t0, t1 = max(step - 1, 0) * STEP_NS, step * STEP_NS
        start = time.perf_counter()
        client.contact(step, t0, t1, zero, zero)
        out.append((time.perf_counter() - start) * 1e6)
    return out


def _normal_run(session: zenoh.Session, run_id: str, steps: int) -> tuple[float, list[float]]:
    with TrackClient(session, run_id, timeout_s=30.0) as client:
        start = time.perf_counter()
        client.configure(NORMAL)
        configure_ms = (time.perf_counter() - start) * 1e3
        return configure_ms, _steps(client, steps)


def _sessions(endpoint: str, n: int) -> int:
    """`n` sessions that each send 10 MB as a request and as a configure (Zenoh drops a query
    that large: no reply); the replies seen."""
    replies = 0
    for i in range(n):
        s = open_session(build_config(connect=[endpoint]))
        try:
            run = f"big{i}"
            s.put(keys.contact_request_key(run), b"\0" * BIG)
            replies += len(list(s.get(keys.configure_key(run), payload=b"\0" * BIG, timeout=2.0)))
        finally:
            s.close()
    return replies


def _runs(session: zenoh.Session, n: int) -> list[float]:
    """`n` runs one after the other (configure, 5 steps, close); each configure's ms."""
    return [_normal_run(session, f"many{i}", 5)[0] for i in range(n)]


def _load(endpoint: str, kind: str, target: str, seconds: float, bands: int | None = None) -> int:
    """Another client, in a process of its own (no GIL shared with the measured client): for
    `seconds`, configure the most expensive allowed configuration again and again ("heavy"), or
    flood `target`'s request key with malformed requests ("garbage"). Returns what it sent."""
    session = open_session(build_config(connect=[endpoint]))
    done, deadline = 0, time.monotonic() + seconds
    try:
        if kind == "garbage":
            pub = session.declare_publisher(keys.contact_request_key(target))
            junk = b"RCTS" + os.urandom(300)
            while time.monotonic() < deadline:
                pub.put(junk)
                done += 1
            return done
        heavy = most_expensive_config()
        if bands is not None:  # e.g. the 100000, to measure a service without the cost rule
            heavy["track"]["stochastic"]["bands"] = bands
        while time.monotonic() < deadline:
            client = TrackClient(session, f"heavy{done % 8}", timeout_s=60.0)
            with client, contextlib.suppress(TrackServiceError):  # e.g. RATE_LIMITED
                client.configure(heavy)
                _steps(client, 1)
            done += 1
        return done
    finally:
        session.close()


@contextlib.contextmanager
def _load_process(
    endpoint: str, kind: str, target: str, seconds: float, bands: int | None = None
) -> Iterator[subprocess.Popen[str]]:
    code = (
        "import sys; from track_service.robustness_bench import _load; "
        f"print(_load({endpoint!r}, {kind!r}, {target!r}, {seconds!r}, {bands!r}))"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        proc.wait(seconds + 60)


def _summary(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {
        "median": round(statistics.median(values), 1),
        "p95": round(float(np.percentile(values, 95)), 1),
        "max": round(max(values), 1),
    }


def measure(
    sessions: int,
    runs: int,
    rounds: int,
    service_args: Sequence[str],
    idle_wait_s: float,
    service_path: str | None = None,
    heavy_bands: int | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with _service(service_args, service_path) as (endpoint, proc):
        session = open_session(build_config(connect=[endpoint]))
        try:
            _normal_run(session, "warm", 50)
            time.sleep(1.0)
            out["rss_baseline_mb"] = round(_rss_mb(proc), 1)
            t = time.perf_counter()
            out["big_message_replies"] = _sessions(endpoint, sessions)
            out["sessions_s"] = round(time.perf_counter() - t, 1)
            time.sleep(1.0)
            out[f"rss_after_{sessions}_sessions_mb"] = round(_rss_mb(proc), 1)
            monitor = session.declare_subscriber("railcosim/*/track/**", lambda sample: None)
            configure_ms = _runs(session, runs)
            out[f"rss_after_{runs}_runs_mb"] = round(_rss_mb(proc), 1)
            out["configure_ms_first_100_runs"] = _summary(configure_ms[:100])
            out["configure_ms_last_100_runs"] = _summary(configure_ms[-100:])
            time.sleep(idle_wait_s)
            out[f"rss_{idle_wait_s:g}_s_after_the_runs_mb"] = round(_rss_mb(proc), 1)
            monitor.undeclare()
            heavy = most_expensive_config()
            out["heavy_bands"] = heavy_bands or heavy["track"]["stochastic"]["bands"]
            phases: dict[str, dict[str, list[float]]] = {}
            for r in range(rounds):
                for phase in (
                    "alone",
                    "heavy-configures",
                    "garbage-flood-this-run",
                    "garbage-flood-unserved-run",
                ):
                    run_id = f"n{r}{phase}"
                    got = phases.setdefault(phase, {"configure_ms": [], "step_us": [], "load_ops": []})
                    if phase == "alone":
                        cfg, steps = _normal_run(session, run_id, 300)
                        got["load_ops"].append(0)
                    else:
                        kind = "heavy" if phase == "heavy-configures" else "garbage"
                        target = run_id if phase == "garbage-flood-this-run" else "unserved"
                        with _load_process(endpoint, kind, target, 6.0, heavy_bands) as load:
                            time.sleep(2.0)  # the load process started and loading
                            try:
                                cfg, steps = _normal_run(session, run_id, 300)
                            except TrackServiceError as exc:  # e.g. no reply to configure
                                cfg, steps = float("nan"), []
                                got.setdefault("failed", []).append(str(exc))  # type: ignore[arg-type]
                        got["load_ops"].append(int(load.stdout.read()))  # type: ignore[union-attr]
                    got["configure_ms"].append(cfg)
                    got["step_us"].extend(steps)
            for phase, got in phases.items():
                out[phase] = {
                    "configure_ms": [round(v, 1) for v in got["configure_ms"]],
                    "step_us": _summary(got["step_us"]),
                    "failed": got.get("failed", []),
                    "load_ops": got["load_ops"],
                }
            out["rss_end_mb"] = round(_rss_mb(proc), 1)
        finally:
            session.close()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--idle-timeout", type=float, default=5.0, help="the service's, s (default 5)")
    parser.add_argument("--service-arg", action="append", default=[], metavar="ARG")
    parser.add_argument("--no-limits", action="store_true", help="an older service: pass no new options")
    parser.add_argument(
        "--heavy-bands",
        type=int,
        metavar="N",
        help="bands of the heavy client's configuration (default: the most allowed)",
    )
    parser.add_argument(
        "--service-path",
        metavar="DIR",
        help="PYTHONPATH of the service process (another checkout, to compare)",
    )
    args = parser.parse_args(argv)
    service_args = list(args.service_arg)
    if not args.no_limits:
        service_args += ["--idle-timeout", f"{args.idle_timeout:g}"]
    result = measure(
        args.sessions,
        args.runs,
        args.rounds,
        service_args,
        args.idle_timeout + 3.0,
        args.service_path,
        args.heavy_bands,
    )
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
