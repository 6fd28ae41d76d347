"""The bag player as a real process over real DDS, playing bags written here with rosbags.

Checked by counts and by the order of what a subscriber receives, never by elapsed time.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from arash_control.session.bag_metadata import TYPESTORE, make_qos, serialize_string
from arash_control.session.bag_reader import header_stamp_ns, ordered_messages
from arash_control.session.bag_writer import BagWriter
from arash_control.session.bag_player import (
    PlayerError,
    parse_remaps,
    playback_qos,
    scheduled_time,
)

from support import ManagedProcess, wait_for
from test_bag_recorder import log, module_cmd
from test_session_report import joint_state_cdr

N = 200


def _ns(tag: str) -> str:
    return f"/playtest_{tag}_{os.getpid()}"


UNINSTALLED_TYPE = "statistics_msgs/msg/MetricsMessage"


def build_bag(path, ns: str, *, garbage: int = 0, uninstalled: int = 0) -> list[int]:
    """A bag whose receive order differs from its header order: every pair of measured_js
    samples arrives swapped. Returns the header stamps in receive order."""
    base = 1_700_000_000_000_000_000
    receive_order = []
    for k in range(0, N, 2):
        receive_order += [k + 1, k]
    with BagWriter(path) as bag:
        bag.add_topic(f"{ns}/measured_js", "sensor_msgs/msg/JointState", [make_qos(depth=1000)])
        bag.add_topic(f"{ns}/other", "sensor_msgs/msg/JointState", [make_qos(depth=1000)])
        bag.add_topic(
            f"{ns}/operating_state",
            "std_msgs/msg/String",
            [make_qos(transient_local=True, depth=1)],
        )
        bag.write(f"{ns}/operating_state", base, serialize_string("ENABLED"))
        stamps = []
        for slot, k in enumerate(receive_order):
            stamp = base + k * 1_000_000
            bag.write(
                f"{ns}/measured_js",
                base + slot * 1_000_000 + 300_000,
                joint_state_cdr(stamp, (float(k), 0.0, 0.0)),
            )
            stamps.append(stamp)
            if slot % 4 == 0:
                bag.write(
                    f"{ns}/other",
                    base + slot * 1_000_000 + 400_000,
                    joint_state_cdr(stamp, (0.0, 0.0, 0.0)),
                )
        good = joint_state_cdr(base, (0.0, 0.0, 0.0))
        for i in range(garbage):
            bag.write(f"{ns}/measured_js", base + N * 1_000_000 + i, good[: len(good) // 2])
        if uninstalled:
            # A Jazzy type that no wheel here installs (tf2_msgs was one until setup built it).
            types = TYPESTORE.types
            bag.add_topic(f"{ns}/metrics", UNINSTALLED_TYPE, [make_qos()])
            zero = types["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
            empty = bytes(
                TYPESTORE.serialize_cdr(
                    types[UNINSTALLED_TYPE](
                        measurement_source_name="",
                        metrics_source="",
                        unit="",
                        window_start=zero,
                        window_stop=zero,
                        statistics=[],
                    ),
                    UNINSTALLED_TYPE,
                )
            )
            for i in range(uninstalled):
                bag.write(f"{ns}/metrics", base + i * 1_000_000, empty)
    return stamps


def _collect(node, topic: str, qos=None):
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    received: list = []
    node.create_subscription(JointState, topic, received.append, qos or QoSProfile(depth=1000))
    return received


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.mark.ros
@pytest.mark.parametrize("order", ["header", "receive"])
@pytest.mark.slow
def test_order_remap_and_topic_filter(tmp_path, ros_node, order):
    node, executor = ros_node
    ns = _ns(order)
    bag = tmp_path / "bag"
    stamps = build_bag(bag, ns, garbage=5, uninstalled=3)
    remapped = _collect(node, f"{ns}/replayed_js")
    other = _collect(node, f"{ns}/other")
    player = ManagedProcess(
        module_cmd(
            "arash_control.session.bag_player",
            str(bag),
            "--order",
            order,
            "--rate",
            "4",
            "--delay",
            "0.2",
            "--topics",
            f"{ns}/measured_js",
            f"{ns}/metrics",
            "--remap",
            f"{ns}/measured_js:={ns}/replayed_js",
            "--wait-subscribers",
            "1",
        ),
        tmp_path / "player.log",
    )
    try:
        assert wait_for(
            lambda: len(remapped) >= N or not player.alive(),
            120,
            spin=lambda: executor.spin_once(timeout_sec=0.02),
        )
        assert wait_for(lambda: not player.alive(), 60), log(player)
    finally:
        assert player.stop() == 0, log(player)
    got = [_stamp_ns(m) for m in remapped]
    expected = sorted(stamps) if order == "header" else stamps
    assert got == expected
    assert other == []
    out = log(player)
    assert f"{ns}/measured_js: {N}" in out
    assert "skipped 8 messages that could not be decoded" in out
    assert f"{ns}/measured_js: not a valid sensor_msgs/msg/JointState: 5" in out
    assert f"{ns}/metrics: type {UNINSTALLED_TYPE} not installed: 3" in out


@pytest.mark.ros
@pytest.mark.slow
def test_latched_topics_stay_latched_and_loop_repeats(tmp_path, ros_node):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    node, executor = ros_node
    ns = _ns("loop")
    bag = tmp_path / "bag"
    build_bag(bag, ns)
    measured = _collect(node, f"{ns}/measured_js")
    player = ManagedProcess(
        module_cmd(
            "arash_control.session.bag_player",
            str(bag),
            "--loop",
            "--rate",
            "4",
            "--delay",
            "0",
            "--wait-subscribers",
            "0",
        ),
        tmp_path / "player.log",
    )
    spin = lambda: executor.spin_once(timeout_sec=0.02)  # noqa: E731
    try:
        assert wait_for(lambda: len(measured) >= 2 * N + 10, 120, spin=spin), log(player)
        infos = {
            t: node.get_publishers_info_by_topic(t)
            for t in (f"{ns}/operating_state", f"{ns}/measured_js")
        }
        assert (
            infos[f"{ns}/operating_state"][0].qos_profile.durability
            == DurabilityPolicy.TRANSIENT_LOCAL
        )
        assert infos[f"{ns}/measured_js"][0].qos_profile.durability == DurabilityPolicy.VOLATILE
        assert all(
            i[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos.values()
        )
        # A late subscriber of the latched topic gets the last value at once.
        late: list = []
        latched_qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, f"{ns}/operating_state", late.append, latched_qos)
        assert wait_for(lambda: bool(late), 30, spin=spin)
        assert late[0].data == "ENABLED"
        player.signal(signal.SIGINT)
        assert wait_for(lambda: not player.alive(), 30)
    finally:
        assert player.stop() == 0, log(player)
    out = log(player)
    passes = int(out.split(" pass(es)")[0].rsplit("(", 1)[1])
    assert passes >= 2, out
    assert "skipped 0 messages" in out


@pytest.mark.slow
def test_bad_arguments_are_clear_errors(tmp_path):
    bag = tmp_path / "bag"
    build_bag(bag, "/p")
    cases = [
        (["--rate", "0"], "rate must be > 0"),
        (["--topics", "/nope"], "topics not in the bag"),
        (["--remap", "nocolon"], "remap must be FROM:=TO"),
    ]
    for extra, message in cases:
        process = ManagedProcess(
            module_cmd("arash_control.session.bag_player", str(bag), *extra), tmp_path / "bad.log"
        )
        assert wait_for(lambda: not process.alive(), 60)
        assert process.stop() == 2, log(process)
        assert message in log(process) and "Traceback" not in log(process)
    process = ManagedProcess(
        module_cmd("arash_control.session.bag_player", str(tmp_path / "missing")),
        tmp_path / "missing.log",
    )
    assert wait_for(lambda: not process.alive(), 60)
    assert process.stop() == 2 and "is not a bag folder" in log(process)


def test_library_pieces():
    assert parse_remaps(["a:=/b", "/c/d:=e"]) == {"/a": "/b", "/c/d": "/e"}
    with pytest.raises(PlayerError, match="FROM:=TO"):
        parse_remaps(["a:="])
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    latched = playback_qos([make_qos(transient_local=True, depth=1)])
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1
    best_effort = playback_qos([make_qos(reliable=False)])
    assert best_effort.reliability == ReliabilityPolicy.BEST_EFFORT
    mixed = playback_qos([make_qos(reliable=False), make_qos(reliable=True, transient_local=True)])
    assert (
        mixed.reliability == ReliabilityPolicy.RELIABLE
        and mixed.durability == DurabilityPolicy.VOLATILE
    )
    unknown = playback_qos([])
    assert unknown.reliability == ReliabilityPolicy.RELIABLE and unknown.depth == 100
    assert scheduled_time(10.0, 1_000_000_000, 3_000_000_000, 2.0) == pytest.approx(11.0)
    assert scheduled_time(10.0, 0, 500_000_000, 0.5) == pytest.approx(11.0)


def test_header_order_with_a_reorder_window(tmp_path):
    bag = tmp_path / "bag"
    stamps = build_bag(bag, "/w")
    got = [m.order_time for m in ordered_messages(bag, order="header", topics=["/w/measured_js"])]
    assert got == sorted(stamps)
    got = [
        header_stamp_ns(m.msgtype, m.data)
        for m in ordered_messages(bag, order="receive", topics=["/w/measured_js"])
    ]
    assert got == stamps
    assert np.all(np.diff([m.timestamp for m in ordered_messages(bag, order="receive")]) >= 0)
