"""The MCAP recording of a run: every signal of every communication step (docs/recording.md).

One file, JSON messages with `jsonschema` schemas (one schema record per message type), log_time
= publish_time = simulation time in integer ns (epoch = simulation start), zstd chunks, summary,
statistics and all indexes. The file is written as `<path>.part` and renamed to `<path>` by
`close()`; a flush every `flush_every_s` of simulated time bounds what a killed run loses, and
`recover()` turns such a `.part` file into a valid indexed MCAP.

Where the work happens: by default in a recorder process (recorder_client, recorder_process): the
stepping process checks each step and copies its raw numbers into a shared-memory ring
(step_ring); the recorder process computes the indices, formats, compresses and writes
(mcap_run). `process=False` runs the same engine on a worker thread of this process,
`background=False` in the caller's thread.

Metadata records (MCAP metadata maps are str → str):
  versions   the given str → str map as it is;
  scenario, modal, indices, summary   each top-level key → the JSON text of its value
             (`read_json_metadata` decodes them).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
import orjson
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from orchestrator.indices import IndexCalculator
from orchestrator.mcap_run import (
    MESSAGES_PER_STEP,
    N_OUTPUTS,
    McapRun,
    RunConfig,
    RunReport,
    json_metadata,
)
from orchestrator.recorder_client import DEFAULT_SLOTS, RecorderProcess
from orchestrator.scene import DEFAULT_GEOMETRY, SceneGeometry
from orchestrator.version import package_version
from track_service.result import ContactResult, ContactValues

__all__ = ["Recorder", "RecordingStats", "json_metadata", "read_json_metadata", "recover"]

JSON_METADATA = ("scenario", "modal", "indices", "summary")


def read_json_metadata(path: Path) -> dict[str, dict[str, Any]]:
    """Every metadata record of a recording, JSON-valued records decoded."""
    out: dict[str, dict[str, Any]] = {}
    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            data = dict(record.metadata)
            if record.name in JSON_METADATA:
                out[record.name] = {k: orjson.loads(v) for k, v in data.items()}
            else:
                out[record.name] = data
    return out


def _scenario_get(scenario: Mapping[str, Any], dotted: str) -> Any:
    node: Any = scenario
    for key in dotted.split("."):
        if not isinstance(node, Mapping) or key not in node:
            return None
        node = node[key]
    return node


def _default_index_calculator(scenario: Mapping[str, Any]) -> IndexCalculator:
    dt = _scenario_get(scenario, "run.communication_step_s")
    speed_kmh = _scenario_get(scenario, "run.speed_kmh")
    if dt is None or speed_kmh is None:
        raise ValueError("Recorder needs index_calculator=..., or a scenario with "
                         "run.communication_step_s and run.speed_kmh to build one")
    return IndexCalculator(float(dt), float(speed_kmh) / 3.6)


def _check_cosim(cosim: Mapping[str, Any]) -> frozenset[str]:
    for key, value in cosim.items():
        if key in ("step", "time") or not isinstance(value, int | float | np.integer | np.floating):
            raise ValueError(f"/cosim/step field {key!r}={value!r}: expected a number under "
                             "a name other than 'step' or 'time'")
    return frozenset(cosim)


@dataclass
class RecordingStats:
    """What was handed over (counted: close() checks the file has all of it) and what it cost."""

    steps: int  # steps handed over by record_step
    messages: int
    ring_full_waits: int  # record_step calls that found the recorder's ring full and waited
    ring_full_wait_s: float  # the time they waited in all
    # the recorder process after close (None before, and in-process): peak RSS, CPU time spent
    # recording (from its start-up, imports excluded, to the end of the file)
    recorder_peak_rss_mb: float | None
    recorder_cpu_s: float | None


class StartedRecorder:
    """A recorder process and its `.part` file, made before the `Recorder` that configures it.
    A run makes it first (`Recorder.start_process`), before its FMU, modal analysis and Zenoh
    session: forked, the child then inherits no Zenoh threads (in a command-line run); spawned,
    its imports (~0.25 s of CPU) overlap the set-up instead of the first steps. `Recorder(...,
    started=this)` takes it over (a Recorder without one makes its own); `cancel()` stops it and
    removes the `.part` file and the directories made for it (a run that fails before its first
    step writes nothing)."""

    def __init__(self, path: Path, ring_slots: int = DEFAULT_SLOTS) -> None:
        self.path = Path(path)
        self.part_path = _part_path(self.path)
        # the directories made, deepest first: removed again by cancel() if still empty
        file, self._made_dirs = _open_part(self.path)
        self.engine: RecorderProcess | None = RecorderProcess(file, ring_slots)

    def take(self) -> RecorderProcess:
        if self.engine is None:
            raise RuntimeError("this recorder process was taken or cancelled already")
        engine, self.engine = self.engine, None
        return engine

    def cancel(self) -> None:
        """Stop the process and remove what it was given; nothing once a Recorder took it."""
        if self.engine is None:
            return
        self.take().abandon()
        self.part_path.unlink(missing_ok=True)
        for d in self._made_dirs:
            try:
                d.rmdir()
            except OSError:  # not empty (someone else's) or gone
                break


def _part_path(path: Path) -> Path:
    return path.with_suffix(path.suffix + ".part")


def _open_part(path: Path) -> tuple[BinaryIO, list[Path]]:
    """The recording's `.part` file, open for writing (its engine owns and closes it), and the
    directories made for it, deepest first."""
    missing = [d for d in (path.parent, *path.parent.parents) if not d.exists()]
    path.parent.mkdir(parents=True, exist_ok=True)
    return open(_part_path(path), "wb"), missing


class Recorder:
    """Writes one run to one MCAP file. Use as a context manager or call `close()`."""

    @staticmethod
    def start_process(path: Path, ring_slots: int = DEFAULT_SLOTS) -> StartedRecorder | None:
        """Start the recorder process for `path` ahead of the Recorder (None where recordings
        are written in this process: not POSIX)."""
        return StartedRecorder(path, ring_slots) if os.name == "posix" else None

    def __init__(
        self,
        path: Path,
        *,
        scenario: dict,
        modal: dict,
        versions: dict[str, str],
        wheelset_x_m: Sequence[float] = (8.8, 6.2, -6.2, -8.8),
        flush_every_s: float = 1.0,
        index_calculator: IndexCalculator | None = None,
        motion_scale: float = 1.0,
        geometry: SceneGeometry = DEFAULT_GEOMETRY,
        chunk_size: int = 1024 * 1024,
        fast_append: bool = True,
        background: bool = True,
        process: bool = True,
        ring_slots: int = DEFAULT_SLOTS,
        live_port: int | None = None,
        started: StartedRecorder | None = None,
    ) -> None:
        """`index_calculator` defaults to one built from scenario run.communication_step_s and
        run.speed_kmh (static wheel loads from the first step). `motion_scale` exaggerates the
        DOFs in /tf for viewing only. `fast_append=False` forces the public Writer.add_message.

        Where the work runs: `process=True` (default) in a recorder process fed through a ring of
        `ring_slots` steps; `process=False` on a worker thread of this process; `background=False`
        all in the caller's thread (the file then grows exactly as the steps come).
        `live_port`: also serve every message to Foxglove over its WebSocket protocol there.
        `started`: the recorder process `start_process(path)` started for this recording."""
        self.path = Path(path)
        self.part_path = _part_path(self.path)
        if started is not None and started.path != self.path:
            raise ValueError(f"the recorder process was started for {started.path}, not {self.path}")
        self.indices = index_calculator or _default_index_calculator(scenario)
        if len(wheelset_x_m) != 4:
            raise ValueError(f"need 4 wheelset positions, got {list(wheelset_x_m)}")
        # the recorder process needs POSIX descriptor passing; elsewhere the thread does the work
        use_process = started is not None or (background and process and os.name == "posix")
        config = RunConfig(
            library=f"railcosim/{package_version()} {LIBRARY_IDENTIFIER}",
            metadata=(("scenario", json_metadata(scenario)), ("modal", json_metadata(modal)),
                      ("versions", {str(k): str(v) for k, v in versions.items()})),
            index_calculator=self.indices, wheelset_x_m=tuple(map(float, wheelset_x_m)),
            track_length_m=_scenario_get(scenario, "run.track_length_m"),
            flush_every_s=flush_every_s, motion_scale=motion_scale, geometry=geometry,
            chunk_size=chunk_size, fast_append=fast_append,
            background=background and not use_process, live_port=live_port)
        self._closed = False
        self._last_time_ns = -1
        self._cosim_keys: frozenset[str] | None = None
        self._report: RunReport | None = None

        if use_process:
            process_engine = (started or StartedRecorder(self.path, ring_slots)).take()
            process_engine.configure(config)
            self._engine: McapRun | RecorderProcess = process_engine
        else:
            self._engine = McapRun(_open_part(self.path)[0], config)

    @property
    def fast_append(self) -> bool:
        """Whether the engine writes the records itself (else through Writer.add_message)."""
        return self._engine.fast_append

    # -- per step --------------------------------------------------------------------------

    def record_step(self, step: int, time_ns: int, vehicle_outputs: np.ndarray,
                    contact: ContactResult | ContactValues, cosim: dict[str, float | int], *,
                    track_position_m: float | None = None) -> None:
        """Record every topic for step `step` at simulation time `time_ns` (ns since the start).

        `contact` is a ContactResult, or the ContactValues the master steps from (the same
        numbers; the run books its steps with those, ContactResult.from_buffer costs ~11 µs).

        `track_position_m` is the car body centre's position along the track (x of the frames in
        /tf); None means speed × time. Every check happens here, before the step is handed over.
        """
        if self._closed:
            raise RuntimeError("record_step after close()")
        if time_ns <= self._last_time_ns:
            raise ValueError(f"time_ns must increase: {time_ns} after {self._last_time_ns}")
        outputs = np.asarray(vehicle_outputs, dtype=float)
        if outputs.shape != (N_OUTPUTS,):
            raise ValueError(f"vehicle_outputs must have shape (75,), got {outputs.shape}")
        if self._cosim_keys is None:
            self._cosim_keys = _check_cosim(cosim)
        elif cosim.keys() != self._cosim_keys:
            raise ValueError(f"/cosim/step keys changed: expected {sorted(self._cosim_keys)}, "
                             f"got {sorted(cosim)}")
        if track_position_m is None:
            track_position_m = self.indices.speed_mps * time_ns * 1e-9
        # nothing is formatted here: the /cosim/step values go over as numbers (as JSON if they
        # are not plain floats and ints; step_batch.CosimEncoder), with the raw step
        self._engine.write(step, time_ns, outputs, contact, cosim, float(track_position_m))
        self._last_time_ns = time_ns

    # -- end -------------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        return self._engine.message_count

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def recorder_pid(self) -> int | None:
        """The recorder process's pid (None when the recording runs in this process)."""
        return self._engine.pid if isinstance(self._engine, RecorderProcess) else None

    @property
    def stats(self) -> RecordingStats:
        engine, report = self._engine, self._report
        if not isinstance(engine, RecorderProcess):  # in-process: nothing apart to report
            return RecordingStats(engine.steps_handed_over, engine.message_count, 0, 0.0, None,
                                  None)
        return RecordingStats(engine.steps_handed_over, engine.message_count, engine.full_waits,
                              engine.full_wait_s, None if report is None else report.peak_rss_mb,
                              None if report is None else report.cpu_s)

    def indices_summary(self) -> dict[str, Any]:
        """The index summary (maxima and verdicts) over every step recorded so far."""
        if not self._closed:
            return self._engine.indices_summary()
        return self.indices.summary()  # the recorder's final state after close

    def flush(self) -> None:
        """Close the open chunk and hand everything recorded so far to the OS (no fsync)."""
        if not self._closed:
            self._engine.flush()

    def close(self, summary: dict | None = None) -> None:
        """Write the index summary (and `summary` if given), finish the file, rename .part → path.

        Checks that the file holds every step handed over. Idempotent: later calls do nothing.
        If the recording failed, the error is raised and the `.part` file is left for
        `recover()`.
        """
        if self._closed:
            return
        self._closed = True
        report = self._engine.finish(summary)
        handed = self._engine.steps_handed_over
        if report.steps != handed or report.messages != handed * MESSAGES_PER_STEP:
            raise RuntimeError(f"the recording holds {report.steps} steps ({report.messages} "
                               f"messages) of the {handed} handed over; {self.part_path} kept")
        self._report = report
        self.indices = report.indices  # the recorder's, with every step in it
        os.replace(self.part_path, self.path)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # an aborted run still leaves a valid file, marked as such
        self.close(None if exc is None else {"status": "aborted", "error": repr(exc)})



def recover(path_part: Path, out: Path) -> int:
    """Salvage a killed run's `.part` file into a valid indexed MCAP `out`.

    Reads records in order with `StreamReader`; every complete chunk whose CRC checks is kept,
    the first truncated or corrupt record ends the salvage (the tail a kill cut off). Returns the
    number of messages recovered.
    """
    schemas_by_id: dict[int, Schema] = {}
    channels_by_id: dict[int, Channel] = {}
    channel_map: dict[int, int] = {}
    schema_map: dict[int, int] = {}
    recovered = 0
    with open(path_part, "rb") as src, open(out, "wb") as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        writer.start(profile="", library=f"railcosim/{package_version()} recover {LIBRARY_IDENTIFIER}")

        def take(record: Any) -> None:
            nonlocal recovered
            if isinstance(record, Schema):
                schemas_by_id[record.id] = record
            elif isinstance(record, Channel):
                channels_by_id[record.id] = record
            elif isinstance(record, Message):
                cid = channel_map.get(record.channel_id)
                if cid is None:
                    cid = channel_map[record.channel_id] = _copy_channel(
                        writer, channels_by_id[record.channel_id], schemas_by_id, schema_map)
                writer.add_message(cid, record.log_time, record.data, record.publish_time,
                                   record.sequence)
                recovered += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))

        records = StreamReader(src, emit_chunks=True, validate_crcs=True).records
        while True:
            try:
                record = next(records)
                # a chunk is taken whole or not at all
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            except StopIteration:
                break
            except Exception:  # truncated or corrupt tail: stop at the last good record
                break
            for r in inner:
                take(r)
        writer.add_metadata("recovery", {"source": str(path_part), "messages": str(recovered)})
        writer.finish()
    return recovered


def _copy_channel(writer: Writer, channel: Channel, schemas_by_id: Mapping[int, Schema],
                  schema_map: dict[int, int]) -> int:
    sid = 0
    if channel.schema_id != 0:
        sid = schema_map.get(channel.schema_id, 0)
        if sid == 0:
            s = schemas_by_id[channel.schema_id]
            sid = schema_map[channel.schema_id] = writer.register_schema(s.name, s.encoding, s.data)
    return writer.register_channel(channel.topic, channel.message_encoding, sid,
                                   dict(channel.metadata))
