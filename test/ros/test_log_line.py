"""``ros_common.log_line``: a node's line reaches /rosout while the process runs, and only stderr
once a stop signal has come (rclpy shuts the context down from its own thread then, so a line of
the safe stop could pass ``context.ok()`` and fail in rcl: "Failed to publish log message to
rosout: publisher's context is invalid", seen once in a fresh-clone run of
test_stop_signals.py's console test).

Real rclpy over DDS in this process (the run's ROS_DOMAIN_ID): one node logs, another reads
/rosout.
"""

from __future__ import annotations

import os
import signal

import pytest
from arash_dynamics import ros_common
from arash_dynamics.ros_common import StopSignals, log_line

from support import wait_for

pytestmark = [
    pytest.mark.ros,
    pytest.mark.skipif(
        "ROS_DOMAIN_ID" not in os.environ,
        reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
    ),
]


def test_after_a_stop_signal_lines_go_to_stderr_not_rosout(monkeypatch, capfd):
    import rclpy
    from rcl_interfaces.msg import Log
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

    from fixtures.ros_node import Spinner

    monkeypatch.setattr(ros_common, "_stop_signalled", False, raising=False)
    context = rclpy.Context()
    rclpy.init(context=context)
    talker = Node("log_line_talker", context=context)
    reader = Node("log_line_reader", context=context)
    seen: list[str] = []
    qos = QoSProfile(
        depth=100,
        reliability=QoSReliabilityPolicy.RELIABLE,
        durability=QoSDurabilityPolicy.VOLATILE,
    )
    reader.create_subscription(
        Log, "/rosout", lambda m: seen.append(m.msg) if m.name == "log_line_talker" else None, qos
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(reader)
    spinner = Spinner(executor).start()
    try:
        # /rosout is discovered when a line of the running process arrives
        assert wait_for(
            lambda: log_line(talker, "info", "running") or "running" in seen, 30, poll=0.2
        )
        signals = StopSignals(shutdown=lambda: None)  # the window before the context goes down
        with pytest.raises(KeyboardInterrupt):
            signals.handle(signal.SIGINT, None)
        assert context.ok()  # the race's window: the context is still up
        log_line(talker, "warning", "during the safe stop")
        talker.get_logger().info("marker")  # the same publisher, reliable: in order after it
        assert wait_for(lambda: "marker" in seen, 30)
        assert "during the safe stop" not in seen
        err = capfd.readouterr().err
        assert "[WARN]" in err and "[log_line_talker]: during the safe stop" in err
        assert "Failed to publish" not in err
        # a second signal is counted, not raised
        signals.handle(signal.SIGTERM, None)
        assert signals.later["SIGTERM"] == 1 and signals.first == "SIGINT"
    finally:
        spinner.stop()
        talker.destroy_node()
        reader.destroy_node()
        rclpy.try_shutdown(context=context)
