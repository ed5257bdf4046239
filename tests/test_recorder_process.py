"""The recorder process: same file as in-process, lossless back-pressure, counts, failures,
the end of the stepping process, SIGINT. Synthetic data (orchestrator.recording_bench)."""

from __future__ import annotations

import contextlib
import os
import pickle
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from orchestrator.indices import IndexCalculator
from orchestrator.recorder_client import RecorderError
from orchestrator.recording import Recorder, read_json_metadata, recover
from orchestrator.recording_bench import STATIC_WHEEL_LOAD_N, synthetic_step

DT_NS = 10_000_000
SCENARIO = {"run": {"speed_kmh": 72.0, "communication_step_s": DT_NS * 1e-9,
                    "track_length_m": 300.0}}
N_TOPICS = 19


def new_recorder(path: Path, **kwargs: Any) -> Recorder:
    calc = IndexCalculator(DT_NS * 1e-9, 20.0, np.full((4, 2), STATIC_WHEEL_LOAD_N))
    return Recorder(path, scenario=SCENARIO, modal={"modes": []}, versions={"t": "1"},
                    index_calculator=calc, **kwargs)


def record(rec: Recorder, steps: range, contact_of: Any = None) -> None:
    for k in steps:
        outputs, contact = synthetic_step(k, DT_NS * 1e-9)
        if contact_of is not None:
            contact = contact_of(contact)
        rec.record_step(k, k * DT_NS, outputs, contact,
                        {"exchange_rtt_us": 10.0 + k, "iterations": 1 + k % 2})


def messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_process_and_in_process_write_the_same_file_content(tmp_path: Path) -> None:
    runs = {}
    for name, kwargs in (("process", {}), ("caller", {"background": False})):
        rec = new_recorder(tmp_path / f"{name}.mcap", **kwargs)
        record(rec, range(250))
        summary_mid_run = rec.indices_summary()
        rec.close({"status": "completed"})
        runs[name] = (messages(tmp_path / f"{name}.mcap"), summary_mid_run,
                      read_json_metadata(tmp_path / f"{name}.mcap"), rec)
    (m_p, s_p, meta_p, rec_p), (m_c, s_c, meta_c, _) = runs["process"], runs["caller"]
    assert m_p == m_c and len(m_p) == 250 * N_TOPICS
    assert s_p == s_c and s_p["steps"] == 250
    assert meta_p == meta_c
    assert rec_p.message_count == 250 * N_TOPICS and rec_p.indices.summary() == s_c
    stats = rec_p.stats
    assert (stats.steps, stats.messages) == (250, 250 * N_TOPICS)
    assert stats.recorder_peak_rss_mb is not None and stats.recorder_peak_rss_mb > 0


def test_a_forked_and_a_spawned_recorder_process_write_the_same_file_content(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the fork must hold none of this process's other descriptors: a pipe's write end kept
    # open in the child would keep its reader from ever seeing EOF
    read_end, write_end = os.pipe()
    got = {}
    try:
        for start in ("fork", "spawn"):
            monkeypatch.setenv("RAILCOSIM_RECORDER_START", start)
            rec = new_recorder(tmp_path / f"{start}.mcap")
            record(rec, range(120))
            pid = rec.recorder_pid
            assert pid is not None and pid != os.getpid()
            held = {os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")}
            assert os.readlink(f"/proc/self/fd/{write_end}") not in held
            rec.close({"status": "completed"})
            got[start] = (messages(tmp_path / f"{start}.mcap"),
                          read_json_metadata(tmp_path / f"{start}.mcap"))
    finally:
        os.close(read_end)
        os.close(write_end)
    assert got["fork"] == got["spawn"] and len(got["fork"][0]) == 120 * N_TOPICS


def test_a_full_ring_makes_record_step_wait_and_loses_nothing(tmp_path: Path) -> None:
    rec = new_recorder(tmp_path / "small.mcap", ring_slots=2)
    record(rec, range(300))  # far faster than the recorder: the ring is full most of the time
    rec.close()
    assert rec.stats.ring_full_waits > 0 and rec.stats.ring_full_wait_s > 0.0
    got = messages(tmp_path / "small.mcap")
    assert len(got) == 300 * N_TOPICS
    times = sorted({t for topic, t, _ in got if topic == "/cosim/step"})
    assert times == [k * DT_NS for k in range(300)]


def test_unusual_array_types_are_converted_like_in_process(tmp_path: Path) -> None:
    def odd(contact: Any) -> Any:
        contact.saturation = contact.saturation.astype(np.float32)
        contact.in_contact = contact.in_contact.astype(float)  # 0/1 floats
        contact.rail_rate = contact.rail_rate.tolist()
        return contact

    for name, kwargs in (("process", {}), ("caller", {"background": False})):
        rec = new_recorder(tmp_path / f"{name}.mcap", **kwargs)
        record(rec, range(20), odd)
        rec.close()
    assert messages(tmp_path / "process.mcap") == messages(tmp_path / "caller.mcap")


def test_flush_puts_every_step_handed_over_in_the_file(tmp_path: Path) -> None:
    rec = new_recorder(tmp_path / "f.mcap", flush_every_s=100.0)
    record(rec, range(40))
    rec.flush()
    part = tmp_path / "copy.part"
    part.write_bytes(rec.part_path.read_bytes())
    rec.close()
    assert recover(part, tmp_path / "copy.mcap") == 40 * N_TOPICS


def test_index_calculator_survives_pickling() -> None:
    calc = IndexCalculator(DT_NS * 1e-9, 20.0)
    copy = pickle.loads(pickle.dumps(calc))
    for k in range(30):
        outputs, contact = synthetic_step(k, DT_NS * 1e-9)
        calc.step(outputs, contact)
        copy.step(outputs, contact)
    np.testing.assert_array_equal(copy.values, calc.values)
    assert copy.summary() == calc.summary()


def test_an_error_in_the_recorder_process_reaches_the_caller(tmp_path: Path) -> None:
    # the recorder process inherits a file-size limit: its writes fail with EFBIG
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, hard))
    try:
        rec = new_recorder(tmp_path / "big.mcap", chunk_size=64 * 1024, ring_slots=16)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    with pytest.raises(RecorderError, match="File too large") as info:
        record(rec, range(100_000))
    assert "OSError" in str(info.value.__cause__)
    with pytest.raises(RecorderError, match="File too large"):
        record(rec, range(100_000, 100_001))
    with pytest.raises(RecorderError, match="File too large"):
        rec.close()
    assert rec.part_path.exists() and not rec.path.exists()


def test_a_dead_recorder_process_is_reported(tmp_path: Path) -> None:
    rec = new_recorder(tmp_path / "dead.mcap", ring_slots=4)
    record(rec, range(5))
    assert rec.recorder_pid is not None
    os.kill(rec.recorder_pid, signal.SIGKILL)
    with pytest.raises(RecorderError, match="ended unexpectedly"):
        record(rec, range(5, 1000))  # raises once the ring is full at the latest
    with pytest.raises(RecorderError):
        rec.close()


def test_the_recorder_process_ignores_sigint(tmp_path: Path) -> None:
    rec = new_recorder(tmp_path / "int.mcap")
    record(rec, range(10))
    assert rec.recorder_pid is not None
    os.kill(rec.recorder_pid, signal.SIGINT)  # as a Ctrl-C to the whole process group would
    time.sleep(0.2)
    record(rec, range(10, 20))
    rec.close()
    assert len(messages(rec.path)) == 20 * N_TOPICS


STEPPER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import numpy as np
    from orchestrator.indices import IndexCalculator
    from orchestrator.recording import Recorder
    from orchestrator.recording_bench import STATIC_WHEEL_LOAD_N, synthetic_step

    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), STATIC_WHEEL_LOAD_N))
    rec = Recorder(Path(sys.argv[1]), scenario={}, modal={}, versions={"child": "1"},
                   index_calculator=calc, flush_every_s=100.0)
    data = [synthetic_step(k) for k in range(100)]
    for k in range(int(sys.argv[2])):
        outputs, contact = data[k % 100]
        rec.record_step(k, k * 1_000_000, outputs, contact, {"exchange_rtt_us": 1.0})
    os.kill(os.getpid(), signal.SIGKILL)  # no close(): the recorder must notice
""")


@pytest.mark.integration
def test_the_recorder_finishes_the_part_file_when_the_stepping_process_dies(tmp_path: Path) -> None:
    path = tmp_path / "orphan.mcap"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    steps = 700  # never flushed by time (100 s): everything comes from the drain at the end
    proc = subprocess.run([sys.executable, "-c", STEPPER, str(path), str(steps)], env=env,
                          timeout=120)
    assert proc.returncode == -signal.SIGKILL
    part = path.with_suffix(".mcap.part")
    meta: dict[str, Any] = {}
    deadline = time.monotonic() + 60
    while "summary" not in meta and time.monotonic() < deadline:
        time.sleep(0.1)
        with contextlib.suppress(Exception):  # not finished yet
            meta = read_json_metadata(part)
    assert meta["summary"]["status"] == "aborted" and "without" in meta["summary"]["error"]
    assert meta["indices"]["steps"] == steps
    assert not path.exists()  # only close() gives a recording its final name
    assert len(messages(part)) == steps * N_TOPICS  # a finished, indexed file: every step
    assert recover(part, tmp_path / "recovered.mcap") == steps * N_TOPICS
