"""Bag files of trainee sessions: write, read, order and recover rosbag2 bags. No rclpy.

The console's bags are rosbag2 folders that ``ros2 bag`` (ROS 2 Jazzy) reads on a lab machine:
``metadata.yaml`` in rosbag2 format version 8 (Jazzy's; rosbags' newer version 9 changes the
QoS field, which Jazzy's yaml-cpp reader cannot parse), one storage file, **mcap** by default (the
Jazzy default; rosbags' own default is sqlite3), sqlite3 on request, message definitions and
type hashes from the Jazzy typestore of ``rosbags``. Messages are stored as the CDR bytes that
came off the wire (no deserialisation on the recording path).

Crash safety: :class:`BagWriter` flushes at least every ``flush_period`` seconds (mcap: the
pending chunk is closed and written, rosbags would otherwise hold up to 1 MiB in memory; sqlite3:
the transaction is committed, rosbags would otherwise commit only at close), and keeps a sidecar
file with the session's custom data while the bag is open. After a SIGKILL (no ``metadata.yaml``,
no mcap summary) :func:`recover_bag` rebuilds a complete bag from the chunks/rows on disk.
:attr:`BagWriter.counts` counts a message only once its chunk is in the file (mcap) or its
transaction committed (sqlite3): after a write error it is what recovery finds.

Damage: the mcap files carry chunk, data-section and summary CRCs and per-topic sequence numbers
(:class:`_CheckedMcapWriter`; rosbags writes zeros). :func:`check_bag` finds and places damage;
:func:`recover_bag` skips a damaged chunk and resynchronises on the next intact one, and tells
the truncated tail a kill leaves from corruption (:class:`Damage`).

Custom data (``metadata.yaml`` ``custom_data``, strings only): see :data:`CUSTOM_DATA_KEYS`.
"""

from __future__ import annotations

import errno
import heapq
import importlib
import math
import mmap
import os
import queue
import re
import shutil
import sqlite3
import struct
import subprocess
import threading
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from io import BytesIO
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.rosbag2.storage_mcap import (
    DECOMPRESSORS,
    McapWriter,
    PendingChunk,
    write_channel,
    write_record,
    write_schema,
    write_uint16,
    write_uint32,
    write_uint64,
)
from rosbags.typesys import Stores, get_typestore

#: Message definitions and type hashes of ROS 2 Jazzy (what a lab machine's ``ros2 bag`` expects).
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
#: rosbag2 metadata version written (Jazzy's rosbag2_storage writes and understands 8).
BAG_FORMAT_VERSION = 8
ROS_DISTRO = "jazzy"
STORAGE_CHOICES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"
#: Longest time written data may stay in memory (s): what a SIGKILL can lose.
DEFAULT_FLUSH_PERIOD = 0.5
#: Sidecar file in the bag folder while a bag is open (custom data for recovery); removed on close.
SIDECAR_NAME = "arash_session.yaml"
#: Topic (relative to the console namespace) of the controller's configuration, std_msgs/String YAML.
CONTROLLER_CONFIG_TOPIC = "controller_config"
STRING_TYPE = "std_msgs/msg/String"

#: Keys of the session metadata in ``custom_data`` (all values are strings).
CUSTOM_DATA_KEYS = (
    "arash_format",       # version of this custom-data layout ("1")
    "trainee",            # trainee ID
    "trainer",            # trainer ID
    "note",               # free text
    "namespace",          # console namespace, e.g. /arash
    "software_version",   # git describe of the recording software
    "start_time",         # ISO 8601 UTC of the recorder start
    "start_time_ns",      # same, ns since the epoch
    "controller_config",  # YAML mapping of every parameter of <ns>/controller (first fetched)
    "topics_requested",   # YAML list
    "end_time",           # ISO 8601 UTC, written at close
    "stop_reason",        # why the recording ended (signal, write error, ...)
    "messages_received",  # YAML mapping topic -> count handed to the writer
    "messages_written",   # YAML mapping topic -> count written
    "publisher_sequence_gaps",  # YAML mapping topic -> messages lost before the recorder
    "recovery_damage",    # YAML list: corrupted parts recover_bag skipped (only when there were)
)
ARASH_FORMAT = "1"

_INFINITE_NS = 2**63 - 1  # rclpy's Infinite duration; rmw's RMW_DURATION_INFINITE is the same


class BagError(Exception):
    """A bag cannot be created, opened, read or recovered; the message names the bag and why."""


class BagWriteError(BagError):
    """Writing a bag failed (disk full, I/O error); ``written`` messages are in the bag."""

    def __init__(self, message: str, *, written: int, cause: BaseException | None = None):
        super().__init__(message)
        self.written = written
        self.cause = cause


# --------------------------------------------------------------------------------------- helpers
def utc_iso(ns: int) -> str:
    """ISO 8601 UTC (microseconds) of ``ns`` nanoseconds since the epoch."""
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="microseconds")


def session_folder_name(start_ns: int, trainee: str) -> str:
    """``2026-12-12T15-04-05_<trainee>`` (UTC; characters unsafe in file names replaced)."""
    stamp = datetime.fromtimestamp(start_ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%dT%H-%M-%S")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in trainee) or "anonymous"
    return f"{stamp}_{safe}"


def software_version(repo: str | os.PathLike[str] | None = None) -> str:
    """``git describe --always --dirty --tags`` of the source tree, or ``"unknown"``.

    Blocks for at most 5 s (a subprocess): call it at start-up, not in a callback.
    """
    where = Path(repo) if repo is not None else Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5.0,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def _duration_time(ns: int) -> QosTime:
    ns = _INFINITE_NS if ns >= _INFINITE_NS or ns < 0 else int(ns)
    sec, nsec = divmod(ns, 1_000_000_000)
    return QosTime(sec=sec, nsec=nsec)


def ros_message_class(msgtype: str) -> type:
    """The generated Python (rclpy) message class of ``pkg/msg/Type``.

    Raises:
        ImportError: the package is not installed here; ValueError: not ``pkg/msg/Type``.
    """
    parts = msgtype.split("/")
    if len(parts) != 3:
        raise ValueError(f"message type must be pkg/msg/Type, got {msgtype!r}")
    package, kind, name = parts
    module = importlib.import_module(f"{package}.{kind}")
    try:
        return getattr(module, name)
    except AttributeError as exc:
        raise ImportError(f"{package}.{kind} has no {name}") from exc


def qos_from_profile(profile: Any) -> Qos:
    """A rosbags ``Qos`` from an rclpy ``QoSProfile`` (duck-typed: no rclpy import here).

    The policy enums of rclpy and rosbags share their integer values (both are rmw's).
    """

    def ns(duration: Any) -> int:
        return int(getattr(duration, "nanoseconds", 0))

    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_duration_time(ns(profile.deadline)),
        lifespan=_duration_time(ns(profile.lifespan)),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_duration_time(ns(profile.liveliness_lease_duration)),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def make_qos(*, reliable: bool = True, transient_local: bool = False, depth: int = 10) -> Qos:
    """A rosbags ``Qos`` (KEEP_LAST ``depth``, default deadline/lifespan/liveliness)."""
    infinite = _duration_time(_INFINITE_NS)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


def to_yaml(data: Any) -> str:
    """Block-style YAML text of plain data (keys in insertion order)."""
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


def serialize_string(text: str) -> bytes:
    """CDR bytes of a ``std_msgs/msg/String``."""
    return bytes(TYPESTORE.serialize_cdr(TYPESTORE.types[STRING_TYPE](data=text), STRING_TYPE))


# ------------------------------------------------------------------------------- mcap storage
MCAP_MAGIC = b"\x89MCAP0\r\n"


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


class _CheckedMcapWriter(McapWriter):
    """rosbags' mcap writer, with what makes damage detectable and recovery resynchronisable.

    rosbags 0.11 writes CRCs of 0 (none) and sequence numbers of 0. This one writes the chunk
    CRC (CRC-32 of the uncompressed chunk records), the data-section and summary CRCs, a
    sequence number per channel (1, 2, ...: a gap tells how many messages a damaged chunk took
    with it), and every schema and channel record also outside the chunks (a damaged first
    chunk then does not take the topics of all later chunks with it). Each chunk is flushed to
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
        super().add_msgtype(connection)
        write_schema(self.bio, self.schemas[-1])

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        super().add_connection(connection, offered_qos_profiles)
        self.kept[connection.id] = 0
        write_channel(self.bio, self.channels[-1], self.schemas)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        # rosbags' McapWriter.write with a sequence number instead of 0.
        cid = connection.id
        sequence = self.sequences.get(cid, 0) + 1
        self.sequences[cid] = sequence
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[cid] += 1
        self.chunk.message_start_time = min(timestamp, self.chunk.message_start_time)
        self.chunk.message_end_time = max(timestamp, self.chunk.message_end_time)
        self.chunk.msgs[cid].append((timestamp, self.chunk.bio.tell()))
        rec = BytesIO()
        write_uint16(rec, cid)
        write_uint32(rec, sequence & 0xFFFFFFFF)
        write_uint64(rec, timestamp)
        write_uint64(rec, timestamp)
        rec.write(data)
        write_record(self.chunk.bio, 0x05, rec)
        if self.chunk.bio.tell() > 2**20:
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
            for ts, offset in msgs:
                write_uint64(rec, ts)
                write_uint64(rec, offset)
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
        super().close(version, metadata)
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
        flush_period: longest time [s] written messages may stay in memory (> 0).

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
    ):
        if storage not in STORAGE_CHOICES:
            raise BagError(f"storage must be one of {STORAGE_CHOICES}, got {storage!r}")
        if not (flush_period > 0 and math.isfinite(flush_period)):
            raise BagError(f"flush_period must be a positive number of seconds, got {flush_period!r}")
        self.path = Path(path)
        self.storage = storage
        self.flush_period = float(flush_period)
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
                    raise BagError(f"cannot create the bag {self.path}: {ancestor} is a file, not a folder")
                break
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create the folder {self.path.parent}: {exc.strerror or exc}") from exc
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
            raise BagError(f"cannot write in the bag folder {self.path}: {exc.strerror or exc}") from exc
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
        self._writer = None
        if self.storage_error is not None:
            # sqlite3: what the failed transaction held is not in the database; the metadata
            # must not count it either (rosbags counts every message handed to it).
            with suppress(sqlite3.Error):
                writer.storage.conn.rollback()
            for topic, connection in self._connections.items():
                writer.counts[connection.id] = self.counts[topic]
            self.pending = dict.fromkeys(self.pending, 0)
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
                raise BagError(f"topic {topic} is recorded as {known.msgtype}, cannot add it as {msgtype}")
            return
        if msgtype not in TYPESTORE.fielddefs:
            raise BagError(f"topic {topic}: message type {msgtype} is not in the ROS 2 Jazzy typestore")
        try:
            connection = writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=list(qos_profiles)
            )
        except WriterError as exc:
            raise BagError(f"cannot add topic {topic} to {self.path}: {exc}") from exc
        self._connections[topic] = connection
        self.counts[topic] = 0
        self.pending[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message with its receive time [ns]; flush if due.

        Raises:
            BagError: topic not declared, bag not open.
            OSError: the storage write failed (disk full, I/O error); nothing is retried.
        """
        writer = self._require_open()
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"topic {topic} was not added to the bag {self.path}")
        if self.storage_error is not None:
            raise OSError(self.storage_error.errno, f"the bag storage failed before: {self.storage_error}")
        try:
            writer.write(connection, int(timestamp_ns), data)
        except sqlite3.OperationalError as exc:  # sqlite reports ENOSPC/EIO as OperationalError
            self.storage_error = OSError(errno.EIO, f"sqlite3: {exc}")
            raise self.storage_error from exc
        except OSError as exc:  # mcap: a chunk rosbags closed at 1 MiB failed to reach the file
            self.storage_error = exc
            raise
        self.pending[topic] += 1
        if self.storage == "mcap" and len(writer.storage.chunks) != self._chunks_seen:
            self._sync_mcap_counts(writer.storage)  # rosbags closed a chunk at 1 MiB
        self.maybe_flush()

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
        """Put everything written so far on disk (mcap: chunk closed, written and fsync'd;
        sqlite3: committed); then it counts in :attr:`counts`.

        Raises:
            OSError: the write failed (:attr:`storage_error` is set, the messages since the last
                flush are not counted).
        """
        writer = self._require_open()
        self._last_flush = time.monotonic()
        if self.storage_error is not None:
            raise OSError(self.storage_error.errno, f"the bag storage failed before: {self.storage_error}")
        try:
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
        for topic, count in self.pending.items():
            self.counts[topic] += count
            self.pending[topic] = 0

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
        content = {"storage": self.storage, "custom_data": dict(self._custom)}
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
    text = meta.read_text(encoding="utf-8")
    text = re.sub(r"(?m)^(\s*ros_distro:) rosbags$", rf"\1 {ROS_DISTRO}", text)
    text = re.sub(r"(?m)^(\s*custom_data:) null$", r"\1 {}", text)
    tmp = meta.with_suffix(".yaml.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(meta)


# ------------------------------------------------------------------------------ threaded writer
@dataclass
class WriterStats:
    """Counters of a :class:`ThreadedBagWriter` (read them from any thread)."""

    submitted: dict[str, int] = field(default_factory=dict)
    written: dict[str, int] = field(default_factory=dict)  # on disk (BagWriter.counts)
    refused: int = 0           # submitted after a write error or after close: not in the bag
    queue_high_water: int = 0  # deepest the queue got (messages)
    flushes: int = 0


class ThreadedBagWriter:
    """A :class:`BagWriter` owned by a writer thread, fed through a queue.

    :meth:`submit` never blocks and never touches the disk, so it can be called from a ROS
    callback at kHz rates. On a write error (``OSError``, e.g. ENOSPC or EFBIG) the thread stops
    writing, keeps what was written (it tries to finish the bag; after a failed mcap write, or if
    finishing fails too, the bag is left for :func:`recover_bag`), stores the error in
    :attr:`error` and calls ``on_error(error)`` from the writer thread. ``stats.written`` and the
    error's ``written`` count what is on disk (:attr:`BagWriter.counts`), not what was handed
    to the storage.

    Test hook: ``fail_after_messages=N`` makes the writer thread raise
    ``OSError(ENOSPC)`` instead of writing message N+1 (a disk-full simulation without root).

    Args:
        writer: an unopened :class:`BagWriter`.
        on_error: called once, from the writer thread, with the :class:`BagWriteError`.
        fail_after_messages: test hook, see above (None = off).

    Raises:
        BagError: from :meth:`BagWriter.open` (raised by :meth:`start`).
    """

    _STOP = object()

    def __init__(
        self,
        writer: BagWriter,
        *,
        on_error: Callable[[BagWriteError], None] | None = None,
        fail_after_messages: int | None = None,
    ):
        self.bag = writer
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._on_error = on_error
        self._fail_after = fail_after_messages
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._lock = threading.Lock()
        self._accepting = False
        self.stats = WriterStats()
        self.error: BagWriteError | None = None
        self.close_error: BagWriteError | None = None
        self._written_total = 0
        self._opened = threading.Event()
        self._open_error: BagError | None = None

    def start(self) -> "ThreadedBagWriter":
        """Start the writer thread and open the bag there (sqlite3 connections belong to the
        thread that made them); waits for the bag to be open.

        Raises:
            BagError: the bag cannot be created.
        """
        self._thread.start()
        self._opened.wait()
        if self._open_error is not None:
            self._thread.join()
            raise self._open_error
        with self._lock:
            self._accepting = True
        return self

    def __enter__(self) -> "ThreadedBagWriter":
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    @property
    def accepting(self) -> bool:
        return self._accepting

    def add_topic(self, topic: str, msgtype: str, qos_profiles: Sequence[Qos] = ()) -> None:
        """Queue a topic declaration (before its first message)."""
        self._put(("topic", topic, msgtype, tuple(qos_profiles)))

    def set_custom_data(self, key: str, value: str) -> None:
        """Queue a custom-data update."""
        if not isinstance(value, str):
            raise BagError(f"custom data {key!r} must be a string, got {type(value).__name__}")
        self._put(("custom", key, value))

    def submit(self, topic: str, timestamp_ns: int, data: bytes) -> bool:
        """Queue one message; False (and counted as refused) after an error or close.

        Call it from one thread (the ROS callback thread): it takes no lock, on the hot path of a
        kHz recorder; a message that races with :meth:`close` is still written (close drains).
        """
        if not self._accepting:
            self.stats.refused += 1
            return False
        submitted = self.stats.submitted
        submitted[topic] = submitted.get(topic, 0) + 1
        self._queue.put(("msg", topic, timestamp_ns, data))
        return True

    def queue_size(self) -> int:
        return self._queue.qsize()

    def close(self, timeout: float | None = None) -> BagWriteError | None:
        """Stop accepting, write what is queued, finish the bag; returns the error if any.

        Args:
            timeout: longest wait [s] for the writer thread (None = until done).
        """
        with self._lock:
            was_accepting, self._accepting = self._accepting, False
        if self._thread.is_alive():
            if was_accepting:
                self._queue.put(self._STOP)
            self._thread.join(timeout)
        elif self.bag.is_open:  # the thread ended without closing (cannot normally happen)
            self.bag.abort()
        return self.error or self.close_error

    # -------------------------------------------------------------- thread
    def _put(self, item: tuple) -> None:
        with self._lock:
            if not self._accepting:
                return
        self._queue.put(item)

    def _run(self) -> None:
        try:
            self.bag.open()
        except BagError as exc:
            self._open_error = exc
            return
        finally:
            self._opened.set()
        while True:
            try:
                item = self._queue.get(timeout=max(0.001, self.bag.seconds_to_next_flush()))
            except queue.Empty:
                item = None
            try:
                if item is self._STOP:
                    self._finish()
                    return
                if item is not None:
                    self._handle(item)
                    depth = self._queue.qsize()
                    if depth > self.stats.queue_high_water:
                        self.stats.queue_high_water = depth
                if self.bag.maybe_flush():
                    self.stats.flushes += 1
                    self.stats.written = dict(self.bag.counts)
            except OSError as exc:
                self._fail(exc)
                return
            except Exception as exc:  # noqa: BLE001 - whatever stops the writer must stop recording loudly
                # BagError: an item the bag refuses (unknown topic, type not in the typestore);
                # anything else is a bug: either way the recording stops with the reason.
                self._fail(exc)
                return

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == "msg":
            _, topic, timestamp_ns, data = item
            if self._fail_after is not None and self._written_total >= self._fail_after:
                raise OSError(errno.ENOSPC, "No space left on device (injected by the fail_after_messages test hook)")
            self.bag.write(topic, timestamp_ns, data)
            self._written_total += 1
            # Replaced, not updated: other threads read it; a message counts once on disk.
            self.stats.written = dict(self.bag.counts)
        elif kind == "topic":
            _, topic, msgtype, qos = item
            self.bag.add_topic(topic, msgtype, qos)
        elif kind == "custom":
            _, key, value = item
            self.bag.set_custom_data(key, value)

    def _finish(self) -> None:
        # Drain what is still queued (close() stops accepting first, so this terminates).
        try:
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is not self._STOP:
                    self._handle(item)
        except (OSError, BagError) as exc:
            self._fail(exc)
            return
        self._record_counts()
        try:
            self.bag.close()
        except BagWriteError as exc:
            self.close_error = exc
        self.stats.written = dict(self.bag.counts)

    def _record_counts(self) -> None:
        # Written into the metadata by close, so: what close keeps if it succeeds (everything
        # handed to the storage); if it fails, BagWriter puts what is on disk in the sidecar.
        handed = {t: self.bag.counts.get(t, 0) + self.bag.pending.get(t, 0) for t in self.bag.counts}
        with suppress(BagError):
            self.bag.set_custom_data("messages_received", to_yaml(dict(self.stats.submitted)).strip())
            self.bag.set_custom_data("messages_written", to_yaml(handed).strip())

    def _fail(self, exc: BaseException) -> None:
        with self._lock:
            self._accepting = False
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        code = errno.errorcode.get(exc.errno, "") if isinstance(exc, OSError) and exc.errno else ""
        message = (
            f"writing the bag {self.bag.path} failed{' (' + code + ')' if code else ''}: {reason}; "
            "recording stopped"
        )
        dropped = self._queue.qsize()
        self.stats.refused += dropped
        self._record_counts()
        with suppress(BagError):
            self.bag.set_custom_data("stop_reason", message)
        unfinished = ""
        try:
            self.bag.close()
        except BagWriteError as close_exc:
            unfinished = f"; the bag could not be finished ({close_exc.cause}): run ros_ws/recover_bag.sh {self.bag.path}"
            self.bag.abort()
        # Only now is it known what reached the disk (close writes what was still pending).
        self.stats.written = dict(self.bag.counts)
        written = sum(self.bag.counts.values())
        message += f"; the {written} messages written before are kept" + unfinished
        self.error = BagWriteError(message, written=written, cause=exc)
        if self._on_error is not None:
            self._on_error(self.error)


# --------------------------------------------------------------------------------------- reading
class RawMessage(NamedTuple):
    """One message of a bag as stored."""

    topic: str
    msgtype: str
    timestamp: int  # receive time [ns] (the bag's timestamp)
    data: bytes     # CDR


class OrderedMessage(NamedTuple):
    """A message with the time it is ordered and paced by."""

    order_time: int  # header stamp [ns] or receive time [ns]
    topic: str
    msgtype: str
    timestamp: int
    data: bytes


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: name, type, message count, the offered QoS recorded."""

    name: str
    msgtype: str
    count: int
    qos_profiles: tuple[Qos, ...]


@dataclass(frozen=True)
class BagInfo:
    """What ``ros2 bag info`` shows, plus the custom data."""

    path: Path
    storage: str
    version: int
    start_ns: int
    duration_ns: int
    message_count: int
    topics: dict[str, TopicSummary]
    custom_data: dict[str, str]
    ros_distro: str | None


def _open_reader(path: Path) -> Reader:
    if not path.is_dir():
        raise BagError(f"{path} is not a bag folder")
    if not (path / "metadata.yaml").is_file():
        hint = " (it was not closed cleanly: run ros_ws/recover_bag.sh first)" if (path / SIDECAR_NAME).exists() else ""
        raise BagError(f"{path} has no metadata.yaml{hint}")
    reader = Reader(path)
    try:
        reader.open()
    except (ReaderError, OSError, KeyError, ValueError) as exc:
        raise BagError(f"cannot open the bag {path}: {exc}") from exc
    return reader


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Summary of a bag from its ``metadata.yaml``.

    Raises:
        BagError: not a bag, unreadable, malformed.
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        topics = {
            conn.topic: TopicSummary(
                conn.topic,
                conn.msgtype,
                conn.msgcount,
                tuple(conn.ext.offered_qos_profiles) if isinstance(conn.ext, ConnectionExtRosbag2) else (),
            )
            for conn in reader.connections
        }
        return BagInfo(
            path=path,
            storage=str(meta["storage_identifier"]),
            version=int(meta["version"]),
            start_ns=int(meta["starting_time"]["nanoseconds_since_epoch"]),
            duration_ns=int(meta["duration"]["nanoseconds"]),
            message_count=int(meta["message_count"]),
            topics=topics,
            custom_data={str(k): str(v) for k, v in (meta.get("custom_data") or {}).items()},
            ros_distro=meta.get("ros_distro"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"malformed metadata.yaml in {path}: {exc}") from exc
    finally:
        reader.close()


def iter_raw(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
    """Messages of a bag in receive-time order, as stored (optionally only ``topics``).

    Raises:
        BagError: not a bag, unreadable, or a storage error while reading.
    """
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    reader = _open_reader(path)
    try:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return
        try:
            for connection, timestamp, data in reader.messages(connections=connections):
                yield RawMessage(connection.topic, connection.msgtype, timestamp, bytes(data))
        except (ReaderError, OSError, sqlite3.Error, struct.error) as exc:
            hint = f"; ros_ws/recover_bag.sh {path} rebuilds it from its intact chunks" if isinstance(exc, ReaderError) else ""
            raise BagError(f"error reading {path}: {exc}{hint}") from exc
    finally:
        reader.close()


def deserialize(message: RawMessage | OrderedMessage) -> Any:
    """The message as a rosbags (Jazzy typestore) object.

    Raises:
        BagError: the bytes do not decode as the message's type.
    """
    try:
        return TYPESTORE.deserialize_cdr(message.data, message.msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises assorted errors on bad CDR
        raise BagError(f"cannot decode a {message.msgtype} message on {message.topic}: {exc}") from exc


def has_header(msgtype: str) -> bool:
    """True if the type's first field is a ``std_msgs/msg/Header`` called ``header``."""
    fields = TYPESTORE.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    name, (_, ref) = fields[1][0]
    return name == "header" and ref == "std_msgs/msg/Header"


def header_stamp_ns(msgtype: str, data: bytes) -> int | None:
    """``header.stamp`` [ns] read straight from the CDR bytes, None without a header.

    The header is the first member, so its stamp (int32 sec, uint32 nanosec) sits right after the
    4-byte encapsulation; byte order from the encapsulation identifier.
    """
    if not has_header(msgtype) or len(data) < 12:
        return None
    little = data[1] & 0x01
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def ordered_messages(
    path: str | os.PathLike[str],
    *,
    order: str = "receive",
    topics: Iterable[str] | None = None,
    window_ns: int = 1_000_000_000,
) -> Iterator[OrderedMessage]:
    """Messages in receive-time or header-stamp order.

    ``order="header"``: messages with a header are ordered by ``header.stamp`` (others and zero
    stamps by receive time) through a reorder window of ``window_ns`` of receive time: exact as
    long as no message arrives more than ``window_ns`` after its stamp (1 s by default).

    Raises:
        BagError: unknown order, or from :func:`iter_raw`.
    """
    if order not in ("receive", "header"):
        raise BagError(f"order must be 'receive' or 'header', got {order!r}")
    if order == "receive":
        for msg in iter_raw(path, topics):
            yield OrderedMessage(msg.timestamp, msg.topic, msg.msgtype, msg.timestamp, msg.data)
        return
    pending: list[tuple[int, int, OrderedMessage]] = []
    counter = 0
    for msg in iter_raw(path, topics):
        stamp = header_stamp_ns(msg.msgtype, msg.data)
        key = stamp if stamp else msg.timestamp
        heapq.heappush(pending, (key, counter, OrderedMessage(key, msg.topic, msg.msgtype, msg.timestamp, msg.data)))
        counter += 1
        while pending and pending[0][0] <= msg.timestamp - window_ns:
            yield heapq.heappop(pending)[2]
    while pending:
        yield heapq.heappop(pending)[2]


# ------------------------------------------------------------------------------ mcap scanning
_CHUNK_COMPRESSIONS = frozenset(DECOMPRESSORS)
_MCAP_OPCODES = frozenset(range(0x01, 0x10))
_DATA_END_RECORD = b"\x0f" + (4).to_bytes(8, "little")


class _Damaged(Exception):
    """A record that does not parse or does not check (internal to the scanner).

    ``incomplete``: it runs past the end of the file (what a kill leaves); ``end``: where the
    record ends by its own length field, when that is plausible.
    """

    def __init__(self, reason: str, *, incomplete: bool = False, end: int | None = None):
        super().__init__(reason)
        self.reason = reason
        self.incomplete = incomplete
        self.end = end
        self.chunk: int | None = None  # set by the scanner for a chunk record
        self.time_range: tuple[int, int] | None = None  # the chunk header's, when readable


@dataclass(frozen=True)
class Damage:
    """One damaged stretch of a storage file, as :func:`check_bag` and :func:`recover_bag` name it.

    ``start``/``end`` are byte offsets in the file ([start, end): from the first record that
    failed to where intact records resume, or the end of the file). ``chunk`` is the number of
    the chunk record at ``start`` (1 = the first chunk of the file; counted as found, so after a
    stretch that could not be parsed at all the numbers may run low: the offsets are exact).
    ``lost`` is the number of messages lost with it when known (from the chunk's message index or
    the gap in the per-topic sequence numbers), ``lost_at_least`` when it is only a lower bound.
    ``truncation`` is the incomplete last record that a kill or a full disk leaves (expected);
    everything else is corruption.
    """

    start: int
    end: int
    reason: str
    chunk: int | None = None
    lost: int | None = None
    lost_at_least: bool = False
    time_range_ns: tuple[int, int] | None = None
    truncation: bool = False

    def describe(self) -> str:
        """One line: what, where, how much was lost."""
        what = f"chunk {self.chunk}" if self.chunk is not None else "records"
        text = f"{what} at bytes {self.start}-{self.end} ({self.end - self.start} bytes): {self.reason}"
        if self.time_range_ns is not None:
            text += f"; its messages were received {utc_iso(self.time_range_ns[0])} to {utc_iso(self.time_range_ns[1])}"
        if self.lost is not None:
            text += f"; {'at least ' if self.lost_at_least else ''}{self.lost} message(s) lost"
        elif not self.truncation:
            text += "; messages lost: unknown"
        return text


@dataclass
class _Chunk:
    number: int
    start: int
    end: int
    time_range: tuple[int, int]
    messages: list[tuple[int, int, int, bytes]]  # (channel id, sequence, log time [ns], data)
    index: dict[int, list[tuple[int, int]]]       # expected message index: cid -> (time, offset)
    crc_checked: bool


@dataclass
class _McapScan:
    """What :func:`_scan_mcap_bytes` found in a data section."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)      # id -> name, encoding, data
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)
    chunks: list[_Chunk] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    index_counts: dict[int, int] = field(default_factory=dict)  # chunk number -> messages in its index
    data_end: int | None = None  # offset of the DataEnd record (a finished file)
    chunk_count: int = 0
    unchecked_chunks: int = 0    # chunks with a CRC of 0 (written by rosbags itself, before CRCs)


def _u16(buf: Any, at: int) -> int:
    return struct.unpack_from("<H", buf, at)[0]


def _u32(buf: Any, at: int) -> int:
    return struct.unpack_from("<I", buf, at)[0]


def _u64(buf: Any, at: int) -> int:
    return struct.unpack_from("<Q", buf, at)[0]


def _text(buf: Any, at: int, end: int) -> tuple[str, int]:
    if at + 4 > end:
        raise _Damaged("a string runs past its record")
    size = _u32(buf, at)
    if at + 4 + size > end:
        raise _Damaged("a string runs past its record")
    try:
        return bytes(buf[at + 4 : at + 4 + size]).decode("utf-8"), at + 4 + size
    except UnicodeDecodeError as exc:
        raise _Damaged("a string is not UTF-8") from exc


def _record_bounds(buf: Any, pos: int, size: int) -> tuple[int, int]:
    """(opcode, end) of the record at ``pos``.

    Raises:
        _Damaged: not an mcap opcode, or (``incomplete``) the record runs past ``size``.
    """
    if size - pos < 9:
        raise _Damaged(f"{size - pos} byte(s) where a record needs at least 9", incomplete=True)
    op = buf[pos]
    end = pos + 9 + _u64(buf, pos + 1)
    if op not in _MCAP_OPCODES:
        # The length after it may still be right (a damaged opcode): say where it would end.
        raise _Damaged(f"byte 0x{op:02x} is not an mcap record opcode", end=end if end <= size else None)
    if end > size:
        raise _Damaged(f"a record (opcode 0x{op:02x}) of {end - pos - 9} bytes runs past the end of the file", incomplete=True)
    return op, end


def _parse_schema(buf: Any, at: int, end: int) -> tuple[int, tuple[str, str, bytes]]:
    if at + 2 > end:
        raise _Damaged("a schema record is too short")
    sid = _u16(buf, at)
    name, at = _text(buf, at + 2, end)
    encoding, at = _text(buf, at, end)
    if at + 4 > end or at + 4 + _u32(buf, at) != end:
        raise _Damaged("a schema record's lengths disagree")
    return sid, (name, encoding, bytes(buf[at + 4 : end]))


def _parse_channel(buf: Any, at: int, end: int) -> tuple[int, tuple[str, int, str, dict[str, str]]]:
    if at + 4 > end:
        raise _Damaged("a channel record is too short")
    cid, sid = _u16(buf, at), _u16(buf, at + 2)
    topic, at = _text(buf, at + 4, end)
    encoding, at = _text(buf, at, end)
    if at + 4 > end or at + 4 + _u32(buf, at) != end:
        raise _Damaged("a channel record's lengths disagree")
    at += 4
    metadata: dict[str, str] = {}
    while at < end:
        key, at = _text(buf, at, end)
        value, at = _text(buf, at, end)
        metadata[key] = value
    return cid, (topic, sid, encoding, metadata)


def _parse_chunk(buf: Any, pos: int, end: int, number: int) -> tuple[_Chunk, dict, dict]:
    """The chunk record [pos, end): its messages, and the schemas and channels it defines.

    Raises:
        _Damaged: a length that disagrees, an unknown compression, a wrong size or CRC, a
            record inside that does not parse.
    """
    body = pos + 9
    if end - body < 40:
        raise _Damaged("too short for a chunk record", end=end)
    t_start, t_end, usize, crc, clen = struct.unpack_from("<QQQII", buf, body)
    at = body + 32
    if clen > 16 or at + clen + 8 > end:
        raise _Damaged("the chunk's compression name is garbled", end=end)
    compression = bytes(buf[at : at + clen]).decode("ascii", errors="replace")
    at += clen
    if compression not in _CHUNK_COMPRESSIONS:
        raise _Damaged(f"unknown chunk compression {compression!r}", end=end)
    csize = _u64(buf, at)
    at += 8
    if at + csize != end:
        raise _Damaged("the chunk's record length and data length disagree", end=end)
    payload = buf[at:end]
    try:
        raw = DECOMPRESSORS[compression](bytes(payload) if compression else payload, usize)
    except Exception as exc:  # noqa: BLE001 - zstd and lz4 raise assorted errors on bad input
        raise _Damaged(f"the chunk does not decompress ({exc})", end=end) from exc
    if len(raw) != usize:
        raise _Damaged(f"the chunk holds {len(raw)} bytes, its header says {usize}", end=end)
    if crc and zlib.crc32(raw) != crc:
        raise _Damaged("the chunk's CRC does not match its data (corrupted)", end=end)
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = {}
    messages: list[tuple[int, int, int, bytes]] = []
    index: dict[int, list[tuple[int, int]]] = {}
    q, n = 0, len(raw)
    while q < n:
        if n - q < 9:
            raise _Damaged("the chunk ends inside a record", end=end)
        op, rend = raw[q], q + 9 + _u64(raw, q + 1)
        if rend > n:
            raise _Damaged("a record inside the chunk runs past it", end=end)
        if op == 0x03:
            sid, schema = _parse_schema(raw, q + 9, rend)
            schemas[sid] = schema
        elif op == 0x04:
            cid, channel = _parse_channel(raw, q + 9, rend)
            channels[cid] = channel
        elif op == 0x05:
            if rend - q - 9 < 22:
                raise _Damaged("a message record inside the chunk is too short", end=end)
            cid, sequence, log_time = _u16(raw, q + 9), _u32(raw, q + 11), _u64(raw, q + 15)
            messages.append((cid, sequence, log_time, bytes(raw[q + 31 : rend])))
            index.setdefault(cid, []).append((log_time, q))
        else:
            raise _Damaged(f"a record of opcode 0x{op:02x} inside the chunk", end=end)
        q = rend
    if messages:
        times = [m[2] for m in messages]
        if (min(times), max(times)) != (t_start, t_end):
            raise _Damaged("the chunk header's time range disagrees with its messages", end=end)
    chunk = _Chunk(number, pos, end, (t_start, t_end), messages, index, crc != 0)
    return chunk, schemas, channels


def _plausibly_torn(buf: Any, pos: int, size: int, expected_index: dict[int, list[tuple[int, int]]] | None) -> bool:
    """Whether the record at ``pos`` that runs past the end of the file is one a writer began
    (its fields that are on disk agree with its length), not one whose length was corrupted."""
    if size - pos < 9:
        return True
    op, length = buf[pos], _u64(buf, pos + 1)
    if op == 0x06 and size - pos >= 9 + 36:
        clen = _u32(buf, pos + 9 + 28)
        if clen > 16:
            return False
        if size - pos >= 9 + 40 + clen:
            usize, csize = _u64(buf, pos + 9 + 16), _u64(buf, pos + 9 + 32 + clen)
            compression = bytes(buf[pos + 9 + 32 : pos + 9 + 32 + clen])
            return length == 40 + clen + csize and (compression != b"" or csize == usize)
    if op == 0x07 and size - pos >= 9 + 6:
        cid, entries = _u16(buf, pos + 9), _u32(buf, pos + 11)
        if length != 6 + entries or entries % 16:
            return False
        if expected_index is not None:
            return 16 * len(expected_index.get(cid, ())) == entries
    return True


def _is_chunk_body(buf: Any, pos: int, end: int) -> bool:
    try:
        _parse_chunk(buf, pos, end, 0)
    except _Damaged:
        return False
    return True


def _valid_chunk_at(buf: Any, pos: int, size: int) -> bool:
    try:
        op, end = _record_bounds(buf, pos, size)
        if op != 0x06:
            return False
        _parse_chunk(buf, pos, end, 0)
    except _Damaged:
        return False
    return True


def _resync(buf: Any, start: int, size: int, *, finished: bool) -> int | None:
    """Offset of the next intact chunk record at or after ``start`` (or, in a finished file, of
    DataEnd), None if there is none."""
    at = start
    while True:
        chunk_at = buf.find(b"\x06", at, size)
        end_at = buf.find(_DATA_END_RECORD, at, size) if finished else -1
        if end_at >= 0 and (chunk_at < 0 or end_at < chunk_at) and end_at + 13 <= size:
            return end_at
        if chunk_at < 0:
            return None
        if _valid_chunk_at(buf, chunk_at, size):
            return chunk_at
        at = chunk_at + 1


def _scan_mcap_bytes(buf: Any, size: int, *, finished: bool) -> _McapScan:
    """Every intact record of an mcap data section ``buf[0:size]``, and every damaged stretch.

    Damage that runs to ``size`` counts as truncation unless ``finished`` (a complete file: its
    data section must end in DataEnd). After damage it resynchronises on the next intact chunk.
    """
    scan = _McapScan()
    # Where each schema/channel record outside the chunks is: a CRC-checked copy in a chunk that
    # disagrees with one wins, and the outside record is the damage.
    outside: dict[tuple[int, int], tuple[int, int]] = {}
    pos = 8
    if size < 8 or bytes(buf[:8]) != MCAP_MAGIC:
        nxt = _resync(buf, 0, size, finished=finished)
        scan.damage.append(Damage(0, nxt if nxt is not None else size, "the file does not start with the mcap magic"))
        if nxt is None:
            return scan
        pos = nxt
    # The chunk that the message index records which follow belong to, and what they must say
    # (None: the chunk is damaged, its index only tells how many messages it held).
    owner: int | None = None
    expected_index: dict[int, list[tuple[int, int]]] | None = None
    while pos < size:
        bounds_end: int | None = None  # where the record ends by its length field
        try:
            op, end = _record_bounds(buf, pos, size)
            bounds_end = end
            if op == 0x0F:
                scan.data_end = pos
                break
            if op == 0x01 and pos != 8:
                raise _Damaged("a second file header", end=end)
            if op == 0x01:
                profile, _ = _text(buf, pos + 9, end)
                if profile != "ros2":
                    raise _Damaged(f"the file header's profile is {profile!r}, not 'ros2'", end=end)
            elif op == 0x03:
                sid, schema = _parse_schema(buf, pos + 9, end)
                if scan.schemas.get(sid, schema) != schema:
                    raise _Damaged(f"schema {sid} is defined twice, differently", end=end)
                outside[(0x03, sid)] = (pos, end)
                scan.schemas[sid] = schema
            elif op == 0x04:
                cid, channel = _parse_channel(buf, pos + 9, end)
                if scan.channels.get(cid, channel) != channel:
                    raise _Damaged(f"channel {cid} is defined twice, differently", end=end)
                outside[(0x04, cid)] = (pos, end)
                scan.channels[cid] = channel
            elif op == 0x06:
                scan.chunk_count += 1
                owner, expected_index = scan.chunk_count, None
                try:
                    chunk, schemas, channels = _parse_chunk(buf, pos, end, scan.chunk_count)
                except _Damaged as exc:
                    exc.chunk = scan.chunk_count
                    if end - pos - 9 >= 16:
                        exc.time_range = struct.unpack_from("<QQ", buf, pos + 9)
                    raise
                for kind, defined, known in ((0x03, schemas, scan.schemas), (0x04, channels, scan.channels)):
                    for key, value in defined.items():
                        if known.setdefault(key, value) == value:
                            continue
                        name = "schema" if kind == 0x03 else "channel"
                        where = outside.get((kind, key))
                        if where is None or not chunk.crc_checked:
                            raise _Damaged(f"{name} {key} is defined twice, differently", end=end)
                        known[key] = value
                        scan.damage.append(Damage(*where, f"{name} record {key} disagrees with its CRC-checked copy in chunk {chunk.number}: corrupted (the copy is used)", lost=0))
                scan.chunks.append(chunk)
                scan.unchecked_chunks += 0 if chunk.crc_checked else 1
                expected_index = dict(chunk.index)
            elif op == 0x07:
                if end - pos - 9 < 6:
                    raise _Damaged("a message index record is too short", end=end)
                cid, entries = _u16(buf, pos + 9), _u32(buf, pos + 11)
                if entries % 16 or 6 + entries != end - pos - 9:
                    raise _Damaged("a message index record's lengths disagree", end=end)
                if owner is not None:
                    listed = [struct.unpack_from("<QQ", buf, pos + 15 + 16 * k) for k in range(entries // 16)]
                    if expected_index is not None and expected_index.pop(cid, None) != listed:
                        number, owner = owner, None
                        raise _Damaged(f"the message index of chunk {number} (channel {cid}) disagrees with the chunk", end=end)
                    scan.index_counts[owner] = scan.index_counts.get(owner, 0) + len(listed)
            elif op == 0x05:
                raise _Damaged("a message record outside a chunk (this writer puts every message in a chunk)", end=end)
            elif op in (0x02, 0x08, 0x0A, 0x0B, 0x0D, 0x0E):
                raise _Damaged(f"a summary record (opcode 0x{op:02x}) in the data section", end=end)
            # 0x09 attachment, 0x0C metadata (rosbags' rosbag2 metadata): kept as they are.
            if op not in (0x06, 0x07):
                owner = None
            pos = end
        except _Damaged as exc:
            chunk_number, time_range = exc.chunk, exc.time_range
            if exc.end is None and not exc.incomplete:
                exc.end = bounds_end
            # Where to go on: after the record by its own length if what follows is intact (a
            # bad CRC, a bad index), else the next intact chunk.
            nxt: int | None = None
            if exc.end is not None and not exc.incomplete:
                if exc.end >= size:
                    nxt = size
                else:
                    with suppress(_Damaged):
                        _record_bounds(buf, exc.end, size)
                        nxt = exc.end
            if nxt is None:
                nxt = _resync(buf, pos + 1, size, finished=finished)
            if nxt is None:
                # Only an incomplete last record (or the zeros a power cut can leave) is what an
                # interrupted write leaves; a complete record that is wrong is corruption.
                torn = (exc.incomplete and _plausibly_torn(buf, pos, size, expected_index if owner else None)) or not any(bytes(buf[pos:size]))
                scan.damage.append(Damage(pos, size, exc.reason, chunk_number, time_range_ns=time_range, truncation=torn and not finished))
                break
            reason = exc.reason
            if chunk_number is None and nxt == exc.end and _is_chunk_body(buf, pos, nxt):
                # A chunk whose opcode was damaged (its body checks): name it as the chunk it was,
                # so that the chunk numbers after it stay right. Its messages are not trusted.
                scan.chunk_count += 1
                chunk_number = scan.chunk_count
                time_range = struct.unpack_from("<QQ", buf, pos + 9)
                reason += " (the record is a chunk with an intact body: its opcode was damaged)"
            scan.damage.append(Damage(pos, nxt, reason, chunk_number, time_range_ns=time_range))
            if exc.end is None or nxt != exc.end or chunk_number is None:
                owner = None  # the index records that follow (if any) are not this chunk's
            else:
                owner, expected_index = chunk_number, None
            pos = nxt
    scan.damage.sort(key=lambda d: d.start)
    if finished and scan.data_end is None and not any(d.end >= size for d in scan.damage):
        scan.damage.append(Damage(size, size, "the data section ends without a DataEnd record"))
    _count_losses(scan)
    return scan


def _count_losses(scan: _McapScan) -> None:
    """Fill in ``lost`` of each damage.

    The damages between the same two intact chunks share one gap in the per-channel sequence
    numbers (exact for a channel with a message after the gap; rosbags' own writer wrote
    sequence numbers of 0, then only the message index of a damaged chunk tells). A damaged
    chunk whose message index was read is given that count; the rest of the gap goes to the
    first damage of the group.
    """
    with_sequences = bool(scan.chunks) and all(seq > 0 for chunk in scan.chunks for _, seq, _, _ in chunk.messages)
    groups: dict[int, list[int]] = {}
    for k, damage in enumerate(scan.damage):
        if not damage.truncation:
            before = sum(1 for chunk in scan.chunks if chunk.end <= damage.start)
            groups.setdefault(before, []).append(k)
    for before, members in groups.items():
        counted = 0
        for k in members:
            damage = scan.damage[k]
            if damage.chunk is not None and damage.chunk in scan.index_counts:
                scan.damage[k] = replace(damage, lost=scan.index_counts[damage.chunk])
                counted += scan.index_counts[damage.chunk]
        if not with_sequences:
            continue
        last: dict[int, int] = {}
        first: dict[int, int] = {}
        for chunk in scan.chunks[:before]:
            for cid, seq, _, _ in chunk.messages:
                last[cid] = max(last.get(cid, 0), seq)
        for chunk in scan.chunks[before:]:
            for cid, seq, _, _ in chunk.messages:
                first.setdefault(cid, seq)
        if not first:
            continue  # nothing intact after it: how much it held is unknown
        gap = sum(first[cid] - last.get(cid, 0) - 1 for cid in first)
        unknown = any(cid not in first for cid in scan.channels)
        rest = [k for k in members if scan.damage[k].lost is None]
        if counted == 0 and not rest:
            continue
        for n, k in enumerate(rest):
            share = max(0, gap - counted) if n == 0 else 0
            scan.damage[k] = replace(scan.damage[k], lost=share, lost_at_least=unknown and n == 0)


@contextmanager
def _mapped(file: Path) -> Iterator[Any]:
    """The bytes of ``file``, memory-mapped read-only (b"" for an empty file).

    Raises:
        BagError: it cannot be opened (the OS reason).
    """
    try:
        stream = file.open("rb")
    except OSError as exc:
        raise BagError(f"cannot read {file}: {exc.strerror or exc}") from exc
    with stream:
        if os.fstat(stream.fileno()).st_size == 0:
            yield b""
            return
        with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
            yield mapped


def _crc(buf: Any, start: int, end: int) -> int:
    with memoryview(buf) as whole, whole[start:end] as part:
        return zlib.crc32(part)


def _check_finished_mcap(buf: Any, size: int) -> tuple[_McapScan, bool]:
    """Scan a finished mcap file (one with a footer) and check its data-section and summary
    CRCs; returns the scan and whether any CRC was there to check."""
    limit, summary_start = size, 0
    footer = size >= 8 + 37 and bytes(buf[size - 8 : size]) == MCAP_MAGIC and buf[size - 37] == 0x02 and _u64(buf, size - 36) == 20
    if footer:
        summary_start = _u64(buf, size - 28)
        footer = 8 + 13 <= summary_start <= size - 37
    if footer:
        limit = summary_start
    scan = _scan_mcap_bytes(buf, limit, finished=True)
    crc_checked = scan.chunk_count > scan.unchecked_chunks
    if not footer:
        scan.damage.append(Damage(max(0, size - 37), size, "the footer at the end of the file is damaged: the summary cannot be checked"))
        return scan, crc_checked
    data_crc, summary_crc = _u32(buf, summary_start - 4), _u32(buf, size - 12)
    if data_crc and not scan.damage and bytes(buf[summary_start - 13 : summary_start - 4]) == _DATA_END_RECORD:
        if _crc(buf, 0, summary_start - 13) != data_crc:
            scan.damage.append(Damage(0, summary_start, (
                "the data section's CRC does not match although every chunk checks: a record outside the "
                "chunks (file header, metadata) or the CRC itself is corrupted; no message is affected"), lost=0))
    if summary_crc and _crc(buf, summary_start, size - 12) != summary_crc:
        scan.damage.append(Damage(summary_start, size, (
            "the summary's CRC does not match: the index at the end of the file is corrupted (the chunks "
            "are intact, but readers that use the index may miss or misplace messages)"), lost=0))
    return scan, crc_checked or bool(data_crc or summary_crc)


# ------------------------------------------------------------------------------ checking bags
@dataclass(frozen=True)
class BagCheck:
    """What :func:`check_bag` found: ``damage`` is empty for an intact bag."""

    path: Path
    storage: str
    crc_checked: bool  # the file carries CRCs (mcap written here); False: structure only
    chunks: int        # mcap chunk records found (0 for sqlite3)
    messages: int      # messages in intact chunks (mcap) or rows (sqlite3)
    damage: tuple[Damage, ...]

    @property
    def ok(self) -> bool:
        return not self.damage

    def describe(self) -> str:
        """A paragraph: intact, or what is damaged where and what to do."""
        if self.ok:
            how = "chunk, data and summary CRCs" if self.crc_checked else "structure only, the file has no CRCs"
            return f"{self.path}: intact ({self.chunks} chunks, {self.messages} messages; checked: {how})" if self.storage == "mcap" else f"{self.path}: intact (sqlite3 integrity check)"
        lines = [f"{self.path}: DAMAGED, {len(self.damage)} damaged part(s) of the storage file:"]
        lines += [f"  {d.describe()}" for d in self.damage]
        lines.append(f"  rebuild it from the intact parts with: ros_ws/recover_bag.sh {self.path}")
        return "\n".join(lines)


class BagCorruptError(BagError):
    """The bag's storage file is damaged; ``check`` says where (see :class:`BagCheck`)."""

    def __init__(self, check: BagCheck):
        super().__init__(check.describe())
        self.check = check


def check_bag(path: str | os.PathLike[str]) -> BagCheck:
    """Check a complete bag's storage file: every chunk's CRC and structure, the message
    indexes, the data-section and summary CRCs (mcap); ``PRAGMA quick_check`` (sqlite3, which has
    no checksums of the data). Reads the whole file once (about 1 s per GB).

    Raises:
        BagError: no bag folder or no storage file (damage is returned, not raised).
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path} is not a bag folder")
    file, storage = _storage_file(path)
    if storage == "sqlite3":
        try:
            with sqlite3.connect(f"file:{file}?mode=ro", uri=True) as conn:
                result = [row[0] for row in conn.execute("PRAGMA quick_check")]
                rows = conn.execute("SELECT COUNT(*) FROM messages").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            return BagCheck(path, storage, False, 0, 0, (Damage(0, file.stat().st_size, f"sqlite3 cannot read it: {exc}"),))
        damage = () if result == ["ok"] else (Damage(0, file.stat().st_size, "sqlite3 integrity check: " + "; ".join(result[:5])),)
        return BagCheck(path, storage, False, 0, int(rows), damage)
    with _mapped(file) as buf:
        scan, crc_checked = _check_finished_mcap(buf, len(buf))
    messages = sum(len(chunk.messages) for chunk in scan.chunks)
    return BagCheck(path, storage, crc_checked, scan.chunk_count, messages, tuple(scan.damage))


# -------------------------------------------------------------------------------------- recovery
@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` found and wrote."""

    path: Path
    storage: str
    messages: int
    topics: dict[str, int]
    kept_original: Path
    truncated: bool  # the original ended in an incomplete record (expected after SIGKILL)
    damage: tuple[Damage, ...] = ()  # every damaged part, the truncated tail included
    crc_checked: bool = False        # the chunks carried CRCs that were checked

    @property
    def corrupt(self) -> tuple[Damage, ...]:
        """The damage that is corruption (not the truncated tail a kill leaves)."""
        return tuple(d for d in self.damage if not d.truncation)


def _storage_file(path: Path) -> tuple[Path, str]:
    candidates = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
    if not candidates:
        raise BagError(f"no .mcap or .db3 storage file in {path}")
    if len(candidates) > 1:
        raise BagError(f"several storage files in {path}: {[c.name for c in candidates]}; recover one bag at a time")
    file = candidates[0]
    return file, "mcap" if file.suffix == ".mcap" else "sqlite3"


def _scan_mcap(file: Path, *, finished: bool = False) -> tuple[list[tuple[str, str, str, int, bytes]], _McapScan, bool]:
    """Messages of the intact chunks of an mcap file: (topic, type, qos_yaml, time, data), the
    scan (damage), and whether CRCs were checked. ``finished``: the file has a footer (a
    complete bag being rebuilt), else it is what a kill or a write error left."""
    with _mapped(file) as buf:
        if finished:
            scan, crc_checked = _check_finished_mcap(buf, len(buf))
        else:
            scan = _scan_mcap_bytes(buf, len(buf), finished=False)
            crc_checked = scan.chunk_count > scan.unchecked_chunks
    messages: list[tuple[str, str, str, int, bytes]] = []
    orphans = 0
    for chunk in scan.chunks:
        for cid, _, log_time, data in chunk.messages:
            channel = scan.channels.get(cid)
            if channel is None:
                orphans += 1
                continue
            topic, sid, _, metadata = channel
            schema = scan.schemas.get(sid)
            messages.append((topic, schema[0] if schema else "", metadata.get("offered_qos_profiles", ""), log_time, data))
    if orphans:
        scan.damage.append(Damage(0, 0, f"{orphans} message(s) of intact chunks are on channels whose definition was lost", lost=orphans))
    return messages, scan, crc_checked


def _scan_sqlite(file: Path) -> tuple[list[tuple[str, str, str, int, bytes]], bool]:
    # Opened read-write on purpose: sqlite rolls back the hot journal of the transaction the kill
    # interrupted (its rows were never committed), which a read-only connection cannot do.
    try:
        with sqlite3.connect(f"file:{file}", uri=True) as conn:
            topics = {
                row[0]: (row[1], row[2], row[3])
                for row in conn.execute("SELECT id, name, type, offered_qos_profiles FROM topics")
            }
            rows = conn.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id").fetchall()
    except sqlite3.Error as exc:
        raise BagError(f"cannot read {file}: {exc}") from exc
    return [(topics[t][0], topics[t][1], topics[t][2], ts, bytes(data)) for t, ts, data in rows if t in topics], False


def _parse_qos_yaml(text: str) -> list[Qos]:
    if not text:
        return []
    out = []
    for item in yaml.safe_load(text) or []:
        out.append(
            Qos(
                history=QosHistory(int(item["history"])),
                depth=int(item["depth"]),
                reliability=QosReliability(int(item["reliability"])),
                durability=QosDurability(int(item["durability"])),
                deadline=QosTime(**item["deadline"]),
                lifespan=QosTime(**item["lifespan"]),
                liveliness=QosLiveliness(int(item["liveliness"])),
                liveliness_lease_duration=QosTime(**item["liveliness_lease_duration"]),
                avoid_ros_namespace_conventions=bool(item["avoid_ros_namespace_conventions"]),
            )
        )
    return out


def recover_bag(path: str | os.PathLike[str], *, progress: Callable[[str], None] | None = None) -> RecoveryReport:
    """Rebuild a readable bag from what an interrupted recorder left on disk, or from the
    intact parts of a complete bag that :func:`check_bag` finds damaged.

    mcap: every intact chunk (CRC and structure checked); after a damaged part the scan
    resynchronises on the next intact chunk, so one bad byte costs one chunk, not the rest of the
    file. The incomplete last record that a kill or a full disk leaves is ``truncation``;
    anything else is corruption, named in ``damage`` with its chunk, byte offsets and the
    messages lost (when known). sqlite3: every committed row.

    Writes a new bag with the same storage, topics, QoS and the custom data of the sidecar (or
    of the damaged bag's metadata.yaml), ``stop_reason`` saying it was recovered and
    ``recovery_damage`` listing the corruption; keeps the original storage file beside it as
    ``<name>.<ext>.orig`` (and a replaced ``metadata.yaml`` as ``metadata.yaml.orig``). If the
    new bag cannot be written (disk full), nothing in the folder is changed and no staging
    folder is left behind.

    Raises:
        BagError: no bag folder, a complete and intact bag, no storage file, nothing
            recoverable, a damaged complete sqlite3 bag, or the new bag cannot be written.
    """
    path = Path(path)
    say = progress or (lambda _text: None)
    if not path.is_dir():
        raise BagError(f"{path} is not a folder")
    file, storage = _storage_file(path)
    meta = path / "metadata.yaml"
    custom: dict[str, str] = {}
    if meta.exists():
        check = check_bag(path)
        if check.ok:
            raise BagError(f"{path} has a metadata.yaml and its storage file checks intact: nothing to recover")
        if storage != "mcap":
            raise BagError(f"{check.describe()}\n  a complete sqlite3 bag cannot be rebuilt here")
        with suppress(yaml.YAMLError, OSError, AttributeError, TypeError, KeyError):
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            custom = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
        origin = "a complete bag with damaged parts"
    else:
        sidecar = path / SIDECAR_NAME
        if sidecar.is_file():
            with suppress(yaml.YAMLError, OSError, AttributeError, TypeError):
                custom = {str(k): str(v) for k, v in (yaml.safe_load(sidecar.read_text(encoding="utf-8")) or {}).get("custom_data", {}).items()}
        origin = "an interrupted recording"
    say(f"reading {file.name} ({file.stat().st_size} bytes, {storage})")
    damage: tuple[Damage, ...] = ()
    crc_checked = False
    if storage == "mcap":
        messages, scan, crc_checked = _scan_mcap(file, finished=meta.exists())
        damage = tuple(scan.damage)
    else:
        messages, _ = _scan_sqlite(file)
    truncated = any(d.truncation for d in damage)
    corrupt = [d for d in damage if not d.truncation]
    if not messages:
        detail = "".join(f"; {d.describe()}" for d in damage)
        raise BagError(f"no complete message found in {file}{detail}")
    custom["stop_reason"] = (
        custom.get("stop_reason", "") + ("; " if custom.get("stop_reason") else "")
        + f"recovered by recover_bag at {utc_iso(time.time_ns())} from {origin}"
        + (f"; CORRUPTION: {len(corrupt)} damaged part(s) skipped (see recovery_damage)" if corrupt else "")
    )
    if corrupt:
        custom["recovery_damage"] = to_yaml([d.describe() for d in corrupt]).strip()
    messages.sort(key=lambda m: m[3])
    staging_root = path.parent / f".{path.name}.recovering"
    if staging_root.exists():
        shutil.rmtree(staging_root)
    staging = staging_root / path.name
    counts: dict[str, int] = {}
    writer = BagWriter(staging, storage=storage, custom_data=custom, flush_period=3600.0)
    try:
        with writer:
            for topic, msgtype, qos, timestamp, data in messages:
                if not writer.has_topic(topic):
                    writer.add_topic(topic, msgtype, _parse_qos_yaml(qos))
                writer.write(topic, timestamp, data)
                counts[topic] = counts.get(topic, 0) + 1
    except (OSError, BagError) as exc:  # BagWriteError from close, BagError from open: a full disk
        shutil.rmtree(staging_root, ignore_errors=True)
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise BagError(f"cannot write the recovered bag next to {path}: {reason}; nothing in {path} was changed") from exc
    original = file.with_name(file.name + ".orig")
    file.rename(original)
    if meta.exists():
        meta.rename(path / "metadata.yaml.orig")
    for item in staging.iterdir():
        if item.name != SIDECAR_NAME:
            item.rename(path / item.name)
    shutil.rmtree(staging_root, ignore_errors=True)
    with suppress(OSError):
        (path / SIDECAR_NAME).unlink()
    say(f"recovered {len(messages)} messages on {len(counts)} topics into {path}")
    return RecoveryReport(path, storage, len(messages), counts, original, truncated, damage, crc_checked)


#: Exit codes of ``recover_bag.sh``.
EXIT_RECOVERED = 0        # recovered; at most a truncated tail (expected after a kill)
EXIT_ERROR = 1            # nothing written (not a bag, nothing recoverable, disk full)
EXIT_CORRUPT = 3          # recovered, but corrupted parts were skipped: messages were lost


def main_recover(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m arash_control.bagio recover DIR`` (used by ros_ws/recover_bag.sh).

    Exit codes: :data:`EXIT_RECOVERED`, :data:`EXIT_ERROR`, :data:`EXIT_CORRUPT`.
    """
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog="recover_bag",
        description="Rebuild a readable rosbag2 bag from an interrupted recording, or from the intact parts of a damaged bag.",
        epilog="exit codes: 0 recovered (at most an incomplete last record, as a kill leaves); "
        "3 recovered, but corrupted parts were skipped; 1 error, nothing changed",
    )
    parser.add_argument("bag", help="bag folder left by a killed recorder (no metadata.yaml), or a damaged bag")
    args = parser.parse_args(argv)
    try:
        report = recover_bag(args.bag, progress=lambda text: print(f"recover_bag: {text}", file=sys.stderr))
    except BagError as exc:
        print(f"recover_bag: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    for topic, count in sorted(report.topics.items()):
        print(f"  {topic}: {count}")
    for damage in report.corrupt:
        print(f"recover_bag: CORRUPT: {damage.describe()}")
    tail = next((d for d in report.damage if d.truncation), None)
    print(
        f"recover_bag: {report.messages} messages in {report.path} ({report.storage}); "
        f"original kept as {report.kept_original.name}"
        + (f" (it ended in an incomplete record at bytes {tail.start}-{tail.end}, as expected after a kill)" if tail else "")
    )
    if report.corrupt:
        lost = [d.lost for d in report.corrupt]
        known = sum(n for n in lost if n is not None)
        print(
            f"recover_bag: CORRUPTION: {len(report.corrupt)} damaged part(s) skipped, "
            f"{'at least ' if None in lost or any(d.lost_at_least for d in report.corrupt) else ''}{known} message(s) lost"
        )
        return EXIT_CORRUPT
    if report.storage == "mcap" and not report.crc_checked:
        print("recover_bag: note: the chunks carry no CRCs (an older bag): corruption inside them cannot be detected")
    return EXIT_RECOVERED


if __name__ == "__main__":
    raise SystemExit(main_recover())
