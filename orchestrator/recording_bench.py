"""Cost of the recording per communication step, on synthetic data (no FMU, no Zenoh).

    .venv/bin/python -m orchestrator.recording_bench [--steps N] [--slow-append]

Measures wall time of `Recorder.record_step` over a run (periodic flushes, chunk compression and
indexes included; the final `close` is reported apart) and the file size. Not a test: timings
depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.indices import IndexCalculator
from track_service.result import ContactResult

STATIC_WHEEL_LOAD_N = 94_600.0


def synthetic_step(step: int, dt_s: float = 1e-3) -> tuple[np.ndarray, ContactResult]:
    """Plausible, deterministic vehicle outputs and contact for step `step` (a few harmonics)."""
    t = step * dt_s
    phase = np.arange(25) * 0.37
    omega = 2.0 * np.pi * (1.0 + 0.3 * np.arange(25))
    amp = np.full(25, 1e-3)
    disp = amp * np.sin(omega * t + phase)
    rate = amp * omega * np.cos(omega * t + phase)
    accel = -amp * omega**2 * np.sin(omega * t + phase)
    outputs = np.concatenate((disp, rate, accel))
    w = 2.0 * np.pi * 3.0 * t + np.arange(8).reshape(4, 2)
    q = STATIC_WHEEL_LOAD_N * (1.0 + 0.1 * np.sin(w))
    y = 5e3 * np.sin(w + 0.5)
    zeros44 = np.zeros((4, 4))
    contact = ContactResult(
        step=step, time_s=t, end_time_s=t + dt_s,
        normal_force_N=q, longitudinal_force_N=2e3 * np.cos(w), lateral_force_N=y,
        spin_moment_Nm=10.0 * np.sin(w), creepage_longitudinal=1e-4 * np.cos(w),
        creepage_lateral=2e-4 * np.sin(w), creepage_spin_per_m=1e-3 * np.sin(w),
        semi_axis_a_m=np.full((4, 2), 6.1e-3), semi_axis_b_m=np.full((4, 2), 4.3e-3),
        saturation=0.1 + 0.05 * np.sin(w), in_contact=np.ones((4, 2), dtype=bool),
        generalized_force=np.column_stack((q.sum(axis=1), y.sum(axis=1), 1e3 * np.sin(w[:, 0]),
                                           5e2 * np.cos(w[:, 0]))),
        stiffness_jacobian=np.zeros((4, 4, 4)), damping_jacobian=np.zeros((4, 4, 4)),
        irregularity_m=1e-3 * np.sin(np.stack((w, w + 1.0), axis=-1)),
        rail_offset=zeros44, rail_rate=zeros44,
    )
    return outputs, contact


def recording_bench(steps: int = 5000, dt_s: float = 1e-3, speed_mps: float = 60 / 3.6,
                    fast_append: bool = True, background: bool = True,
                    directory: Path | None = None) -> dict[str, Any]:
    """Record `steps` synthetic steps; return µs per record_step and bytes per 1000 steps.

    us_per_step_*: wall time inside record_step (the simulation loop's cost); us_total_per_step:
    wall time of all steps plus close (the writer thread drained); cpu_us_per_step: process CPU
    time (both threads) per step, i.e. what the recording costs the machine.
    """
    from orchestrator.recording import Recorder

    distinct = min(steps, 1000)  # data made up front, so only the recording is timed
    data = [synthetic_step(k, dt_s) for k in range(distinct)]
    cosim = {"exchange_rtt_us": 120.0, "fmu_step_us": 35.0, "interface_residual": 1e-9,
             "iterations": 1}
    scenario = {"run": {"speed_kmh": speed_mps * 3.6, "communication_step_s": dt_s,
                        "track_length_m": 300.0}}
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        path = Path(tmp) / "bench.mcap"
        calc = IndexCalculator(dt_s, speed_mps, np.full((4, 2), STATIC_WHEEL_LOAD_N))
        rec = Recorder(path, scenario=scenario, modal={"modes": []}, versions={"bench": "1"},
                       index_calculator=calc, fast_append=fast_append, background=background)
        per_step = np.empty(steps)
        clock = time.perf_counter_ns
        start = clock()
        cpu_start = time.process_time_ns()
        for k in range(steps):
            outputs, contact = data[k % distinct]
            t0 = clock()
            rec.record_step(k, (k + 1) * round(dt_s * 1e9), outputs, contact, cosim,
                            track_position_m=speed_mps * k * dt_s)
            per_step[k] = clock() - t0
        loop_ns = clock() - start
        t0 = clock()
        rec.close({"bench": True})
        close_ns = clock() - t0
        cpu_ns = time.process_time_ns() - cpu_start
        size = path.stat().st_size
        messages = rec.message_count
    return {
        "steps": steps,
        "fast_append": fast_append,
        "background": background,
        "us_per_step_mean": per_step.mean() / 1e3,
        "us_per_step_median": float(np.median(per_step)) / 1e3,
        "us_per_step_p99": float(np.percentile(per_step, 99)) / 1e3,
        "us_total_per_step": (loop_ns + close_ns) / steps / 1e3,
        "cpu_us_per_step": cpu_ns / steps / 1e3,
        "close_ms": close_ns / 1e6,
        "messages": messages,
        "file_bytes": size,
        "bytes_per_1000_steps": size / steps * 1000,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--slow-append", action="store_true",
                        help="use the public Writer.add_message for comparison")
    parser.add_argument("--sync", action="store_true",
                        help="write and compress in the calling thread (no writer thread)")
    args = parser.parse_args(argv)
    result = recording_bench(args.steps, fast_append=not args.slow_append,
                             background=not args.sync)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
