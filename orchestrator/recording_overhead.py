"""What recording adds to a real run: µs per step of the run loop without and with recording.

    .venv/bin/python -m orchestrator.recording_overhead [--rounds 8] [--modes bare,process,thread]
        [--warm] [--transport direct] [--set KEY=VALUE ...]

Modes: `bare` (no recording), `process` (the recorder process, the default of `Recorder`),
`thread` (`Recorder(process=False)`: the engine on a worker thread of the stepping process).
A round is one run of each mode, back to back. By default each run is a process of its own
(`--one MODE`), as `railcosim run` is; `--warm` runs them all in this process after one warm-up
run per mode (JIT and file caches warm, the order of the modes alternating), which is the
steady state of a long run. On a shared machine a round during which other processes used more
than 5 % of a CPU is discarded (Linux /proc/stat) and run again, up to `--attempts` rounds.
Default scenario: the issue's, `default` with run.track_length_m=100,
communication_step_s=0.005, substeps=25. Not a test: timings depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DEFAULT_SET = ("run.track_length_m=100", "run.communication_step_s=0.005", "run.substeps=25")
MODES = ("bare", "process", "thread")
BUSY_LIMIT = 0.05  # CPUs other processes may use during a round that is kept


def _instrument() -> dict[str, Any]:
    """Wrap the Recorder (once per process): its mode from `seen["mode"]`, record_step timed.

    run.py has no option for where the recording runs, so the bench wraps the Recorder."""
    import orchestrator.recording as recording

    seen: dict[str, Any] = {"mode": "process", "ns": 0, "calls": 0}
    base_init, base_step = recording.Recorder.__init__, recording.Recorder.record_step

    def init(self: Any, *args: Any, **kwargs: Any) -> None:
        base_init(self, *args, **kwargs, process=seen["mode"] != "thread")
        seen["recorder"] = self

    def record_step(self: Any, *args: Any, **kwargs: Any) -> None:
        t0 = time.perf_counter_ns()
        base_step(self, *args, **kwargs)
        seen["ns"] += time.perf_counter_ns() - t0
        seen["calls"] += 1

    recording.Recorder.__init__ = init  # type: ignore[method-assign]
    recording.Recorder.record_step = record_step  # type: ignore[method-assign]
    return seen


def run_one(mode: str, transport: str, overrides: Sequence[str], out: Path,
            seen: dict[str, Any]) -> dict[str, Any]:
    """One run in this process (instrumented by `_instrument`)."""
    from orchestrator.mcap_run import peak_rss_mb
    from orchestrator.run import RunOptions, execute

    seen.update(mode=mode, ns=0, calls=0)
    result = execute(RunOptions("default", list(overrides), out=out, force=True,
                                transport=transport, progress=False, record=mode != "bare"))
    row: dict[str, Any] = {"mode": mode, "status": result.status, "steps": result.steps_done,
                           "loop_us_per_step": result.loop_s / result.steps_done * 1e6,
                           "stepping_peak_rss_mb": peak_rss_mb()}
    if mode != "bare":
        stats = seen["recorder"].stats
        row.update(record_step_us=seen["ns"] / seen["calls"] / 1e3,
                   file_mb=out.stat().st_size / 1e6, ring_full_waits=stats.ring_full_waits,
                   ring_full_wait_s=stats.ring_full_wait_s,
                   recorder_cpu_us_per_step=(None if stats.recorder_cpu_s is None
                                             else stats.recorder_cpu_s / result.steps_done * 1e6),
                   recorder_peak_rss_mb=stats.recorder_peak_rss_mb)
    return row


def _cpu_jiffies() -> tuple[int, int]:
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    return sum(values), values[3] + values[4]  # all, idle + iowait


def _round(modes: Sequence[str], transport: str, overrides: Sequence[str], directory: Path,
           seen: dict[str, Any] | None) -> tuple[list[dict[str, Any]], float]:
    """One run per mode (here if `seen`, else each in a new process); returns the rows and the
    CPUs other processes used meanwhile."""
    total0, idle0 = _cpu_jiffies()
    self0, children0 = (resource.getrusage(resource.RUSAGE_SELF),
                        resource.getrusage(resource.RUSAGE_CHILDREN))
    wall0 = time.perf_counter()
    rows = []
    for mode in modes:
        out = directory / f"{mode}.mcap"
        if seen is not None:
            rows.append(run_one(mode, transport, overrides, out, seen))
            continue
        proc = subprocess.run([sys.executable, "-m", "orchestrator.recording_overhead", "--one",
                               mode, "--transport", transport, "--out", str(out),
                               *(a for o in overrides for a in ("--set", o))],
                              capture_output=True, text=True, check=True)
        rows.append(json.loads(proc.stdout))
    total1, idle1 = _cpu_jiffies()
    self1, children1 = (resource.getrusage(resource.RUSAGE_SELF),
                        resource.getrusage(resource.RUSAGE_CHILDREN))
    busy_s = ((total1 - total0) - (idle1 - idle0)) / os.sysconf("SC_CLK_TCK")
    ours_s = sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime
                 for a, b in ((self0, self1), (children0, children1)))
    return rows, (busy_s - ours_s) / (time.perf_counter() - wall0)


def summarise(rounds: list[list[dict[str, Any]]]) -> dict[str, Any]:
    by_mode: dict[str, list[dict[str, Any]]] = {}
    for rows in rounds:
        for row in rows:
            by_mode.setdefault(row["mode"], []).append(row)
    out: dict[str, Any] = {"rounds": len(rounds)}
    bare = [r["loop_us_per_step"] for r in by_mode.get("bare", [])]
    for mode, rows in by_mode.items():
        loop = [r["loop_us_per_step"] for r in rows]
        entry: dict[str, Any] = {"loop_us_per_step": [round(x, 1) for x in loop],
                                 "loop_median": statistics.median(loop), "loop_min": min(loop)}
        if mode != "bare" and bare:
            per_round = [100.0 * (x / b - 1.0) for x, b in zip(loop, bare, strict=True)]
            entry["overhead_pct_per_round"] = [round(x, 1) for x in per_round]
            entry["overhead_pct_median"] = statistics.median(per_round)
            entry["overhead_pct_of_minima"] = 100.0 * (min(loop) / min(bare) - 1.0)
        for key in ("record_step_us", "recorder_cpu_us_per_step", "recorder_peak_rss_mb",
                    "stepping_peak_rss_mb", "file_mb", "ring_full_waits"):
            values = [r[key] for r in rows if r.get(key) is not None]
            if values:
                entry[f"{key}_median"] = statistics.median(values)
        out[mode] = entry
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--attempts", type=int, default=100)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--warm", action="store_true",
                        help="all runs in this process after a warm-up run per mode")
    parser.add_argument("--transport", default="direct", choices=("direct", "zenoh"))
    parser.add_argument("--set", dest="overrides", action="append", default=None)
    parser.add_argument("--one", choices=MODES, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    overrides = args.overrides or list(DEFAULT_SET)
    if args.one:
        print(json.dumps(run_one(args.one, args.transport, overrides, args.out, _instrument())))
        return
    modes = args.modes.split(",")
    kept: list[list[dict[str, Any]]] = []
    seen = _instrument() if args.warm else None
    with tempfile.TemporaryDirectory() as tmp:
        if seen is not None:
            _round(modes, args.transport, overrides, Path(tmp), seen)  # warm-up
        for attempt in range(args.attempts):
            order = modes if attempt % 2 == 0 or seen is None else modes[::-1]
            rows, others = _round(order, args.transport, overrides, Path(tmp), seen)
            print(f"round: other processes used {others:.2f} CPUs"
                  f"{'' if others <= BUSY_LIMIT else ' (discarded)'}", file=sys.stderr)
            if others <= BUSY_LIMIT:
                kept.append(rows)
            if len(kept) >= args.rounds:
                break
    print(json.dumps({"transport": args.transport, "overrides": overrides, "warm": args.warm,
                      **summarise(kept)}, indent=2))


if __name__ == "__main__":
    main()
