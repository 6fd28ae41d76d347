"""What a session bag is: format, storage, custom data, errors, QoS and CDR helpers. No rclpy.

The console's bags are rosbag2 folders that ``ros2 bag`` (ROS 2 Jazzy) reads on a lab machine:
``metadata.yaml`` in rosbag2 format version 8 (Jazzy's; rosbags' newer version 9 changes the
QoS field, which Jazzy's yaml-cpp reader cannot parse), one storage file, **mcap** by default (the
Jazzy default; rosbags' own default is sqlite3), sqlite3 on request, message definitions and
type hashes from the Jazzy typestore of ``rosbags`` (:data:`TYPESTORE`). Messages are stored as
the CDR bytes that came off the wire (no deserialisation on the recording path).

Custom data (``metadata.yaml`` ``custom_data``, strings only): see :data:`CUSTOM_DATA_KEYS`.

The other modules of :mod:`arash_control.session` build on this one: the writer
(:mod:`.bag_writer`, :mod:`.threaded_writer`), reading (:mod:`.bag_reader`), checking and
recovery (:mod:`.mcap_scan`, :mod:`.bag_recovery`).
"""

from __future__ import annotations

import importlib
import os
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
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
    "arash_format",  # version of this custom-data layout ("1")
    "trainee",  # trainee ID
    "trainer",  # trainer ID
    "note",  # free text
    "namespace",  # console namespace, e.g. /arash
    "software_version",  # git describe of the recording software
    "start_time",  # ISO 8601 UTC of the recorder start
    "start_time_ns",  # same, ns since the epoch
    "controller_config",  # YAML mapping of every parameter of <ns>/controller (first fetched)
    "topics_requested",  # YAML list
    "end_time",  # ISO 8601 UTC, written at close
    "stop_reason",  # why the recording ended (signal, write error, ...)
    "messages_received",  # YAML mapping topic -> count handed to the writer
    "messages_written",  # YAML mapping topic -> count written
    "publisher_sequence_gaps",  # YAML mapping topic -> messages lost before the recorder
    "recovery_damage",  # YAML list: corrupted parts recover_bag skipped (only when there were)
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
    where = Path(repo) if repo is not None else Path(__file__).resolve().parents[3]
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
