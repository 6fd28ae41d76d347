"""Scanning an mcap storage file record by record: what is intact, what is damaged, what was lost.

The mcap files this project writes carry chunk, data-section and summary CRCs and per-topic
sequence numbers (:mod:`~arash_control.session.bag_writer`). :func:`scan_mcap_bytes` parses the
data section without trusting its summary, skips a damaged chunk and resynchronises on the next
intact one, tells the truncated tail a kill leaves from corruption, and names each damaged
stretch as a :class:`Damage`; :func:`check_finished_mcap` adds the data-section and summary
CRCs of a finished file. :mod:`~arash_control.session.bag_recovery` is built on it. No rclpy.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

from .bag_metadata import BagError, utc_iso

#: The magic bytes at the start and the end of an mcap file.
MCAP_MAGIC = b"\x89MCAP0\r\n"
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
    index: dict[int, list[tuple[int, int]]]  # expected message index: cid -> (time, offset)
    crc_checked: bool


@dataclass
class McapScan:
    """What :func:`scan_mcap_bytes` found in a data section."""

    schemas: dict[int, tuple[str, str, bytes]] = field(
        default_factory=dict
    )  # id -> name, encoding, data
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)
    chunks: list[_Chunk] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    index_counts: dict[int, int] = field(
        default_factory=dict
    )  # chunk number -> messages in its index
    data_end: int | None = None  # offset of the DataEnd record (a finished file)
    chunk_count: int = 0
    unchecked_chunks: int = 0  # chunks with a CRC of 0 (written by rosbags itself, before CRCs)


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
        raise _Damaged(
            f"byte 0x{op:02x} is not an mcap record opcode", end=end if end <= size else None
        )
    if end > size:
        raise _Damaged(
            f"a record (opcode 0x{op:02x}) of {end - pos - 9} bytes runs past the end of the file",
            incomplete=True,
        )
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


def _parse_channel(
    buf: Any, at: int, end: int
) -> tuple[int, tuple[str, int, str, dict[str, str]]]:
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


def _plausibly_torn(
    buf: Any, pos: int, size: int, expected_index: dict[int, list[tuple[int, int]]] | None
) -> bool:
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


@dataclass(frozen=True)
class Definitions:
    """A trusted copy of a file's schema and channel records (as :class:`McapScan` holds them):
    from the sidecar of a recording (what the writer wrote, a separate file) or from the CRC-checked
    summary of a finished file. ``source`` names it in a damage report."""

    source: str
    schemas: dict[int, tuple[str, str, bytes]]
    channels: dict[int, tuple[str, int, str, dict[str, str]]]


def definitions_from_sidecar(entries: Any) -> Definitions | None:
    """The ``definitions`` list of a recording's sidecar (``BagWriter``), or None if unusable."""
    if not isinstance(entries, list) or not entries:
        return None
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = {}
    try:
        for entry in entries:
            sid = int(entry["schema_id"])
            schemas[sid] = (
                str(entry["schema_name"]),
                str(entry["schema_encoding"]),
                str(entry["schema_data"]).encode(),
            )
            channels[int(entry["channel_id"])] = (
                str(entry["topic"]),
                sid,
                str(entry["message_encoding"]),
                {str(k): str(v) for k, v in dict(entry["metadata"]).items()},
            )
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    return Definitions("the recording's sidecar", schemas, channels)


def _summary_definitions(buf: Any, start: int, end: int) -> Definitions | None:
    """The schema and channel records of a summary section ``buf[start:end]`` (None if it does
    not parse)."""
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = {}
    pos = start
    try:
        while pos < end:
            op, rend = _record_bounds(buf, pos, end)
            if op == 0x03:
                sid, schema = _parse_schema(buf, pos + 9, rend)
                schemas[sid] = schema
            elif op == 0x04:
                cid, channel = _parse_channel(buf, pos + 9, rend)
                channels[cid] = channel
            pos = rend
    except _Damaged:
        return None
    return Definitions("the summary (CRC-checked)", schemas, channels)


def scan_mcap_bytes(
    buf: Any, size: int, *, finished: bool, copies: Definitions | None = None
) -> McapScan:
    """Every intact record of an mcap data section ``buf[0:size]``, and every damaged stretch.

    Damage that runs to ``size`` counts as truncation unless ``finished`` (a complete file: its
    data section must end in DataEnd). After damage it resynchronises on the next intact chunk.
    ``copies``: a trusted copy of the schema and channel records (this writer writes each once,
    outside the chunks): a record that disagrees with its copy is damage and the copy is used; a
    definition lost in a damaged stretch is taken from the copy.
    """
    scan = McapScan()
    # Where each schema/channel record outside the chunks is: a CRC-checked copy in a chunk that
    # disagrees with one wins, and the outside record is the damage.
    outside: dict[tuple[int, int], tuple[int, int]] = {}
    pos = 8
    if size < 8 or bytes(buf[:8]) != MCAP_MAGIC:
        nxt = _resync(buf, 0, size, finished=finished)
        scan.damage.append(
            Damage(
                0, nxt if nxt is not None else size, "the file does not start with the mcap magic"
            )
        )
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
                    raise _Damaged(
                        f"the file header's profile is {profile!r}, not 'ros2'", end=end
                    )
            elif op in (0x03, 0x04):
                name = "schema" if op == 0x03 else "channel"
                key, value = (_parse_schema if op == 0x03 else _parse_channel)(buf, pos + 9, end)
                known = scan.schemas if op == 0x03 else scan.channels
                copy = None
                if copies is not None:
                    copy = (copies.schemas if op == 0x03 else copies.channels).get(key)
                if copy is not None and copy != value:
                    scan.damage.append(
                        Damage(
                            pos,
                            end,
                            f"{name} record {key} disagrees with its copy in {copies.source}: "  # type: ignore[union-attr]
                            "corrupted (the copy is used)",
                            lost=0,
                        )
                    )
                    value = copy
                if known.get(key, value) != value:
                    raise _Damaged(f"{name} {key} is defined twice, differently", end=end)
                outside[(op, key)] = (pos, end)
                known[key] = value  # type: ignore[assignment]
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
                for kind, defined, known in (
                    (0x03, schemas, scan.schemas),
                    (0x04, channels, scan.channels),
                ):
                    for key, value in defined.items():
                        if known.setdefault(key, value) == value:
                            continue
                        name = "schema" if kind == 0x03 else "channel"
                        where = outside.get((kind, key))
                        if where is None or not chunk.crc_checked:
                            raise _Damaged(f"{name} {key} is defined twice, differently", end=end)
                        known[key] = value
                        scan.damage.append(
                            Damage(
                                *where,
                                f"{name} record {key} disagrees with its CRC-checked copy in chunk {chunk.number}: corrupted (the copy is used)",
                                lost=0,
                            )
                        )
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
                    listed = [
                        struct.unpack_from("<QQ", buf, pos + 15 + 16 * k)
                        for k in range(entries // 16)
                    ]
                    if expected_index is not None and expected_index.pop(cid, None) != listed:
                        number, owner = owner, None
                        raise _Damaged(
                            f"the message index of chunk {number} (channel {cid}) disagrees with the chunk",
                            end=end,
                        )
                    scan.index_counts[owner] = scan.index_counts.get(owner, 0) + len(listed)
            elif op == 0x05:
                raise _Damaged(
                    "a message record outside a chunk (this writer puts every message in a chunk)",
                    end=end,
                )
            elif op in (0x02, 0x08, 0x0A, 0x0B, 0x0D, 0x0E):
                raise _Damaged(
                    f"a summary record (opcode 0x{op:02x}) in the data section", end=end
                )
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
                torn = (
                    exc.incomplete
                    and _plausibly_torn(buf, pos, size, expected_index if owner else None)
                ) or not any(bytes(buf[pos:size]))
                scan.damage.append(
                    Damage(
                        pos,
                        size,
                        exc.reason,
                        chunk_number,
                        time_range_ns=time_range,
                        truncation=torn and not finished,
                    )
                )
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
    if copies is not None:
        # Definitions whose records were in a damaged stretch.
        for key, value in copies.schemas.items():
            scan.schemas.setdefault(key, value)
        for key, value in copies.channels.items():
            scan.channels.setdefault(key, value)
    scan.damage.sort(key=lambda d: d.start)
    if finished and scan.data_end is None and not any(d.end >= size for d in scan.damage):
        scan.damage.append(Damage(size, size, "the data section ends without a DataEnd record"))
    _count_losses(scan)
    return scan


def _count_losses(scan: McapScan) -> None:
    """Fill in ``lost`` of each damage.

    The damages between the same two intact chunks share one gap in the per-channel sequence
    numbers (exact for a channel with a message after the gap; rosbags' own writer wrote
    sequence numbers of 0, then only the message index of a damaged chunk tells). A damaged
    chunk whose message index was read is given that count; the rest of the gap goes to the
    first damage of the group.
    """
    with_sequences = bool(scan.chunks) and all(
        seq > 0 for chunk in scan.chunks for _, seq, _, _ in chunk.messages
    )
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
def mapped_file(file: Path) -> Iterator[Any]:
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


def check_finished_mcap(buf: Any, size: int) -> tuple[McapScan, bool]:
    """Scan a finished mcap file (one with a footer) and check its data-section and summary
    CRCs; returns the scan and whether any CRC was there to check."""
    limit, summary_start = size, 0
    footer = (
        size >= 8 + 37
        and bytes(buf[size - 8 : size]) == MCAP_MAGIC
        and buf[size - 37] == 0x02
        and _u64(buf, size - 36) == 20
    )
    if footer:
        summary_start = _u64(buf, size - 28)
        footer = 8 + 13 <= summary_start <= size - 37
    copies = None
    if footer:
        limit = summary_start
        summary_crc = _u32(buf, size - 12)
        if summary_crc and _crc(buf, summary_start, size - 12) == summary_crc:
            copies = _summary_definitions(buf, summary_start, size - 37)
    scan = scan_mcap_bytes(buf, limit, finished=True, copies=copies)
    crc_checked = scan.chunk_count > scan.unchecked_chunks
    if not footer:
        scan.damage.append(
            Damage(
                max(0, size - 37),
                size,
                "the footer at the end of the file is damaged: the summary cannot be checked",
            )
        )
        return scan, crc_checked
    data_crc, summary_crc = _u32(buf, summary_start - 4), _u32(buf, size - 12)
    if (
        data_crc
        and not scan.damage
        and bytes(buf[summary_start - 13 : summary_start - 4]) == _DATA_END_RECORD
    ):
        if _crc(buf, 0, summary_start - 13) != data_crc:
            scan.damage.append(
                Damage(
                    0,
                    summary_start,
                    (
                        "the data section's CRC does not match although every chunk checks: a record outside the "
                        "chunks (file header, metadata) or the CRC itself is corrupted; no message is affected"
                    ),
                    lost=0,
                )
            )
    if summary_crc and _crc(buf, summary_start, size - 12) != summary_crc:
        scan.damage.append(
            Damage(
                summary_start,
                size,
                (
                    "the summary's CRC does not match: the index at the end of the file is corrupted (the chunks "
                    "are intact, but readers that use the index may miss or misplace messages)"
                ),
                lost=0,
            )
        )
    return scan, crc_checked or bool(data_crc or summary_crc)
