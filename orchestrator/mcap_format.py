"""The MCAP Message records of many steps at once: one orjson call, one join, no per-message work.

Why: formatting message by message costs ~1.5 µs of Python per message (a template fill, a
header pack, index bookkeeping), ~45 µs for the 19 messages of a step. Here a batch of B steps
(the recorder process takes up to 64 from its ring) becomes:

- every number of every step: ONE `orjson.dumps` of the (B, n) float64 matrix (shortest
  round-trip text, NaN/inf → null, exactly what `number_tokens` gives per step), split once;
- the records: ONE `b"".join` over a plan made once per batch size: the constant text of every
  message (keys, frame ids, the whole /scene) interleaved with the tokens and the record headers
  (`itemgetter` picks them in plan order);
- the record headers: their lengths from the token lengths (the comma positions of the orjson
  text, one matrix product with the count of every token in every message), packed by numpy;
- the message index entries and step ends from the same lengths (`Records`).

The bytes are exactly those of the per-message path (`JsonTemplate.fill` and a Message record
per message: opcode, length, channel, sequence, log time, publish time = log time, data).

Where it can (orchestrator/native.py), the split, the fill and the headers are one pass of C over
the orjson text (recording_kernels.c, the same plan as op codes): the Python objects per token and piece are
most of the cost above. Both give the same bytes (tests/test_recording.py).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import numpy as np
import orjson
from mcap.opcode import Opcode

from orchestrator import native
from orchestrator.jsontemplate import JsonTemplate
from orchestrator.step_batch import CosimRows

# a Message record: opcode u8, record length u64, channel u16, sequence u32, log u64, publish u64
HEADER_DTYPE = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"),
                         ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])
HEADER_BYTES = HEADER_DTYPE.itemsize  # 31: the 9-byte record prefix + 22 fixed bytes
_FIXED = HEADER_BYTES - 9  # record length = this + data length
_COMMA = ord(",")
_TRUE, _FALSE = b"true", b"false"
# where a slot of the step plan takes its token from
_NUMBER, _STAMP, _BOOL, _WHOLE, _HEADER = range(5)
# recording_kernels.c's op codes
_OP_BEGIN, _OP_END, _OP_CONST, _OP_NUMBER, _OP_STAMP, _OP_BOOL, _OP_COSIM, _OP_STEP, _OP_VALUE = range(9)
_STAMP_MAX = 48  # bytes of {"sec":…,"nsec":…} at most
_INT_MAX = 21  # bytes of an int64 in decimal at most


@dataclass
class Records:
    """The Message records of B steps, step after step, each step's messages in channel order."""

    data: bytes | memoryview  # a memoryview is the formatter's buffer: valid until its next batch
    log_times: list[int]  # (B,)
    sequences: list[int]  # (B,)
    step_ends: list[int]  # (B,) the end of each step's records in `data`
    offsets: np.ndarray  # (B, M) int64: where each record starts in `data`
    lengths: np.ndarray  # (B, M) int64: each record's length (prefix included)
    channels: tuple[int, ...]  # (M,)

    def __len__(self) -> int:
        return len(self.log_times)

    def detached(self) -> Records:
        """These records with their own copy of the data (the formatter reuses its buffer)."""
        if isinstance(self.data, bytes):
            return self
        return Records(bytes(self.data), self.log_times, self.sequences, self.step_ends,
                       self.offsets.copy(), self.lengths.copy(), self.channels)

    def messages(self, b: int) -> list[tuple[int, bytes]]:
        """Step b's (channel, data) pairs (for the slow paths: public add_message, live view)."""
        view = memoryview(self.data)
        return [(cid, bytes(view[start + HEADER_BYTES:start + length]))
                for cid, start, length in zip(self.channels, self.offsets[b].tolist(),
                                              self.lengths[b].tolist(), strict=True)]


def number_tokens_batch(numbers: np.ndarray) -> tuple[list[bytes], np.ndarray]:
    """JSON text of every element of a C-contiguous float64 array in C order, and the length of
    each text (non-finite values become null)."""
    text = orjson.dumps(numbers.reshape(-1), option=orjson.OPT_SERIALIZE_NUMPY)
    commas = np.flatnonzero(np.frombuffer(text, np.uint8) == _COMMA)
    bounds = np.empty(len(commas) + 2, np.int64)
    bounds[0], bounds[-1] = 0, len(text) - 1
    bounds[1:-1] = commas
    return text[1:-1].split(b","), np.diff(bounds) - 1


class BatchFormatter:
    """The records of every topic of a step, for batches of steps.

    `topics`: (channel id, template) per templated message, in channel order; a template's slots
    index the step's tokens: `n_numbers` numbers, then the timestamp, then `n_bools` booleans.
    After them /cosim/step (`cosim_channel`): its JSON text per step, or, made by the kernel,
    `cosim_template` filled with the step number, the time (number column n_numbers) and the
    values (columns n_numbers + 1 …) or their ints. The numbers matrix has `n_columns` columns.
    """

    def __init__(self, topics: Sequence[tuple[int, JsonTemplate]], cosim_channel: int,
                 n_numbers: int, n_bools: int, cosim_template: JsonTemplate | None = None,
                 n_columns: int | None = None) -> None:
        self.channels = (*(cid for cid, _ in topics), cosim_channel)
        n_messages = len(self.channels)
        n_columns = n_numbers if n_columns is None else n_columns
        stamp_slot, bool_base = n_numbers, n_numbers + 1
        constants: list[bytes] = []
        refs: list[tuple[int, int]] = []
        counts = np.zeros((n_columns + 1 + n_bools, n_messages))
        const_length = np.zeros(n_messages, np.int64)
        tail = b""
        for m, (_, template) in enumerate(topics):
            constants.append(tail)
            refs.append((_HEADER, m))
            tail = template.constants[0]
            const_length[m] = sum(map(len, template.constants))
            for slot, after in zip(template.slot_indices, template.constants[1:], strict=True):
                if slot < n_numbers:
                    ref, row = (_NUMBER, slot), slot
                elif slot == stamp_slot:
                    ref, row = (_STAMP, 0), n_columns
                elif bool_base <= slot < bool_base + n_bools:
                    ref, row = (_BOOL, slot - bool_base), n_columns + 1 + slot - bool_base
                else:
                    raise ValueError(f"template slot {slot} is not a token of the step")
                counts[row, m] += 1
                constants.append(tail)
                refs.append(ref)
                tail = after
        constants += [tail, b""]
        refs += [(_HEADER, n_messages - 1), (_WHOLE, 0)]
        self._constants = constants  # the text before each ref; a step ends with its last ref
        self._refs = np.array(refs, np.int64)
        self._widths = np.array([n_columns, 1, n_bools, 1, n_messages], np.int64)
        self._n_numbers, self._n_bools, self._n_messages = n_columns, n_bools, n_messages
        self._time_column = n_numbers
        self._cosim_template = cosim_template
        self._counts_numbers = counts[:n_columns]
        self._counts_stamp = counts[n_columns]
        self._counts_bools = counts[n_columns + 1:]
        self._const_length = const_length
        self._channel_array = np.array(self.channels, np.uint16)
        self._plans: dict[int, tuple[Any, list[bytes | None]]] = {}
        self._fill = native.fill_records() if cosim_template is not None else None
        if self._fill is not None:
            self._native_plan()

    @property
    def native(self) -> bool:
        """Whether the records are made by recording_kernels.c (else by the Python plan: same bytes)."""
        return self._fill is not None

    def _native_plan(self) -> None:
        """The step plan as recording_kernels.c's op codes, the constants as one pool."""
        ops: list[tuple[int, int]] = []
        pool: list[bytes] = []
        for constant, (space, index) in zip(self._constants, self._refs.tolist(), strict=True):
            if constant:
                ops.append((_OP_CONST, len(pool)))
                pool.append(constant)
            if space == _HEADER:
                if index:
                    ops.append((_OP_END, index - 1))
                ops.append((_OP_BEGIN, index))
            elif space == _WHOLE:
                ops += self._cosim_ops(pool)
            else:
                ops.append(({_NUMBER: _OP_NUMBER, _STAMP: _OP_STAMP, _BOOL: _OP_BOOL}[space], index))
        ops.append((_OP_END, self._n_messages - 1))
        self._ops = np.array(ops, np.int32)
        self._pool = b"".join(pool)
        lengths = np.array([len(c) for c in pool], np.int64)
        self._const_len = lengths
        self._const_off = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
        n_refs = np.bincount(self._refs[:, 0], minlength=5)
        n_values = sum(1 for op, _ in ops if op == _OP_VALUE)
        # bytes per step besides the number tokens and a /cosim/step given as text
        self._step_bound = (len(self._pool) + HEADER_BYTES * self._n_messages
                            + _STAMP_MAX * int(n_refs[_STAMP]) + 5 * int(n_refs[_BOOL])
                            + _INT_MAX * (1 + n_values))
        self._value_base = self._time_column + 1
        self._n_values = n_values
        self._number_uses = int(self._counts_numbers.sum(axis=1).max(initial=0)) + 1  # + cosim
        self._out = bytearray(0)
        self._tok = np.empty(0, np.int64)

    def _cosim_ops(self, pool: list[bytes]) -> list[tuple[int, int]]:
        """OP_COSIM and the ops of /cosim/step's template: step, time, then the values."""
        template = self._cosim_template
        assert template is not None
        block: list[tuple[int, int]] = []
        for i, constant in enumerate(template.constants):
            if constant:
                block.append((_OP_CONST, len(pool)))
                pool.append(constant)
            if i < len(template.slot_indices):
                slot = template.slot_indices[i]
                block.append((_OP_STEP, 0) if slot == 0 else
                             (_OP_NUMBER, self._time_column) if slot == 1 else (_OP_VALUE, slot - 2))
        return [(_OP_COSIM, len(block)), *block]

    def _plan(self, n_steps: int) -> tuple[Any, list[bytes | None]]:
        """For B steps: the getter of every token in record order, and the piece list (constant
        text at the even places, the odd places filled per batch)."""
        plan = self._plans.get(n_steps)
        if plan is None:
            space, index = self._refs[:, 0], self._refs[:, 1]
            bases = np.concatenate(([0], np.cumsum(self._widths * n_steps)[:-1]))
            where = (bases[space][None, :] + np.arange(n_steps)[:, None] * self._widths[space][None, :]
                     + index[None, :])
            pieces: list[bytes | None] = [None] * (2 * where.size + 1)
            pieces[0::2] = [*(self._constants * n_steps), b""]
            plan = self._plans[n_steps] = (itemgetter(*where.ravel().tolist()), pieces)
        return plan

    def format(self, numbers: np.ndarray, log_times: np.ndarray, sequences: np.ndarray,
               bools: np.ndarray, cosim: CosimRows) -> Records:
        """`numbers` (B, n_columns) C-contiguous float64, `log_times` and `sequences` (B,),
        `bools` (B, n_bools), `cosim` the /cosim/step messages of the steps."""
        if self._fill is not None:
            return self._format_native(numbers, log_times, sequences, bools, cosim)
        n_steps = len(log_times)
        whole = cosim.payloads()
        times = log_times.tolist()
        tokens, token_lengths = number_tokens_batch(numbers)
        stamps = [b'{"sec":%d,"nsec":%d}' % divmod(t, 1_000_000_000) for t in times]
        flags = bools.reshape(-1).tolist()
        bool_tokens = [_TRUE if f else _FALSE for f in flags]

        data_length = (self._const_length
                       + token_lengths.reshape(n_steps, -1) @ self._counts_numbers
                       + np.fromiter(map(len, stamps), np.int64, n_steps)[:, None] * self._counts_stamp
                       + (5 - bools.reshape(n_steps, -1).astype(np.int64)) @ self._counts_bools
                       ).astype(np.int64)
        data_length[:, -1] = np.fromiter(map(len, whole), np.int64, n_steps)
        headers = np.empty((n_steps, self._n_messages), HEADER_DTYPE)
        headers["opcode"] = Opcode.MESSAGE
        headers["length"] = data_length + _FIXED
        headers["channel"] = self._channel_array
        headers["sequence"] = sequences[:, None]
        headers["log_time"] = log_times[:, None]
        headers["publish_time"] = log_times[:, None]
        raw = headers.tobytes()
        header_pieces = [raw[i:i + HEADER_BYTES] for i in range(0, len(raw), HEADER_BYTES)]

        getter, pieces = self._plan(n_steps)
        pieces[1::2] = getter([*tokens, *stamps, *bool_tokens, *whole, *header_pieces])
        data = b"".join(pieces)  # type: ignore[arg-type]

        lengths = data_length + HEADER_BYTES
        ends = np.cumsum(lengths.reshape(-1))
        offsets = (ends - lengths.reshape(-1)).reshape(n_steps, -1)
        step_ends = ends[self._n_messages - 1::self._n_messages].tolist()
        return Records(data, times, sequences.tolist(), step_ends, offsets, lengths, self.channels)

    def _format_native(self, numbers: np.ndarray, log_times: np.ndarray, sequences: np.ndarray,
                       bools: np.ndarray, cosim: CosimRows) -> Records:
        n_steps = len(log_times)
        text = orjson.dumps(numbers.reshape(-1), option=orjson.OPT_SERIALIZE_NUMPY)
        modes, steps, ivals, kinds, texts = cosim.arrays(self._n_values)
        whole_data = b"".join(texts)
        whole_off = np.zeros(n_steps + 1, np.int64)
        np.cumsum(np.maximum(modes, 0), out=whole_off[1:])
        times = np.ascontiguousarray(log_times, np.int64)
        seqs = np.ascontiguousarray(sequences, np.int64)
        flags = np.ascontiguousarray(bools, np.uint8)
        bound = n_steps * self._step_bound + self._number_uses * len(text) + len(whole_data)
        if len(self._out) < bound:
            self._out = bytearray(2 * bound)  # a new one: an old view of it may still be in use
        if len(self._tok) < n_steps * self._n_numbers + 1:
            self._tok = np.empty(2 * n_steps * self._n_numbers + 1, np.int64)
        offsets = np.empty((n_steps, self._n_messages), np.int64)
        lengths = np.empty((n_steps, self._n_messages), np.int64)
        out = (ctypes.c_char * len(self._out)).from_buffer(self._out)
        size = self._fill(text, len(text), self._n_numbers,
                          self._ops.ctypes.data, len(self._ops), self._pool,
                          self._const_off.ctypes.data, self._const_len.ctypes.data,
                          flags.ctypes.data, self._n_bools, whole_data, whole_off.ctypes.data,
                          modes.ctypes.data, steps.ctypes.data, ivals.ctypes.data,
                          kinds.ctypes.data, self._n_values, self._value_base,
                          self._channel_array.ctypes.data, self._n_messages,
                          times.ctypes.data, seqs.ctypes.data, n_steps, self._tok.ctypes.data,
                          ctypes.addressof(out), len(self._out), offsets.ctypes.data,
                          lengths.ctypes.data)
        del out  # the bytearray may be replaced later only without a ctypes export on it
        if size < 0:
            raise RuntimeError(f"recording_kernels.c failed ({size}) on a batch of {n_steps} steps")
        step_ends = (offsets[:, -1] + lengths[:, -1]).tolist()
        return Records(memoryview(self._out)[:size], times.tolist(), seqs.tolist(), step_ends,
                       offsets, lengths, self.channels)
