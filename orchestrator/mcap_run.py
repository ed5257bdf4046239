"""One run's MCAP file: schemas, channels, message templates and the per-step formatting.

The engine behind `orchestrator.recording.Recorder`. It runs in the recorder process
(`orchestrator.recorder_process`) or, with `Recorder(process=False)`, in the caller's process.
It checks nothing per step (the Recorder checks every step before handing it over) and does not
rename the `.part` file (the Recorder does, once the file is finished).

Steps come in batches (the recorder process takes up to 64 from its ring; in-process, one step
or 32): the indices (IndexCalculator.step_batch) and the frames (VehicleFrames.update_batch) of
the whole batch at once, every number of the batch formatted by one orjson call and every record
of the batch made by one join (mcap_format), the records written into the open chunk a run of
steps at a time (mcap_batch), the sink (write_thread) flushing every flush interval.
"""

from __future__ import annotations

import contextlib
import resource
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
import orjson
import zstandard
from mcap.writer import CompressionType, IndexType, Writer

from orchestrator import schemas
from orchestrator.indices import SIDES, IndexCalculator
from orchestrator.jsontemplate import JsonTemplate, Slot, merge, nest
from orchestrator.mcap_batch import StepAppender
from orchestrator.mcap_format import BatchFormatter
from orchestrator.scene import (
    DEFAULT_GEOMETRY,
    N_FRAMES,
    SceneGeometry,
    VehicleFrames,
    frame_transforms_skeleton,
    scene_update_skeleton,
)
from orchestrator.step_batch import (
    COSIM_NUMBERS,
    RAW_FLOATS,
    CosimEncoder,
    CosimFormatter,
    StepBatch,
    copy_step,
    raw_slice,
)
from orchestrator.step_ring import COSIM_CAPACITY
from orchestrator.write_thread import SyncSink, ThreadSink
from track_service.result import ARRAY_FIELDS, ContactResult, ContactValues

N_OUTPUTS = 75
N_DOF = 25
BODY_TOPICS = ("carbody", "bogie1", "bogie2")
WHEELSETS = tuple(f"wheelset{w}" for w in range(1, 5))
DEFAULT_TRACK_LENGTH_M = 300.0
MESSAGES_PER_STEP = len(BODY_TOPICS) + 3 * len(WHEELSETS) + 4  # + /cosim/step /indices /tf /scene

# Layout of the per-step number vector (token i = JSON text of element i), then extra tokens
_VEH = 0                                   # 75 FMU outputs
_WHEEL = _VEH + N_OUTPUTS                  # 10 per-wheel fields × (4, 2)
_GEN = _WHEEL + 10 * 8                     # generalized_force (4, 4)
_IRR = _GEN + 16                           # irregularity_m (4, 2, 2)
_TRANS = _IRR + 16                         # frame translations (3, 7)
_ROT = _TRANS + 3 * N_FRAMES               # frame rotations (4, 7)
_IDX = _ROT + 4 * N_FRAMES                 # IndexCalculator.values
N_BOOLS = 8                                # in_contact, after the numbers and the timestamp
# ContactResult fields of the step vector after the 75 outputs, in its order
WHEEL_ARRAYS = ("normal_force_N", "longitudinal_force_N", "lateral_force_N", "spin_moment_Nm",
                "creepage_longitudinal", "creepage_lateral", "creepage_spin_per_m",
                "semi_axis_a_m", "semi_axis_b_m", "saturation")
# the outputs and the per-wheel fields are adjacent in a step's raw numbers: one copy
if tuple(ARRAY_FIELDS)[:len(WHEEL_ARRAYS)] != WHEEL_ARRAYS:
    raise ImportError("mcap_run: ARRAY_FIELDS no longer starts with WHEEL_ARRAYS")
_RAW_GEN, _RAW_IRR = raw_slice("generalized_force"), raw_slice("irregularity_m")
_RAW_NORMAL, _RAW_LATERAL = raw_slice("normal_force_N"), raw_slice("lateral_force_N")
_RAW_IN_CONTACT = raw_slice("in_contact")
MAX_BATCH = 128  # steps formatted at once (larger batches are split)
IN_PROCESS_BATCH = 32  # steps the writer-thread mode collects before formatting them


@dataclass
class RunConfig:
    """Everything the engine needs, prepared by the Recorder (picklable: sent to the process)."""

    library: str
    metadata: Sequence[tuple[str, dict[str, str]]]  # written after the header, in this order
    index_calculator: IndexCalculator
    wheelset_x_m: Sequence[float] = (8.8, 6.2, -6.2, -8.8)
    track_length_m: float | None = None
    flush_every_s: float = 1.0
    motion_scale: float = 1.0
    geometry: SceneGeometry = DEFAULT_GEOMETRY
    chunk_size: int = 1024 * 1024
    fast_append: bool = True
    background: bool = False  # compress on a worker thread (only used in the caller's process)
    live_port: int | None = None  # also serve every message to Foxglove's WebSocket protocol


@dataclass
class RunReport:
    """What `finish` reports: the counts close() verifies, the final indices, the cost."""

    steps: int
    messages: int
    indices: IndexCalculator
    peak_rss_mb: float  # of the process that wrote the file
    cpu_s: float  # CPU time of that process (all threads) from the engine's start to the end


def json_text(value: Any) -> str:
    # anything JSON has no type for (a Path, a set) is recorded as its str(), not an error
    return orjson.dumps(value, default=str,
                        option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS).decode()


def json_metadata(record: Mapping[str, Any]) -> dict[str, str]:
    """A dict as an MCAP metadata map: each top-level key → JSON text of its value."""
    return {str(k): json_text(v) for k, v in record.items()}


class _ZstdAtLevel:
    """Stands in for the `zstandard` module inside mcap.writer, which compresses every chunk with
    `zstandard.compress(data)` (level 3). On these chunks (JSON of float64 text) level 1 takes
    a third less time and compresses better (7.1 against 6.4 on a 1 MiB chunk of a run)."""

    def __init__(self, level: int) -> None:
        self.level = level

    def compress(self, data: bytes) -> bytes:
        return zstandard.ZstdCompressor(level=self.level).compress(data)


def use_zstd_level(level: int) -> None:
    """Compress the chunks of every mcap Writer of this process at `level` (the recorder
    process calls it: it writes one file; the caller's process keeps mcap's default)."""
    import mcap.writer

    if getattr(mcap.writer, "zstandard", None) is not None:
        mcap.writer.zstandard = _ZstdAtLevel(level)  # type: ignore[attr-defined]


def peak_rss_mb() -> float:
    """Peak resident memory of this process image (VmHWM: ru_maxrss would count the parent's
    memory at fork time too)."""
    with contextlib.suppress(OSError), open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kB


def _dof_skeleton(first_dof: int, dofs: Sequence[str]) -> dict[str, Slot]:
    """Fields of a /vehicle message: displacements, then rates, then accelerations."""
    fields: dict[str, Slot] = {}
    for block, suffix in enumerate(("", "_rate", "_accel")):
        for k, dof in enumerate(dofs):
            fields[f"{dof}{suffix}"] = Slot(_VEH + block * N_DOF + first_dof + k)
    return fields


def _contact_skeleton(w: int, bool_base: int) -> dict[str, Any]:
    msg: dict[str, Any] = {}
    for s, side in enumerate(SIDES):
        wheel: dict[str, Any] = {name: Slot(_WHEEL + f * 8 + 2 * w + s)
                                 for f, (name, _, _, _) in enumerate(schemas.WHEEL_FIELDS)}
        wheel["in_contact"] = Slot(bool_base + 2 * w + s)
        msg[side] = wheel
    msg["generalized"] = {name: Slot(_GEN + 4 * w + c)
                          for c, (name, _) in enumerate(schemas.GENERALIZED_FIELDS)}
    return msg


def _track_skeleton(w: int) -> dict[str, Any]:
    return {side: {name: Slot(_IRR + 4 * w + 2 * s + c)
                   for c, (name, _) in enumerate(schemas.IRREGULARITY_FIELDS)}
            for s, side in enumerate(SIDES)}


class McapRun:
    """Writes the steps of one run into an open `.part` file; `finish` completes the file."""

    def __init__(self, file: BinaryIO, config: RunConfig) -> None:
        """Writes the header, the metadata and every schema and channel but /cosim/step's (its
        fields come with the first step), and hands them to the OS before the first step."""
        self._file = file
        self.indices = config.index_calculator
        self._frames = VehicleFrames(config.wheelset_x_m, config.geometry, config.motion_scale)
        self._steps = 0
        self._message_count = 0
        self._cosim_channel: int | None = None
        self._cosim: CosimFormatter | None = None
        self._formatter: BatchFormatter | None = None
        # in-process: steps collected here before they are formatted (1 in the caller's thread:
        # the file grows step by step; 32 with the writer thread)
        self._batch_limit = IN_PROCESS_BATCH if config.background else 1
        self._pending = _PendingSteps(self._batch_limit)
        self._schema_of: dict[int, Mapping[str, Any]] = {}
        self._live = None
        try:
            if config.live_port is not None:
                from orchestrator.foxglove_live import LiveSink

                self._live = LiveSink(config.live_port)
            self._writer = Writer(file, chunk_size=config.chunk_size,
                                  compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                                  use_chunking=True, use_statistics=True, use_summary_offsets=True)
            self._writer.start(profile="", library=config.library)
            for name, data in config.metadata:
                self._writer.add_metadata(name, data)
            self._setup_channels(config.track_length_m, config.geometry)
            if self._live is not None:
                self._live.start()  # every channel but /cosim/step is known: one advertisement
            self._writer.flush()  # header and metadata reach the file before the first step
            appender = StepAppender(self._writer, fast=config.fast_append)
            self.fast_append = appender.fast
            flush_every_ns = max(1, round(config.flush_every_s * 1e9))
            self._sink: SyncSink | ThreadSink = (
                ThreadSink(self._writer, appender, flush_every_ns) if config.background
                else SyncSink(self._writer, appender, flush_every_ns))
        except BaseException:
            file.close()
            raise
        self._cpu_start = time.process_time()

    # -- setup -----------------------------------------------------------------------------

    def _schema(self, schema: Mapping[str, Any]) -> int:
        schema_id = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                                 data=schemas.schema_bytes(schema))
        self._schema_of[schema_id] = schema
        return schema_id

    def _channel(self, topic: str, schema_id: int, **metadata: str) -> int:
        channel_id = self._writer.register_channel(topic=topic, message_encoding="json",
                                                   schema_id=schema_id, metadata=metadata)
        if self._live is not None:
            self._live.add_channel(channel_id, topic, self._schema_of[schema_id])
        return channel_id

    def _setup_channels(self, track_length_m: float | None, geometry: SceneGeometry) -> None:
        n_numbers = _IDX + len(self.indices.values)
        ts_slot = n_numbers
        bool_base = n_numbers + 1
        self._n_numbers = n_numbers

        body_id = self._schema(schemas.vehicle_body_schema())
        wheelset_id = self._schema(schemas.vehicle_wheelset_schema())
        contact_id = self._schema(schemas.contact_schema())
        track_id = self._schema(schemas.track_irregularity_schema())
        indices_id = self._schema(schemas.indices_schema())
        tf_id = self._schema(schemas.foxglove_schema(schemas.FRAME_TRANSFORMS))
        scene_id = self._schema(schemas.foxglove_schema(schemas.SCENE_UPDATE))

        channels: list[int] = []
        templates: list[JsonTemplate] = []

        def add(topic: str, schema_id: int, skeleton: Mapping[str, Any], **meta: str) -> None:
            channels.append(self._channel(topic, schema_id, **meta))
            templates.append(JsonTemplate(skeleton))

        for b, body in enumerate(BODY_TOPICS):
            add(f"/vehicle/{body}", body_id, _dof_skeleton(3 * b, schemas.BODY_DOFS))
        for w, ws in enumerate(WHEELSETS):
            add(f"/vehicle/{ws}", wheelset_id, _dof_skeleton(9 + 4 * w, schemas.WHEELSET_DOFS),
                x_m=repr(float(self._frames.x_offset_m[3 + w])))
        for w, ws in enumerate(WHEELSETS):
            add(f"/contact/{ws}", contact_id, _contact_skeleton(w, bool_base))
        for w, ws in enumerate(WHEELSETS):
            add(f"/track/{ws}", track_id, _track_skeleton(w))
        index_paths = schemas.indices_paths()
        n_values = len(self.indices.values)
        index_slots = [Slot(_IDX + i) for i in range(n_values)]
        add("/indices", indices_id,
            merge(nest(index_paths[:n_values], index_slots), self.indices.constants()))
        add("/tf", tf_id, frame_transforms_skeleton(_TRANS, _ROT, ts_slot))
        length = DEFAULT_TRACK_LENGTH_M if track_length_m is None else float(track_length_m)
        add("/scene", scene_id, scene_update_skeleton(ts_slot, length, geometry))
        self._topics = list(zip(channels, templates, strict=True))

    def _setup_cosim(self, cosim_json: bytes) -> None:
        # the fields of /cosim/step are the first step's keys after "step" and "time"
        self._cosim = CosimFormatter(cosim_json)
        schema_id = self._schema(schemas.cosim_step_schema(self._cosim.keys))
        self._cosim_channel = self._channel("/cosim/step", schema_id)
        # the numbers of a step, then its time and /cosim/step values (formatted with them)
        n_columns = self._n_numbers + 1 + len(self._cosim.keys)
        self._numbers = np.empty((MAX_BATCH, n_columns))
        self._formatter = BatchFormatter(self._topics, self._cosim_channel, self._n_numbers,
                                         N_BOOLS, self._cosim.template, n_columns)

    # -- per step --------------------------------------------------------------------------

    def write(self, step: int, time_ns: int, outputs: np.ndarray,
              contact: ContactResult | ContactValues, cosim: Mapping[str, Any],
              track_position_m: float) -> None:
        """One step, in this process (the Recorder has checked it): collected, and written once
        the in-process batch is full."""
        self._pending.add(step, time_ns, outputs, contact, cosim, track_position_m)
        if len(self._pending) >= self._batch_limit:
            self._write_pending()

    def _write_pending(self) -> None:
        if len(self._pending):
            try:
                self.write_batch(self._pending.batch())
            finally:
                self._pending.clear()

    def write_batch(self, batch: StepBatch) -> None:
        """Every topic of every step of `batch`, in order: in parts of at most MAX_BATCH steps,
        as equal as can be; for the Python formatter each a power of two (it makes a plan per
        batch size, recording_kernels.c needs none)."""
        start, left = 0, len(batch)
        while left:
            if self._formatter is None or self._formatter.native:
                size = -(-left // -(-left // MAX_BATCH))  # ceil(left / parts)
            else:
                size = min(MAX_BATCH, 1 << (left.bit_length() - 1))
            self._write_rows(batch.rows(start, start + size) if size != len(batch) else batch)
            start += size
            left -= size

    def _write_rows(self, batch: StepBatch) -> None:
        n = len(batch)
        if self._formatter is None:
            if int(batch.cosim_mode[0]) == COSIM_NUMBERS:
                raise ValueError("the first step's /cosim/step must come as JSON (it has the keys)")
            # registers a schema and channel before the sink sees any step: safe with the thread
            self._setup_cosim(bytes(batch.cosim_bytes[0, :int(batch.cosim_mode[0])]))
        assert self._formatter is not None and self._cosim is not None
        raw = batch.raw
        outputs = raw[:, :N_OUTPUTS]
        numbers = self._numbers[:n]
        numbers[:, :_GEN] = raw[:, :_GEN]  # the outputs and the per-wheel fields
        numbers[:, _GEN:_IRR] = raw[:, _RAW_GEN]
        numbers[:, _IRR:_TRANS] = raw[:, _RAW_IRR]
        self._frames.update_batch(outputs, batch.position_m, numbers[:, _TRANS:_IDX])
        self.indices.step_batch(outputs, raw[:, _RAW_NORMAL].reshape(n, 4, 2),
                                raw[:, _RAW_LATERAL].reshape(n, 4, 2),
                                raw[:, _RAW_GEN].reshape(n, 4, 4),
                                numbers[:, _IDX:self._n_numbers])
        numbers[:, self._n_numbers] = batch.time_ns * 1e-9  # /cosim/step's time and values
        numbers[:, self._n_numbers + 1:] = self._cosim.values(batch)
        records = self._formatter.format(numbers, batch.time_ns, batch.step & 0xFFFFFFFF,
                                         raw[:, _RAW_IN_CONTACT] != 0.0, self._cosim.rows(batch))
        self._sink.append_records(records)  # flushes every flush_every_s
        if self._live is not None:
            for b, log_time in enumerate(records.log_times):
                self._live.log(log_time, records.messages(b))
        self._message_count += n * MESSAGES_PER_STEP
        self._steps += n

    # -- end -------------------------------------------------------------------------------

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def steps_handed_over(self) -> int:
        return self._steps + len(self._pending)

    @property
    def message_count(self) -> int:
        return self._message_count + len(self._pending) * MESSAGES_PER_STEP

    def indices_summary(self) -> dict[str, Any]:
        """The index summary over every step handed over so far."""
        self._write_pending()
        return self.indices.summary()

    def flush(self) -> None:
        """Close the open chunk and hand everything written so far to the OS (no fsync)."""
        self._write_pending()
        self._sink.flush()

    def finish(self, summary: Mapping[str, Any] | None) -> RunReport:
        """Index summary (and `summary`) as metadata, then Data End, summary section, footer."""
        try:
            self._write_pending()
            self._sink.close()
            if self._live is not None:
                self._live.close()
            self._writer.add_metadata("indices", json_metadata(self.indices.summary()))
            if summary is not None:
                self._writer.add_metadata("summary", json_metadata(summary))
            self._writer.finish()
        finally:
            self._file.close()
        return RunReport(self._steps, self._message_count, self.indices, peak_rss_mb(),
                         time.process_time() - self._cpu_start)

    def abandon(self) -> None:
        """Stop after a failure: close the file as it is (its completed chunks stay readable)."""
        with contextlib.suppress(OSError):
            self._file.close()


class _PendingSteps:
    """Steps handed over in this process, as a StepBatch of up to `capacity` rows."""

    def __init__(self, capacity: int) -> None:
        self._capacity = COSIM_CAPACITY  # the same limit for /cosim/step as in the ring
        self._step = np.zeros(capacity, np.int64)
        self._time = np.zeros(capacity, np.int64)
        self._position = np.zeros(capacity)
        self._raw = np.zeros((capacity, RAW_FLOATS))
        self._mode = np.zeros(capacity, np.int64)
        self._cosim_buffer = bytearray(capacity * COSIM_CAPACITY)
        self._cosim = np.frombuffer(self._cosim_buffer, np.uint8).reshape(capacity, COSIM_CAPACITY)
        self._encoder = CosimEncoder()
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def add(self, step: int, time_ns: int, outputs: np.ndarray,
            contact: ContactResult | ContactValues, cosim: Mapping[str, Any],
            track_position_m: float) -> None:
        i = self._n
        copy_step(outputs, contact, self._raw[i])
        self._mode[i] = self._encoder.encode_into(self._cosim_buffer, i * self._capacity,
                                                  self._capacity, step, time_ns, cosim)
        self._step[i], self._time[i], self._position[i] = step, time_ns, track_position_m
        self._n = i + 1

    def batch(self) -> StepBatch:
        n = self._n
        return StepBatch(self._step[:n], self._time[:n], self._position[:n], self._raw[:n],
                         self._mode[:n], self._cosim[:n])

    def clear(self) -> None:
        self._n = 0
