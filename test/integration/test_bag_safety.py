"""Bags that survive damage: chunk CRCs, recovery that resynchronises, counts of what is on disk.

Every bag here is written by the real writer (:class:`BagWriter` / ``ThreadedBagWriter``),
in a subprocess where the test needs a real SIGKILL or a real failing ``write(2)``
(``RLIMIT_FSIZE``: EFBIG, as a full disk gives ENOSPC; no root needed). Flips are real single-bit
flips of the storage file, at positions from a seeded generator, and every flip is checked.
Chunk boundaries come from the flush cadence (one explicit flush every ``PER_CHUNK`` messages)
and the byte offsets of the chunks from the ``mcap`` library's reading of the summary, not
from the code under test. Nothing here depends on timing.
"""

from __future__ import annotations

import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from arash_control.session.bag_metadata import BagError, SIDECAR_NAME
from arash_control.session.bag_reader import bag_info, deserialize, iter_raw
from arash_control.session.bag_recovery import (
    BagCorruptError,
    check_bag,
    main_recover,
    recover_bag,
)
from arash_control.session.session_report import main as report_main
from arash_control.session.session_report import write_report

N_MESSAGES = 600
PER_CHUNK = 100
T0_NS = 1_800_000_000_000_000_000

# Writes the test's messages with the real writer; argv: bag storage mode limit [size].
#   kill: flush every PER_CHUNK messages, then SIGKILL itself (what a killed recorder leaves);
#   close: the same, closed cleanly; threaded: ThreadedBagWriter, flushes only when rosbags
#   closes a 1 MiB chunk (deterministic, by size); flushed: BagWriter, flush every PER_CHUNK
#   messages, until a write fails. limit > 0: RLIMIT_FSIZE in bytes. Prints a JSON line.
#   The messages come in log-time order, so no reorder window (0): a flush puts every message
#   written before it on disk, which these tests count (the window: test_bag_validation.py).
WRITER = r"""
import json, os, resource, signal, sys
from arash_control.session.bag_metadata import BagError, BagWriteError, SIDECAR_NAME, serialize_string
from arash_control.session.bag_reader import bag_info, deserialize, iter_raw
from arash_control.session.bag_recovery import BagCorruptError, check_bag, main_recover, recover_bag
from arash_control.session.bag_writer import BagWriter
from arash_control.session.threaded_writer import ThreadedBagWriter
bag, storage, mode, limit = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
size = int(sys.argv[5]) if len(sys.argv) > 5 else 0
count, per_chunk, t0 = int(sys.argv[6]) if len(sys.argv) > 6 else 600, 100, 1_800_000_000_000_000_000
if limit:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

def message(i):
    return ("/t/b" if i % 3 == 0 else "/t/a"), t0 + i * 1_000_000, serialize_string(f"{i:06d} " + "x" * size)

if mode == "threaded":
    writer = ThreadedBagWriter(BagWriter(bag, storage=storage, flush_period=3600.0, reorder_window=0.0)).start()
    writer.add_topic("/t/a", "std_msgs/msg/String")
    writer.add_topic("/t/b", "std_msgs/msg/String")
    for i in range(count):
        writer.submit(*message(i))
    error = writer.close()
    print(json.dumps({"error": str(error) if error else None, "written": error.written if error else None,
                      "stats": writer.stats.written}))
    sys.exit(0)
writer = BagWriter(bag, storage=storage, flush_period=3600.0, reorder_window=0.0, custom_data={"trainee": "T-1"}).open()
writer.add_topic("/t/a", "std_msgs/msg/String")
writer.add_topic("/t/b", "std_msgs/msg/String")
error = None
try:
    for i in range(count):
        writer.write(*message(i))
        if i % per_chunk == per_chunk - 1:
            writer.flush()
except OSError as exc:
    error = exc
if mode == "kill":
    os.kill(os.getpid(), signal.SIGKILL)
close_error = None
try:
    writer.close()
except BagWriteError as exc:
    close_error = exc
print(json.dumps({"error": str(error) if error else None, "close_error": str(close_error) if close_error else None,
                  "counts": writer.counts}))
"""


def run_writer(
    bag: Path,
    mode: str,
    *,
    storage: str = "mcap",
    limit: int = 0,
    size: int = 0,
    count: int = N_MESSAGES,
) -> dict | None:
    done = subprocess.run(
        [
            sys.executable,
            "-P",
            "-c",
            WRITER,
            str(bag),
            storage,
            mode,
            str(limit),
            str(size),
            str(count),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if mode == "kill":
        assert done.returncode == -9, done.stderr
        return None
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def chunk_ranges(mcap_file: Path) -> list[tuple[int, int]]:
    """[start, end) of every chunk record, from the summary, as the ``mcap`` library reads it."""
    with mcap_file.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    return sorted(
        (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length)
        for c in summary.chunk_indexes
    )


def numbers(bag: Path) -> list[int]:
    """The message numbers (0..N-1) in a bag, read with rosbags' Reader (what report/play use)."""
    return sorted(int(deserialize(m).data.split()[0]) for m in iter_raw(bag))


def flip(src: Path, dst_folder: Path, bit: int, *, extra: tuple[Path, ...] = ()) -> Path:
    """A copy of the bag file ``src`` in ``dst_folder`` with bit ``bit`` flipped."""
    dst_folder.mkdir()
    data = bytearray(src.read_bytes())
    data[bit // 8] ^= 1 << (bit % 8)
    (dst_folder / src.name).write_bytes(bytes(data))
    for item in extra:
        shutil.copy(item, dst_folder / item.name)
    return dst_folder / src.name


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A killed bag (SIGKILL after the 6th flush) and the same recording closed cleanly."""
    root = tmp_path_factory.mktemp("safety")
    run_writer(root / "killed", "kill")
    run_writer(root / "complete", "close")
    killed, complete = root / "killed" / "killed.mcap", root / "complete" / "complete.mcap"
    ranges = chunk_ranges(complete)
    assert len(ranges) == N_MESSAGES // PER_CHUNK
    # Same writer, same messages: the killed file is the complete one up to its last chunk's index.
    assert (
        complete.read_bytes().startswith(killed.read_bytes())
        and killed.stat().st_size > ranges[-1][1]
    )
    return root, killed, complete, ranges


def chunk_of(offset: int, ranges: list[tuple[int, int]]) -> int | None:
    """Number (1 = first) of the chunk record that holds byte ``offset``."""
    return next((k + 1 for k, (a, b) in enumerate(ranges) if a <= offset < b), None)


def in_chunk(number: int) -> set[int]:
    return set(range((number - 1) * PER_CHUNK, number * PER_CHUNK))


# ------------------------------------------------------------------------------------ item 8
@pytest.mark.slow
def test_bags_carry_crcs_and_stay_readable(bags):
    root, _, complete, _ = bags
    with complete.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert all(c.message_end_time >= c.message_start_time for c in summary.chunk_indexes)
        assert sum(1 for _ in reader.iter_messages()) == N_MESSAGES
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    with complete.open("rb") as stream:  # decoded from the ros2msg schemas, as ros2 tools do
        from mcap_ros2.decoder import DecoderFactory

        decoded = [
            m.decoded_message.data
            for m in make_reader(
                stream, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages()
        ]
        assert sorted(int(text.split()[0]) for text in decoded) == list(range(N_MESSAGES))
    raw = complete.read_bytes()
    # Chunk CRC (after 9 + 24 bytes of each chunk record), DataEnd and summary CRCs: all set.
    for start, _ in chunk_ranges(complete):
        assert int.from_bytes(raw[start + 33 : start + 37], "little") != 0
    assert int.from_bytes(raw[-12:-8], "little") != 0
    assert numbers(root / "complete") == list(range(N_MESSAGES))  # rosbags' Reader
    check = check_bag(root / "complete")
    assert check.ok and check.crc_checked and check.chunks == 6 and check.messages == N_MESSAGES
    info = bag_info(root / "complete")
    assert info.message_count == N_MESSAGES and info.version == 9 and info.ros_distro == "jazzy"


@pytest.mark.slow
def test_every_single_bit_flip_of_a_complete_bag_is_found_and_placed(bags):
    root, _, complete, ranges = bags
    rng = random.Random(20261216)
    size = complete.stat().st_size
    in_chunks = 0
    for k in range(60):
        bit = rng.randrange(8 * size)
        offset = bit // 8
        folder = root / f"complete_flip{k}"
        flip(complete, folder, bit, extra=(root / "complete" / "metadata.yaml",))
        check = check_bag(folder)
        assert not check.ok, f"flip of bit {bit} (byte {offset}) not detected"
        where = [d for d in check.damage if d.start <= offset < d.end]
        assert where, (
            f"byte {offset}: damage named elsewhere: {[d.describe() for d in check.damage]}"
        )
        number = chunk_of(offset, ranges)
        if number is not None:
            in_chunks += 1
            assert any(d.chunk == number for d in where), (
                f"byte {offset} is in chunk {number}: {[d.describe() for d in where]}"
            )
    assert in_chunks >= 40  # most of the file is chunks: the test exercised them


@pytest.mark.slow
def test_report_refuses_a_damaged_bag_naming_the_chunk_and_recovery_rebuilds_it(bags, capsys):
    root, _, complete, ranges = bags
    folder = root / "complete_bad_chunk3"
    middle = (ranges[2][0] + ranges[2][1]) // 2
    flip(complete, folder, 8 * middle + 3, extra=(root / "complete" / "metadata.yaml",))
    # The flip changes a message's text but not its length: it still decodes (what went unseen).
    with pytest.raises(BagError, match=r"chunk 3 at bytes") as caught:
        write_report(folder, root / "report_bad")
    assert isinstance(caught.value, BagCorruptError)
    assert "100 message(s) lost" in str(caught.value) and "recover_bag.sh" in str(caught.value)
    assert not (root / "report_bad").exists()
    assert report_main([str(folder), "--out", str(root / "report_bad")]) == 3
    assert "chunk 3 at bytes" in capsys.readouterr().err
    # A complete bag that checks damaged can be rebuilt from its intact chunks.
    assert main_recover([str(folder)]) == 3
    out = capsys.readouterr().out
    assert (
        "CORRUPT: chunk 3 at bytes" in out
        and "1 damaged part(s) skipped, 100 message(s) lost" in out
    )
    assert numbers(folder) == sorted(set(range(N_MESSAGES)) - in_chunk(3))
    assert (folder / "metadata.yaml.orig").is_file() and (folder / "complete.mcap.orig").is_file()
    report = write_report(folder, root / "report_rebuilt")
    assert (
        report.content["integrity"]["intact"]
        and len(report.content["integrity"]["recovery_damage"]) == 1
    )
    assert "chunk 3" in report.content["integrity"]["recovery_damage"][0]


# ------------------------------------------------------------------------------------ item 7
@pytest.mark.slow
def test_recovery_resynchronises_after_each_random_flip_of_a_killed_bag(bags):
    root, killed, _, ranges = bags
    rng = random.Random(7)
    size = killed.stat().st_size
    outcomes = {"chunk lost and named": 0, "damage outside chunks named": 0, "nothing lost": 0}
    for k in range(48):
        bit = rng.randrange(8 * size)
        offset = bit // 8
        folder = root / f"killed_flip{k}"
        flip(killed, folder, bit)
        report = recover_bag(folder)
        got = set(numbers(folder))
        assert len(got) >= N_MESSAGES - PER_CHUNK, (
            f"flip {k} (byte {offset}): more than one chunk lost"
        )
        named = {d.chunk for d in report.corrupt if d.chunk is not None}
        # Every message of every chunk not named damaged is there; nothing else is missing.
        expected = set(range(N_MESSAGES)) - set().union(*(in_chunk(c) for c in named))
        assert got == expected, (
            f"flip {k} (byte {offset}): {len(got)} recovered, damage {[d.describe() for d in report.damage]}"
        )
        assert sum(d.lost or 0 for d in report.corrupt) == N_MESSAGES - len(got)
        assert not report.truncated  # the kill came after a flush: no incomplete record
        number = chunk_of(offset, ranges)
        if named:
            assert named == {number}, f"byte {offset} is in chunk {number}, named {named}"
            outcomes["chunk lost and named"] += 1
        elif report.corrupt:
            assert any(d.start <= offset < d.end for d in report.corrupt)
            outcomes["damage outside chunks named"] += 1
        else:
            # Only bytes that hold no message may change unseen (the writer's name in the header).
            assert got == set(range(N_MESSAGES)) and offset < ranges[0][0]
            outcomes["nothing lost"] += 1
    # Measured with this seed: 32 flips cost their chunk (named, 100 messages lost each), 16 hit
    # a message index record (named, nothing lost).
    assert outcomes["chunk lost and named"] >= 30, outcomes


@pytest.mark.parametrize("bit", range(8))
def test_a_flipped_opcode_in_chunk_2_is_corruption_not_truncation(bags, capsys, bit):
    """The issue's case: any bit of chunk 2's opcode (0x06 becomes 0x07, 0x04, 0x02 (a footer),
    0x0e, 0x16, ... not an opcode at all)."""
    root, killed, _, ranges = bags
    folder = root / f"killed_opcode{bit}"
    flip(killed, folder, 8 * ranges[1][0] + bit)
    assert main_recover([str(folder)]) == 3
    out = capsys.readouterr().out
    # Named chunk 2 (its body checks); its message index records say how many it held.
    assert (
        f"CORRUPT: chunk 2 at bytes {ranges[1][0]}-{ranges[1][1]}" in out
        and "100 message(s) lost" in out
    )
    assert "as expected after a kill" not in out
    assert numbers(folder) == sorted(set(range(N_MESSAGES)) - in_chunk(2))


def test_a_torn_last_chunk_is_truncation_and_exits_0(bags, capsys):
    root, killed, _, ranges = bags
    folder = root / "killed_torn"
    folder.mkdir()
    # What a kill in the middle of writing chunk 6 leaves: the file ends inside that chunk.
    (folder / "killed.mcap").write_bytes(killed.read_bytes()[: (ranges[5][0] + ranges[5][1]) // 2])
    assert main_recover([str(folder)]) == 0
    out = capsys.readouterr().out
    assert (
        "CORRUPT" not in out
        and f"incomplete record at bytes {ranges[5][0]}-" in out
        and "as expected after a kill" in out
    )
    assert numbers(folder) == list(range(5 * PER_CHUNK))


@pytest.mark.slow
def test_bursts_of_garbage_never_cost_an_untouched_chunk(bags):
    """Seeded bursts (1 byte to 9 kB of random bytes or zeros, some with the file cut short
    after them) over the killed bag: recovery raises nothing but BagError, invents nothing,
    keeps every chunk the burst did not touch, and never loses a message without saying so."""
    root, killed, _, ranges = bags
    rng = random.Random(3)
    data = killed.read_bytes()
    for k in range(40):
        a = rng.randrange(len(data))
        b = min(len(data), a + rng.choice([1, 8, 100, 3000, 9000]))
        damaged = bytearray(data)
        damaged[a:b] = rng.randbytes(b - a) if rng.random() < 0.7 else bytes(b - a)
        cut = rng.randrange(b, len(data) + 1) if rng.random() < 0.2 else len(data)
        folder = root / f"killed_burst{k}"
        folder.mkdir()
        (folder / killed.name).write_bytes(bytes(damaged[:cut]))
        try:
            report = recover_bag(folder)
        except BagError as exc:
            assert "no complete message" in str(exc), exc
            continue
        got = set(numbers(folder))
        untouched = {c + 1 for c, (x, y) in enumerate(ranges) if (y <= a or x >= b) and y <= cut}
        assert set().union(*(in_chunk(c) for c in untouched)) <= got <= set(range(N_MESSAGES)), (
            f"burst {k}"
        )
        if got != set(range(N_MESSAGES)):
            assert report.damage, f"burst {k}: messages lost without a word"


# ------------------------------------------------------------------------------------ item 9
@pytest.mark.slow
def test_disk_full_counts_only_what_reached_the_file_mcap(tmp_path):
    """ThreadedBagWriter (the recorder's) with 10 kB messages: rosbags closes a chunk at 1 MiB,
    about every 100 messages; the file-size limit falls in the middle of chunk 3."""
    reference = tmp_path / "reference"
    run_writer(reference, "threaded", size=10_000, count=1000)
    ranges = chunk_ranges(reference / "reference.mcap")
    limit = (ranges[2][0] + ranges[2][1]) // 2
    bag = tmp_path / "full"
    result = run_writer(bag, "threaded", limit=limit, size=10_000, count=1000)
    assert (
        result["error"] is not None
        and "EFBIG" in result["error"]
        and "recover_bag.sh" in result["error"]
    )
    assert not (bag / "metadata.yaml").exists()
    report = recover_bag(bag)
    assert report.messages == result["written"] == sum(result["stats"].values())
    assert f"the {report.messages} messages written before are kept" in result["error"]
    assert report.truncated and not report.corrupt
    # The messages of chunks 1 and 2, and not one more: chunk 3 never reached the file whole.
    with (reference / "reference.mcap").open("rb") as stream:
        second = sorted(
            make_reader(stream).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )[1]
    assert numbers(bag) == list(range((second.message_end_time - T0_NS) // 1_000_000 + 1))
    sidecar = bag / SIDECAR_NAME
    assert not sidecar.exists()  # recovery removed it; the recovered bag says what was kept
    assert bag_info(bag).message_count == report.messages


@pytest.mark.slow
def test_disk_full_sqlite_metadata_and_counts_match_the_rows(tmp_path):
    bag = tmp_path / "full"
    # 10 kB messages, a commit every 100 (1 MB): the limit falls inside the third transaction.
    result = run_writer(
        bag, "flushed", storage="sqlite3", limit=2_500_000, size=10_000, count=1000
    )
    assert result["error"] is not None
    import sqlite3

    with sqlite3.connect(bag / "full.db3") as conn:
        rows = conn.execute("SELECT COUNT(*) FROM messages").fetchone()[0]
    assert rows == sum(result["counts"].values()) and rows % PER_CHUNK == 0 and rows > 0
    if (bag / "metadata.yaml").exists():
        assert bag_info(bag).message_count == rows
        assert {t: s.count for t, s in bag_info(bag).topics.items()} == result["counts"]
    else:
        assert recover_bag(bag).messages == rows


@pytest.mark.slow
def test_recovery_on_a_full_disk_leaves_nothing_behind(bags, tmp_path):
    root, killed, _, _ = bags
    folder = tmp_path / "killed"
    folder.mkdir()
    shutil.copy(killed, folder / killed.name)
    before = sorted(p.name for p in folder.iterdir())
    # The recovered file needs about as many bytes as the original: half of it does not fit.
    limit = killed.stat().st_size // 2
    done = subprocess.run(
        [
            sys.executable,
            "-P",
            "-c",
            "import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]),) * 2); "
            "from arash_control.session.bag_recovery import main_recover; sys.exit(main_recover(sys.argv[2:]))",
            str(limit),
            str(folder),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1, done.stderr
    assert (
        "recover_bag: error: cannot write the recovered bag" in done.stderr
        and "File too large" in done.stderr
    )
    assert f"nothing in {folder} was changed" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / ".killed.recovering").exists()
    assert sorted(p.name for p in folder.iterdir()) == before
    assert (folder / killed.name).read_bytes() == killed.read_bytes()
