"""What a session bag is: format, storage, custom data, errors, QoS and CDR helpers. No rclpy.

The console's bags are rosbag2 folders that ``ros2 bag`` (ROS 2 Jazzy) reads on a lab machine:
``metadata.yaml`` in rosbag2 format version 9 (what Jazzy's rosbag2 writes: the QoS profiles as a
YAML list with named policies), one storage file, **mcap** by default (the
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
import json
import math
import os
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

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

#: Message definitions and type hashes of ROS 2 Jazzy (what a lab machine's ``ros2 bag`` expects),
#: with the installed interface packages that are not part of it (crtk_msgs: operating_state).
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
#: Interface packages whose installed ``.msg`` files are added to :data:`TYPESTORE`.
EXTRA_INTERFACE_PACKAGES = ("crtk_msgs",)


def _register_installed_interfaces(store, packages=EXTRA_INTERFACE_PACKAGES) -> None:
    """Add the messages of ``packages`` (their installed ``share/<pkg>/msg/*.msg``, found
    through the ament index) to ``store``; a package that is not installed is left out."""
    from pathlib import Path

    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    from rosbags.typesys import get_types_from_msg

    types = {}
    for package in packages:
        try:
            share = Path(get_package_share_directory(package))
        except (PackageNotFoundError, ValueError):
            continue
        for path in sorted((share / "msg").glob("*.msg")):
            types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    store.register(types)


_register_installed_interfaces(TYPESTORE)
#: rosbag2 metadata version written: Jazzy's rosbag2_storage writes 9 (``BagMetadata::version``)
#: and reads 1..9.
BAG_FORMAT_VERSION = 9
#: mcap channel metadata key of the type hash (RIHS01_...), as rosbag2 Jazzy's mcap plugin writes.
TOPIC_TYPE_HASH_KEY = "topic_type_hash"
ROS_DISTRO = "jazzy"
STORAGE_CHOICES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"
#: Longest time written data may stay in memory (s) once out of the reorder window (0.25 s: with
#: the window, a kill loses at most the 0.5 s it lost before the window).
DEFAULT_FLUSH_PERIOD = 0.25
#: How long (s of log time) the writer holds a message so that older ones arriving later (the
#: core's batches, a stalled callback) are written before it: the file stays in log-time order.
#: A SIGKILL loses at most the newest DEFAULT_FLUSH_PERIOD + DEFAULT_REORDER_WINDOW.
DEFAULT_REORDER_WINDOW = 0.25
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
    "log_time_raised",  # YAML mapping topic -> messages logged later than their time (only when any)
    "recovery_damage",  # YAML list: corrupted parts recover_bag skipped (only when there were)
    "training",  # YAML mapping of a dual-user training session (TRAINING_KEYS; training bags only)
    "eye_task",  # YAML mapping of a task session on the virtual eye (EYE_TASK_KEYS; task bags only)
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


# ------------------------------------------------------------------------- training sessions
#: Custom-data key of a dual-user training session's metadata (a YAML mapping).
TRAINING_KEY = "training"
#: Where the two consoles' cores ran: one process (peer states through the rings), or two
#: processes (peer states over DDS).
TRAINING_ARRANGEMENTS = ("one_process", "two_process")
#: The keys of the ``training`` mapping, in the order they are written.
TRAINING_KEYS = (
    "trainer",  # trainer ID (the recorder's trainer parameter)
    "trainee",  # trainee ID (the recorder's trainee parameter)
    "scenario",  # mapping (name, duration [s], hands, authority schedule, ...) or None
    "authority_schedule",  # [[t, a], ...]: a in [0, 1] set at t [s] from the scenario's t = 0
    "arrangement",  # one of TRAINING_ARRANGEMENTS
    "coupling",  # mapping: the coupling block of config/training.yaml used
    "namespaces",  # optional mapping {trainer: /trainer, trainee: /trainee}
)
DEFAULT_TRAINING_NAMESPACES = {"trainer": "/trainer", "trainee": "/trainee"}


class TrainingMetadataError(BagError):
    """A training session's metadata is malformed; the message names the field and the value."""


def training_metadata(
    value: str | Mapping[str, Any], *, trainer: str, trainee: str
) -> dict[str, Any]:
    """The checked ``training`` mapping of a session bag.

    Args:
        value: a JSON object (the recorder's ``training_metadata`` parameter) or a mapping, with
            ``scenario`` (a mapping, or None when the session ran without a scenario),
            ``authority_schedule``, ``arrangement``, ``coupling`` and optionally ``trainer``,
            ``trainee``, ``namespaces``.
        trainer, trainee: the session's names (the recorder's parameters). Names given in
            ``value`` must equal them.

    Returns:
        A mapping with the keys of :data:`TRAINING_KEYS` (``namespaces`` filled with
        :data:`DEFAULT_TRAINING_NAMESPACES` where not given).

    Raises:
        TrainingMetadataError: not JSON, not an object, a missing or unknown key, a name that
            differs from the session's, a scenario that is not a mapping (or None), whose
            ``name`` is not a string or whose ``duration`` is not > 0, a
            schedule that is not ``[[t, a], ...]`` with ``t >= 0`` non-decreasing and
            ``0 <= a <= 1``, an unknown arrangement, a coupling that is not a mapping.
    """
    where = "training metadata"
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError as exc:
            raise TrainingMetadataError(f"{where} is not JSON: {exc}") from exc
    if not isinstance(value, Mapping):
        raise TrainingMetadataError(f"{where} must be a JSON object, got {type(value).__name__}")
    unknown = sorted(set(value) - set(TRAINING_KEYS))
    if unknown:
        raise TrainingMetadataError(
            f"{where}: unknown key(s) {unknown} (expected {list(TRAINING_KEYS)})"
        )
    for key in ("scenario", "authority_schedule", "arrangement", "coupling"):
        if key not in value:
            raise TrainingMetadataError(f"{where}: missing key {key!r}")
    for key, name in (("trainer", trainer), ("trainee", trainee)):
        if key in value and value[key] != name:
            raise TrainingMetadataError(
                f"{where}: {key} {value[key]!r} differs from the session's {key} {name!r}"
            )
    scenario = value["scenario"]
    if scenario is not None and (
        not isinstance(scenario, Mapping) or not isinstance(scenario.get("name", ""), str)
    ):
        raise TrainingMetadataError(
            f"{where}: scenario must be None or a mapping (its 'name' a string), got {scenario!r}"
        )
    if scenario and "duration" in scenario and not _positive_number(scenario["duration"]):
        raise TrainingMetadataError(
            f"{where}: scenario duration must be a number of seconds > 0, "
            f"got {scenario['duration']!r}"
        )
    schedule = _authority_schedule(value["authority_schedule"], f"{where}: authority_schedule")
    if value["arrangement"] not in TRAINING_ARRANGEMENTS:
        raise TrainingMetadataError(
            f"{where}: arrangement must be one of {TRAINING_ARRANGEMENTS}, "
            f"got {value['arrangement']!r}"
        )
    if not isinstance(value["coupling"], Mapping):
        raise TrainingMetadataError(
            f"{where}: coupling must be a mapping (config/training.yaml's coupling block), "
            f"got {value['coupling']!r}"
        )
    namespaces = dict(DEFAULT_TRAINING_NAMESPACES)
    given = value.get("namespaces", {})
    if not isinstance(given, Mapping) or set(given) - set(namespaces):
        raise TrainingMetadataError(
            f"{where}: namespaces must map trainer/trainee to a namespace, got {given!r}"
        )
    for role, ns in given.items():
        if not isinstance(ns, str) or not ns.strip("/"):
            raise TrainingMetadataError(f"{where}: namespaces.{role} must be a name, got {ns!r}")
        namespaces[role] = "/" + ns.strip("/")
    return {
        "trainer": trainer,
        "trainee": trainee,
        "scenario": None if scenario is None else _plain_data(scenario),
        "authority_schedule": schedule,
        "arrangement": value["arrangement"],
        "coupling": _plain_data(value["coupling"]),
        "namespaces": namespaces,
    }


def read_training_metadata(custom: Mapping[str, str]) -> dict[str, Any] | None:
    """The ``training`` mapping of a bag's custom data; None when the bag has none.

    Raises:
        TrainingMetadataError: it is there but malformed.
    """
    text = custom.get(TRAINING_KEY)
    if not text:
        return None
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise TrainingMetadataError(f"the bag's training metadata is not YAML: {exc}") from exc
    if not isinstance(value, Mapping):
        raise TrainingMetadataError(
            f"the bag's training metadata is not a mapping: {type(value).__name__}"
        )
    return training_metadata(
        value,
        trainer=str(value.get("trainer", custom.get("trainer", ""))),
        trainee=str(value.get("trainee", custom.get("trainee", ""))),
    )


# ------------------------------------------------------------------------- eye task sessions
#: Custom-data key of a task session on the virtual eye (docs/eye.md#the-session-index): a YAML
#: mapping; ``arash_control.eye.scoring.score_bag`` scores the bag with it.
EYE_TASK_KEY = "eye_task"
#: The keys of the ``eye_task`` mapping: the task's name (its key in config/tasks.yaml), what
#: scoring needs of it as recorded (targets [m, base frame], radius [m], hold [s] or None,
#: force_band [N]) and the emulated hands that did it (role -> hand spec; empty: people).
EYE_TASK_KEYS = ("name", "targets", "radius", "hold", "force_band", "hands")


def eye_task_metadata(value: str | Mapping[str, Any]) -> dict[str, Any]:
    """The checked ``eye_task`` mapping of a session bag.

    Args:
        value: a JSON object (the recorder's ``eye_task`` parameter) or a mapping with
            :data:`EYE_TASK_KEYS` (``name`` required, ``hands`` optional).

    Raises:
        BagError: not JSON, not an object, an unknown key, a name that is not a non-empty
            string, targets that are not a list of [x, y, z] numbers.
    """
    where = "eye task metadata"
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError as exc:
            raise BagError(f"{where} is not JSON: {exc}") from exc
    if not isinstance(value, Mapping):
        raise BagError(f"{where} must be a JSON object, got {type(value).__name__}")
    unknown = sorted(set(value) - set(EYE_TASK_KEYS))
    if unknown:
        raise BagError(f"{where}: unknown key(s) {unknown} (expected {list(EYE_TASK_KEYS)})")
    name = value.get("name")
    if not isinstance(name, str) or not name:
        raise BagError(f"{where}: name must be a task's name, got {name!r}")
    targets = value.get("targets")
    if targets is not None and not (
        isinstance(targets, (list, tuple))
        and targets
        and all(
            isinstance(p, (list, tuple)) and len(p) == 3 and all(_finite_number(x) for x in p)
            for p in targets
        )
    ):
        raise BagError(f"{where}: targets must be a list of [x, y, z] [m], got {targets!r}")
    return {key: _plain_data(value[key]) for key in EYE_TASK_KEYS if key in value}


def _finite_number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def _positive_number(value: Any) -> bool:
    return (
        not isinstance(value, bool)
        and isinstance(value, (int, float))
        and math.isfinite(value)
        and value > 0
    )


def _authority_schedule(value: Any, where: str) -> list[list[float]]:
    if not isinstance(value, (list, tuple)) or not value:
        raise TrainingMetadataError(
            f"{where} must be a non-empty list [[t, a], ...], got {value!r}"
        )
    out: list[list[float]] = []
    for k, entry in enumerate(value):
        ok = isinstance(entry, (list, tuple)) and len(entry) == 2
        ok = ok and all(
            not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)
            for x in entry
        )
        if not ok:
            raise TrainingMetadataError(f"{where}[{k}] must be [t, a] (numbers), got {entry!r}")
        t, a = float(entry[0]), float(entry[1])
        if t < 0 or (out and t < out[-1][0]):
            raise TrainingMetadataError(
                f"{where}[{k}]: t = {t} s must be >= 0 and not before the previous entry"
            )
        if not 0.0 <= a <= 1.0:
            raise TrainingMetadataError(f"{where}[{k}]: authority a = {a} is outside [0, 1]")
        out.append([t, a])
    return out


def _plain_data(value: Any) -> Any:
    """Mappings and sequences as dicts and lists (YAML- and JSON-safe)."""
    if isinstance(value, Mapping):
        return {str(k): _plain_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_data(v) for v in value]
    return value
