"""Bags as rosbag2 Jazzy writes them, judged by the mcap library and ``mcap doctor``'s rules.

No DDS: the real writer (``BagWriter``, ``ThreadedBagWriter``) fed the way the console's recorder
feeds it (the core's sample batches topic by topic, stamped at the sample, with the DDS topics at
their receive times in between), real files, read back with the ``mcap`` library (CRCs
validated), rosbags and recovery. ``mcap_doctor.doctor`` is the test's twin of ``mcap doctor``
(the CLI cannot be installed here). Jazzy's layouts are rosbag2's ``yaml.hpp``/``qos.cpp`` (jazzy
branch): ``BagMetadata`` version 9, the QoS profiles a YAML list of named policies.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Channel, DataEnd, Schema
from mcap.stream_reader import StreamReader

from arash_control.session.bag_metadata import STRING_TYPE, TYPESTORE, make_qos, serialize_string
from arash_control.session.bag_reader import bag_info, deserialize, iter_raw
from arash_control.session.bag_recovery import recover_bag
from arash_control.session.bag_writer import BagWriter
from arash_control.session.threaded_writer import ThreadedBagWriter
from fixtures.mcap_doctor import doctor

T0_NS = 1_800_000_000_000_000_000
CORE_TOPICS = ("/arash/measured_js", "/arash/servo_jf", "/arash/setpoint_js")
DDS_TOPICS = ("/arash/measured_cp", "/arash/operating_state")
#: Jazzy's BagMetadata::encode keys, TopicMetadata's, and convert<rclcpp::QoS>::encode's.
JAZZY_BAG_KEYS = {
    "version",
    "storage_identifier",
    "duration",
    "starting_time",
    "message_count",
    "topics_with_message_count",
    "compression_format",
    "compression_mode",
    "relative_file_paths",
    "files",
    "custom_data",
    "ros_distro",
}
JAZZY_TOPIC_KEYS = {"name", "type", "serialization_format", "offered_qos_profiles"}
JAZZY_TOPIC_KEYS |= {"type_description_hash"}
JAZZY_QOS_KEYS = {
    "history",
    "depth",
    "reliability",
    "durability",
    "deadline",
    "lifespan",
    "liveliness",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
}
#: rmw_qos_*_policy_to_str (Jazzy), what a version 9 file names the policies.
RMW_NAMES = {
    "history": {"system_default", "keep_last", "keep_all", "unknown"},
    "reliability": {"system_default", "reliable", "best_effort", "unknown", "best_available"},
    "durability": {"system_default", "transient_local", "volatile", "unknown", "best_available"},
    "liveliness": {"system_default", "automatic", "manual_by_topic", "unknown", "best_available"},
}


def record_like_the_console(
    path: Path, *, batches: int = 60, per_batch: int = 20, batch_delay_ms: int = 35, **options
) -> ThreadedBagWriter:
    """What the in-process recorder does: every ``per_batch`` ms the core's batch arrives
    ``batch_delay_ms`` after its newest sample and is submitted topic by topic, each message
    stamped at its sample; the DDS topics arrive in between at their receive times."""
    writer = ThreadedBagWriter(BagWriter(path, **options)).start()
    for topic in CORE_TOPICS + DDS_TOPICS:
        latched = topic.endswith("operating_state")
        writer.add_topic(topic, STRING_TYPE, [make_qos(transient_local=latched)])
    sample = 0
    for batch in range(batches):
        stamps = [T0_NS + (batch * per_batch + i) * 1_000_000 for i in range(per_batch)]
        arrival = stamps[-1] + batch_delay_ms * 1_000_000
        # DDS messages received while the batch was on its way (newer than its samples).
        for k, topic in enumerate(DDS_TOPICS):
            writer.submit(topic, arrival - (k + 1) * 3_000_000, serialize_string("dds"))
        for topic in CORE_TOPICS:
            for i, stamp in enumerate(stamps):
                writer.submit(topic, stamp, serialize_string(f"{sample + i}"))
        sample += per_batch
    return writer


def channels_and_schemas(mcap_file: Path) -> tuple[list[Channel], list[Schema]]:
    """Every channel and schema record of the data section, as the mcap library reads them."""
    channels, schemas = [], []
    with mcap_file.open("rb") as stream:
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, DataEnd):
                break  # the summary repeats them, as it should
            if isinstance(record, Channel):
                channels.append(record)
            elif isinstance(record, Schema):
                schemas.append(record)
    return channels, schemas


def test_a_console_shaped_recording_passes_mcap_doctor_in_strict_order(tmp_path):
    """The issue's bags: 16 635 log times going backwards and 14 duplicate schema/channel
    records. Written here the same way: log times in order, each definition once."""
    bag = tmp_path / "session"
    writer = record_like_the_console(bag)
    assert writer.close() is None
    mcap_file = bag / "session.mcap"
    diagnosis = doctor(mcap_file, strict=True)
    assert diagnosis.errors == [] and diagnosis.warnings == []
    assert writer.bag.log_time_raised == dict.fromkeys(CORE_TOPICS + DDS_TOPICS, 0)
    # Every message there, each core message at its sample's stamp (rosbags' reader).
    info = bag_info(bag)
    assert info.message_count == 60 * (3 * 20 + 2)
    for topic in CORE_TOPICS:
        got = [(m.timestamp, deserialize(m).data) for m in iter_raw(bag, [topic])]
        assert got == [(T0_NS + k * 1_000_000, str(k)) for k in range(1200)]
    # In the file in log-time order (the mcap library, chunk CRCs checked).
    with mcap_file.open("rb") as stream:
        times = [
            m.log_time
            for _, _, m in make_reader(stream, validate_crcs=True).iter_messages(
                log_time_order=False
            )
        ]
    assert times == sorted(times) and len(times) == info.message_count
    channels, schemas = channels_and_schemas(mcap_file)
    assert sorted(c.topic for c in channels) == sorted(CORE_TOPICS + DDS_TOPICS)
    assert [s.name for s in schemas] == [STRING_TYPE]
    # rosbag2 Jazzy's channel metadata: the QoS as version 9 names them, the type hash.
    for channel in channels:
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert channel.metadata["topic_type_hash"] == TYPESTORE.hash_rihs01(STRING_TYPE)
        (qos,) = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert set(qos) == JAZZY_QOS_KEYS
        for policy, names in RMW_NAMES.items():
            assert qos[policy] in names, (policy, qos[policy])
        durability = "transient_local" if channel.topic.endswith("state") else "volatile"
        assert qos["durability"] == durability and qos["history"] == "keep_last"


def test_the_old_writer_order_is_what_doctor_flags(tmp_path):
    """The twin really checks: without the reorder window (arrival order, times raised) the
    console-shaped stream is raised, and a file with its messages out of order is flagged."""
    bag = tmp_path / "no_window"
    writer = record_like_the_console(bag, reorder_window=0.0)
    assert writer.close() is None
    raised = writer.bag.log_time_raised
    # Each batch's samples came after newer DDS messages, and each topic after the previous.
    assert raised["/arash/measured_js"] == 60 * 20 and raised["/arash/servo_jf"] == 60 * 20
    assert doctor(bag / "no_window.mcap", strict=True).errors == []
    # rosbags' own writer keeps arrival order: the log times go backwards, as in the issue.
    from rosbags.rosbag2 import StoragePlugin, Writer

    plain = tmp_path / "rosbags_plain"
    with Writer(plain, version=9, storage_plugin=StoragePlugin.MCAP) as raw:
        conns = {t: raw.add_connection(t, STRING_TYPE, typestore=TYPESTORE) for t in CORE_TOPICS}
        for batch in range(3):
            for topic in CORE_TOPICS:
                for i in range(20):
                    raw.write(
                        conns[topic],
                        T0_NS + (batch * 20 + i) * 1_000_000,
                        serialize_string("x"),
                    )
    found = doctor(plain / "rosbags_plain.mcap")
    # Per batch, servo_jf and setpoint_js went back to its first sample: 19 of their 20 samples
    # are older than the newest (the last equals it), twice per batch.
    assert found.count("is less than the latest log time") == 3 * 2 * 19
    assert doctor(plain / "rosbags_plain.mcap", strict=True).errors


def test_a_message_later_than_the_window_is_logged_at_the_newest_time_and_counted(tmp_path):
    bag = tmp_path / "late"
    with BagWriter(bag, reorder_window=0.1) as writer:
        writer.add_topic("/a", STRING_TYPE)
        writer.add_topic("/b", STRING_TYPE)
        for k in range(500):  # 0.5 s at 1 kHz
            writer.write("/a", T0_NS + k * 1_000_000, serialize_string(f"a{k}"))
        writer.write("/b", T0_NS + 50_000_000, serialize_string("late by 0.45 s"))
        writer.write("/b", T0_NS + 450_000_000, serialize_string("in the window"))
    assert writer.log_time_raised == {"/a": 0, "/b": 1}
    info = bag_info(bag)
    assert yaml.safe_load(info.custom_data["log_time_raised"]) == {"/a": 0, "/b": 1}
    got = {deserialize(m).data: m.timestamp for m in iter_raw(bag, ["/b"])}
    # Raised to the newest time written when it arrived: /a's sample 399 (500 - 1 - 100 ms).
    assert got == {"late by 0.45 s": T0_NS + 399_000_000, "in the window": T0_NS + 450_000_000}
    diagnosis = doctor(bag / "late.mcap", strict=True)
    assert diagnosis.errors == [] and diagnosis.warnings == []


def test_metadata_is_jazzys_version_9_in_the_yaml_and_in_the_file(tmp_path):
    bag = tmp_path / "meta"
    writer = record_like_the_console(bag, batches=3)
    assert writer.close() is None
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert set(meta) == JAZZY_BAG_KEYS
    assert meta["version"] == 9 and meta["ros_distro"] == "jazzy"
    for entry in meta["topics_with_message_count"]:
        topic = entry["topic_metadata"]
        assert set(topic) == JAZZY_TOPIC_KEYS
        (qos,) = topic["offered_qos_profiles"]
        assert set(qos) == JAZZY_QOS_KEYS and qos["reliability"] == "reliable"
        assert topic["type_description_hash"] == TYPESTORE.hash_rihs01(topic["type"])
    # The copy rosbag2's mcap plugin reads first: the 'rosbag2' metadata record.
    with (bag / "meta.mcap").open("rb") as stream:
        (record,) = [m for m in make_reader(stream).iter_metadata() if m.name == "rosbag2"]
    inner = yaml.safe_load(record.metadata["serialized_metadata"])
    assert inner["version"] == 9 and inner["ros_distro"] == "jazzy"
    assert inner["custom_data"] == meta["custom_data"]


def test_recovery_takes_a_damaged_definition_from_the_sidecar(tmp_path):
    """Each definition is once in the data section (outside the chunks): its copy for a killed
    recording is the sidecar. A flipped byte in a channel's topic is named and repaired."""
    bag = tmp_path / "killed"
    writer = BagWriter(bag, reorder_window=0.0).open()
    for topic in CORE_TOPICS:
        writer.add_topic(topic, STRING_TYPE)
    for k in range(300):
        writer.write(CORE_TOPICS[k % 3], T0_NS + k * 1_000_000, serialize_string(str(k)))
        if k % 100 == 99:
            writer.flush()
    writer.abort()  # what a kill leaves: no summary, no metadata.yaml, the sidecar
    mcap_file = bag / "killed.mcap"
    data = bytearray(mcap_file.read_bytes())
    at = data.find(b"/arash/servo_jf")
    assert 0 < at < data.find(b"\x06")  # outside the chunks, before the first
    data[at + 8] ^= 0x01  # "/arash/s" + "e" -> "d"
    mcap_file.write_bytes(bytes(data))
    report = recover_bag(bag)
    assert [d.describe() for d in report.corrupt] and all(
        "disagrees with its copy in the recording's sidecar" in d.describe()
        for d in report.corrupt
    )
    info = bag_info(bag)
    assert {t: s.count for t, s in info.topics.items()} == dict.fromkeys(CORE_TOPICS, 100)
    diagnosis = doctor(bag / "killed.mcap", strict=True)
    assert diagnosis.errors == [] and diagnosis.warnings == []


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_quiet_recording_still_reaches_the_disk(tmp_path, storage):
    """A message followed by nothing newer is not held for ever: after a whole flush period
    with nothing newer it is written (what a SIGKILL then keeps)."""
    bag = tmp_path / f"quiet_{storage}"
    writer = BagWriter(bag, storage=storage, reorder_window=10.0).open()
    writer.add_topic("/a", STRING_TYPE)
    writer.write("/a", T0_NS, serialize_string("only one"))
    writer.flush()
    assert writer.held == 1 and writer.counts["/a"] == 0  # newest changed since the last flush
    writer.flush()
    assert writer.held == 0 and writer.counts["/a"] == 1
    writer.abort()
    shutil.rmtree(bag)
