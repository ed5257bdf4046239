"""Reading a recording back: every CDR topic as numpy arrays by field, and the metadata.

    from orchestrator.recording import read_recording
    rec = read_recording("recordings/default.mcap")
    rec["/vehicle/carbody"]["z"]             # float64 array, one value per step
    rec["/contact/wheelset1"]["left.in_contact"]   # bool array
    rec["/vehicle/carbody"]["log_time_ns"]   # int64: the simulation time of each step

The messages are read with the `mcap` package; each topic's payloads are decoded at once with
the numpy type of its message layout (recording.cdr), the one the writer filled.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.reader import make_reader

from orchestrator.recording import cdr, topics
from orchestrator.recording.writer import JSON_METADATA

_FIXED_TYPES = {
    s.type_name: s
    for s in (
        topics.VEHICLE_BODY,
        topics.VEHICLE_WHEELSET,
        topics.CONTACT,
        topics.TRACK,
        topics.INDICES,
        topics.frame_transforms_struct(),
    )
}


class RecordingFormatError(Exception):
    """A recording this version of railcosim cannot decode."""


def _struct_of(schema_name: str, schema_text: str) -> cdr.Struct:
    if schema_name == "railcosim/msg/CosimStep":
        # step, time, then the run's own keys: the schema's field lines name them
        lines = schema_text.split(cdr.SEPARATOR)[0].splitlines()
        keys = [line.split()[1] for line in lines if line.strip()][2:]
        struct = topics.cosim_struct(keys)
    elif schema_name in _FIXED_TYPES:
        struct = _FIXED_TYPES[schema_name]
    else:
        raise RecordingFormatError(f"unknown message type {schema_name!r}")
    if cdr.schema_text(struct) != schema_text:
        raise RecordingFormatError(f"{schema_name}: the schema differs from this version's")
    return struct


def read_recording(
    path: str | Path, topics_wanted: Iterable[str] | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """Every CDR topic of the recording (or those named) → field path → one value per message,
    plus `log_time_ns`. /scene (a constant protobuf message) is not among them."""
    payloads: dict[str, list[bytes]] = defaultdict(list)
    times: dict[str, list[int]] = defaultdict(list)
    structs: dict[str, cdr.Struct] = {}
    with open(path, "rb") as f:
        wanted = None if topics_wanted is None else list(topics_wanted)
        for schema, channel, message in make_reader(f).iter_messages(topics=wanted):
            if channel.message_encoding != "cdr" or schema is None:
                continue
            if channel.topic not in structs:
                structs[channel.topic] = _struct_of(schema.name, schema.data.decode())
            payloads[channel.topic].append(message.data)
            times[channel.topic].append(message.log_time)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, struct in structs.items():
        layout = cdr.layout(struct)
        data = payloads[topic]
        if any(len(d) != layout.size for d in data):
            raise RecordingFormatError(f"{topic}: a message is not {layout.size} bytes")
        rows = np.frombuffer(b"".join(data), dtype=layout.dtype)
        fields: dict[str, np.ndarray] = {"log_time_ns": np.array(times[topic], dtype=np.int64)}
        for leaf in layout.leaves:
            column = rows[leaf.path]
            fields[leaf.path] = column.astype(bool) if leaf.kind == "bool" else column.copy()
        out[topic] = fields
    return out


def read_json_metadata(path: str | Path) -> dict[str, dict[str, Any]]:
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
