"""Append all messages of one step to an `mcap.writer.Writer` in one buffer write.

Why: `Writer.add_message` costs ~3.6 µs per message here (a dataclass, five small writes and two
seeks per record, statistics per message), i.e. ~70 µs for the 19 topics of a step, more than
everything else in the recording. `StepAppender` does the same bookkeeping (chunk message
indexes, chunk time range, file statistics) once per step and writes the step's Message records
with one `write`; chunk finalisation, compression, indexes, summary and footer stay the Writer's.

It uses the Writer's private state (`_Writer__chunk_builder`, `_Writer__statistics`), checked at
construction against mcap 1.6's layout; anything unexpected falls back to the public
`add_message`, which gives the same records (tests/test_recording.py compares both).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from io import BytesIO
from typing import Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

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


class StepAppender:
    """`append(log_time, sequence, messages)` with messages = [(channel_id, data), ...]."""

    def __init__(self, writer: Writer, *, fast: bool = True) -> None:
        self._writer = writer
        self._chunks: Any = None
        self._stats: Any = None
        if fast:
            chunks = getattr(writer, "_Writer__chunk_builder", None)
            stats = getattr(writer, "_Writer__statistics", None)
            finalize = getattr(writer, "_Writer__maybe_finalize_chunk", None)
            if (chunks is not None and callable(finalize)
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

        n = len(messages)
        if chunks.num_messages == 0:
            chunks.message_start_time = log_time
            chunks.message_end_time = log_time
        else:
            chunks.message_start_time = min(chunks.message_start_time, log_time)
            chunks.message_end_time = max(chunks.message_end_time, log_time)
        chunks.num_messages += n
        if stats.message_count == 0:
            stats.message_start_time = log_time
        else:
            stats.message_start_time = min(stats.message_start_time, log_time)
        stats.message_end_time = max(stats.message_end_time, log_time)
        stats.message_count += n
        self._finalize()
