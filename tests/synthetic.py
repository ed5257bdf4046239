"""A synthetic step for the recording and index tests: every number of it differs."""

from __future__ import annotations

from typing import Any

import numpy as np

from track_service.result import ARRAY_FIELDS, ContactResult

STATIC_WHEEL_LOAD_N = 95_000.0


def synthetic_step(k: int, dt_s: float = 0.01) -> tuple[np.ndarray, ContactResult]:
    """Outputs and a contact of step k whose every number differs (a sine per value)."""
    t = k * dt_s
    outputs = 1e-3 * np.sin(2.0 * np.pi * (1.0 + 0.1 * np.arange(75)) * t + np.arange(75))
    fields: dict[str, Any] = {}
    for i, (name, shape) in enumerate(ARRAY_FIELDS.items()):
        size = int(np.prod(shape))
        wave = np.sin(2.0 * np.pi * 0.5 * t + i + np.arange(size)).reshape(shape)
        fields[name] = STATIC_WHEEL_LOAD_N * (1.0 + 0.1 * wave) if name == "normal_force_N" else wave
    fields["in_contact"] = np.ones((4, 2), bool)
    fields["in_contact"][k % 4, k % 2] = k % 3 != 0
    return outputs, ContactResult(step=k, time_s=t, end_time_s=t + dt_s, **fields)
