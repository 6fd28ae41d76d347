"""The console in Foxglove: a WebSocket server (``foxglove.sdk.v1``) carrying its ROS 2 topics.

``ros_ws/foxglove.sh [--port 8765] [--host 127.0.0.1] [--ns /arash] [TOPIC ...]``
(``python -m arash_control.foxglove_bridge``). In Foxglove, "Open connection" ->
``ws://HOST:8765``: the 3D panel draws the console from ``<ns>/robot_description`` (the URDF's
visuals) posed by ``/tf`` and ``/tf_static`` (``state_publisher``), the plot panels take
``<ns>/measured_js.position[0]`` and the rest. Server: the ``foxglove-sdk`` package (its Rust
WebSocket server, ``foxglove.start_server``).

Every topic of the graph (or the ``TOPIC`` arguments; ``/rosout`` and ``/parameter_events`` left
out) whose type is in the Jazzy typestore and installed here becomes a channel: schema
encoding ``ros2msg`` (the message definition with its dependencies, as a bag's), message encoding
``cdr``: the bytes off the wire are forwarded as they came, never deserialised, logged at their
DDS receive time. Latched topics (every publisher transient local: ``robot_description``,
``/tf_static``, ``operating_state``) are sent again to each client that subscribes later, as a
ROS subscriber would get them.

The 1 kHz topics at their full rate: a Python callback per message does not keep up on a loaded
machine (about 190 Hz measured with such a bridge). Here the subscriptions are on a side node no
executor spins; a timer (``drain_rate``, 50 Hz) takes everything waiting on each of them with
rclpy's direct ``take`` (what the executor itself calls, about 10 us a message) and hands it to
the server, which encodes and sends it on its own threads. Each reader keeps ``depth`` (1000)
messages, so a drain up to a second late loses nothing; a loss before the bridge shows as a gap in
the publisher's sequence numbers, counted per topic (``stats``, printed at exit).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import foxglove
import rclpy
from foxglove import Channel, Schema
from foxglove.websocket import ChannelView, Client, ServerListener
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy

from arash_dynamics import placement
from arash_dynamics.config import ConfigError
from arash_dynamics.ros_common import (
    DEFAULT_NAMESPACE,
    EXECUTOR_NAMES,
    spin_node,
)

from .session.bag_metadata import TYPESTORE, ros_message_class
from .session.bag_recorder import adapted_qos, resolve_topic

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
#: Topics never forwarded (noise for a viewer).
SKIPPED_TOPICS = ("/rosout", "/parameter_events")
#: Most messages taken from one subscription per drain (fairness; the rest waits for the next).
DRAIN_LIMIT = 5000


@dataclass
class TopicStats:
    forwarded: int = 0
    sequence_gaps: int = 0  # messages lost before the bridge (one publisher: exact)
    latched_resent: int = 0
    subscriptions: int = 0  # client subscriptions to the channel


class FoxgloveRelay(ServerListener):
    """The channels of the server and what each forwarded; the latched values for late clients.

    No rclpy: :meth:`add` declares a topic, :meth:`forward` logs one CDR message. Thread-safe
    (the server calls :meth:`on_subscribe` on its own thread).
    """

    def __init__(self, say: Callable[[str], None] | None = None) -> None:
        """``say`` gets a line for each client subscription (the server's thread)."""
        self._say = say
        self._channels: dict[str, Channel] = {}
        self._latched: dict[str, tuple[bytes, int] | None] = {}
        self._lock = threading.Lock()
        self.stats: dict[str, TopicStats] = {}

    def add(self, topic: str, msgtype: str, *, latched: bool) -> Channel:
        """A channel for ``topic`` (once): ros2msg schema from the Jazzy typestore, cdr.

        Raises:
            KeyError: ``msgtype`` is not in the typestore.
        """
        with self._lock:
            known = self._channels.get(topic)
            if known is not None:
                return known
            definition, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
            channel = Channel(
                topic,
                schema=Schema(name=msgtype, encoding="ros2msg", data=definition.encode()),
                message_encoding="cdr",
            )
            self._channels[topic] = channel
            self.stats[topic] = TopicStats()
            if latched:
                self._latched[topic] = None
            return channel

    def forward(self, topic: str, data: bytes, log_time_ns: int) -> None:
        channel = self._channels[topic]
        if topic in self._latched:
            with self._lock:
                self._latched[topic] = (data, log_time_ns)
        channel.log(data, log_time=log_time_ns)
        self.stats[topic].forwarded += 1

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        # A latched value for a late subscriber (the others get it again, as harmless as a
        # transient-local publisher's history replayed to a new reader).
        # By the view's topic, not by an id noted after Channel() returned: the channel is
        # advertised from inside Channel(), and a quick client may subscribe before it returns.
        with self._lock:
            topic = channel.topic if channel.topic in self._channels else None
            latched = self._latched.get(topic) if topic is not None else None
            if topic is not None:
                self.stats[topic].subscriptions += 1
        if topic is not None and self._say is not None:
            self._say(f"a client subscribed to {topic}")
        if latched is not None:
            self._channels[topic].log(latched[0], log_time=latched[1])  # type: ignore[index]
            self.stats[topic].latched_resent += 1  # type: ignore[index]


@dataclass
class _Tap:
    subscription: Any
    last_sequence: int | None = None
    single_publisher: bool = True
    seen_publishers: set = field(default_factory=set)


class FoxgloveBridge(Node):
    """Discovers the topics, subscribes them raw on a side node, drains them into the server."""

    def __init__(self, relay: FoxgloveRelay, *, topics: Sequence[str] = (), **kwargs):
        super().__init__("foxglove_bridge", **kwargs)
        namespace = self.declare_parameter(
            "console_namespace",
            DEFAULT_NAMESPACE,
            ParameterDescriptor(description="namespace of relative TOPIC arguments"),
        ).value
        self.depth = int(
            self.declare_parameter(
                "depth", 1000, ParameterDescriptor(description="messages each reader keeps")
            ).value
        )
        drain_rate = float(
            self.declare_parameter(
                "drain_rate", 50.0, ParameterDescriptor(description="drains per second [Hz]")
            ).value
        )
        discovery_period = float(
            self.declare_parameter(
                "discovery_period", 0.5, ParameterDescriptor(description="s between discoveries")
            ).value
        )
        if not (self.depth >= 1 and 1.0 <= drain_rate <= 1000.0 and discovery_period > 0):
            raise ValueError(
                f"depth >= 1, drain_rate in [1, 1000] Hz, discovery_period > 0: got "
                f"{self.depth}, {drain_rate}, {discovery_period}"
            )
        self.relay = relay
        self.wanted = [resolve_topic(t, namespace) for t in topics]
        self._tap_node = rclpy.create_node(
            "foxglove_bridge_tap", namespace=self.get_namespace(), context=self.context
        )
        self._taps: dict[str, _Tap] = {}
        self._refused: set[str] = set()
        self.drains = 0
        self.longest_drain_gap = 0.0
        self._last_drain = 0.0
        self.create_timer(discovery_period, self._discover)
        self.create_timer(1.0 / drain_rate, self._drain)
        self._discover()

    # ------------------------------------------------------------------ discovery
    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._taps or topic in self._refused or topic in SKIPPED_TOPICS:
                continue
            if self.wanted and topic not in self.wanted:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # subscribers only: nothing to forward yet
            msgtype = types[0]
            try:
                msg_class = ros_message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                self._refuse(topic, f"type {msgtype} is not installed here")
                continue
            if msgtype not in TYPESTORE.fielddefs:
                self._refuse(topic, f"type {msgtype} is not in the Jazzy typestore")
                continue
            qos = adapted_qos(publishers, self.depth)
            latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
            self.relay.add(topic, msgtype, latched=latched)
            subscription = self._tap_node.create_subscription(
                msg_class, topic, lambda _msg: None, qos, raw=True
            )
            self._taps[topic] = _Tap(subscription, single_publisher=len(publishers) == 1)
            self.get_logger().info(
                f"forwarding {topic} ({msgtype}, {len(publishers)} publisher(s), "
                f"{qos.reliability.name.lower()}, {qos.durability.name.lower()})"
            )

    def _refuse(self, topic: str, reason: str) -> None:
        self._refused.add(topic)
        self.get_logger().warning(f"{topic}: {reason}: not forwarded")

    # ------------------------------------------------------------------ drain
    def _drain(self) -> None:
        now = time.monotonic()
        if self._last_drain:
            self.longest_drain_gap = max(self.longest_drain_gap, now - self._last_drain)
        self._last_drain = now
        forward = self.relay.forward
        for topic, tap in self._taps.items():
            subscription = tap.subscription
            handle = subscription.handle
            msg_type = subscription.msg_type
            for _ in range(DRAIN_LIMIT):
                with handle:
                    taken = handle.take_message(msg_type, True)
                if taken is None:
                    break
                data, info = taken
                forward(topic, data, info.get("received_timestamp") or time.time_ns())
                sequence = info.get("publication_sequence_number")
                if sequence:
                    last = tap.last_sequence
                    if last is not None and sequence > last + 1 and tap.single_publisher:
                        self.relay.stats[topic].sequence_gaps += sequence - last - 1
                    tap.last_sequence = sequence
        self.drains += 1

    def summary(self) -> str:
        parts = [
            f"{topic} {s.forwarded}"
            + (f" (lost before the bridge: {s.sequence_gaps})" if s.sequence_gaps else "")
            for topic, s in sorted(self.relay.stats.items())
        ]
        return (
            f"forwarded: {', '.join(parts) or 'nothing'}; {self.drains} drains, longest gap "
            f"{self.longest_drain_gap * 1e3:.0f} ms"
        )

    def destroy_node(self) -> None:
        self._tap_node.destroy_node()
        super().destroy_node()


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="foxglove.sh",
        description="A Foxglove WebSocket server (foxglove.sdk.v1) carrying the console's topics.",
    )
    parser.add_argument("--host", default=DEFAULT_HOST, help=f"bind address ({DEFAULT_HOST})")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port ({DEFAULT_PORT})")
    parser.add_argument("--ns", default=DEFAULT_NAMESPACE, help="console namespace of TOPICs")
    parser.add_argument("--executor", choices=EXECUTOR_NAMES, default="events")
    parser.add_argument("topics", nargs="*", help="topics to carry (default: every topic)")
    return parser.parse_args(argv)


def main(args: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0; 2 for bad arguments or a port in use)."""
    argv = sys.argv if args is None else args
    try:  # before rclpy: its threads inherit the CPUs
        placement.place_this_process("foxglove")
    except ConfigError as exc:
        print(f"foxglove_bridge: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    options = parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    relay = FoxgloveRelay(say=rclpy.logging.get_logger("foxglove_bridge").info)
    try:
        server = foxglove.start_server(
            name="arash-console",
            host=options.host,
            port=options.port,
            server_listener=relay,
            supported_encodings=["cdr"],
        )
    except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types: report, exit 2
        print(f"foxglove.sh: error: cannot serve on {options.host}:{options.port}: {exc}")
        rclpy.try_shutdown()
        return 2
    try:
        return spin_node(
            "foxglove_bridge",
            lambda: FoxgloveBridge(
                relay,
                topics=options.topics,
                parameter_overrides=[
                    rclpy.parameter.Parameter("console_namespace", value=options.ns)
                ],
            ),
            options.executor,
            on_start=lambda _node: print(
                f"FOXGLOVE READY ws://{options.host}:{server.port} (foxglove.sdk.v1)", flush=True
            ),
        )
    finally:
        server.stop()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
