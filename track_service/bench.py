"""Micro-benchmark of one contact evaluation (all 8 wheels, forces and Jacobians).

    .venv/bin/python -m track_service.bench

prints the median µs per call of `TrackModel.evaluate` (the whole step: irregularities, rail
offsets, contact, ContactResult) and of `ContactModel.evaluate` alone, on a harmonic track and a
stochastic one, plus the cost of one elementary numpy operation on this machine for scale.
Timing lives here, never in the tests.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from track_service.model import TrackModel

HARMONIC: dict[str, Any] = {
    "speed_mps": 30.0,
    "track": {
        "vertical": {"amplitude_m": 0.01, "wavelength_m": 7.5, "lag_deg": 90.0},
        "lateral": {"amplitude_m": 0.004, "wavelength_m": 18.234},
    },
}
STOCHASTIC: dict[str, Any] = {
    "speed_mps": 30.0,
    "track": {"stochastic": {"spectrum": "fra", "track_class": 5, "seed": 1}},
}


def _median_us(call: Callable[[int], object], repeats: int = 15, number: int = 200) -> float:
    """Median over `repeats` batches of the mean µs of `number` calls."""
    batches = []
    for r in range(repeats):
        t0 = time.perf_counter()
        for i in range(number):
            call(r * number + i)
        batches.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(batches)


def _state(model: TrackModel, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Static pose plus small motions: all wheels in contact, creep partly saturated."""
    rng = np.random.default_rng(seed)
    q = model.static_relative_displacement() + rng.standard_normal((4, 4)) * [1e-6, 1e-3, 1e-5, 1e-3]
    qd = rng.standard_normal((4, 4)) * [0.01, 0.05, 0.01, 0.02]
    return q, qd


def contact_call_us(config: dict[str, Any] | None = None) -> float:
    """Median µs of one `TrackModel.evaluate` (the call the track service makes every step),
    for wheelsets riding on the rails at t = 1 s (communication step 1 ms)."""
    model = TrackModel.from_config(config or HARMONIC)
    dq, dv = _state(model)
    offset, rate = model.rail_motion(1.0)
    q, qd = offset + dq, rate + dv
    return _median_us(lambda i: model.evaluate(i, 1.0, 1.001, q, qd))


def contact_kernel_us(config: dict[str, Any] | None = None) -> float:
    """Median µs of `ContactModel.evaluate` alone (no track, no ContactResult)."""
    model = TrackModel.from_config(config or HARMONIC)
    q, qd = _state(model)
    cm, v = model.contact_model, model.speed_mps
    yaw = qd[:, 3]
    return _median_us(lambda i: cm.evaluate(q, qd, yaw, v))


def numpy_op_us() -> float:
    """Median µs of one elementwise numpy multiplication of two (4, 2) arrays (the unit of cost)."""
    a = np.ones((4, 2))
    return _median_us(lambda i: a * a, number=2000)


def main() -> None:
    print(f"one numpy op on a (4, 2) array:        {numpy_op_us():7.2f} µs")
    print(f"ContactModel.evaluate, harmonic track:  {contact_kernel_us():7.1f} µs")
    print(f"TrackModel.evaluate, harmonic track:    {contact_call_us():7.1f} µs")
    print(f"TrackModel.evaluate, stochastic track:  {contact_call_us(STOCHASTIC):7.1f} µs")


if __name__ == "__main__":
    main()
