"""Append the messages of one step, or the records of many (mcap_format), to an `mcap.writer.Writer`.

Why: `Writer.add_message` costs ~3.6 µs per message here (a dataclass, five small writes and two
seeks per record, statistics per message), i.e. ~70 µs for the 19 topics of a step, more than
everything else in the recording. `StepAppender` does the same bookkeeping (chunk message
indexes, chunk time range, file statistics) once per step and writes the step's Message records
with one `write`; `append_records` does it once per run of steps that go into the same chunk,
with the message index entries as numpy arrays. Chunk finalisation, compression, indexes, summary
and footer stay the Writer's. A chunk ends, and the file is flushed, after exactly the same steps
as when the steps come one by one.

It uses the Writer's private state (`_Writer__chunk_builder`, `_Writer__statistics`,
`_Writer__chunk_size`), checked at construction against mcap 1.6's layout; anything unexpected
falls back to the public `add_message`, which gives the same records (tests/test_recording.py
compares both).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from io import BytesIO
from typing import Any

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

from orchestrator.mcap_format import Records

_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # record bytes before the payload
_RECORD_PREFIX = 1 + 8
_OP_MESSAGE = int(Opcode.MESSAGE)  # struct packs a plain int ~15 % faster than the IntEnum


class _FastMessageIndex(MessageIndex):
    """A MessageIndex that writes its (log_time, offset) pairs with one pack, not two per entry."""

    def write(self, stream: Any) -> None:
        n = len(self.records)
        flat = [v for pair in self.records for v in pair]
        stream.write(struct.pack(f"<BQHI{2 * n}Q", Opcode.MESSAGE_INDEX, 2 + 4 + 16 * n,
                                 self.channel_id, 16 * n, *flat))


class _ArrayMessageIndex(MessageIndex):
    """A MessageIndex whose (log_time, offset) pairs come as (n, 2) uint64 arrays, written with
    one `tobytes` (`records` stays empty: only `append_records` adds to it)."""

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.parts: list[np.ndarray] = []

    def write(self, stream: Any) -> None:
        if self.records:
            raise RuntimeError("a step appended one by one into a chunk of array message indexes")
        pairs = np.concatenate(self.parts) if self.parts else np.empty((0, 2), np.uint64)
        n = len(pairs)
        stream.write(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + 16 * n, self.channel_id,
                                 16 * n))
        stream.write(pairs.astype("<u8", copy=False).tobytes())


def _count(chunks: Any, stats: Any, n: int, t_min: int, t_max: int) -> None:
    """Add `n` messages logged between `t_min` and `t_max` to the open chunk's and the file's
    counts and time ranges (what mcap's Writer.add_message does per message)."""
    if chunks.num_messages == 0:
        chunks.message_start_time, chunks.message_end_time = t_min, t_max
    else:
        chunks.message_start_time = min(chunks.message_start_time, t_min)
        chunks.message_end_time = max(chunks.message_end_time, t_max)
    chunks.num_messages += n
    if stats.message_count == 0:
        stats.message_start_time = t_min
    else:
        stats.message_start_time = min(stats.message_start_time, t_min)
    stats.message_end_time = max(stats.message_end_time, t_max)
    stats.message_count += n


class StepAppender:
    """`append(log_time, sequence, messages)` with messages = [(channel_id, data), ...], and
    `append_records(records, flush_due)` for many steps at once."""

    def __init__(self, writer: Writer, *, fast: bool = True) -> None:
        self._writer = writer
        self._chunks: Any = None
        self._stats: Any = None
        if fast:
            chunks = getattr(writer, "_Writer__chunk_builder", None)
            stats = getattr(writer, "_Writer__statistics", None)
            finalize = getattr(writer, "_Writer__maybe_finalize_chunk", None)
            if (chunks is not None and callable(finalize)
                    and isinstance(getattr(writer, "_Writer__chunk_size", None), int)
                    and isinstance(getattr(chunks, "message_indices", None), dict)
                    and isinstance(getattr(chunks, "num_messages", None), int)
                    and isinstance(getattr(getattr(chunks, "record_writer", None), "_buffer", None),
                                   BytesIO)
                    and all(hasattr(stats, a) for a in ("message_count", "message_start_time",
                                                        "message_end_time",
                                                        "channel_message_counts"))):
                self._chunks, self._stats, self._finalize = chunks, stats, finalize

    @property
    def fast(self) -> bool:
        return self._chunks is not None

    def append(self, log_time: int, sequence: int, messages: Sequence[tuple[int, bytes]]) -> None:
        if self._chunks is None:
            for channel_id, data in messages:
                self._writer.add_message(channel_id, log_time, data, log_time, sequence)
            return
        chunks, stats = self._chunks, self._stats
        buffer: BytesIO = chunks.record_writer._buffer  # replaced by the Writer at every chunk end
        offset = buffer.tell()
        indices = chunks.message_indices
        counts = stats.channel_message_counts
        pack = _MESSAGE_HEADER.pack
        pieces: list[bytes] = []
        for channel_id, data in messages:
            index = indices.get(channel_id)
            if index is None:
                index = indices[channel_id] = _FastMessageIndex(channel_id=channel_id, records=[])
            index.records.append((log_time, offset))
            length = _MESSAGE_FIXED + len(data)
            pieces.append(pack(_OP_MESSAGE, length, channel_id, sequence, log_time, log_time))
            pieces.append(data)
            offset += _RECORD_PREFIX + length
            counts[channel_id] += 1
        buffer.write(b"".join(pieces))

        _count(chunks, stats, len(messages), log_time, log_time)
        self._finalize()

    def append_records(self, records: Records, flush_due: Callable[[int], bool]) -> None:
        """Every step of `records`, in order. After each step, as `append` + the sink would: the
        chunk ends if it is over the chunk size, then the file is flushed if `flush_due(log_time)`
        (which also sets the next flush time)."""
        times = records.log_times
        if self._chunks is None:
            for b, log_time in enumerate(times):
                self.append(log_time, records.sequences[b], records.messages(b))
                if flush_due(log_time):
                    self._writer.flush()
            return
        chunk_size = self._writer._Writer__chunk_size  # type: ignore[attr-defined]
        ends = records.step_ends
        first, begin = 0, 0  # the first step and byte of the run not yet written
        size = self._chunks.count
        for b, end in enumerate(ends):
            size += end - (ends[b - 1] if b else 0)
            full = size > chunk_size
            flush = flush_due(times[b])
            if full or flush or b == len(ends) - 1:
                self._write_run(records, first, b + 1, begin, end)
                if full:
                    self._finalize()
                if flush:
                    self._writer.flush()
                first, begin, size = b + 1, end, self._chunks.count

    def _write_run(self, records: Records, first: int, stop: int, begin: int, end: int) -> None:
        """Steps first … stop-1 (bytes begin … end of records.data) into the open chunk."""
        chunks, stats = self._chunks, self._stats
        buffer: BytesIO = chunks.record_writer._buffer
        base = buffer.tell() - begin  # chunk offset of byte 0 of records.data
        buffer.write(memoryview(records.data)[begin:end])
        times = records.log_times[first:stop]
        pairs = np.empty((stop - first, len(records.channels), 2), np.uint64)
        pairs[:, :, 0] = np.array(times, np.uint64)[:, None]
        pairs[:, :, 1] = records.offsets[first:stop] + base
        indices = chunks.message_indices
        counts = stats.channel_message_counts
        for m, channel_id in enumerate(records.channels):
            index = indices.get(channel_id)
            if not isinstance(index, _ArrayMessageIndex):
                if index is not None:
                    raise RuntimeError("mixed per-message and array message indexes in a chunk")
                index = indices[channel_id] = _ArrayMessageIndex(channel_id)
            index.parts.append(pairs[:, m])
            counts[channel_id] += stop - first
        t_min, t_max = min(times), max(times)
        _count(chunks, stats, len(times) * len(records.channels), t_min, t_max)
