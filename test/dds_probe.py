"""A measured_js source in a process of its own, for test_native_dds.py: it publishes
``--samples`` JointStates at about 1 kHz (stamp = CLOCK_REALTIME at publishing), collects the
servo_jf answers (by stamp) and prints one JSON line: the stamps sent and answered.

Its own process, so that a test holding the GIL in the controller's process does not hold up
the source or the count.
"""

from __future__ import annotations

import argparse
import json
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


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--ns", default="/arash")
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--connect-timeout", type=float, default=60.0)
    options = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node("dds_probe")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    answered: list[int] = []
    node.create_subscription(
        JointState,
        f"{options.ns}/servo_jf",
        lambda m: answered.append(stamp_to_ns(m.header.stamp)),
        STREAM_QOS,
    )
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
    sent: list[int] = []
    next_at = time.monotonic()
    for _ in range(options.samples):
        stamp = time.time_ns()
        measured.publish(
            make_joint_state(stamp, position=[0.0, 0.26, 0.0], velocity=[0.0, 0.0, 0.0])
        )
        sent.append(stamp)
        next_at += 0.001
        while True:  # answers are taken between samples; never a busy wait
            left = next_at - time.monotonic()
            if left <= 0:
                break
            executor.spin_once(timeout_sec=left)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    print(json.dumps({"sent": sent, "answered": answered}), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
