"""A measured_js source in a process of its own, for test_native_dds.py: it publishes JointStates
at about 1 kHz and counts the servo_jf answers into a small shared file the test reads without
releasing the GIL (``--counters``), until the test sets the stop word there.

The counters file holds four little-endian int64 words (:data:`WORDS`):

* ``mark`` (the test writes it): the index of the first sample to count answers for;
* ``sent`` (this process): samples published so far;
* ``answered`` (this process): answers received for samples of index >= ``mark``;
* ``stop`` (the test writes it): nonzero ends the run.

Its own process, so that a test holding the GIL in the controller's process does not hold up
the source or the count.
"""

from __future__ import annotations

import argparse
import json
import mmap
import struct
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from crtk_msgs.msg import OperatingState

from arash_dynamics.ros_common import (
    LATCHED_QOS,
    STREAM_PUBLISHER_QOS,
    STREAM_QOS,
    make_joint_state,
    stamp_to_ns,
)

WORDS = ("mark", "sent", "answered", "stop")
SIZE = 8 * len(WORDS)


class Counters:
    """The shared counters file, mapped (reads and writes of a word take no lock and, in
    CPython, do not release the GIL)."""

    def __init__(self, path: str):
        self._file = open(path, "r+b")
        self._map = mmap.mmap(self._file.fileno(), SIZE)

    @staticmethod
    def create(path: str) -> None:
        with open(path, "wb") as handle:
            handle.write(struct.pack("<4q", -1, 0, 0, 0))

    def get(self, word: str) -> int:
        return struct.unpack_from("<q", self._map, 8 * WORDS.index(word))[0]

    def set(self, word: str, value: int) -> None:
        struct.pack_into("<q", self._map, 8 * WORDS.index(word), value)

    def close(self) -> None:
        self._map.close()
        self._file.close()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--ns", default="/arash")
    parser.add_argument("--counters", required=True, help="the counters file (Counters.create)")
    parser.add_argument("--connect-timeout", type=float, default=60.0)
    parser.add_argument("--max-seconds", type=float, default=300.0, help="give up after this")
    options = parser.parse_args()
    counters = Counters(options.counters)
    rclpy.init()
    node = rclpy.create_node("dds_probe")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    index_of: dict[int, int] = {}
    answered_total = 0

    def on_answer(msg: JointState) -> None:
        nonlocal answered_total
        answered_total += 1
        index = index_of.get(stamp_to_ns(msg.header.stamp))
        mark = counters.get("mark")
        if index is not None and mark >= 0 and index >= mark:
            counters.set("answered", counters.get("answered") + 1)

    node.create_subscription(JointState, f"{options.ns}/servo_jf", on_answer, STREAM_QOS)
    measured = node.create_publisher(JointState, f"{options.ns}/measured_js", STREAM_PUBLISHER_QOS)
    state = node.create_publisher(OperatingState, f"{options.ns}/operating_state", LATCHED_QOS)
    state.publish(OperatingState(state="ENABLED"))
    deadline = time.monotonic() + options.connect_timeout
    while (
        measured.get_subscription_count() == 0
        or node.count_publishers(f"{options.ns}/servo_jf") == 0
    ) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    print(json.dumps({"ready": True}), flush=True)
    give_up = time.monotonic() + options.max_seconds
    next_at = time.monotonic()
    sent = 0
    while counters.get("stop") == 0 and time.monotonic() < give_up:
        stamp = time.time_ns()
        index_of[stamp] = sent
        measured.publish(
            make_joint_state(stamp, position=[0.0, 0.26, 0.0], velocity=[0.0, 0.0, 0.0])
        )
        sent += 1
        counters.set("sent", sent)
        next_at = max(next_at + 0.001, time.monotonic() - 0.01)  # no catch-up burst
        while True:  # answers are taken between samples; never a busy wait
            left = next_at - time.monotonic()
            if left <= 0:
                break
            executor.spin_once(timeout_sec=left)
    print(json.dumps({"sent": sent, "answered_total": answered_total}), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    counters.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
