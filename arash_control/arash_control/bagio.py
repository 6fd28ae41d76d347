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

Custom data (``metadata.yaml`` ``custom_data``, strings only): see :data:`CUSTOM_DATA_KEYS`.
"""

from __future__ import annotations

import errno
import heapq
import importlib
import math
import os
import queue
import re
import shutil
import sqlite3
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from datetime import datetime, timezone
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
        self.counts: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._dirty = False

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
        writer = Writer(self.path, version=BAG_FORMAT_VERSION, storage_plugin=plugin)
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

        Raises:
            BagWriteError: the storage could not be finished (what is on disk can be recovered
                with :func:`recover_bag`; the sidecar is kept for that).
        """
        writer = self._writer
        if writer is None:
            return
        self._writer = None
        for key, value in self._custom.items():
            writer.set_custom_data(key, value)
        try:
            writer.close()
        except (OSError, sqlite3.Error, WriterError) as exc:
            with suppress(Exception):
                writer.abort()
            raise BagWriteError(
                f"cannot finish the bag {self.path}: {exc}; run ros_ws/recover_bag.sh {self.path}",
                written=sum(self.counts.values()),
                cause=exc,
            ) from exc
        _patch_metadata(self.path)
        with suppress(OSError):
            (self.path / SIDECAR_NAME).unlink()

    def abort(self) -> None:
        """Close the storage file without a summary (keeps what is on disk and the sidecar)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            with suppress(Exception):
                self._flush_storage(writer)
            with suppress(Exception):
                writer.abort()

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
        try:
            writer.write(connection, int(timestamp_ns), data)
        except sqlite3.OperationalError as exc:  # sqlite reports ENOSPC/EIO as OperationalError
            raise OSError(errno.EIO, f"sqlite3: {exc}") from exc
        self.counts[topic] += 1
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
        """Put everything written so far on disk (mcap chunk closed, sqlite3 committed).

        Raises:
            OSError: the write failed.
        """
        writer = self._require_open()
        self._last_flush = time.monotonic()
        self._flush_storage(writer)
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
        elif hasattr(storage, "conn"):
            try:
                storage.conn.commit()
            except sqlite3.OperationalError as exc:
                raise OSError(errno.EIO, f"sqlite3: {exc}") from exc
        else:  # pragma: no cover - a rosbags version with another layout
            raise BagError("unsupported rosbags storage writer: cannot flush (pin rosbags 0.11)")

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
    written: dict[str, int] = field(default_factory=dict)
    refused: int = 0           # submitted after a write error or after close: not in the bag
    queue_high_water: int = 0  # deepest the queue got (messages)
    flushes: int = 0


class ThreadedBagWriter:
    """A :class:`BagWriter` owned by a writer thread, fed through a queue.

    :meth:`submit` never blocks and never touches the disk, so it can be called from a ROS
    callback at kHz rates. On a write error (``OSError``, e.g. ENOSPC or EFBIG) the thread stops
    writing, keeps what was written (it tries to finish the bag; if that fails too the bag is left
    for :func:`recover_bag`), stores the error in :attr:`error` and calls ``on_error(error)``
    from the writer thread.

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
            self.stats.written[topic] = self.stats.written.get(topic, 0) + 1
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

    def _record_counts(self) -> None:
        with suppress(BagError):
            self.bag.set_custom_data("messages_received", to_yaml(dict(self.stats.submitted)).strip())
            self.bag.set_custom_data("messages_written", to_yaml(dict(self.stats.written)).strip())

    def _fail(self, exc: BaseException) -> None:
        with self._lock:
            self._accepting = False
        written = self._written_total
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        code = errno.errorcode.get(exc.errno, "") if isinstance(exc, OSError) and exc.errno else ""
        message = (
            f"writing the bag {self.bag.path} failed{' (' + code + ')' if code else ''}: {reason}; "
            f"recording stopped; the {written} messages written before are kept"
        )
        dropped = self._queue.qsize()
        self.stats.refused += dropped
        self._record_counts()
        with suppress(BagError):
            self.bag.set_custom_data("stop_reason", message)
        try:
            self.bag.close()
        except BagWriteError as close_exc:
            message += f"; the bag could not be finished ({close_exc.cause}): run ros_ws/recover_bag.sh {self.bag.path}"
            self.bag.abort()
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
            raise BagError(f"error reading {path}: {exc}") from exc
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


def _storage_file(path: Path) -> tuple[Path, str]:
    candidates = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
    if not candidates:
        raise BagError(f"no .mcap or .db3 storage file in {path}")
    if len(candidates) > 1:
        raise BagError(f"several storage files in {path}: {[c.name for c in candidates]}; recover one bag at a time")
    file = candidates[0]
    return file, "mcap" if file.suffix == ".mcap" else "sqlite3"


def _scan_mcap(file: Path) -> tuple[list[tuple[str, str, str, int, bytes]], bool]:
    """Complete messages of a possibly truncated mcap file: (topic, type, qos_yaml, time, data)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    messages: list[tuple[str, str, str, int, bytes]] = []
    truncated = False
    with file.open("rb") as stream:
        reader = StreamReader(stream, skip_magic=False)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    qos = record.metadata.get("offered_qos_profiles", "")
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""), qos)
                elif isinstance(record, Message):
                    topic, msgtype, qos = channels[record.channel_id]
                    messages.append((topic, msgtype, qos, record.log_time, bytes(record.data)))
        except (McapError, EOFError, struct.error, ValueError, KeyError, IndexError):
            truncated = True
    return messages, truncated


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
    """Rebuild a readable bag from what an interrupted recorder left on disk.

    Reads every complete record of the storage file (mcap: all complete chunks; sqlite3: all
    committed rows), writes a new bag with the same storage, topics, QoS and the custom data of
    the sidecar (``stop_reason`` set to say it was recovered), and keeps the original storage
    file beside it as ``<name>.<ext>.orig``.

    Raises:
        BagError: no bag folder, a complete bag already (``metadata.yaml`` present), no storage
            file, or nothing recoverable.
    """
    path = Path(path)
    say = progress or (lambda _text: None)
    if not path.is_dir():
        raise BagError(f"{path} is not a folder")
    if (path / "metadata.yaml").exists():
        raise BagError(f"{path} has a metadata.yaml already: it is a complete bag, nothing to recover")
    file, storage = _storage_file(path)
    say(f"reading {file.name} ({file.stat().st_size} bytes, {storage})")
    messages, truncated = _scan_mcap(file) if storage == "mcap" else _scan_sqlite(file)
    if not messages:
        raise BagError(f"no complete message found in {file}")
    custom: dict[str, str] = {}
    sidecar = path / SIDECAR_NAME
    if sidecar.is_file():
        with suppress(yaml.YAMLError, OSError, AttributeError, TypeError):
            custom = {str(k): str(v) for k, v in (yaml.safe_load(sidecar.read_text(encoding="utf-8")) or {}).get("custom_data", {}).items()}
    custom["stop_reason"] = (
        custom.get("stop_reason", "") + ("; " if custom.get("stop_reason") else "")
        + f"recovered by recover_bag at {utc_iso(time.time_ns())} from an interrupted recording"
    )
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
    except OSError as exc:
        shutil.rmtree(staging_root, ignore_errors=True)
        raise BagError(f"cannot write the recovered bag next to {path}: {exc.strerror or exc}") from exc
    original = file.with_name(file.name + ".orig")
    file.rename(original)
    for item in staging.iterdir():
        if item.name != SIDECAR_NAME:
            item.rename(path / item.name)
    shutil.rmtree(staging_root, ignore_errors=True)
    with suppress(OSError):
        sidecar.unlink()
    say(f"recovered {len(messages)} messages on {len(counts)} topics into {path}")
    return RecoveryReport(path, storage, len(messages), counts, original, truncated)


def main_recover(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m arash_control.bagio recover DIR`` (used by ros_ws/recover_bag.sh)."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog="recover_bag", description="Rebuild a readable rosbag2 bag from an interrupted recording."
    )
    parser.add_argument("bag", help="bag folder left by a killed recorder (no metadata.yaml)")
    args = parser.parse_args(argv)
    try:
        report = recover_bag(args.bag, progress=lambda text: print(f"recover_bag: {text}", file=sys.stderr))
    except BagError as exc:
        print(f"recover_bag: error: {exc}", file=sys.stderr)
        return 1
    for topic, count in sorted(report.topics.items()):
        print(f"  {topic}: {count}")
    print(
        f"recover_bag: {report.messages} messages in {report.path} ({report.storage}); "
        f"original kept as {report.kept_original.name}"
        + (" (it ended in an incomplete record, as expected after a kill)" if report.truncated else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main_recover())
