"""Checking a bag for damage and recovering one: :func:`check_bag`, :func:`recover_bag`, the CLI.

:func:`check_bag` finds and places damage in a complete bag's storage file (mcap: chunk CRCs
and structure, message indexes, data-section and summary CRCs; sqlite3: its integrity check).
:func:`recover_bag` rebuilds a readable bag from what an interrupted recorder left on disk, or
from the intact parts of a damaged bag: it skips a damaged chunk and resynchronises on the next
intact one, and tells the truncated tail a kill leaves from corruption
(:class:`~arash_control.session.mcap_scan.Damage`).

``python -m arash_control.session.bag_recovery DIR`` (``ros_ws/recover_bag.sh``) is the CLI;
its exit codes are :data:`EXIT_RECOVERED`, :data:`EXIT_ERROR`, :data:`EXIT_CORRUPT`. No rclpy.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import time
from collections.abc import Callable, Sequence
from typing import Any
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path

import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from .bag_metadata import SIDECAR_NAME, BagError, to_yaml, utc_iso
from .bag_writer import BagWriter
from .mcap_scan import (
    Damage,
    Definitions,
    McapScan,
    check_finished_mcap,
    definitions_from_sidecar,
    mapped_file,
    scan_mcap_bytes,
)


@dataclass(frozen=True)
class BagCheck:
    """What :func:`check_bag` found: ``damage`` is empty for an intact bag."""

    path: Path
    storage: str
    crc_checked: bool  # the file carries CRCs (mcap written here); False: structure only
    chunks: int  # mcap chunk records found (0 for sqlite3)
    messages: int  # messages in intact chunks (mcap) or rows (sqlite3)
    damage: tuple[Damage, ...]

    @property
    def ok(self) -> bool:
        return not self.damage

    def describe(self) -> str:
        """A paragraph: intact, or what is damaged where and what to do."""
        if self.ok:
            how = (
                "chunk, data and summary CRCs"
                if self.crc_checked
                else "structure only, the file has no CRCs"
            )
            return (
                f"{self.path}: intact ({self.chunks} chunks, {self.messages} messages; checked: {how})"
                if self.storage == "mcap"
                else f"{self.path}: intact (sqlite3 integrity check)"
            )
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
            return BagCheck(
                path,
                storage,
                False,
                0,
                0,
                (Damage(0, file.stat().st_size, f"sqlite3 cannot read it: {exc}"),),
            )
        damage = (
            ()
            if result == ["ok"]
            else (
                Damage(
                    0, file.stat().st_size, "sqlite3 integrity check: " + "; ".join(result[:5])
                ),
            )
        )
        return BagCheck(path, storage, False, 0, int(rows), damage)
    with mapped_file(file) as buf:
        scan, crc_checked = check_finished_mcap(buf, len(buf))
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
    crc_checked: bool = False  # the chunks carried CRCs that were checked

    @property
    def corrupt(self) -> tuple[Damage, ...]:
        """The damage that is corruption (not the truncated tail a kill leaves)."""
        return tuple(d for d in self.damage if not d.truncation)


def _storage_file(path: Path) -> tuple[Path, str]:
    candidates = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
    if not candidates:
        raise BagError(f"no .mcap or .db3 storage file in {path}")
    if len(candidates) > 1:
        raise BagError(
            f"several storage files in {path}: {[c.name for c in candidates]}; recover one bag at a time"
        )
    file = candidates[0]
    return file, "mcap" if file.suffix == ".mcap" else "sqlite3"


def _scan_mcap(
    file: Path, *, finished: bool = False, copies: Definitions | None = None
) -> tuple[list[tuple[str, str, str, int, bytes]], McapScan, bool]:
    """Messages of the intact chunks of an mcap file: (topic, type, qos_yaml, time, data), the
    scan (damage), and whether CRCs were checked. ``finished``: the file has a footer (a
    complete bag being rebuilt), else it is what a kill or a write error left; ``copies``: the
    sidecar's copy of the definitions (an unfinished file)."""
    with mapped_file(file) as buf:
        if finished:
            scan, crc_checked = check_finished_mcap(buf, len(buf))
        else:
            scan = scan_mcap_bytes(buf, len(buf), finished=False, copies=copies)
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
            messages.append(
                (
                    topic,
                    schema[0] if schema else "",
                    metadata.get("offered_qos_profiles", ""),
                    log_time,
                    data,
                )
            )
    if orphans:
        scan.damage.append(
            Damage(
                0,
                0,
                f"{orphans} message(s) of intact chunks are on channels whose definition was lost",
                lost=orphans,
            )
        )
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
            rows = conn.execute(
                "SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id"
            ).fetchall()
    except sqlite3.Error as exc:
        raise BagError(f"cannot read {file}: {exc}") from exc
    return [
        (topics[t][0], topics[t][1], topics[t][2], ts, bytes(data))
        for t, ts, data in rows
        if t in topics
    ], False


def _parse_qos_yaml(text: str) -> list[Qos]:
    if not text:
        return []
    out = []

    def policy(kind: Any, value: Any) -> Any:
        # rosbag2 <= 8 writes the policies as numbers, 9 (Jazzy) by name ("keep_last", ...).
        return kind[value.upper()] if isinstance(value, str) else kind(int(value))

    for item in yaml.safe_load(text) or []:
        out.append(
            Qos(
                history=policy(QosHistory, item["history"]),
                depth=int(item["depth"]),
                reliability=policy(QosReliability, item["reliability"]),
                durability=policy(QosDurability, item["durability"]),
                deadline=QosTime(**item["deadline"]),
                lifespan=QosTime(**item["lifespan"]),
                liveliness=policy(QosLiveliness, item["liveliness"]),
                liveliness_lease_duration=QosTime(**item["liveliness_lease_duration"]),
                avoid_ros_namespace_conventions=bool(item["avoid_ros_namespace_conventions"]),
            )
        )
    return out


def recover_bag(
    path: str | os.PathLike[str], *, progress: Callable[[str], None] | None = None
) -> RecoveryReport:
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
    copies: Definitions | None = None
    if meta.exists():
        check = check_bag(path)
        if check.ok:
            raise BagError(
                f"{path} has a metadata.yaml and its storage file checks intact: nothing to recover"
            )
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
                content = yaml.safe_load(sidecar.read_text(encoding="utf-8")) or {}
                custom = {str(k): str(v) for k, v in content.get("custom_data", {}).items()}
                copies = definitions_from_sidecar(content.get("definitions"))
        origin = "an interrupted recording"
    say(f"reading {file.name} ({file.stat().st_size} bytes, {storage})")
    damage: tuple[Damage, ...] = ()
    crc_checked = False
    if storage == "mcap":
        messages, scan, crc_checked = _scan_mcap(file, finished=meta.exists(), copies=copies)
        damage = tuple(scan.damage)
    else:
        messages, _ = _scan_sqlite(file)
    truncated = any(d.truncation for d in damage)
    corrupt = [d for d in damage if not d.truncation]
    if not messages:
        detail = "".join(f"; {d.describe()}" for d in damage)
        raise BagError(f"no complete message found in {file}{detail}")
    custom["stop_reason"] = (
        custom.get("stop_reason", "")
        + ("; " if custom.get("stop_reason") else "")
        + f"recovered by recover_bag at {utc_iso(time.time_ns())} from {origin}"
        + (
            f"; CORRUPTION: {len(corrupt)} damaged part(s) skipped (see recovery_damage)"
            if corrupt
            else ""
        )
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
        raise BagError(
            f"cannot write the recovered bag next to {path}: {reason}; nothing in {path} was changed"
        ) from exc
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
    return RecoveryReport(
        path, storage, len(messages), counts, original, truncated, damage, crc_checked
    )


#: Exit codes of ``recover_bag.sh``.
EXIT_RECOVERED = 0  # recovered; at most a truncated tail (expected after a kill)
EXIT_ERROR = 1  # nothing written (not a bag, nothing recoverable, disk full)
EXIT_CORRUPT = 3  # recovered, but corrupted parts were skipped: messages were lost


def main_recover(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m arash_control.session.bag_recovery DIR`` (used by ros_ws/recover_bag.sh).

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
    parser.add_argument(
        "bag", help="bag folder left by a killed recorder (no metadata.yaml), or a damaged bag"
    )
    args = parser.parse_args(argv)
    try:
        report = recover_bag(
            args.bag, progress=lambda text: print(f"recover_bag: {text}", file=sys.stderr)
        )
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
        + (
            f" (it ended in an incomplete record at bytes {tail.start}-{tail.end}, as expected after a kill)"
            if tail
            else ""
        )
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
        print(
            "recover_bag: note: the chunks carry no CRCs (an older bag): corruption inside them cannot be detected"
        )
    return EXIT_RECOVERED


if __name__ == "__main__":
    raise SystemExit(main_recover())
