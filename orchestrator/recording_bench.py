"""Cost of the recording per communication step, on synthetic data (no FMU, no Zenoh).

    .venv/bin/python -m orchestrator.recording_bench [--steps N] [--pause-us US]
        [--thread | --sync] [--slow-append]

Where the recording runs: by default in the recorder process (the stepping process only copies
each step into the shared-memory ring), `--thread` on a worker thread of the stepping process,
`--sync` all in the caller. `--pause-us` busy-waits that long between steps, as the simulation
would: with 0 the loop outruns the recorder, so record_step then measures the recorder's
throughput (the ring is full; waits are counted), with a pause of a real step it measures what a
step costs the stepping process. Also reported: CPU of the stepping process per step (pause
excluded) and of the recorder process, peak RSS of both, file size. Not a test: timings depend
on the machine.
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
from track_service.result import BUFFER_SIZE, FIELD_SLICES, ContactResult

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
    fields = dict(
        normal_force_N=q, longitudinal_force_N=2e3 * np.cos(w), lateral_force_N=y,
        spin_moment_Nm=10.0 * np.sin(w), creepage_longitudinal=1e-4 * np.cos(w),
        creepage_lateral=2e-4 * np.sin(w), creepage_spin_per_m=1e-3 * np.sin(w),
        semi_axis_a_m=np.full((4, 2), 6.1e-3), semi_axis_b_m=np.full((4, 2), 4.3e-3),
        saturation=0.1 + 0.05 * np.sin(w), in_contact=np.ones((4, 2)),
        generalized_force=np.column_stack((q.sum(axis=1), y.sum(axis=1), 1e3 * np.sin(w[:, 0]),
                                           5e2 * np.cos(w[:, 0]))),
        stiffness_jacobian=np.zeros((4, 4, 4)), damping_jacobian=np.zeros((4, 4, 4)),
        irregularity_m=1e-3 * np.sin(np.stack((w, w + 1.0), axis=-1)),
        rail_offset=zeros44, rail_rate=zeros44,
    )
    # one buffer with every field a view of it, as the contact kernel and the wire decoder make
    buffer = np.empty(BUFFER_SIZE)
    for name, where in FIELD_SLICES.items():
        buffer[where] = fields[name].reshape(-1)
    contact = ContactResult.from_buffer(step, t, t + dt_s, buffer, np.ones((4, 2), dtype=bool))
    return outputs, contact


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def recording_bench(steps: int = 5000, dt_s: float = 1e-3, speed_mps: float = 60 / 3.6,
                    fast_append: bool = True, background: bool = True, process: bool = True,
                    pause_s: float = 0.0, directory: Path | None = None) -> dict[str, Any]:
    """Record `steps` synthetic steps; return µs per record_step, CPU, memory, bytes.

    us_per_step_*: wall time inside record_step (the stepping process's cost, waits for a full
    ring included); us_total_per_step: wall time of all record_steps plus close, pauses
    excluded; stepping_cpu_us_per_step: CPU time of the stepping process (all its threads) per
    step, pauses excluded; recorder_cpu_us_per_step: the recorder process's (process mode).
    """
    from orchestrator.mcap_run import peak_rss_mb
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
                       index_calculator=calc, fast_append=fast_append, background=background,
                       process=process)
        per_step = np.empty(steps)
        clock, cpu = time.perf_counter_ns, time.process_time_ns
        pause_cpu_ns = 0
        cpu_start = cpu()
        for k in range(steps):
            outputs, contact = data[k % distinct]
            t0 = clock()
            rec.record_step(k, (k + 1) * round(dt_s * 1e9), outputs, contact, cosim,
                            track_position_m=speed_mps * k * dt_s)
            per_step[k] = clock() - t0
            if pause_s:
                c0 = cpu()
                _busy(pause_s)
                pause_cpu_ns += cpu() - c0
        t0 = clock()
        rec.close({"bench": True})
        close_ns = clock() - t0
        cpu_ns = cpu() - cpu_start - pause_cpu_ns
        size = path.stat().st_size
        stats = rec.stats
    return {
        "steps": steps,
        "mode": "sync" if not background else ("process" if process else "thread"),
        "fast_append": fast_append,
        "pause_us": pause_s * 1e6,
        "us_per_step_mean": per_step.mean() / 1e3,
        "us_per_step_median": float(np.median(per_step)) / 1e3,
        "us_per_step_p99": float(np.percentile(per_step, 99)) / 1e3,
        "us_total_per_step": (per_step.sum() + close_ns) / steps / 1e3,
        "stepping_cpu_us_per_step": cpu_ns / steps / 1e3,
        "recorder_cpu_us_per_step": (None if stats.recorder_cpu_s is None
                                     else stats.recorder_cpu_s / steps * 1e6),
        "ring_full_waits": stats.ring_full_waits,
        "ring_full_wait_s": stats.ring_full_wait_s,
        "close_ms": close_ns / 1e6,
        "messages": stats.messages,
        "stepping_peak_rss_mb": peak_rss_mb(),
        "recorder_peak_rss_mb": stats.recorder_peak_rss_mb,
        "file_bytes": size,
        "bytes_per_1000_steps": size / steps * 1000,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--pause-us", type=float, default=0.0,
                        help="busy wait between steps, as the simulation would (µs)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--thread", action="store_true",
                       help="record on a worker thread of this process (no recorder process)")
    where.add_argument("--sync", action="store_true",
                       help="record in the calling thread (no process, no thread)")
    parser.add_argument("--slow-append", action="store_true",
                        help="use the public Writer.add_message for comparison")
    args = parser.parse_args(argv)
    result = recording_bench(args.steps, fast_append=not args.slow_append,
                             background=not args.sync, process=not args.thread,
                             pause_s=args.pause_us * 1e-6)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
