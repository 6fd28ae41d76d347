"""Replays a session bag like ``ros2 bag play``, without the C++ rosbag2.

``ros_ws/play.sh BAG [--rate R] [--topics T ...] [--remap FROM:=TO ...] [--loop]
[--order header|receive] [--delay S] [--wait-subscribers N]``

- Order and pace: messages in header-stamp order (``--order header``, the default: messages
  without a header, or with a zero stamp, go by receive time) or in receive-time order, published
  at the recorded pace times ``--rate`` (2 = twice as fast).
- QoS per topic from the recording's offered profiles: reliable unless every recorded publisher
  was best-effort, transient-local if every one was (latched topics such as ``operating_state``
  stay latched); depth = the recorded depth, or 100 (1 for transient-local) when the recording
  does not say (publishers seen in the graph report depth 0).
- Messages that do not decode as their type (or whose type is not installed) are skipped and
  counted; the counts are printed at the end.
- ``--delay`` s (0.5) before the first message, so subscribers can be discovered;
  ``--wait-subscribers N`` first waits until every played topic has N subscribers.
"""

from __future__ import annotations

import argparse
import gc
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from arash_dynamics.ros_common import shut_down_under_us

from .bag_metadata import BagError, ros_message_class
from .bag_reader import bag_info, ordered_messages

DEFAULT_DEPTH = 100


class PlayerError(BagError):
    """Bad player arguments (rate, remap, order, topics); the message names the argument."""


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``["FROM:=TO", ...]`` as ``{"/FROM": "/TO"}`` (names made absolute).

    Raises:
        PlayerError: an item without ``:=`` or with an empty side.
    """
    out: dict[str, str] = {}
    for item in items:
        source, sep, target = item.partition(":=")
        if not sep or not source or not target:
            raise PlayerError(f"remap must be FROM:=TO, got {item!r}")
        out["/" + source.lstrip("/")] = "/" + target.lstrip("/")
    return out


def playback_qos(profiles: Sequence[Qos]) -> QoSProfile:
    """The QoS to publish a recorded topic with (see the module docstring)."""
    reliable = not profiles or any(p.reliability != QosReliability.BEST_EFFORT for p in profiles)
    transient = bool(profiles) and all(
        p.durability == QosDurability.TRANSIENT_LOCAL for p in profiles
    )
    depths = [p.depth for p in profiles if p.history == QosHistory.KEEP_LAST and p.depth > 0]
    depth = max(depths) if depths else (1 if transient else DEFAULT_DEPTH)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


def scheduled_time(start_wall: float, start_order_ns: int, order_ns: int, rate: float) -> float:
    """Monotonic time [s] at which a message is due: the recorded offset divided by ``rate``."""
    return start_wall + (order_ns - start_order_ns) / 1e9 / rate


@dataclass
class PlaybackStats:
    """What a playback did."""

    published: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> count
    loops: int = 0
    late_max_s: float = 0.0  # worst lateness of a publish behind its scheduled time

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def summary(self) -> str:
        lines = [f"published {sum(self.published.values())} messages ({self.loops} pass(es)):"]
        lines += [f"  {topic}: {count}" for topic, count in sorted(self.published.items())]
        lines.append(f"skipped {sum(self.skipped.values())} messages that could not be decoded")
        lines += [f"  {reason}: {count}" for reason, count in sorted(self.skipped.items())]
        lines.append(f"worst lateness behind schedule {self.late_max_s * 1e3:.1f} ms")
        return "\n".join(lines)


class BagPlayer(Node):
    """Publishes a bag's messages; see the module docstring. Call :meth:`play` to run.

    Parameters: ``bag`` (folder), ``rate`` (> 0), ``topics`` (list; empty = all), ``remap``
    (list of ``FROM:=TO``), ``loop``, ``order`` (header|receive), ``delay`` [s],
    ``wait_subscribers``, ``wait_timeout`` [s], ``ack_timeout`` [s] (at the end, how long to wait
    for reliable subscribers to acknowledge the last messages).

    Raises:
        PlayerError, BagError: bad parameters, or the bag cannot be opened (at construction).
    """

    def __init__(self, *, parameter_overrides: list[Parameter] | None = None):
        super().__init__("bag_player", parameter_overrides=parameter_overrides)
        self._bag = self.declare_parameter("bag", "").value
        self._rate = float(self.declare_parameter("rate", 1.0).value)
        self._topics = list(
            self.declare_parameter("topics", Parameter.Type.STRING_ARRAY).value or []
        )
        remaps = list(self.declare_parameter("remap", Parameter.Type.STRING_ARRAY).value or [])
        self._loop = bool(self.declare_parameter("loop", False).value)
        self._order = self.declare_parameter("order", "header").value
        self._delay = float(self.declare_parameter("delay", 0.5).value)
        self._wait_subscribers = int(self.declare_parameter("wait_subscribers", 0).value)
        self._wait_timeout = float(self.declare_parameter("wait_timeout", 30.0).value)
        self._ack_timeout = float(self.declare_parameter("ack_timeout", 5.0).value)
        if not self._bag:
            raise PlayerError("no bag given")
        if not self._rate > 0:
            raise PlayerError(f"rate must be > 0, got {self._rate}")
        if self._order not in ("header", "receive"):
            raise PlayerError(f"order must be header or receive, got {self._order!r}")
        self._remap = parse_remaps(remaps)
        self.info = bag_info(self._bag)
        unknown = [t for t in self._topics if t not in self.info.topics]
        if unknown:
            raise PlayerError(
                f"topics not in the bag {self._bag}: {unknown} (it has {sorted(self.info.topics)})"
            )
        self.stats = PlaybackStats()
        self._stop = threading.Event()
        self.context.on_shutdown(self._stop.set)
        self._players = {}
        self._classes: dict[str, type | None] = {}
        for topic in self._topics or sorted(self.info.topics):
            summary = self.info.topics[topic]
            try:
                cls = ros_message_class(summary.msgtype)
            except (ImportError, ValueError):
                cls = None
                self.get_logger().warning(
                    f"{topic}: type {summary.msgtype} is not installed: its messages are skipped"
                )
            self._classes[topic] = cls
            if cls is not None:
                out = self._remap.get(topic, topic)
                self._players[topic] = self.create_publisher(
                    cls, out, playback_qos(summary.qos_profiles)
                )
        self.get_logger().info(
            f"playing {self._bag}: {len(self._players)} topics, {self.info.message_count} messages, "
            f"{self.info.duration_ns / 1e9:.1f} s, rate {self._rate:g}, order {self._order}"
        )

    def request_stop(self) -> None:
        self._stop.set()

    def play(self) -> PlaybackStats:
        """Publish the bag (again and again with ``loop``) until done or stopped.

        Raises:
            PlayerError: ``wait_subscribers`` were not matched within ``wait_timeout``.
        """
        if self._wait_subscribers > 0:
            deadline = time.monotonic() + self._wait_timeout
            while (
                min((p.get_subscription_count() for p in self._players.values()), default=0)
                < self._wait_subscribers
            ):
                if time.monotonic() > deadline:
                    raise PlayerError(
                        f"fewer than {self._wait_subscribers} subscriber(s) after {self._wait_timeout:g} s"
                    )
                if self._stop.wait(0.01):  # graph matching has no event to wait on in rclpy
                    return self.stats
        if self._stop.wait(self._delay):
            return self.stats
        topics = list(self._classes)
        while not self._stop.is_set():
            self._play_once(topics)
            self.stats.loops += 1
            if not self._loop:
                break
        # Reliable subscribers get the last messages too before the publishers go away.
        for topic, publisher in self._players.items():
            if not publisher.wait_for_all_acked(Duration(seconds=self._ack_timeout)):
                self.get_logger().warning(
                    f"{topic}: not every message was acknowledged within {self._ack_timeout:g} s"
                )
        return self.stats

    def _play_once(self, topics: list[str]) -> None:
        start_wall = None
        start_bag = 0
        for message in ordered_messages(self._bag, order=self._order, topics=topics):
            if start_wall is None:
                start_wall, start_bag = time.monotonic(), message.order_time
            target = scheduled_time(start_wall, start_bag, message.order_time, self._rate)
            delay = target - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            if self._stop.is_set():
                return
            self.stats.late_max_s = max(self.stats.late_max_s, -delay)
            cls = self._classes[message.topic]
            if cls is None:
                self.stats.skip(f"{message.topic}: type {message.msgtype} not installed")
                continue
            try:
                deserialize_message(message.data, cls)
            except Exception:  # noqa: BLE001 - rclpy raises assorted errors on bad CDR
                # A SIGINT inside the conversion surfaces as a TypeError (pybind11 eats the
                # KeyboardInterrupt): with the context down it is the shutdown, not a bad message.
                if not self.context.ok():
                    return
                self.stats.skip(f"{message.topic}: not a valid {message.msgtype}")
                continue
            self._players[message.topic].publish(message.data)
            self.stats.published[message.topic] = self.stats.published.get(message.topic, 0) + 1


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The CLI of ``ros_ws/play.sh`` (ROS arguments already removed)."""
    parser = argparse.ArgumentParser(prog="play.sh", description="Replay a session bag.")
    parser.add_argument("bag", help="bag folder")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="playback speed factor (default 1)"
    )
    parser.add_argument(
        "--topics", nargs="+", default=[], help="only these topics (names as in the bag)"
    )
    parser.add_argument(
        "--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish FROM on TO"
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument(
        "--order",
        choices=("header", "receive"),
        default="header",
        help="message order (default header)",
    )
    parser.add_argument(
        "--delay", type=float, default=0.5, help="s to wait before the first message (default 0.5)"
    )
    parser.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="first wait until every topic has N subscribers (default 0: do not wait)",
    )
    parser.add_argument(
        "--wait-timeout", type=float, default=30.0, help="s to wait for them (default 30)"
    )
    return parser.parse_args(list(argv))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros_ws/play.sh``; 0 when done, 2 on bad arguments or an unreadable bag."""
    argv = list(sys.argv if args is None else args)
    # Split by hand: rcl would take the FROM:=TO of --remap for its own (deprecated) remap rules.
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    cli = parse_args(argv[1:cut])
    rclpy.init(args=argv[:1] + argv[cut:])
    node = None
    code = 0
    try:
        overrides = [
            Parameter("bag", value=cli.bag),
            Parameter("rate", value=float(cli.rate)),
            Parameter("loop", value=bool(cli.loop)),
            Parameter("order", value=cli.order),
            Parameter("delay", value=float(cli.delay)),
            Parameter("wait_subscribers", value=int(cli.wait_subscribers)),
            Parameter("wait_timeout", value=float(cli.wait_timeout)),
        ]
        # An empty list would become a BYTE_ARRAY parameter: leave the declared default then.
        for name, values in (("topics", cli.topics), ("remap", cli.remap)):
            if values:
                overrides.append(Parameter(name, Parameter.Type.STRING_ARRAY, list(values)))
        node = BagPlayer(parameter_overrides=overrides)
        gc.freeze()  # no 100 ms full collections over the start-up objects while pacing messages
        node.play()
    except BagError as exc:
        print(f"play: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if not shut_down_under_us(node):  # a SIGINT during a publish: the shutdown, exit 0
            raise
    finally:
        if node is not None:
            print(node.stats.summary(), flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
