"""The MCAP recording of a run: every signal of every communication step (docs/recording.md).

One file, JSON messages with `jsonschema` schemas (one schema record per message type), log_time
= publish_time = simulation time in integer ns (epoch = simulation start), zstd chunks, summary,
statistics and all indexes. The file is written as `<path>.part` and renamed to `<path>` by
`close()`; `flush()` of the writer every `flush_every_s` of simulated time bounds what a killed
run loses, and `recover()` turns such a `.part` file into a valid indexed MCAP.

Per step, every number is formatted once (jsontemplate), the 19 messages go into the open chunk
in one write (mcap_batch), and chunk compression runs on a worker thread (write_thread).

Metadata records (MCAP metadata maps are str → str):
  versions   the given str → str map as it is;
  scenario, modal, indices, summary   each top-level key → the JSON text of its value
             (`read_json_metadata` decodes them).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
import orjson
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from orchestrator import schemas
from orchestrator.indices import SIDES, IndexCalculator
from orchestrator.jsontemplate import JsonTemplate, Slot, merge, nest, number_tokens
from orchestrator.mcap_batch import StepAppender
from orchestrator.scene import (
    DEFAULT_GEOMETRY,
    N_FRAMES,
    SceneGeometry,
    VehicleFrames,
    frame_transforms_skeleton,
    scene_update_skeleton,
)
from orchestrator.write_thread import SyncSink, ThreadSink
from track_service.result import ContactResult

N_OUTPUTS = 75
N_DOF = 25
BODY_TOPICS = ("carbody", "bogie1", "bogie2")
WHEELSETS = tuple(f"wheelset{w}" for w in range(1, 5))
DEFAULT_TRACK_LENGTH_M = 300.0
JSON_METADATA = ("scenario", "modal", "indices", "summary")

# Layout of the per-step number vector (token i = JSON text of element i), then extra tokens
_VEH = 0                                   # 75 FMU outputs
_WHEEL = _VEH + N_OUTPUTS                  # 10 per-wheel fields × (4, 2)
_GEN = _WHEEL + 10 * 8                     # generalized_force (4, 4)
_IRR = _GEN + 16                           # irregularity_m (4, 2, 2)
_TRANS = _IRR + 16                         # frame translations (3, 7)
_ROT = _TRANS + 3 * N_FRAMES               # frame rotations (4, 7)
_IDX = _ROT + 4 * N_FRAMES                 # IndexCalculator.values
_TRUE, _FALSE = b"true", b"false"


def _package_version() -> str:
    try:
        return version("railcosim")
    except PackageNotFoundError:
        return "0+unknown"


def _json_text(value: Any) -> str:
    # anything JSON has no type for (a Path, a set) is recorded as its str(), not an error
    return orjson.dumps(value, default=str,
                        option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS).decode()


def json_metadata(record: Mapping[str, Any]) -> dict[str, str]:
    """A dict as an MCAP metadata map: each top-level key → JSON text of its value."""
    return {str(k): _json_text(v) for k, v in record.items()}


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


def _timestamp_token(time_ns: int) -> bytes:
    sec, nsec = divmod(time_ns, 1_000_000_000)
    return b'{"sec":%d,"nsec":%d}' % (sec, nsec)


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


class Recorder:
    """Writes one run to one MCAP file. Use as a context manager or call `close()`."""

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
    ) -> None:
        """`index_calculator` defaults to one built from scenario run.communication_step_s and
        run.speed_kmh (static wheel loads from the first step). `motion_scale` exaggerates the
        DOFs in /tf for viewing only. `fast_append=False` forces the public Writer.add_message;
        `background=False` writes and compresses in the caller's thread instead of a worker."""
        self.path = Path(path)
        self.part_path = self.path.with_suffix(self.path.suffix + ".part")
        self.indices = index_calculator or _default_index_calculator(scenario)
        flush_every_ns = max(1, round(flush_every_s * 1e9))
        self._frames = VehicleFrames(wheelset_x_m, geometry, motion_scale)
        self._closed = False
        self._message_count = 0
        self._last_time_ns = -1
        self._cosim_keys: tuple[str, ...] | None = None
        self._cosim_channel = 0

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.part_path, "wb")  # noqa: SIM115 (closed in close())
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size,
                                  compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                                  use_chunking=True, use_statistics=True, use_summary_offsets=True)
            self._writer.start(profile="", library=f"railcosim/{_package_version()} {LIBRARY_IDENTIFIER}")
            self._writer.add_metadata("scenario", json_metadata(scenario))
            self._writer.add_metadata("modal", json_metadata(modal))
            self._writer.add_metadata("versions", {str(k): str(v) for k, v in versions.items()})
            self._setup_channels(_scenario_get(scenario, "run.track_length_m"), geometry)
            self._writer.flush()  # header and metadata reach the file before the first step
            appender = StepAppender(self._writer, fast=fast_append)
            self.fast_append = appender.fast
            self._sink: SyncSink | ThreadSink = (
                ThreadSink(self._writer, appender, flush_every_ns) if background
                else SyncSink(self._writer, appender, flush_every_ns))
        except BaseException:
            self._file.close()
            raise

    # -- setup -----------------------------------------------------------------------------

    def _schema(self, schema: Mapping[str, Any]) -> int:
        return self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                            data=schemas.schema_bytes(schema))

    def _channel(self, topic: str, schema_id: int, **metadata: str) -> int:
        return self._writer.register_channel(topic=topic, message_encoding="json",
                                             schema_id=schema_id, metadata=metadata)

    def _setup_channels(self, track_length_m: float | None, geometry: SceneGeometry) -> None:
        n_numbers = _IDX + len(self.indices.values)
        ts_slot = n_numbers
        bool_base = n_numbers + 1
        self._n_numbers = n_numbers
        self._vec = np.zeros(n_numbers)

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

    def _setup_cosim(self, cosim: Mapping[str, float | int]) -> None:
        for key, value in cosim.items():
            if key in ("step", "time") or not isinstance(value, int | float | np.integer | np.floating):
                raise ValueError(f"/cosim/step field {key!r}={value!r}: expected a number under "
                                 "a name other than 'step' or 'time'")
        self._cosim_keys = tuple(cosim)
        self._cosim_keyset = frozenset(cosim)
        schema_id = self._schema(schemas.cosim_step_schema(self._cosim_keys))
        self._cosim_channel = self._channel("/cosim/step", schema_id)

    # -- per step --------------------------------------------------------------------------

    def record_step(self, step: int, time_ns: int, vehicle_outputs: np.ndarray,
                    contact: ContactResult, cosim: dict[str, float | int], *,
                    track_position_m: float | None = None) -> None:
        """Write every topic for step `step` at simulation time `time_ns` (ns since the start).

        `track_position_m` is the car body centre's position along the track (x of the frames in
        /tf); None means speed × time.
        """
        if self._closed:
            raise RuntimeError("record_step after close()")
        if time_ns <= self._last_time_ns:
            raise ValueError(f"time_ns must increase: {time_ns} after {self._last_time_ns}")
        outputs = np.asarray(vehicle_outputs, dtype=float)
        if outputs.shape != (N_OUTPUTS,):
            raise ValueError(f"vehicle_outputs must have shape (75,), got {outputs.shape}")
        if self._cosim_keys is None:
            # registers a schema and channel in the caller's thread: safe, because the writer
            # thread gets its first batch only after this step
            self._setup_cosim(cosim)
        elif cosim.keys() != self._cosim_keyset:
            raise ValueError(f"/cosim/step keys changed: expected {sorted(self._cosim_keyset)}, "
                             f"got {sorted(cosim)}")
        if track_position_m is None:
            track_position_m = self.indices.speed_mps * time_ns * 1e-9

        self.indices.step(outputs, contact)
        self._frames.update(outputs, track_position_m)
        c = contact
        np.concatenate((  # axis=None flattens each array: no per-array ravel()
            outputs,
            c.normal_force_N, c.longitudinal_force_N, c.lateral_force_N, c.spin_moment_Nm,
            c.creepage_longitudinal, c.creepage_lateral, c.creepage_spin_per_m, c.semi_axis_a_m,
            c.semi_axis_b_m, c.saturation, c.generalized_force, c.irregularity_m,
            self._frames.values, self.indices.values,
        ), axis=None, out=self._vec)
        tokens = number_tokens(self._vec)
        tokens.append(_timestamp_token(time_ns))
        tokens.extend([_TRUE if b else _FALSE for b in c.in_contact.ravel().tolist()])

        messages = [(cid, tpl.fill(tokens)) for cid, tpl in self._topics]
        cosim_msg = {"step": step, "time": time_ns * 1e-9, **cosim}
        messages.append((self._cosim_channel,
                         orjson.dumps(cosim_msg, option=orjson.OPT_SERIALIZE_NUMPY)))
        self._sink.append(time_ns, step & 0xFFFFFFFF, messages)  # flushes every flush_every_s
        self._message_count += len(messages)
        self._last_time_ns = time_ns

    # -- end -------------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        return self._message_count

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Close the open chunk and hand everything recorded so far to the OS (no fsync)."""
        if not self._closed:
            self._sink.flush()

    def close(self, summary: dict | None = None) -> None:
        """Write the index summary (and `summary` if given), finish the file, rename .part → path.

        Idempotent: later calls do nothing. If the writer thread failed, the error is raised and
        the `.part` file is left for `recover()`.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._sink.close()
            self._writer.add_metadata("indices", json_metadata(self.indices.summary()))
            if summary is not None:
                self._writer.add_metadata("summary", json_metadata(summary))
            self._writer.finish()
        finally:
            self._file.close()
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
        writer.start(profile="", library=f"railcosim/{_package_version()} recover {LIBRARY_IDENTIFIER}")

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
