"""The bag recorder as a real process over real DDS, writing real bags.

Checks are by counts and by what is in the bag and in the logs, never by elapsed time; each test
uses its own console namespace so leftovers of other tests cannot mix in.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest
import yaml

from arash_control.session.bag_metadata import BagError, SIDECAR_NAME
from arash_control.session.bag_reader import bag_info, deserialize, header_stamp_ns, iter_raw
from arash_control.session.bag_recovery import recover_bag
from rosbags.interfaces import QosDurability, QosReliability
from arash_control.session.tools.bag_benchmark import load_topics

from fixtures.mcap_doctor import doctor
from support import ManagedProcess, managed, wait_for

pytestmark = pytest.mark.ros


def module_cmd(module: str, *args: str) -> list[str]:
    """``python -P -m module args``: -P so the repository root cannot shadow the installed packages."""
    return [sys.executable, "-P", "-m", module, *args]


def log(process: ManagedProcess) -> str:
    """Everything a managed process wrote so far (also after it was stopped)."""
    return process.log_path.read_text(errors="replace")


def unique_ns(tag: str) -> str:
    return f"/bagtest_{tag}_{os.getpid()}"


def start_recorder(
    tmp_path: Path, name: str, *args: str, prefix: list[str] | None = None
) -> ManagedProcess:
    cmd = (prefix or []) + module_cmd("arash_control.session.bag_recorder", *args)
    process = ManagedProcess(cmd, tmp_path / f"{name}.log")
    if not wait_for(lambda: "RECORDER READY" in log(process) or not process.alive(), 60):
        process.stop()
        raise AssertionError(f"recorder did not start:\n{log(process)}")
    return process


def numbers_per_topic(bag: Path, topics) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {t: [] for t in topics}
    for msg in iter_raw(bag, topics):
        out[msg.topic].append(int(deserialize(msg).position[0]))
    return out


def publisher_cmd(ns: str, *, count: int, topics: int = 3, rate: float = 1000.0) -> list[str]:
    """The load publisher at 1 kHz. Its history is 1000 deep (1 s) rather than STREAM_QOS's 100:
    on this shared machine the recorder process is sometimes not scheduled for 100-300 ms, and
    a reliable KEEP_LAST writer drops what it no longer holds. The recorder is what is tested
    here; the README's benchmark gives the figures with STREAM_QOS."""
    return module_cmd(
        "arash_control.session.tools.bag_benchmark",
        "publish",
        "--ns",
        ns,
        "--rate",
        str(rate),
        "--count",
        str(count),
        "--topics",
        str(topics),
        "--wait-timeout",
        "60",
        "--depth",
        "1000",
    )


@pytest.mark.slow
def test_three_1khz_topics_every_message_in_the_bag(tmp_path):
    ns = unique_ns("load")
    bag = tmp_path / "load"
    topics = load_topics(ns, 3)
    count = 3000  # 3 s at 1 kHz on each of three topics
    recorder = start_recorder(
        tmp_path,
        "recorder",
        "--output",
        str(bag),
        "--ns",
        ns,
        "--trainee",
        "T-17",
        "--trainer",
        "dr. who",
        "--note",
        "load test",
        *topics,
    )
    try:
        with managed(publisher_cmd(ns, count=count), tmp_path / "publisher.log") as publisher:
            assert wait_for(lambda: not publisher.alive(), 120), log(publisher)
            assert publisher.proc.returncode == 0, log(publisher)
            assert all(f"PUBLISHED {t} {count}" in log(publisher) for t in topics), log(publisher)
    finally:
        assert recorder.stop() == 0, log(recorder)
    numbers = numbers_per_topic(bag, topics)
    for topic in topics:
        assert sorted(numbers[topic]) == list(range(count)), (
            f"{topic}: {len(numbers[topic])} of {count}"
        )
    info = bag_info(bag)
    assert info.version == 9 and info.storage == "mcap" and info.ros_distro == "jazzy"
    assert info.message_count == 3 * count
    # What mcap doctor says of it: nothing (log times in order, each definition once).
    diagnosis = doctor(next(bag.glob("*.mcap")), strict=True)
    assert diagnosis.errors == [] and diagnosis.warnings == []
    assert info.custom_data["trainee"] == "T-17" and info.custom_data["trainer"] == "dr. who"
    assert info.custom_data["note"] == "load test" and info.custom_data["namespace"] == ns
    assert info.custom_data["software_version"] not in ("", "unknown")
    assert (
        info.custom_data["stop_reason"].startswith("shutdown")
        or info.custom_data["stop_reason"] == "SIGINT"
    )
    assert yaml.safe_load(info.custom_data["messages_written"]) == {t: count for t in topics}
    assert yaml.safe_load(info.custom_data["publisher_sequence_gaps"]) in ({}, None)
    qos = info.topics[topics[0]].qos_profiles
    assert len(qos) == 1 and qos[0].reliability == QosReliability.RELIABLE
    assert not (bag / SIDECAR_NAME).exists()
    assert "received 3000, written 3000" in log(recorder)


@pytest.mark.slow
def test_qos_follows_the_publishers_and_is_rechecked(tmp_path, ros_node):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from arash_dynamics.ros_common import LATCHED_QOS

    node, executor = ros_node
    ns = unique_ns("qos")
    bag = tmp_path / "qos"
    latched = node.create_publisher(String, f"{ns}/latched", LATCHED_QOS)
    latched.publish(String(data="published before the recorder started"))
    best_effort = QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE
    )
    mixed_reliable = node.create_publisher(String, f"{ns}/mixed", QoSProfile(depth=10))
    recorder = start_recorder(
        tmp_path,
        "recorder",
        "--output",
        str(bag),
        "--ns",
        ns,
        "latched",
        "mixed",
        "late",
        "--storage",
        "sqlite3",
    )
    try:
        spin = lambda: executor.spin_once(timeout_sec=0.02)  # noqa: E731
        assert wait_for(lambda: f"subscribed {ns}/mixed" in log(recorder), 30, spin=spin), log(
            recorder
        )
        assert (
            f"subscribed {ns}/latched (std_msgs/msg/String, 1 publisher(s), reliable, transient_local)"
            in log(recorder)
        )
        assert (
            f"subscribed {ns}/mixed (std_msgs/msg/String, 1 publisher(s), reliable, volatile)"
            in log(recorder)
        )
        assert wait_for(lambda: mixed_reliable.get_subscription_count() == 1, 30, spin=spin)
        mixed_reliable.publish(String(data="reliable 1"))
        # A best-effort publisher joins: the recorder must fall back to best effort to hear it.
        mixed_be = node.create_publisher(String, f"{ns}/mixed", best_effort)
        assert wait_for(
            lambda: "re-subscribing with reliability=BEST_EFFORT" in log(recorder), 30, spin=spin
        ), log(recorder)
        assert wait_for(
            lambda: (
                mixed_be.get_subscription_count() == 1
                and mixed_reliable.get_subscription_count() == 1
            ),
            30,
            spin=spin,
        )
        # A topic that appears after the recorder started.
        late = node.create_publisher(String, f"{ns}/late", best_effort)
        assert wait_for(lambda: late.get_subscription_count() == 1, 30, spin=spin), log(recorder)
        late_line = (
            f"subscribed {ns}/late (std_msgs/msg/String, 1 publisher(s), best_effort, volatile)"
        )
        assert wait_for(lambda: late_line in log(recorder), 30, spin=spin), log(recorder)
        # Best effort on loopback: repeat until the recorder has them (counted in the bag below).
        for _ in range(20):
            mixed_be.publish(String(data="best effort"))
            mixed_reliable.publish(String(data="reliable 2"))
            late.publish(String(data="late"))
            spin()
    finally:
        assert recorder.stop() == 0, log(recorder)
    texts: dict[str, list[str]] = {}
    for msg in iter_raw(bag):
        texts.setdefault(msg.topic, []).append(deserialize(msg).data)
    assert texts[f"{ns}/latched"] == ["published before the recorder started"]
    assert "reliable 1" in texts[f"{ns}/mixed"] and "best effort" in texts[f"{ns}/mixed"]
    assert "reliable 2" in texts[f"{ns}/mixed"] and "late" in texts[f"{ns}/late"]
    info = bag_info(bag)
    assert info.storage == "sqlite3"
    assert info.topics[f"{ns}/latched"].qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL


@pytest.mark.slow
def test_controller_configuration_in_custom_data_and_on_its_topic(tmp_path, ros_node):
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    node, executor = ros_node
    ns = unique_ns("config")
    bag = tmp_path / "config"
    controller = Node("controller", namespace=ns)
    executor.add_node(controller)
    try:
        controller.declare_parameter("mode", "gravity")
        controller.declare_parameter("control_law", "idc")
        controller.declare_parameter("model_params", "cad")
        controller.declare_parameter("trajectory", "tracking")
        controller.declare_parameter("gains.kp", [500.0, 750.0, 325.0])
        recorder = start_recorder(
            tmp_path, "recorder", "--output", str(bag), "--ns", ns, "measured_js"
        )
        try:
            spin = lambda: executor.spin_once(timeout_sec=0.02)  # noqa: E731
            assert wait_for(
                lambda: "controller configuration fetched: mode='gravity'" in log(recorder),
                30,
                spin=spin,
            ), log(recorder)
            result = controller.set_parameters([Parameter("mode", value="track")])
            assert result[0].successful
            assert wait_for(
                lambda: "controller configuration changed: mode='track'" in log(recorder),
                30,
                spin=spin,
            ), log(recorder)
        finally:
            assert recorder.stop() == 0, log(recorder)
    finally:
        executor.remove_node(controller)
        controller.destroy_node()
    assert rclpy.ok()
    info = bag_info(bag)
    first = yaml.safe_load(info.custom_data["controller_config"])
    assert first["mode"] == "gravity" and first["gains.kp"] == [500.0, 750.0, 325.0]
    assert (
        first["control_law"] == "idc"
        and first["trajectory"] == "tracking"
        and first["model_params"] == "cad"
    )
    configs = [
        yaml.safe_load(deserialize(m).data) for m in iter_raw(bag, [f"{ns}/controller_config"])
    ]
    assert [c["mode"] for c in configs] == ["gravity", "track"]
    assert configs[1]["gains.kp"] == [500.0, 750.0, 325.0]
    assert info.topics[f"{ns}/controller_config"].msgtype == "std_msgs/msg/String"


@pytest.mark.slow
def test_sigterm_closes_the_bag(tmp_path):
    ns = unique_ns("term")
    bag = tmp_path / "term"
    topics = load_topics(ns, 1)
    recorder = start_recorder(tmp_path, "recorder", "--output", str(bag), "--ns", ns, *topics)
    with managed(publisher_cmd(ns, count=500, topics=1), tmp_path / "publisher.log") as publisher:
        assert wait_for(lambda: not publisher.alive(), 60), log(publisher)
    recorder.signal(signal.SIGTERM)
    assert wait_for(lambda: not recorder.alive(), 30)
    assert recorder.stop() == 0, log(recorder)
    assert (bag / "metadata.yaml").is_file() and not (bag / SIDECAR_NAME).exists()
    assert sorted(numbers_per_topic(bag, topics)[topics[0]]) == list(range(500))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.slow
def test_sigkill_loses_at_most_the_last_second_and_recovers(tmp_path, storage):
    ns = unique_ns(f"kill_{storage}")
    bag = tmp_path / "killed"
    topics = load_topics(ns, 3)
    recorder = start_recorder(
        tmp_path, "recorder", "--output", str(bag), "--ns", ns, "--storage", storage, *topics
    )
    with managed(
        publisher_cmd(ns, count=20_000, topics=3), tmp_path / "publisher.log"
    ) as publisher:
        assert wait_for(lambda: "PUBLISHING" in log(publisher), 60), log(publisher)
        time.sleep(3.0)  # let it record a few seconds; not a timing check
        killed_at_ns = time.time_ns()
        recorder.signal(signal.SIGKILL)
        assert wait_for(lambda: not recorder.alive(), 10)
    recorder.stop()
    assert not (bag / "metadata.yaml").exists()
    assert (bag / SIDECAR_NAME).exists()
    with pytest.raises(BagError, match="recover_bag"):
        bag_info(bag)
    done = ManagedProcess(
        [str(Path(__file__).resolve().parents[2] / "ros_ws" / "recover_bag.sh"), str(bag)],
        tmp_path / "recover.log",
    )
    assert wait_for(lambda: not done.alive(), 120)
    assert done.stop() == 0, log(done)
    info = bag_info(bag)
    assert info.storage == storage and info.custom_data["namespace"] == ns
    assert "recovered by recover_bag" in info.custom_data["stop_reason"]
    newest = {}
    for msg in iter_raw(bag, topics):
        stamp = header_stamp_ns(msg.msgtype, msg.data)
        newest[msg.topic] = max(newest.get(msg.topic, 0), stamp)
    numbers = numbers_per_topic(bag, topics)
    for topic in topics:
        got = sorted(numbers[topic])
        assert got == list(range(len(got))), f"{topic}: a gap in the recovered messages"
        assert len(got) > 1000
        # Everything published more than a second before the kill is in the bag.
        assert newest[topic] >= killed_at_ns - 1_000_000_000, (
            f"{topic}: {(killed_at_ns - newest[topic]) / 1e9:.2f} s lost"
        )
    assert (bag / f"killed.{'mcap' if storage == 'mcap' else 'db3'}.orig").is_file()


@pytest.mark.slow
def test_unwritable_output_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for output, reason in (
        (blocker / "sub" / "bag", "is a file, not a folder"),
        (tmp_path, "exists already"),
    ):
        with managed(
            module_cmd(
                "arash_control.session.bag_recorder",
                "--output",
                str(output),
                "--ns",
                unique_ns("rw"),
            ),
            tmp_path / "rw.log",
        ) as process:
            assert wait_for(lambda: not process.alive(), 60)
        assert process.proc.returncode == 2, log(process)
        assert "record: error:" in log(process) and reason in log(process)
        assert "Traceback" not in log(process)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@pytest.mark.slow
def test_read_only_folder_is_a_clear_error(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    with managed(
        module_cmd("arash_control.session.bag_recorder", "--output", str(folder / "bag")),
        tmp_path / "ro.log",
    ) as process:
        assert wait_for(lambda: not process.alive(), 60)
    assert process.proc.returncode == 2 and "permission denied" in log(process).lower()


@pytest.mark.slow
def test_injected_disk_full_stops_the_recorder_and_keeps_what_was_written(tmp_path):
    ns = unique_ns("enospc")
    bag = tmp_path / "full"
    topics = load_topics(ns, 1)
    recorder = start_recorder(
        tmp_path, "recorder", "--output", str(bag), "--ns", ns, "--test-fail-after", "700", *topics
    )
    with managed(publisher_cmd(ns, count=2000, topics=1), tmp_path / "publisher.log"):
        assert wait_for(lambda: not recorder.alive(), 120), log(recorder)
    assert recorder.stop() == 1, log(recorder)
    out = log(recorder)
    assert "record: error: writing the bag" in out and "(ENOSPC)" in out and "injected" in out
    assert "the 700 messages written before are kept" in out
    info = bag_info(bag)  # finished cleanly: the disk was not really full
    assert info.message_count == 700
    assert "ENOSPC" in info.custom_data["stop_reason"]
    assert sorted(numbers_per_topic(bag, topics)[topics[0]]) == list(range(700))


@pytest.mark.slow
def test_real_write_error_file_size_limit_then_recover(tmp_path):
    """A real failing write without root: RLIMIT_FSIZE makes write(2) fail with EFBIG (CPython
    ignores SIGXFSZ), as a full disk makes it fail with ENOSPC."""
    ns = unique_ns("efbig")
    bag = tmp_path / "limited"
    topics = load_topics(ns, 3)
    limit = 400_000
    wrapper = [
        sys.executable,
        "-c",
        "import os, resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]),) * 2); "
        "os.execv(sys.argv[2], sys.argv[2:])",
        str(limit),
    ]
    recorder = start_recorder(
        tmp_path, "recorder", "--output", str(bag), "--ns", ns, *topics, prefix=wrapper
    )
    with managed(publisher_cmd(ns, count=10_000, topics=3), tmp_path / "publisher.log"):
        assert wait_for(lambda: not recorder.alive(), 120), log(recorder)
    assert recorder.stop() == 1, log(recorder)
    out = log(recorder)
    assert "(EFBIG): File too large" in out and "recording stopped" in out, out
    if not (bag / "metadata.yaml").exists():
        assert "recover_bag.sh" in out
        report = recover_bag(bag)
        assert report.messages > 0
    numbers = numbers_per_topic(bag, topics)
    total = sum(len(v) for v in numbers.values())
    assert total > 500
    # FastDDS cannot create its shared-memory segments under this file-size limit and falls back
    # to UDP, where a loaded machine can lose samples before the recorder; the recorder counts
    # those from the publishers' sequence numbers. Nothing else may be missing.
    gaps_line = next(line for line in out.splitlines() if "publisher sequence gaps" in line)
    gaps = yaml.safe_load(gaps_line.split(": ", 1)[1]) or {}
    for topic in topics:
        got = sorted(numbers[topic])
        assert len(set(got)) == len(got) and got[0] == 0, topic
        assert (got[-1] + 1 - len(got)) <= gaps.get(topic, 0), (
            f"{topic}: missing beyond the publisher gaps"
        )
    storage_bytes = (
        (bag / "limited.mcap.orig").stat().st_size
        if (bag / "limited.mcap.orig").exists()
        else limit
    )
    assert storage_bytes <= limit
