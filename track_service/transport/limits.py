"""The track service's bounds on what clients may make it do (docs/service-limits.md).

`ServiceLimits` holds every bound a `TrackService` enforces on its own (the configuration's cost
is bounded before any work, in track_service/physics/validation.py; message sizes in
protocol.py and Zenoh's `max_message_size`, zenoh_config.service_limits). `TokenBucket` is the
per-run rate bound: O(1) a request, a request beyond it gets a RATE_LIMITED error reply.
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class ServiceLimits:
    # A run's contact requests: a run at full speed exchanges at most ~10,000 times a second
    # (≥ 100 µs a round trip on loopback, docs/protocol.md §8); twice that, in bursts of 2000.
    requests_per_s: float = 20_000.0
    request_burst: int = 2_000
    # Of those, the malformed ones (each costs a full decode to say what is wrong): a flood of
    # garbage on a run's key beyond this gets the O(1) RATE_LIMITED reply instead.
    malformed_per_s: float = 1_000.0
    malformed_burst: int = 100
    # Contact requests for run ids no run of this service has: one bucket shared by all of them.
    unconfigured_per_s: float = 2_000.0
    unconfigured_burst: int = 200
    # Configure requests of one run id (a sweep configures each run once).
    configures_per_s: float = 5.0
    configure_burst: int = 10
    configure_buckets: int = 4096  # run ids whose configure rate is remembered (least recent dropped)
    # Runs are forgotten when nobody subscribes to their replies any more or, since a wildcard
    # monitor (railcosim/*/track/**) keeps every reply publisher matched, after this long idle.
    idle_timeout_s: float = 120.0
    max_runs: int = 256
    # Configures are served by a small pool, never by the thread that delivers requests.
    configure_workers: int = 4
    max_pending_configures: int = 256  # ≤ 64 KiB each: ≤ 16 MB held
    # The pool's threads run at this nice value (Linux: per thread), so that building a costly
    # table yields the CPU to the threads serving steps; 0 leaves them as they are.
    configure_nice: int = 10

    def __post_init__(self) -> None:
        # every rate and timeout (a float by default) must be > 0, every count (an int) ≥ 1; the
        # nice value is free
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "configure_nice":
                continue
            if isinstance(f.default, float) and not value > 0:
                raise ValueError(f"ServiceLimits.{f.name} must be > 0, got {value!r}")
            if isinstance(f.default, int) and not value >= 1:
                raise ValueError(f"ServiceLimits.{f.name} must be >= 1, got {value!r}")


class TokenBucket:
    """`take()` is True for at most `burst` requests at once and `rate_per_s` on average.
    Not locked: under concurrent callers the count may be off by the callers in flight."""

    __slots__ = ("_burst", "_rate", "_tokens", "_updated")

    def __init__(self, rate_per_s: float, burst: int) -> None:
        self._rate, self._burst = float(rate_per_s), float(burst)
        self._tokens, self._updated = float(burst), time.monotonic()

    def take(self, now: float) -> bool:
        """One request at monotonic time `now`: True if within the bound."""
        tokens = min(self._burst, self._tokens + (now - self._updated) * self._rate)
        self._updated = now
        if tokens < 1.0:
            self._tokens = tokens
            return False
        self._tokens = tokens - 1.0
        return True


class BucketsByKey:
    """A token bucket per key, at most `size` of them (the least recently used is dropped: a
    flood of fresh keys cannot grow the service)."""

    def __init__(self, rate_per_s: float, burst: int, size: int) -> None:
        self._rate, self._burst, self._size = rate_per_s, burst, size
        self._buckets: OrderedDict[str, TokenBucket] = OrderedDict()
        self._lock = threading.Lock()

    def take(self, key: str, now: float) -> bool:
        with self._lock:
            bucket = self._buckets.get(key)
            if bucket is None:
                bucket = self._buckets[key] = TokenBucket(self._rate, self._burst)
                if len(self._buckets) > self._size:
                    self._buckets.popitem(last=False)
            else:
                self._buckets.move_to_end(key)
            return bucket.take(now)


def lower_priority(nice: int) -> None:
    """Raise the calling thread's nice value by `nice` (Linux: setpriority on a thread id acts
    on that thread alone); elsewhere, or if refused, nothing."""
    if nice <= 0:
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
    except (AttributeError, OSError):
        pass
