"""A :class:`~arash_control.session.bag_writer.BagWriter` on a thread of its own, fed by a queue.

What a recorder calls from its ROS callbacks: :meth:`ThreadedBagWriter.submit` never blocks
and never touches the disk. No rclpy.
"""

from __future__ import annotations

import errno
import queue
import threading
from collections.abc import Callable, Sequence
from contextlib import suppress
from dataclasses import dataclass, field

from rosbags.interfaces import Qos

from .bag_metadata import BagError, BagWriteError, to_yaml
from .bag_writer import BagWriter


@dataclass
class WriterStats:
    """Counters of a :class:`ThreadedBagWriter` (read them from any thread)."""

    submitted: dict[str, int] = field(default_factory=dict)
    written: dict[str, int] = field(default_factory=dict)  # on disk (BagWriter.counts)
    refused: int = 0  # submitted after a write error or after close: not in the bag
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

    def submit_many(
        self, topic: str, timestamps_ns: Sequence[int], data: Sequence[bytes | memoryview]
    ) -> int:
        """Queue several messages of one topic (one queue item: :meth:`BagWriter.write_many`);
        how many were accepted (0, counted as refused, after an error or close). The same
        thread rule as :meth:`submit`."""
        count = len(data)
        if not self._accepting:
            self.stats.refused += count
            return 0
        if count:
            submitted = self.stats.submitted
            submitted[topic] = submitted.get(topic, 0) + count
            self._queue.put(("msgs", topic, timestamps_ns, data))
        return count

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
                raise OSError(
                    errno.ENOSPC,
                    "No space left on device (injected by the fail_after_messages test hook)",
                )
            self.bag.write(topic, timestamp_ns, data)
            self._written_total += 1
            # Replaced, not updated: other threads read it; a message counts once on disk.
            self.stats.written = dict(self.bag.counts)
        elif kind == "msgs":
            _, topic, stamps, data = item
            if self._fail_after is not None:  # the test hook counts message by message
                for stamp, message in zip(stamps, data):
                    self._handle(("msg", topic, stamp, message))
                return
            self.bag.write_many(topic, stamps, data)
            self._written_total += len(data)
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
        handed = {
            t: self.bag.counts.get(t, 0) + self.bag.pending.get(t, 0) for t in self.bag.counts
        }
        with suppress(BagError):
            self.bag.set_custom_data(
                "messages_received", to_yaml(dict(self.stats.submitted)).strip()
            )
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
