"""Salvaging a killed run's `.part` file into a valid indexed MCAP (docs/recording.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import foxglove
from foxglove.mcap import MCAPWriteOptions
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from orchestrator.recording.writer import COMPRESSION


def recover(path_part: Path, out: Path) -> int:
    """Copy every message and metadata record of `path_part` that lies in a complete record
    into a new recording `out`, written as a run's is. Records are read in order with mcap's
    `StreamReader`; a chunk is kept whole when its CRC checks, and the first truncated or corrupt
    record (the tail a kill cut off) ends the salvage. Returns the number of messages recovered."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    copies: dict[int, foxglove.Channel] = {}
    recovered = 0
    context = foxglove.Context()
    options = MCAPWriteOptions(compression=COMPRESSION, compression_threads=0, profile="")
    with (
        open(path_part, "rb") as src,
        foxglove.open_mcap(out, allow_overwrite=True, context=context, writer_options=options) as writer,
    ):

        def take(record: Any) -> None:
            nonlocal recovered
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                copy = copies.get(record.channel_id)
                if copy is None:
                    copy = copies[record.channel_id] = _copy_channel(
                        channels[record.channel_id], schemas, context
                    )
                copy.log(record.data, log_time=record.log_time)
                recovered += 1
            elif isinstance(record, Metadata):
                writer.write_metadata(record.name, dict(record.metadata))

        records = StreamReader(src, emit_chunks=True, validate_crcs=True).records
        while True:
            try:
                record = next(records)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            except StopIteration:
                break
            except Exception:  # truncated or corrupt tail: stop at the last good record
                break
            for r in inner:
                take(r)
        writer.write_metadata("recovery", {"source": str(path_part), "messages": str(recovered)})
    for copy in copies.values():
        copy.close()
    return recovered


def _copy_channel(
    channel: Channel, schemas: dict[int, Schema], context: foxglove.Context
) -> foxglove.Channel:
    schema = schemas.get(channel.schema_id)
    return foxglove.Channel(
        channel.topic,
        message_encoding=channel.message_encoding,
        context=context,
        metadata=dict(channel.metadata),
        schema=None
        if schema is None
        else foxglove.Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
    )
