"""The checks of ``mcap doctor`` over the records the ``mcap`` library reads: a test oracle.

The mcap CLI cannot be installed here (its Go module is refused by the module proxy; the Rust CLI
is not published), so this is a Python twin of the Go CLI's ``doctor`` command (foxglove/mcap
``go/cli/mcap/cmd/doctor.go``, the last version before the Go CLI was removed), rule by rule and
with its wording, run over the records of the mcap library's own ``StreamReader`` with
``validate_crcs=True`` (so the chunk and data-section CRCs are the library's checks). Each
``mcap doctor`` warning and error that applies to a ros2 mcap file is here; ``strict`` is its
``--strict-message-order`` (a backwards log time is an error, not a warning).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk


@dataclass
class Diagnosis:
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def count(self, fragment: str) -> int:
        """Warnings and errors whose text contains ``fragment``."""
        return sum(fragment in text for text in self.errors + self.warnings)


def doctor(path: Path, *, strict: bool = False) -> Diagnosis:
    """Diagnose the mcap file ``path`` as ``mcap doctor [--strict-message-order]`` does.

    Raises:
        mcap.exceptions.McapError: the library itself cannot read the file (a CRC, a record).
    """
    out = Diagnosis()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    summary_schemas: set[int] = set()
    summary_channels: set[int] = set()
    chunk_indexes: dict[int, ChunkIndex] = {}
    channels_by_chunk: dict[int, set[int]] = {}
    chunks_at: dict[int, Chunk] = {}
    in_summary = False
    statistics: Statistics | None = None
    message_count, min_time, max_time = 0, 2**64 - 1, 0
    data_end = footer = None

    def schema_record(schema: Schema) -> None:
        previous = schemas.get(schema.id)
        if schema.id == 0:
            out.errors.append("Schema.ID 0 is reserved. Do not make Schema records with ID 0.")
        if previous is not None and (
            previous.name != schema.name
            or previous.encoding != schema.encoding
            or previous.data != schema.data
        ):
            out.errors.append(f"Two schema records with same ID {schema.id} but different content")
        if in_summary:
            if previous is None:
                out.errors.append(
                    f"Schema with id {schema.id} in summary section does not exist in data section"
                )
            summary_schemas.add(schema.id)
        else:
            if previous is not None:
                out.warnings.append(
                    f"Duplicate schema records in data section with ID {schema.id}"
                )
            schemas[schema.id] = schema

    def channel_record(channel: Channel) -> None:
        previous = channels.get(channel.id)
        if previous is not None and (
            previous.schema_id != channel.schema_id
            or previous.topic != channel.topic
            or previous.message_encoding != channel.message_encoding
            or previous.metadata != channel.metadata
        ):
            out.errors.append(
                f"Two channel records with same ID {channel.id} but different content"
            )
        if in_summary:
            if previous is None:
                out.errors.append(
                    f"Channel with ID {channel.id} in summary section does not exist in data section"
                )
            summary_channels.add(channel.id)
        else:
            if previous is not None:
                out.warnings.append(
                    f"Duplicate channel records in data section with ID {channel.id}"
                )
            channels[channel.id] = channel
        if channel.schema_id != 0 and channel.schema_id not in schemas:
            out.errors.append(
                f"Encountered Channel ({channel.id}) with unknown Schema ({channel.schema_id})"
            )

    with path.open("rb") as stream:
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=True)
        for record in reader.records:
            start = len(chunks_at)  # the chunk's number (the library does not give offsets)
            if isinstance(record, Header):
                if not record.library:
                    out.warnings.append("Set the Header.library field")
                if record.profile not in ("", "ros1", "ros2"):
                    out.warnings.append(
                        f"Header.profile field {record.profile!r} is not well-known"
                    )
            elif isinstance(record, Schema):
                schema_record(record)
            elif isinstance(record, Channel):
                channel_record(record)
            elif isinstance(record, Message):
                out.errors.append("a Message record outside a chunk")
            elif isinstance(record, Chunk):
                chunk_min, chunk_max, chunk_messages = 2**64 - 1, 0, 0
                referenced: set[int] = set()
                for inner in breakup_chunk(record, validate_crc=True):
                    if isinstance(inner, Schema):
                        schema_record(inner)
                    elif isinstance(inner, Channel):
                        channel_record(inner)
                    elif isinstance(inner, Message):
                        referenced.add(inner.channel_id)
                        channel = channels.get(inner.channel_id)
                        if channel is None:
                            out.errors.append(
                                f"Got a Message record for channel: {inner.channel_id} before a channel record."
                            )
                        if inner.log_time < max_time:
                            text = (
                                f"Message.log_time {inner.log_time} on "
                                f"{channel.topic if channel else '?'!r} is less than the latest log time {max_time}"
                            )
                            (out.errors if strict else out.warnings).append(text)
                        chunk_min = min(chunk_min, inner.log_time)
                        chunk_max = max(chunk_max, inner.log_time)
                        max_time = max(max_time, inner.log_time)
                        chunk_messages += 1
                        message_count += 1
                    else:
                        out.errors.append(f"Illegal record in chunk: {type(inner).__name__}")
                if chunk_messages:
                    if chunk_min != record.message_start_time:
                        out.errors.append(
                            f"Chunk.message_start_time {record.message_start_time} does not match "
                            f"the earliest message log time {chunk_min}"
                        )
                    if chunk_max != record.message_end_time:
                        out.errors.append(
                            f"Chunk.message_end_time {record.message_end_time} does not match "
                            f"the latest message log time {chunk_max}"
                        )
                    min_time = min(min_time, chunk_min)
                chunks_at[start] = record
                channels_by_chunk[start] = referenced
            elif isinstance(record, MessageIndex):
                pass
            elif isinstance(record, ChunkIndex):
                if record.chunk_start_offset in chunk_indexes:
                    out.errors.append(
                        f"Multiple chunk indexes found for chunk at offset {record.chunk_start_offset}"
                    )
                chunk_indexes[record.chunk_start_offset] = record
            elif isinstance(record, Statistics):
                if statistics is not None:
                    out.errors.append("File contains multiple Statistics records")
                statistics = record
            elif isinstance(record, DataEnd):
                data_end = record
                in_summary = True
            elif isinstance(record, Footer):
                footer = record
    if data_end is None:
        out.errors.append("File does not contain a DataEnd record")
    if footer is None:
        out.errors.append("File does not contain a Footer record")
    # The chunk indexes against the chunks they point at (the lexer's offsets are not exposed by
    # the library's StreamReader: the chunk is found by its start and end times and sizes).
    by_times = {
        (c.message_start_time, c.message_end_time, len(c.data)): c for c in chunks_at.values()
    }
    for at, index in chunk_indexes.items():
        chunk = by_times.get(
            (index.message_start_time, index.message_end_time, index.compressed_size)
        )
        if chunk is None:
            out.errors.append(f"Chunk index points to offset {at} but no such chunk was read")
            continue
        if chunk.uncompressed_size != index.uncompressed_size:
            out.errors.append(f"Chunk at offset {at} has another uncompressed size than its index")
        if chunk.compression != index.compression:
            out.errors.append(f"Chunk at offset {at} has another compression than its index")
    for referenced in channels_by_chunk.values():
        for cid in referenced:
            if chunk_indexes and cid not in summary_channels:
                out.errors.append(
                    f"Indexed chunk contains messages referencing channel ({cid}) not duplicated in summary section"
                )
            channel = channels.get(cid)
            if chunk_indexes and channel is not None and channel.schema_id not in summary_schemas:
                out.errors.append(
                    f"Indexed chunk contains messages referencing schema ({channel.schema_id}) not duplicated in summary section"
                )
    if statistics is not None:
        if message_count:
            if statistics.message_start_time != min_time:
                out.errors.append(
                    f"Statistics has message start time {statistics.message_start_time}, but the "
                    f"minimum message start time is {min_time}"
                )
            if statistics.message_end_time != max_time:
                out.errors.append(
                    f"Statistics has message end time {statistics.message_end_time}, but the "
                    f"maximum message end time is {max_time}"
                )
        if statistics.message_count != message_count:
            out.errors.append(
                f"Statistics has message count {statistics.message_count}, but actual number of "
                f"messages is {message_count}"
            )
    return out
