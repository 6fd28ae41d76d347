"""Writing a session bag: :class:`BagWriter` and the CRC-checked mcap storage under it. No rclpy.

Crash safety: :class:`BagWriter` flushes at least every ``flush_period`` seconds (mcap: the
pending chunk is closed and written, rosbags would otherwise hold up to 1 MiB in memory; sqlite3:
the transaction is committed, rosbags would otherwise commit only at close), and keeps a sidecar
file with the session's custom data while the bag is open. After a SIGKILL (no ``metadata.yaml``,
no mcap summary) :func:`~arash_control.session.bag_recovery.recover_bag` rebuilds a complete bag
from the chunks/rows on disk. :attr:`BagWriter.counts` counts a message only once its chunk is in
the file (mcap) or its transaction committed (sqlite3): after a write error it is what recovery
finds.

Damage: the mcap files carry chunk, data-section and summary CRCs and per-topic sequence numbers
(:class:`_CheckedMcapWriter`; rosbags writes zeros), which
:mod:`~arash_control.session.mcap_scan` checks.

Order: messages reach the file in log-time order (what ``mcap doctor`` and rosbag2 expect). The
1 kHz streams of the core arrive in batches stamped at the sample, the DDS topics at their receive
time, so :class:`BagWriter` holds each message for ``reorder_window`` seconds of log time and
writes the held ones oldest first; one that arrives later than that (a consumer stalled longer)
is logged at the newest time already written (its header keeps its stamp) and counted in
:attr:`BagWriter.log_time_raised`.
"""

from __future__ import annotations

import errno
import heapq
import itertools
import math
import os
import re
import sqlite3
import struct
import time
import zlib
from collections import defaultdict
from collections.abc import Mapping, Sequence
from contextlib import suppress
from io import BytesIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection, MessageDefinitionFormat, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.rosbag2.storage_mcap import (
    Channel,
    McapWriter,
    PendingChunk,
    Schema,
    write_channel,
    write_record,
    write_schema,
    write_string,
    write_uint16,
    write_uint32,
    write_uint64,
)

from .bag_metadata import (
    BAG_FORMAT_VERSION,
    DEFAULT_FLUSH_PERIOD,
    DEFAULT_REORDER_WINDOW,
    DEFAULT_STORAGE,
    ROS_DISTRO,
    SIDECAR_NAME,
    STORAGE_CHOICES,
    TOPIC_TYPE_HASH_KEY,
    TYPESTORE,
    BagError,
    BagWriteError,
    to_yaml,
)


class _CrcFile:
    """The storage file of :class:`_CheckedMcapWriter`: passes writes on, keeps a running CRC-32.

    ``crc_at[offset]`` is the CRC of every byte before ``offset`` for each offset where a
    one-byte write (a record's opcode) began: the data-section CRC is the entry of DataEnd.
    """

    def __init__(self, raw: Any, crc: int):
        self._raw = raw
        self.crc = crc
        self.crc_at: dict[int, int] = {}

    def write(self, data: bytes | bytearray | memoryview) -> int:
        if len(data) == 1:
            self.crc_at[self._raw.tell()] = self.crc
        written = self._raw.write(data)
        self.crc = zlib.crc32(data, self.crc)
        return written

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        self._raw.flush()

    def fileno(self) -> int:
        return self._raw.fileno()

    def close(self) -> None:
        self._raw.close()


#: An mcap Message record's opcode, length, channel id, sequence, log and publish time
#: (little-endian, no padding), and the length of its fields before the data.
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8


class _CheckedMcapWriter(McapWriter):
    """rosbags' mcap writer, with what makes damage detectable and recovery resynchronisable.

    rosbags 0.11 writes CRCs of 0 (none) and sequence numbers of 0. This one writes the chunk
    CRC (CRC-32 of the uncompressed chunk records), the data-section and summary CRCs, a
    sequence number per channel (1, 2, ...: a gap tells how many messages a damaged chunk took
    with it), and every schema and channel record once in the data section, outside the chunks
    (rosbags writes them into the pending chunk; a damaged first chunk would then take the
    topics of all later chunks with it). Their copies for recovery are in the summary (a
    complete file) and in the sidecar (:attr:`definitions`, while recording), not repeated in
    the data section, which ``mcap doctor`` counts as duplicates. Channels carry rosbag2
    Jazzy's metadata: ``offered_qos_profiles`` and ``topic_type_hash``. Each chunk is flushed to
    the file as soon as it is written; :attr:`kept` counts its messages only after that.
    The file layout stays rosbag2's (ros2msg schemas, cdr channels, ``rosbag2`` metadata record),
    so ``ros2 bag`` and rosbags read it as before.
    """

    def __init__(self, path: Path, compression: Any) -> None:
        super().__init__(path, compression)
        self.bio.flush()
        self.bio = _CrcFile(self.bio, zlib.crc32(self.path.read_bytes()))  # type: ignore[assignment]
        self.sequences: dict[int, int] = {}
        #: Messages per channel id in chunks written to the file successfully.
        self.kept: dict[int, int] = {}

    def add_msgtype(self, connection: Connection) -> None:
        # rosbags' add_msgtype without its copy in the pending chunk.
        encoding = (
            "ros2msg" if connection.msgdef.format == MessageDefinitionFormat.MSG else "ros2idl"
        )
        schema = Schema(
            len(self.schemas) + 1, connection.msgtype, encoding, connection.msgdef.data
        )
        self.schemas.append(schema)
        write_schema(self.bio, schema)

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        # rosbags' add_connection with rosbag2 Jazzy's metadata and no copy in the pending chunk.
        metadata = BytesIO()
        for key, value in (
            ("offered_qos_profiles", offered_qos_profiles),
            (TOPIC_TYPE_HASH_KEY, connection.digest),
        ):
            write_string(metadata, key)
            write_string(metadata, value)
        channel = Channel(
            connection.id,
            connection.msgtype,
            connection.topic,
            connection.ext.serialization_format,  # type: ignore[union-attr]
            metadata.getvalue(),
        )
        self.channels.append(channel)
        self.channel_stats[connection.id] = 0
        self.kept[connection.id] = 0
        write_channel(self.bio, channel, self.schemas)

    def definitions(self) -> list[dict[str, Any]]:
        """The schema and channel of every channel, as the sidecar keeps them for recovery."""
        schemas = {schema.id: schema for schema in self.schemas}
        out = []
        for channel in self.channels:
            schema = next(s for s in schemas.values() if s.name == channel.schema)
            out.append(
                {
                    "channel_id": channel.id,
                    "topic": channel.topic,
                    "message_encoding": channel.message_encoding,
                    "metadata": _metadata_map(channel.metadata),
                    "schema_id": schema.id,
                    "schema_name": schema.name,
                    "schema_encoding": schema.encoding,
                    "schema_data": schema.data,
                }
            )
        return out

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        # rosbags' McapWriter.write with a sequence number instead of 0, the record's header
        # packed at once (the same bytes as rosbags' field by field: a bag holds a message per
        # sample and topic, and this runs for each).
        cid = connection.id
        sequence = self.sequences.get(cid, 0) + 1
        self.sequences[cid] = sequence
        if timestamp < self.message_start_time:
            self.message_start_time = timestamp
        if timestamp > self.message_end_time:
            self.message_end_time = timestamp
        self.channel_stats[cid] += 1
        chunk = self.chunk
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        size = len(data) if isinstance(data, bytes) else memoryview(data).nbytes
        bio.write(
            _MESSAGE_RECORD.pack(
                0x05, _MESSAGE_FIELDS + size, cid, sequence & 0xFFFFFFFF, timestamp, timestamp
            )
        )
        bio.write(data)
        if bio.tell() > 2**20:
            self.close_chunk()

    def close_chunk(self) -> None:
        # rosbags' McapWriter.close_chunk with the CRC, then a flush to the file.
        raw = self.chunk.bio.getvalue()
        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, len(raw))
        write_uint32(rec, zlib.crc32(raw))
        compressed = self.compressor(raw)
        write_uint32(rec, len(self.compression.encode()))
        rec.write(self.compression.encode())
        write_uint64(rec, len(compressed))
        rec.write(compressed)
        chunk_start = self.bio.tell()
        write_record(self.bio, 0x06, rec)
        chunk_end = self.bio.tell()
        offsets: list[tuple[int, int]] = []
        for cid, msgs in self.chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            rec = BytesIO()
            write_uint16(rec, cid)
            write_uint32(rec, len(msgs) * 16)
            # (log time, offset) per message, as rosbags writes them one uint64 at a time
            rec.write(struct.pack(f"<{2 * len(msgs)}Q", *itertools.chain.from_iterable(msgs)))
            write_record(self.bio, 0x07, rec)
        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, chunk_start)
        write_uint64(rec, chunk_end - chunk_start)
        write_uint32(rec, len(offsets) * 10)
        for cid, offset in offsets:
            write_uint16(rec, cid)
            write_uint64(rec, offset)
        write_uint64(rec, self.bio.tell() - chunk_end)
        write_uint32(rec, len(self.compression.encode()))
        rec.write(self.compression.encode())
        write_uint64(rec, len(compressed))
        write_uint64(rec, len(raw))
        # Counted as kept only once the chunk and its index are in the file (an OSError here
        # leaves them uncounted, and the chunk pending).
        self.bio.flush()
        self.chunks.append(rec)
        for cid, msgs in self.chunk.msgs.items():
            self.kept[cid] = self.kept.get(cid, 0) + len(msgs)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))

    def close(self, version: int, metadata: str) -> None:
        """Finish the file (rosbags' summary), then fill in the data-section and summary CRCs.

        Raises:
            OSError: a write failed.
        """
        crcs = self.bio
        super().close(version, _jazzy_metadata_text(metadata))
        with self.path.open("r+b") as stream:
            size = stream.seek(0, os.SEEK_END)
            stream.seek(size - 37)
            footer = stream.read(29)
            summary_start = struct.unpack_from("<Q", footer, 9)[0]
            data_end = summary_start - 13
            stream.seek(data_end + 9)
            stream.write(struct.pack("<I", crcs.crc_at[data_end]))
            stream.seek(summary_start)
            summary = stream.read(size - 12 - summary_start)
            stream.seek(size - 12)
            stream.write(struct.pack("<I", zlib.crc32(summary)))
            stream.flush()
            os.fsync(stream.fileno())


def _metadata_map(raw: bytes) -> dict[str, str]:
    """The key/value pairs of an mcap channel's metadata bytes (rosbags' encoding, no length)."""
    out: dict[str, str] = {}
    at = 0
    while at < len(raw):
        pair = []
        for _ in range(2):
            size = struct.unpack_from("<I", raw, at)[0]
            pair.append(raw[at + 4 : at + 4 + size].decode())
            at += 4 + size
        out[pair[0]] = pair[1]
    return out


def _jazzy_metadata_text(text: str) -> str:
    """rosbags' rosbag2 metadata YAML with Jazzy's distro and an empty custom data as ``{}``."""
    text = re.sub(r"(?m)^(\s*ros_distro:) rosbags$", rf"\1 {ROS_DISTRO}", text)
    return re.sub(r"(?m)^(\s*custom_data:) null$", r"\1 {}", text)


class _Rosbag2Writer(Writer):
    """rosbags' rosbag2 writer with :class:`_CheckedMcapWriter` for mcap."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _CheckedMcapWriter}


# --------------------------------------------------------------------------------------- writer
class BagWriter:
    """A rosbag2 bag being written, with periodic flushes and a recovery sidecar.

    Not thread-safe: one thread owns it (see :class:`ThreadedBagWriter`). Use as a context
    manager or call :meth:`open` and :meth:`close`.

    Args:
        path: the bag folder to create (must not exist; its parent is created).
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        custom_data: initial session metadata (string values).
        flush_period: longest time [s] written messages may stay in memory (> 0) once they
            leave the reorder window.
        reorder_window: how long [s of log time] a message is held so that later-arriving older
            ones can be written before it (>= 0; 0: in arrival order, times raised as needed).
            A SIGKILL can lose up to ``flush_period + reorder_window`` of the newest data.

    Raises:
        BagError: bad storage name, the folder exists, or it cannot be created (the OS reason).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        storage: str = DEFAULT_STORAGE,
        custom_data: Mapping[str, str] | None = None,
        flush_period: float = DEFAULT_FLUSH_PERIOD,
        reorder_window: float = DEFAULT_REORDER_WINDOW,
    ):
        if storage not in STORAGE_CHOICES:
            raise BagError(f"storage must be one of {STORAGE_CHOICES}, got {storage!r}")
        if not (flush_period > 0 and math.isfinite(flush_period)):
            raise BagError(
                f"flush_period must be a positive number of seconds, got {flush_period!r}"
            )
        if not (reorder_window >= 0 and math.isfinite(reorder_window)):
            raise BagError(
                f"reorder_window must be a non-negative number of seconds, got {reorder_window!r}"
            )
        self.path = Path(path)
        self.storage = storage
        self.flush_period = float(flush_period)
        self._window_ns = int(round(reorder_window * 1e9))
        # Messages held for the reorder window: (log time, arrival, topic, data), a min-heap.
        self._held: list[tuple[int, int, str, bytes | memoryview]] = []
        self._arrival = itertools.count()
        self._held_per_topic: dict[str, int] = {}
        self._newest_ns: int | None = None  # newest log time handed in
        self._written_ns = 0  # newest log time handed to the storage
        self._newest_at_flush: int | None = None
        #: Per topic: messages that arrived after the reorder window and were logged at the
        #: newest time already written instead of their own (their header keeps the stamp).
        self.log_time_raised: dict[str, int] = {}
        self._custom: dict[str, str] = {}
        for key, value in (custom_data or {}).items():
            self.set_custom_data(key, value)
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}
        #: Messages per topic known to be in the storage file: in an mcap chunk written to the
        #: file, in a committed sqlite3 transaction (what a crash or a write error keeps).
        self.counts: dict[str, int] = {}
        #: Messages per topic handed to the storage and not yet in ``counts``.
        self.pending: dict[str, int] = {}
        #: The storage write that failed (the bag is not finished after it: see :meth:`close`).
        self.storage_error: OSError | None = None
        self._last_flush = time.monotonic()
        self._dirty = False
        self._chunks_seen = 0  # mcap chunks written when the counts were last taken

    # -------------------------------------------------------------- life cycle
    def open(self) -> "BagWriter":
        """Create the folder and the storage file, write the sidecar.

        Raises:
            BagError: the folder exists or cannot be created/written.
        """
        if self.path.exists():
            raise BagError(f"bag folder {self.path} exists already: choose another --output")
        for ancestor in self.path.parents:
            if ancestor.exists():
                if not ancestor.is_dir():
                    raise BagError(
                        f"cannot create the bag {self.path}: {ancestor} is a file, not a folder"
                    )
                break
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(
                f"cannot create the folder {self.path.parent}: {exc.strerror or exc}"
            ) from exc
        if not os.access(self.path.parent, os.W_OK):
            raise BagError(f"cannot write in {self.path.parent}: permission denied")
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        writer = _Rosbag2Writer(self.path, version=BAG_FORMAT_VERSION, storage_plugin=plugin)
        try:
            writer.open()
        except (OSError, WriterError, sqlite3.Error) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise BagError(f"cannot create the bag {self.path}: {reason}") from exc
        self._writer = writer
        try:
            self._write_sidecar()
        except OSError as exc:
            self.abort()
            raise BagError(
                f"cannot write in the bag folder {self.path}: {exc.strerror or exc}"
            ) from exc
        self._last_flush = time.monotonic()
        return self

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def close(self) -> None:
        """Write the rest, the mcap summary and ``metadata.yaml``; remove the sidecar.

        After a storage write error (:attr:`storage_error`) an mcap file may end in a torn
        record, so it is not finished: the bag is left for :func:`recover_bag`. A sqlite3 bag is
        rolled back to its last commit and finished with the counts of what was committed.
        On success every message written is in :attr:`counts`.

        Raises:
            BagWriteError: the storage could not be finished, or was not after a write error
                (what is on disk can be recovered with :func:`recover_bag`; the sidecar, with
                ``messages_written`` set to :attr:`counts`, is kept for that).
        """
        writer = self._writer
        if writer is None:
            return
        if self.storage_error is not None and self.storage == "mcap":
            self.abort()
            self._save_sidecar_after_error()
            raise BagWriteError(
                f"the bag {self.path} was not finished after the write error ({self.storage_error}); "
                f"run ros_ws/recover_bag.sh {self.path}",
                written=sum(self.counts.values()),
                cause=self.storage_error,
            )
        if self.storage_error is None:
            try:
                self._release(None)
            except OSError as exc:
                self.storage_error = exc
                return self.close()
        self._writer = None
        if self.storage_error is not None:
            # sqlite3: what the failed transaction held is not in the database; the metadata
            # must not count it either (rosbags counts every message handed to it).
            with suppress(sqlite3.Error):
                writer.storage.conn.rollback()
            for topic, connection in self._connections.items():
                writer.counts[connection.id] = self.counts[topic]
            self.pending = dict.fromkeys(self.pending, 0)
        if any(self.log_time_raised.values()):
            self._custom["log_time_raised"] = to_yaml(dict(self.log_time_raised)).strip()
        for key, value in self._custom.items():
            writer.set_custom_data(key, value)
        storage = writer.storage
        try:
            writer.close()
        except (OSError, sqlite3.Error, WriterError) as exc:
            with suppress(Exception):
                writer.abort()
            self._sync_mcap_counts(storage)
            self._save_sidecar_after_error()
            raise BagWriteError(
                f"cannot finish the bag {self.path}: {exc}; run ros_ws/recover_bag.sh {self.path}",
                written=sum(self.counts.values()),
                cause=exc,
            ) from exc
        self._promote_pending()
        _patch_metadata(self.path)
        with suppress(OSError):
            (self.path / SIDECAR_NAME).unlink()

    def abort(self) -> None:
        """Close the storage file without a summary (keeps what is on disk and the sidecar)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            storage = writer.storage
            # After a write error the file may end in a torn record: appending to it could put a
            # valid-looking chunk after garbage, so nothing more is written.
            if self.storage_error is None:
                with suppress(Exception):  # abort is the last resort: it must not raise
                    self._writer = writer
                    try:
                        self._release(None)
                    finally:
                        self._writer = None
                    self._flush_storage(writer)
                    if self.storage == "sqlite3":
                        self._promote_pending()
            with suppress(Exception):
                writer.abort()
            self._sync_mcap_counts(storage)

    # -------------------------------------------------------------- content
    def set_custom_data(self, key: str, value: str) -> None:
        """Set one custom-data entry (string); the sidecar follows at the next flush."""
        if not isinstance(key, str) or not key:
            raise BagError(f"custom data key must be a non-empty string, got {key!r}")
        if not isinstance(value, str):
            raise BagError(f"custom data {key!r} must be a string, got {type(value).__name__}")
        self._custom[key] = value
        self._dirty = True

    @property
    def custom_data(self) -> dict[str, str]:
        return dict(self._custom)

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def add_topic(self, topic: str, msgtype: str, qos_profiles: Sequence[Qos] = ()) -> None:
        """Declare a topic (once per topic; a second call with the same type is a no-op).

        Raises:
            BagError: the bag is not open, the type is not in the Jazzy typestore, or the topic
                was declared with another type.
        """
        writer = self._require_open()
        known = self._connections.get(topic)
        if known is not None:
            if known.msgtype != msgtype:
                raise BagError(
                    f"topic {topic} is recorded as {known.msgtype}, cannot add it as {msgtype}"
                )
            return
        if msgtype not in TYPESTORE.fielddefs:
            raise BagError(
                f"topic {topic}: message type {msgtype} is not in the ROS 2 Jazzy typestore"
            )
        try:
            connection = writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=list(qos_profiles)
            )
        except WriterError as exc:
            raise BagError(f"cannot add topic {topic} to {self.path}: {exc}") from exc
        self._connections[topic] = connection
        self.counts[topic] = 0
        self.pending[topic] = 0
        self.log_time_raised[topic] = 0
        if self.storage == "mcap":
            # Recovery's copy of the definitions, on disk before any message of the topic.
            try:
                self._write_sidecar()
            except OSError as exc:
                raise BagError(
                    f"cannot write in the bag folder {self.path}: {exc.strerror or exc}"
                ) from exc

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Hand over one serialized (CDR) message with its log time [ns]; it reaches the
        storage in log-time order once it is ``reorder_window`` older than the newest one
        (module docstring); flush if due.

        Raises:
            BagError: topic not declared, bag not open.
            OSError: the storage write failed (disk full, I/O error); nothing is retried.
        """
        self._require_open()
        if topic not in self._connections:
            raise BagError(f"topic {topic} was not added to the bag {self.path}")
        if self.storage_error is not None:
            raise OSError(
                self.storage_error.errno, f"the bag storage failed before: {self.storage_error}"
            )
        stamp = int(timestamp_ns)
        heapq.heappush(self._held, (stamp, next(self._arrival), topic, data))
        self._held_per_topic[topic] = self._held_per_topic.get(topic, 0) + 1
        self.pending[topic] += 1
        if self._newest_ns is None or stamp > self._newest_ns:
            self._newest_ns = stamp
        self._release(self._newest_ns - self._window_ns)
        self.maybe_flush()

    def write_many(
        self, topic: str, timestamps_ns: Sequence[int], data: Sequence[bytes | memoryview]
    ) -> None:
        """:meth:`write` of several messages of one topic, in order, the reorder window applied
        once after them all (what :meth:`write` one by one writes, in the same order, unless it
        would have raised a log time: then in log-time order), then a flush if due.

        Raises:
            BagError: topic not declared, bag not open, lengths differ.
            OSError: the storage write failed (disk full, I/O error); nothing is retried.
        """
        self._require_open()
        if topic not in self._connections:
            raise BagError(f"topic {topic} was not added to the bag {self.path}")
        if len(timestamps_ns) != len(data):
            raise BagError(f"{len(timestamps_ns)} log times for {len(data)} messages on {topic}")
        if self.storage_error is not None:
            raise OSError(
                self.storage_error.errno, f"the bag storage failed before: {self.storage_error}"
            )
        if not data:
            return
        held, arrival, push = self._held, self._arrival, heapq.heappush
        newest = self._newest_ns
        for stamp, message in zip(timestamps_ns, data):
            stamp = int(stamp)
            push(held, (stamp, next(arrival), topic, message))
            if newest is None or stamp > newest:
                newest = stamp
        count = len(data)
        self._held_per_topic[topic] = self._held_per_topic.get(topic, 0) + count
        self.pending[topic] += count
        self._newest_ns = newest
        self._release(newest - self._window_ns)
        self.maybe_flush()

    @property
    def held(self) -> int:
        """Messages in the reorder window (handed over, not yet given to the storage)."""
        return len(self._held)

    def _release(self, up_to_ns: int | None) -> None:
        """Give the storage every held message with a log time <= ``up_to_ns`` (None: all),
        oldest first; a log time below one already written is raised to it (counted)."""
        writer = self._require_open()
        held = self._held
        if not held or (up_to_ns is not None and held[0][0] > up_to_ns):
            return
        pop, per_topic, connections = heapq.heappop, self._held_per_topic, self._connections
        write = writer.write
        mcap = self.storage == "mcap"
        while held and (up_to_ns is None or held[0][0] <= up_to_ns):
            stamp, _, topic, data = pop(held)
            per_topic[topic] -= 1
            if stamp < self._written_ns:
                stamp = self._written_ns
                self.log_time_raised[topic] += 1
            try:
                write(connections[topic], stamp, data)
            except sqlite3.OperationalError as exc:  # sqlite reports ENOSPC/EIO this way
                self.storage_error = OSError(errno.EIO, f"sqlite3: {exc}")
                raise self.storage_error from exc
            except (
                OSError
            ) as exc:  # mcap: a chunk rosbags closed at 1 MiB failed to reach the file
                self.storage_error = exc
                raise
            self._written_ns = stamp
            if mcap and len(writer.storage.chunks) != self._chunks_seen:
                self._sync_mcap_counts(writer.storage)  # rosbags closed a chunk at 1 MiB

    def maybe_flush(self, now: float | None = None) -> bool:
        """Flush if ``flush_period`` has passed since the last flush; True if it flushed."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush < self.flush_period:
            return False
        self.flush()
        return True

    def seconds_to_next_flush(self) -> float:
        return max(0.0, self.flush_period - (time.monotonic() - self._last_flush))

    def flush(self) -> None:
        """Put everything out of the reorder window on disk (mcap: chunk closed, written and
        fsync'd; sqlite3: committed); then it counts in :attr:`counts`.

        Raises:
            OSError: the write failed (:attr:`storage_error` is set, the messages since the last
                flush are not counted).
        """
        writer = self._require_open()
        self._last_flush = time.monotonic()
        if self.storage_error is not None:
            raise OSError(
                self.storage_error.errno, f"the bag storage failed before: {self.storage_error}"
            )
        try:
            # A quiet stretch (nothing newer for a whole flush period) must not keep the last
            # messages in memory: nothing is left to reorder them against.
            if self._newest_ns == self._newest_at_flush:
                self._release(None)
            self._newest_at_flush = self._newest_ns
            self._flush_storage(writer)
        except OSError as exc:
            self.storage_error = exc
            if self.storage == "mcap":
                self._sync_mcap_counts(writer.storage)
            raise
        if self.storage == "mcap":
            self._sync_mcap_counts(writer.storage)
        else:
            self._promote_pending()
        if self._dirty:
            self._write_sidecar()

    # -------------------------------------------------------------- internals
    def _require_open(self) -> Writer:
        if self._writer is None:
            raise BagError(f"the bag {self.path} is not open")
        return self._writer

    @staticmethod
    def _flush_storage(writer: Writer) -> None:
        # rosbags 0.11 keeps an mcap chunk in memory until it reaches 1 MiB and commits sqlite3 only
        # at close; both are too late for crash safety, so reach into its storage objects.
        storage = writer.storage
        if storage is None:
            return
        if hasattr(storage, "close_chunk"):
            if storage.chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()
            os.fsync(storage.bio.fileno())
        elif hasattr(storage, "conn"):
            try:
                storage.conn.commit()
            except sqlite3.OperationalError as exc:
                raise OSError(errno.EIO, f"sqlite3: {exc}") from exc
        else:  # pragma: no cover - a rosbags version with another layout
            raise BagError("unsupported rosbags storage writer: cannot flush (pin rosbags 0.11)")

    def _promote_pending(self) -> None:
        # sqlite3 after a commit: everything given to the storage is in the file; what the reorder
        # window still holds is not.
        for topic, count in self.pending.items():
            held = self._held_per_topic.get(topic, 0)
            self.counts[topic] += count - held
            self.pending[topic] = held

    def _sync_mcap_counts(self, storage: Any) -> None:
        # The mcap storage counts per channel what reached the file (chunk by chunk).
        if not isinstance(storage, _CheckedMcapWriter):
            return
        self._chunks_seen = len(storage.chunks)
        for topic, connection in self._connections.items():
            kept = storage.kept.get(connection.id, 0)
            self.pending[topic] += self.counts[topic] - kept
            self.counts[topic] = kept

    def _save_sidecar_after_error(self) -> None:
        # The sidecar is what recovery reads: it says what was really kept. Best effort (the disk
        # may be full); the log has the same numbers.
        self._custom["messages_written"] = to_yaml(dict(self.counts)).strip()
        with suppress(OSError):
            self._write_sidecar()

    def _write_sidecar(self) -> None:
        content: dict[str, Any] = {"storage": self.storage, "custom_data": dict(self._custom)}
        storage = self._writer.storage if self._writer is not None else None
        if isinstance(storage, _CheckedMcapWriter):
            content["definitions"] = storage.definitions()
        tmp = self.path / (SIDECAR_NAME + ".tmp")
        tmp.write_text(to_yaml(content), encoding="utf-8")
        tmp.replace(self.path / SIDECAR_NAME)
        self._dirty = False


def _patch_metadata(path: Path) -> None:
    """rosbags writes ``ros_distro: rosbags``; the bag's definitions are Jazzy's: say so.

    A line edit, so that the rest of rosbags' ``metadata.yaml`` stays byte for byte; an empty
    ``custom_data`` becomes ``{}`` rather than null.
    """
    meta = path / "metadata.yaml"
    text = _jazzy_metadata_text(meta.read_text(encoding="utf-8"))
    tmp = meta.with_suffix(".yaml.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(meta)
