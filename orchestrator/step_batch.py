"""A step's raw numbers as the stepping side hands them over, and batches of steps.

One step is
- `raw`: 355 float64, the 75 FMU outputs then the ContactResult arrays in ARRAY_FIELDS order
  (`in_contact` as 0/1), i.e. `ContactResult.packed()`: two copies per step;
- the /cosim/step values: as numbers (8 bytes each, float64 or int64, plus one kind byte each)
  when they are plain floats and ints in the order of the first step's keys, else the message
  as JSON text, encoded the way the Recorder always did (`CosimEncoder`). The message itself
  is formatted later, many steps at once (`CosimFormatter`), to exactly the text orjson gives
  the dict: orjson writes a numpy float64 or int64 as it writes a Python float or int.

The first step's /cosim/step always travels as JSON: it carries the keys (and their order),
which fix the /cosim/step schema.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from orchestrator.jsontemplate import JsonTemplate, Slot
from track_service.result import ARRAY_FIELDS, BUFFER_SIZE, FIELD_SLICES, ContactResult, ContactValues

N_OUTPUTS = 75
RAW_FLOATS = N_OUTPUTS + BUFFER_SIZE  # 355
COSIM_NUMBERS = -1  # cosim_mode of a step whose /cosim/step values travel as numbers
KIND_FLOAT, KIND_INT = 0, 1
_KIND_OF: dict[type, tuple[str, int]] = {float: ("d", KIND_FLOAT), np.float64: ("d", KIND_FLOAT),
                                         int: ("q", KIND_INT), np.int64: ("q", KIND_INT)}
_STEP_TYPES = (int, np.int64)  # others (a bool, a float) keep the JSON path, which keeps them
_MISSING: Any = object()


def raw_slice(name: str) -> slice:
    """Where ContactResult field `name` (flattened) is in a step's raw numbers."""
    sl = FIELD_SLICES[name]
    return slice(N_OUTPUTS + sl.start, N_OUTPUTS + sl.stop)


_SIZES = tuple(math.prod(shape) for shape in ARRAY_FIELDS.values())


def copy_step(outputs: np.ndarray, contact: ContactResult | ContactValues,
              out: np.ndarray) -> None:
    """The step's raw numbers into `out` (RAW_FLOATS float64): `outputs` (75,) float64, then the
    contact's buffer in one copy when it has one (`packed()`: ContactValues always), else each field
    converted (lists, float32, 0/1 floats for in_contact all become float64)."""
    out[:N_OUTPUTS] = outputs
    packed = getattr(contact, "packed", None)
    buffer = packed() if packed is not None else None
    if buffer is not None:
        out[N_OUTPUTS:] = buffer
        return
    arrays = [np.asarray(getattr(contact, name), dtype=np.float64).reshape(-1)
              for name in ARRAY_FIELDS]
    if tuple(a.size for a in arrays) != _SIZES:
        raise ValueError("a ContactResult array has the wrong size")
    np.concatenate(arrays, out=out[N_OUTPUTS:])


class CosimEncoder:
    """The /cosim/step values of one step into a buffer, as numbers when it can (see module)."""

    def __init__(self) -> None:
        self.keys: tuple[str, ...] | None = None
        self._packers: dict[tuple[type, ...], tuple[struct.Struct, bytes] | None] = {}

    def encode_into(self, buffer: Any, offset: int, capacity: int, step: Any, time_ns: Any,
                    cosim: Mapping[str, Any]) -> int:
        """Write at buffer[offset:] at most `capacity` bytes; returns COSIM_NUMBERS or the length
        of the JSON text written."""
        keys = self.keys
        if keys is not None and type(step) in _STEP_TYPES and tuple(cosim) == keys:
            values = tuple(cosim.values())
            types = tuple(map(type, values))
            packer = self._packers.get(types, _MISSING)
            if packer is _MISSING:
                packer = self._packers[types] = self._packer(types, capacity)
            if packer is not None:
                layout, kinds = packer
                try:
                    layout.pack_into(buffer, offset, *values, kinds)
                    return COSIM_NUMBERS
                except struct.error:  # an int beyond int64: the JSON text has it
                    pass
        text = orjson.dumps({"step": step, "time": time_ns * 1e-9, **cosim},
                            option=orjson.OPT_SERIALIZE_NUMPY)
        if len(text) > capacity:
            raise ValueError(f"/cosim/step message of {len(text)} bytes: at most {capacity} fit "
                             "a ring slot")
        buffer[offset:offset + len(text)] = text
        if keys is None:
            self.keys = tuple(cosim)
        return len(text)

    @staticmethod
    def _packer(types: tuple[type, ...], capacity: int) -> tuple[struct.Struct, bytes] | None:
        if not all(t in _KIND_OF for t in types) or 9 * len(types) > capacity:
            return None
        codes = [_KIND_OF[t] for t in types]
        layout = struct.Struct("<" + "".join(c for c, _ in codes) + f"{len(codes)}s")
        return layout, bytes(k for _, k in codes)


class CosimFormatter:
    """The /cosim/step messages of a batch: {"step":…,"time":…, then the first step's keys}."""

    def __init__(self, first_json: bytes) -> None:
        self.keys: tuple[str, ...] = tuple(orjson.loads(first_json))[2:]
        n = len(self.keys)
        self.template = JsonTemplate({"step": Slot(0), "time": Slot(1),
                                      **{k: Slot(2 + i) for i, k in enumerate(self.keys)}})
        self._n = n

    def rows(self, batch: StepBatch) -> CosimRows:
        return CosimRows(self, batch)

    def values(self, batch: StepBatch) -> np.ndarray:
        """(B, n) float64: the values of the steps that came as numbers (ints: their bits)."""
        n = self._n
        if 9 * n > batch.cosim_bytes.shape[1]:  # never numbers: every step came as text
            return np.zeros((len(batch), n))
        return np.ascontiguousarray(batch.cosim_bytes[:, :8 * n]).view(np.float64)


class CosimRows:
    """The /cosim/step messages of the steps of one batch: whole (`payloads`, for the Python
    formatter) or as the kernel's arrays (`arrays`)."""

    def __init__(self, formatter: CosimFormatter, batch: StepBatch) -> None:
        self._formatter, self._batch = formatter, batch

    def _texts(self) -> list[bytes]:
        batch = self._batch
        return [b"" if mode == COSIM_NUMBERS else bytes(batch.cosim_bytes[b, :mode])
                for b, mode in enumerate(batch.cosim_mode.tolist())]

    def arrays(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[bytes]]:
        """modes (B,), steps (B,), the values as int64 (B, n) and their kinds (B, n), all
        C-contiguous, and the JSON texts (b"" for the steps that came as numbers)."""
        batch = self._batch
        modes = np.ascontiguousarray(batch.cosim_mode, np.int64)
        steps = np.ascontiguousarray(batch.step, np.int64)
        texts = self._texts() if (modes != COSIM_NUMBERS).any() else []
        if 9 * n > batch.cosim_bytes.shape[1]:
            return modes, steps, np.zeros((len(batch), n), np.int64), np.zeros((len(batch), n),
                                                                              np.uint8), texts
        rows = batch.cosim_bytes
        ints = np.ascontiguousarray(rows[:, :8 * n]).view(np.int64)
        return modes, steps, ints, np.ascontiguousarray(rows[:, 8 * n:9 * n]), texts

    def payloads(self) -> list[bytes]:
        """Every step's /cosim/step message."""
        batch, n = self._batch, self._formatter._n
        out = self._texts()
        fast = [b for b, mode in enumerate(batch.cosim_mode.tolist()) if mode == COSIM_NUMBERS]
        if not fast:
            return out
        rows = batch.cosim_bytes[fast]
        steps = _tokens(batch.step[fast])
        times = _tokens(batch.time_ns[fast] * 1e-9)
        if n:
            words = np.ascontiguousarray(rows[:, :8 * n]).view(np.float64)
            kinds = rows[:, 8 * n:9 * n]
            floats = _tokens(words)
            if kinds.any():
                ints = _tokens(words.view(np.int64))
                flat = kinds.reshape(-1).tolist()
                floats = [i if k else f for f, i, k in zip(floats, ints, flat, strict=True)]
        fill = self._formatter.template.fill
        for j, b in enumerate(fast):
            tokens = [steps[j], times[j]]
            if n:
                tokens += floats[j * n:(j + 1) * n]
            out[b] = fill(tokens)
        return out


def _tokens(values: np.ndarray) -> list[bytes]:
    return orjson.dumps(np.ascontiguousarray(values).reshape(-1),
                        option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")


@dataclass
class StepBatch:
    """B steps: views into the ring's slots (valid until the slots are released) or arrays."""

    step: np.ndarray  # (B,) int64
    time_ns: np.ndarray  # (B,) int64
    position_m: np.ndarray  # (B,) float64: the car body's track position
    raw: np.ndarray  # (B, RAW_FLOATS) float64
    cosim_mode: np.ndarray  # (B,) int64: COSIM_NUMBERS, or the length of the JSON text
    cosim_bytes: np.ndarray  # (B, capacity) uint8: the numbers and kinds, or the JSON text

    def __len__(self) -> int:
        return len(self.step)

    def rows(self, start: int, stop: int) -> StepBatch:
        return StepBatch(self.step[start:stop], self.time_ns[start:stop],
                         self.position_m[start:stop], self.raw[start:stop],
                         self.cosim_mode[start:stop], self.cosim_bytes[start:stop])
