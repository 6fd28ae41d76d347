"""A stand-in for ``ros2 topic echo`` (the ros2 CLI is not installed here): the same load.

``python -m arash_control.tools.topic_echo TOPIC [--output FILE] [--quiet]``

Subscribes to ``TOPIC`` once a publisher exists, with the QoS ``ros2 topic echo`` picks
(``sensor_data`` adapted to the publishers: :func:`arash_dynamics.ros_common.echo_qos`), and
prints every message as YAML as the CLI does (to stdout or ``--output``; ``--quiet`` counts
only). The real-time benchmark runs one beside the console. Ends on SIGINT/SIGTERM with a line
``ECHO <topic>: N messages in S s (R Hz)``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, TextIO

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from arash_dynamics.ros_common import echo_qos

from ..session.bag_metadata import ros_message_class


def message_to_yaml(msg: Any, indent: int = 0) -> str:
    """A message as the YAML ``ros2 topic echo`` prints (rosidl_runtime_py's message_to_yaml,
    which no wheel here provides): nested messages indented, sequences one item per line."""
    pad = " " * indent
    lines = []
    for field in msg.get_fields_and_field_types():
        value = getattr(msg, field)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{pad}{field}:\n{message_to_yaml(value, indent + 2)}")
        elif isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
            items = value.tolist() if hasattr(value, "tolist") else list(value)
            if not items:
                lines.append(f"{pad}{field}: []\n")
            elif hasattr(items[0], "get_fields_and_field_types"):
                lines.append(
                    f"{pad}{field}:\n"
                    + "".join(
                        f"{pad}- " + message_to_yaml(item, indent + 2).lstrip() for item in items
                    )
                )
            else:
                lines.append(
                    f"{pad}{field}:\n" + "".join(f"{pad}- {_scalar(item)}\n" for item in items)
                )
        else:
            lines.append(f"{pad}{field}: {_scalar(value)}\n")
    return "".join(lines)


def _scalar(value: Any) -> str:
    return f"'{value}'" if isinstance(value, str) else str(value)


class TopicEcho(Node):
    """Echo one topic (module docstring)."""

    def __init__(self, topic: str, *, output: TextIO | None):
        super().__init__("topic_echo", start_parameter_services=False, enable_rosout=False)
        self.topic = topic
        self.output = output
        self.count = 0
        self.started = time.monotonic()
        self._subscription: Any = None
        self._timer = self.create_timer(0.2, self._discover)

    def _discover(self) -> None:
        if self._subscription is not None:
            return
        types = dict(self.get_topic_names_and_types()).get(self.topic)
        if not types:
            return
        self._subscription = self.create_subscription(
            ros_message_class(types[0]), self.topic, self._on_message, echo_qos(self, self.topic)
        )
        self.get_logger().info(f"echoing {self.topic} ({types[0]})")
        self.started = time.monotonic()

    def _on_message(self, msg: Any) -> None:
        self.count += 1
        if self.output is not None:
            self.output.write(message_to_yaml(msg))
            self.output.write("---\n")

    def summary(self) -> str:
        seconds = max(1e-9, time.monotonic() - self.started)
        return f"ECHO {self.topic}: {self.count} messages in {seconds:.1f} s ({self.count / seconds:.1f} Hz)"


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog="topic_echo", description=__doc__.split("\n")[0])
    parser.add_argument("topic", help="absolute topic name, e.g. /arash/measured_js")
    parser.add_argument("--output", default=None, help="write the messages here (default: stdout)")
    parser.add_argument("--quiet", action="store_true", help="count only")
    options = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    output = (
        None
        if options.quiet
        else (open(options.output, "w", encoding="utf-8") if options.output else sys.stdout)
    )
    node = TopicEcho(options.topic, output=output)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(node.summary(), file=sys.stderr, flush=True)
        if output not in (None, sys.stdout):
            output.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
