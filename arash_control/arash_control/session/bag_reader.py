"""Reading a session bag: its summary, its messages as stored, decoded, or in header-stamp order.

No rclpy: messages come out as CDR bytes (:class:`RawMessage`) or as rosbags objects of the
Jazzy typestore (:func:`deserialize`). A bag that was not closed cleanly is refused with a hint
to recover it first (:mod:`~arash_control.session.bag_recovery`).
"""

from __future__ import annotations

import functools
import heapq
import os
import sqlite3
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml
from rosbags.interfaces import ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from .bag_metadata import SIDECAR_NAME, TYPESTORE, BagError


class RawMessage(NamedTuple):
    """One message of a bag as stored."""

    topic: str
    msgtype: str
    timestamp: int  # receive time [ns] (the bag's timestamp)
    data: bytes  # CDR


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
        hint = (
            " (it was not closed cleanly: run ros_ws/recover_bag.sh first)"
            if (path / SIDECAR_NAME).exists()
            else ""
        )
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
        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))[
            "rosbag2_bagfile_information"
        ]
        topics = {
            conn.topic: TopicSummary(
                conn.topic,
                conn.msgtype,
                conn.msgcount,
                tuple(conn.ext.offered_qos_profiles)
                if isinstance(conn.ext, ConnectionExtRosbag2)
                else (),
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


def iter_raw(
    path: str | os.PathLike[str], topics: Iterable[str] | None = None
) -> Iterator[RawMessage]:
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
            hint = (
                f"; ros_ws/recover_bag.sh {path} rebuilds it from its intact chunks"
                if isinstance(exc, ReaderError)
                else ""
            )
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
        raise BagError(
            f"cannot decode a {message.msgtype} message on {message.topic}: {exc}"
        ) from exc


@functools.cache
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


_STAMP_AND_LENGTH = struct.Struct("<iII")  # header.stamp (sec, nanosec), frame_id's length
_UINT32 = struct.Struct("<I")


def joint_state_from_cdr(
    data: bytes,
) -> tuple[int, list[str], np.ndarray, np.ndarray, np.ndarray] | None:
    """``(header stamp [ns], names, position, velocity, effort)`` of a ``sensor_msgs/JointState``
    read straight from its CDR bytes, in the message's own order; None for anything but the
    usual encoding (little-endian XCDR1, strings with their NUL, the arrays within the bytes),
    which the caller decodes with :func:`deserialize` instead (and which then raises if it is
    malformed). The same values as :func:`deserialize`'s: a session's ``measured_js`` is one
    message per sample, and rosbags' generic decoding was most of what reading it cost.

    CDR (OMG DDS-XTypes 1.3, 7.4.3): a string is its u32 length counting the NUL, then its
    bytes; a sequence its u32 count, then its elements; each primitive aligned to its size,
    counted from the end of the 4-byte encapsulation.
    """
    if len(data) < 16 or data[0] != 0 or data[1] != 1:
        return None
    try:
        sec, nanosec, length = _STAMP_AND_LENGTH.unpack_from(data, 4)
        pos = 16 + length  # past the frame_id
        if length == 0 or data[pos - 1] != 0:
            return None
        data[16 : pos - 1].decode()  # not kept; bytes that are not UTF-8: rosbags refuses them
        pos += -(pos - 4) % 4
        (count,) = _UINT32.unpack_from(data, pos)
        pos += 4
        names = []
        for _ in range(count):
            pos += -(pos - 4) % 4
            (length,) = _UINT32.unpack_from(data, pos)
            if length == 0 or data[pos + 3 + length] != 0:
                return None
            names.append(data[pos + 4 : pos + 3 + length].decode())
            pos += 4 + length
        arrays = []
        for _ in range(3):  # position, velocity, effort
            pos += -(pos - 4) % 4
            (count,) = _UINT32.unpack_from(data, pos)
            pos += 4
            if count:
                pos += -(pos - 4) % 8
            arrays.append(np.frombuffer(data, "<f8", count, pos))
            pos += 8 * count
    except (struct.error, ValueError, IndexError, UnicodeDecodeError):
        return None
    return sec * 1_000_000_000 + nanosec, names, arrays[0], arrays[1], arrays[2]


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
        heapq.heappush(
            pending,
            (key, counter, OrderedMessage(key, msg.topic, msg.msgtype, msg.timestamp, msg.data)),
        )
        counter += 1
        while pending and pending[0][0] <= msg.timestamp - window_ns:
            yield heapq.heappop(pending)[2]
    while pending:
        yield heapq.heappop(pending)[2]
