"""Hostile JointStates on the three native DDS readers (arash_driver/native/ros/dds.cpp), sent by real
rclpy publishers over real DDS (issue 26, items 1 and 3):

- every size from an empty frame_id to past the readers' limit (``_native.dds.MAX_MESSAGE_BYTES``,
  one UDP datagram's worth) and far past it (1 MB, fragmented by DDS), and strings of any byte
  content (invalid UTF-8, no terminating NUL, a NUL inside, a name of 60 two-byte characters),
  on the driver's ``servo_jf``, on its ``peer_topic`` and on the controller node's
  ``measured_js``: the process keeps running, counts what it refused (oversized messages by
  themselves), answers a valid message afterwards, and exits cleanly on SIGINT. Before the fix,
  a 1200-character frame_id killed each of them (``free(): double free detected``): rmw grew
  the reader's buffer, a std::vector's, with ``realloc`` and the vector freed the old block
  again; a 500-character one corrupted the heap and the driver aborted at SIGINT;
- a rejection text that crosses the binding is valid UTF-8 however a name is cut, and the
  driver's events thread survives it: operating-state changes still reach ROS.

Verdicts by counts and logs (the driver's /diagnostics counters, the controller's exit summary);
the timeouts are upper bounds for a loaded machine.
"""

from __future__ import annotations

import os
import re
import signal
import socket

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from crtk_msgs.msg import OperatingState  # noqa: E402

from arash_driver import _native  # noqa: E402
from arash_dynamics.ros_common import LATCHED_QOS, STREAM_QOS, make_joint_state  # noqa: E402
from fixtures.driver import NS, driver_cmd  # noqa: E402
from fixtures.probe import wait_state  # noqa: E402
from fixtures.joint_state_cdr import joint_state_cdr  # noqa: E402
from support import managed, wait_for  # noqa: E402

pytestmark = [
    pytest.mark.ros,
    pytest.mark.skipif(
        "ROS_DOMAIN_ID" not in os.environ,
        reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
    ),
]

LIMIT = _native.dds.MAX_MESSAGE_BYTES
TIMEOUT = 60.0
MS = 1_000_000
#: A reliable writer that keeps every message until the reader has it (the readers' own QoS
#: decides what they keep).
RELIABLE = QoSProfile(
    depth=200, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE
)
#: What rclpy or a process prints when the heap is corrupted or a thread dies of an exception.
CRASH = re.compile(
    r"double free|free\(\)|corrupted|Aborted|Segmentation|terminate called|"
    r"UnicodeDecodeError|Traceback|Exception in thread"
)


def frame_of_size(cdr_size: int, **fields) -> bytes:
    """A JointState whose CDR is exactly ``cdr_size`` bytes: the frame_id fills it, and zero
    bytes after the message the rest (the alignment of the fields after the frame_id makes
    some sizes unreachable otherwise; trailing bytes are ignored by every CDR reader)."""
    base = len(joint_state_cdr(frame_id=b"", **fields))
    for length in range(max(0, cdr_size - base), -1, -1):
        data = joint_state_cdr(frame_id=b"f" * length, **fields)
        if len(data) <= cdr_size:
            return data + bytes(cdr_size - len(data))
    raise AssertionError(f"no frame_id gives {cdr_size} bytes")


NAME_REFUSALS = 4  # of hostile_messages: the messages refused for their names


def hostile_messages(**fields) -> list[bytes]:
    """CDR of every size class and of odd strings, in the order they are sent; ``fields`` make
    the rest of each message valid for the reader under test."""
    messages = [
        joint_state_cdr(frame_id=b"", **fields),
        joint_state_cdr(frame_id=b"x" * 500, **fields),
        joint_state_cdr(frame_id=b"x" * 1200, **fields),  # killed every reader before the fix
        frame_of_size(4096, **fields),  # the buffer's first size, exactly
        frame_of_size(4100, **fields),  # one word more: the first growth
        joint_state_cdr(frame_id=bytes(range(1, 256)) * 40, **fields),  # any byte but NUL
        joint_state_cdr(frame_id="é".encode() * 9000, **fields),
        frame_of_size(LIMIT, **fields),  # the largest taken
        frame_of_size(LIMIT + 4, **fields),  # the smallest refused (DDS pads a payload to 4)
        joint_state_cdr(frame_id=b"x" * (64 * 1024), **fields),  # a 64 KiB frame_id: refused
        joint_state_cdr(frame_id=b"y" * 300_000, **fields),
        joint_state_cdr(frame_id=b"z" * 1_000_000, **fields),  # DDS fragments it
        frame_of_size(2000, **fields),  # taken again after the refusals
        # strings of any bytes in the names: refused for their names (NAME_REFUSALS of them)
        joint_state_cdr(names=(b"x" + "é".encode() * 60, b"psi", b"d"), **fields),
        joint_state_cdr(names=(b"\xff\xfe\xfd", b"psi", b"d"), **fields),
        joint_state_cdr(names=(b"phiU", b"psi", b"d"), name_nul=(False, True, True), **fields),
        joint_state_cdr(names=(b"\xe9" * 200, b"\xc3", b"d"), **fields),
        # "phi" with a NUL before its terminating one: "phi", as rclpy reads it (a C string ends
        # at its first NUL: cdr_decode.hpp), so taken
        joint_state_cdr(names=(b"phi\x00", b"psi", b"d"), **fields),
    ]
    for data in messages:
        assert data[:4] == b"\x00\x01\x00\x00"
    return messages


class Publisher:
    """A test node publishing raw CDR (rclpy's ``Publisher.publish(bytes)``) on one topic."""

    def __init__(self, topic: str, qos: QoSProfile = RELIABLE):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("hostile_publisher", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.topic = topic
        self.publisher = self.node.create_publisher(JointState, topic, qos)
        self.diagnostics: dict[str, str] = {}
        self.states: list[str] = []

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.02)

    def wait(self, predicate, timeout: float = TIMEOUT) -> bool:
        return wait_for(predicate, timeout, spin=self.spin)

    def wait_reader(self) -> None:
        assert self.wait(lambda: self.publisher.get_subscription_count() >= 1), (
            f"nobody subscribed to {self.topic}"
        )

    def watch_driver(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        def on_diag(msg) -> None:
            for status in msg.status:
                if status.name == f"{NS}/driver":
                    self.diagnostics = {kv.key: kv.value for kv in status.values}

        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        self.node.create_subscription(
            OperatingState,
            f"{NS}/operating_state",
            lambda m: self.states.append(m.state),
            LATCHED_QOS,
        )

    def diag_int(self, key: str) -> int:
        value = self.diagnostics.get(key)
        return int(value) if value not in (None, "") else -1

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def assert_clean_exit(process) -> None:
    process.signal(signal.SIGINT)
    assert wait_for(lambda: not process.alive(), TIMEOUT), "no exit after SIGINT"
    code = process.stop()
    output = process.log_path.read_text(errors="replace")
    assert code == 0, f"exit code {code}:\n{output[-4000:]}"
    assert not CRASH.search(output), output[-4000:]


@pytest.fixture
def silent_board():
    """A UDP port that takes the driver's hellos and never answers (no STATE: the readers alone
    are under test)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        yield sock.getsockname()[1]
    finally:
        sock.close()


@pytest.mark.slow
def test_driver_servo_jf_of_any_size_and_content(silent_board, tmp_path):
    """Lock-step: the servo_jf reader is reliable, so every message arrives and is counted."""
    messages = hostile_messages(effort=(0.1, 0.2, 0.3))
    taken = sum(len(m) <= LIMIT for m in messages)
    oversized = len(messages) - taken
    sender = Publisher(f"{NS}/servo_jf")
    sender.watch_driver()
    cmd = driver_cmd(silent_board, "lockstep:=true", "diagnostics_period:=0.2")
    try:
        with managed(cmd, tmp_path / "driver.log") as driver:
            sender.wait_reader()
            for data in messages:
                sender.publisher.publish(data)
                sender.spin()
            assert sender.wait(
                lambda: (
                    (
                        sender.diag_int("native_dds_servo_taken") == taken
                        and sender.diag_int("native_dds_servo_oversized") == oversized
                    )
                    or not driver.alive()
                )
            ), (sender.diagnostics, driver.output()[-3000:])
            assert driver.alive(), driver.output()[-3000:]
            # every oversized one is a rejected servo_jf too (zero current, as a malformed one)
            assert sender.diag_int("native_dds_servo_rejected") == oversized + NAME_REFUSALS
            # and the reader still takes a valid one
            sender.publisher.publish(serialize_message(make_joint_state(5 * MS, effort=(0, 0, 0))))
            assert sender.wait(lambda: sender.diag_int("native_dds_servo_taken") == taken + 1)
            assert_clean_exit(driver)
    finally:
        sender.close()


@pytest.mark.slow
def test_driver_peer_topic_of_any_size_and_content(silent_board, tmp_path):
    """The peer reader keeps the newest message only (BEST_EFFORT, depth 1): what it takes is
    not exact, so each message is sent until the reader has counted one more (taken or
    oversized)."""
    topic = "/hostile_peer/measured_js"
    messages = hostile_messages(position=(0.0, 0.2, 0.0), velocity=(0.0, 0.0, 0.0))
    sender = Publisher(topic, STREAM_QOS)
    sender.watch_driver()
    cmd = driver_cmd(silent_board, f"peer_topic:={topic}", "diagnostics_period:=0.2")
    try:
        with managed(cmd, tmp_path / "driver.log") as driver:
            sender.wait_reader()
            assert sender.wait(lambda: sender.diag_int("native_dds_peer_taken") == 0)
            for data in messages:
                before = sender.diag_int("native_dds_peer_taken") + sender.diag_int(
                    "native_dds_peer_oversized"
                )

                def counted() -> bool:
                    now = sender.diag_int("native_dds_peer_taken") + sender.diag_int(
                        "native_dds_peer_oversized"
                    )
                    if now > before or not driver.alive():
                        return True
                    sender.publisher.publish(data)
                    return False

                assert sender.wait(counted), (len(data), sender.diagnostics)
                assert driver.alive(), (len(data), driver.output()[-3000:])
            assert sender.diag_int("native_dds_peer_oversized") >= 1
            assert sender.diag_int("native_dds_peer_rejected") >= NAME_REFUSALS
            assert_clean_exit(driver)
    finally:
        sender.close()


@pytest.mark.slow
def test_controller_native_loop_measured_js_of_any_size_and_content(tmp_path):
    """The controller node's native loop: after each hostile measured_js a valid one is still
    answered with a servo_jf; the exit summary counts the refused ones (the reader keeps the
    newest only, so a hostile one may be replaced by the valid one after it: at least one of
    each kind is counted, at most all)."""
    from test_controller_node import node_cmd

    messages = hostile_messages(position=(0.0, 0.2, 0.0), velocity=(0.0, 0.0, 0.0))
    sender = Publisher(f"{NS}/measured_js", STREAM_QOS)
    answers: list[int] = []
    sender.node.create_subscription(
        JointState,
        f"{NS}/servo_jf",
        lambda m: answers.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
        STREAM_QOS,
    )
    state = sender.node.create_publisher(OperatingState, f"{NS}/operating_state", LATCHED_QOS)
    try:
        with managed(node_cmd("-p", "mode:=gravity"), tmp_path / "controller.log") as node:
            sender.wait_reader()
            state.publish(OperatingState(state="ENABLED"))
            assert sender.wait(lambda: "console ENABLED" in node.output()), node.output()
            for k, data in enumerate(messages, start=1):
                sender.publisher.publish(data)
                sender.spin()
                stamp = k * MS
                valid = serialize_message(
                    make_joint_state(stamp, position=(0.0, 0.2, 0.0), velocity=(0.0, 0.0, 0.0))
                )

                def answered() -> bool:
                    if stamp in answers or not node.alive():
                        return True
                    sender.publisher.publish(valid)
                    return False

                assert sender.wait(answered), (k, len(data), node.output()[-3000:])
                assert node.alive(), (k, len(data), node.output()[-3000:])
            assert_clean_exit(node)
        output = (tmp_path / "controller.log").read_text(errors="replace")
        summary = re.search(r"(\d+) malformed measured_js", output)
        assert summary is not None, output[-3000:]
        refused = sum(len(m) > LIMIT for m in messages) + NAME_REFUSALS
        assert 1 <= int(summary.group(1)) <= refused, summary.group(0)
    finally:
        sender.close()


@pytest.mark.slow
def test_driver_events_survive_a_rejection_cut_mid_character(probe, tmp_path):
    """A joint name of 60 two-byte characters: the rejection text is cut in the middle of one.
    Before the fix that text crossed the binding as invalid UTF-8, ``take_events`` raised
    UnicodeDecodeError, the events thread died, and operating_state stayed ENABLED through
    disable/enable/disable. Now the text is repaired where it is made and where it crosses, and
    the events thread logs and goes on whatever one event does."""
    from test_driver_emulated import emulator, enable_emulated

    with (
        emulator(tmp_path, "--quiet") as emu,
        managed(driver_cmd(emu.port), tmp_path / "driver.log") as driver,
    ):
        assert wait_state(probe, "DISABLED", TIMEOUT), driver.output()
        enable_emulated(probe, emu)
        assert wait_state(probe, "ENABLED", TIMEOUT)
        bad = JointState(name=["x" + "é" * 60, "psi", "d"], effort=[0.0, 0.0, 0.0])
        probe.servo.publish(bad)
        assert wait_for(lambda: "rejected servo_jf: names must be" in driver.output(), TIMEOUT), (
            driver.output()[-3000:]
        )
        for action, state in (
            ("disable", "DISABLED"),
            ("enable", "ENABLED"),
            ("disable", "DISABLED"),
        ):
            assert probe.call(action).success
            assert wait_state(probe, state, TIMEOUT), (
                action,
                probe.states[-5:],
                driver.output()[-3000:],
            )
        line = next(
            text for text in driver.output().splitlines() if "rejected servo_jf: names" in text
        )
        assert "x" + "é" * 10 in line  # the cut text is whole characters
        assert_clean_exit(driver)
