"""Records a trainee session as a rosbag2 bag (mcap by default) without the C++ ``ros2 bag``.

``ros_ws/record.sh [--output DIR] [--trainee ID] [--trainer ID] [--note TEXT]
[--storage mcap|sqlite3] [--ns /arash] [--sessions-dir DIR] [TOPIC ...]``

- Topics: the console's (``<ns>/measured_js``, ``setpoint_js``, ``servo_jf``, ``measured_cp``,
  ``gravity_js``, ``operating_state``, ``buttons``, the virtual eye's ``eye/tissue_wrench`` and
  ``eye/rendered_wrench``) and ``/diagnostics`` by default; explicit
  topics replace them (relative names are taken in the console namespace). Topics are
  discovered every ``discovery_period`` s, so publishers may start after the recorder.
- QoS as ``ros2 bag record`` chooses it: reliable if every publisher is, transient-local if every
  publisher is, re-checked whenever the set of publishers changes (the subscription is then
  re-created); a deep KEEP_LAST queue (``queue_depth``, 1000) for the 1 kHz streams.
- Raw subscriptions (CDR bytes, never deserialised) stamped with the middleware's receive time,
  handed to a writer thread through a queue (:class:`~arash_control.session.threaded_writer.ThreadedBagWriter`).
- The controller's parameters (``<ns>/controller``, ListParameters + GetParameters) go into the
  custom data and, on every change seen on ``/parameter_events``, onto
  ``<ns>/controller_config`` (``std_msgs/String``, YAML) in the bag.
- In the console process (``console_node --record``) the 1 kHz streams (``measured_js``,
  ``servo_jf``, ``setpoint_js``, and the eye's wrenches when it renders one) come straight from
  the real-time core's sample ring instead
  (:meth:`BagRecorder.attach_core_stream`, :meth:`BagRecorder.record_batch`): every STATE the
  core received is in the bag, in order, whatever DDS or this process's scheduling did; the
  bag's ``core_stream`` custom data says so and gives the counts.
- SIGINT/SIGTERM close the bag (``metadata.yaml`` written); after SIGKILL at most
  ``flush_period`` + the writer's reorder window (0.25 + 0.25 s) is lost and
  ``ros_ws/recover_bag.sh DIR`` rebuilds the bag. A write
  error (disk full) stops the recorder with exit code 1 and a message; what was written is kept.

Prints ``RECORDER READY bag=<folder>`` on stdout once the bag is open.
"""

from __future__ import annotations

import argparse
import gc
import functools
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_parameter_events,
)
from rclpy.task import Future

from arash_dynamics import placement
from arash_dynamics.config import ConfigError
from arash_dynamics.ros_common import (
    DEFAULT_NAMESPACE,
    LATCHED_QOS,
    TOPIC_BUTTONS,
    TOPIC_DIAGNOSTICS,
    TOPIC_GRAVITY_JS,
    TOPIC_MEASURED_CP,
    TOPIC_MEASURED_JS,
    TOPIC_OPERATING_STATE,
    TOPIC_RENDERED_WRENCH,
    TOPIC_SERVO_JF,
    TOPIC_SETPOINT_JS,
    TOPIC_TISSUE_WRENCH,
    EYE_FRAME,
)

from .bag_metadata import (
    ARASH_FORMAT,
    CONTROLLER_CONFIG_TOPIC,
    DEFAULT_FLUSH_PERIOD,
    DEFAULT_STORAGE,
    EYE_TASK_KEY,
    STORAGE_CHOICES,
    STRING_TYPE,
    TRAINING_KEY,
    TYPESTORE,
    BagError,
    BagWriteError,
    eye_task_metadata,
    qos_from_profile,
    ros_message_class,
    serialize_string,
    session_folder_name,
    software_version,
    to_yaml,
    training_metadata,
    utc_iso,
)
from .bag_writer import BagWriter
from .threaded_writer import ThreadedBagWriter

#: The core's streams a recorder in the console process takes from the sample ring.
CORE_STREAM_TOPICS = (TOPIC_MEASURED_JS, TOPIC_SERVO_JF, TOPIC_SETPOINT_JS)
#: ... and the virtual eye's, when the core renders one (topic -> which wrench of the batch).
CORE_EYE_TOPICS = {TOPIC_TISSUE_WRENCH: "tissue", TOPIC_RENDERED_WRENCH: "rendered"}
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED_TYPE = "geometry_msgs/msg/WrenchStamped"

#: The console topics recorded by default (relative to the console namespace), + /diagnostics.
DEFAULT_TOPICS = (
    TOPIC_MEASURED_JS,
    TOPIC_SETPOINT_JS,
    TOPIC_SERVO_JF,
    TOPIC_MEASURED_CP,
    TOPIC_GRAVITY_JS,
    TOPIC_OPERATING_STATE,
    TOPIC_BUTTONS,
    TOPIC_TISSUE_WRENCH,
    TOPIC_RENDERED_WRENCH,
    TOPIC_DIAGNOSTICS,
)
CONTROLLER_NODE = "controller"
#: Most messages taken from one subscription per callback (fairness between topics).
DRAIN_BATCH = 256
#: A pause between two messages taken longer than this is counted (s).
STALL_S = 0.05
READY_LINE = "RECORDER READY"
EXIT_WRITE_ERROR = 1
EXIT_BAD_SETUP = 2


def resolve_topic(name: str, namespace: str) -> str:
    """Absolute topic name: ``/x`` as is, ``x`` inside ``namespace``."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def adapted_qos(publishers: Sequence[Any], depth: int) -> QoSProfile:
    """The QoS ``ros2 bag record`` subscribes with for these publishers (rosbag2 adapt_request_to_offers).

    Reliable only if every publisher is reliable, transient-local only if every one is; KEEP_LAST
    ``depth``. No publishers: reliable, volatile.
    """
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    transient = bool(publishers) and all(
        p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers
    )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


def _plain(value: Any) -> Any:
    """A parameter value as plain YAML-able data (arrays become lists)."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    return [_plain(v) for v in value]


class BagRecorder(Node):
    """The recorder node; see the module docstring. Call :meth:`start` after construction.

    Parameters (all declared here; the CLI flags of :func:`main` set them): ``output`` (bag
    folder; '' = a dated folder under ``sessions_dir``), ``sessions_dir``, ``trainee``,
    ``trainer``, ``note``, ``storage`` (mcap|sqlite3), ``console_namespace``, ``topics`` (list;
    empty = the defaults), ``queue_depth``, ``discovery_period`` [s], ``flush_period`` [s],
    ``status_period`` [s], ``software_version``, ``training_metadata`` (a JSON object: a
    dual-user training session's scenario, authority schedule, arrangement and coupling, stored
    as the ``training`` custom data; '' = not a training session; see
    :func:`~arash_control.session.bag_metadata.training_metadata`), ``eye_task`` (a JSON
    object: the task on the virtual eye, stored as the ``eye_task`` custom data; '' = not a task
    session; see :func:`~arash_control.session.bag_metadata.eye_task_metadata`),
    ``test_fail_after_messages`` (test hook: -1 = off). The node has no parameter services (set
    them at start-up) and no /rosout.

    Raises:
        TrainingMetadataError: ``training_metadata`` is malformed (names the field).
        BagError: ``eye_task`` is malformed (names the field).
    """

    def __init__(self, *, parameter_overrides: list[Parameter] | None = None):
        # No parameter services and no type-description service: every entity of the node costs
        # time in each executor round, and the recorder takes thousands of rounds per second.
        overrides = [Parameter("start_type_description_service", value=False)] + list(
            parameter_overrides or []
        )
        super().__init__(
            "bag_recorder",
            parameter_overrides=overrides,
            start_parameter_services=False,
            enable_rosout=False,
        )
        declare = self.declare_parameter
        self._output = declare("output", "").value
        self._sessions_dir = declare(
            "sessions_dir", os.environ.get("ARASH_SESSIONS_DIR", "sessions")
        ).value
        self._trainee = declare("trainee", "anonymous").value
        self._trainer = declare("trainer", "").value
        self._note = declare("note", "").value
        self._storage = declare("storage", DEFAULT_STORAGE).value
        self._namespace = declare("console_namespace", DEFAULT_NAMESPACE).value
        topics = declare("topics", Parameter.Type.STRING_ARRAY).value or []
        self._depth = declare("queue_depth", 1000).value
        self._discovery_period = declare("discovery_period", 0.25).value
        self._flush_period = declare("flush_period", DEFAULT_FLUSH_PERIOD).value
        self._status_period = declare("status_period", 10.0).value
        self._software_version = declare("software_version", "").value
        self._fail_after = declare("test_fail_after_messages", -1).value
        training_text = declare("training_metadata", "").value
        eye_task_text = declare("eye_task", "").value
        eye_task = eye_task_metadata(eye_task_text) if eye_task_text else None
        # Checked before the bag exists: a malformed schedule must not leave an empty bag behind.
        training = (
            training_metadata(training_text, trainer=self._trainer, trainee=self._trainee)
            if training_text
            else None
        )
        self._namespace = "/" + self._namespace.strip("/")
        requested = list(topics) if topics else list(DEFAULT_TOPICS)
        self.topics = [resolve_topic(t, self._namespace) for t in requested]
        self.config_topic = resolve_topic(CONTROLLER_CONFIG_TOPIC, self._namespace)
        self.controller_name = resolve_topic(CONTROLLER_NODE, self._namespace)

        self.start_ns = time.time_ns()
        folder = (
            Path(self._output)
            if self._output
            else (Path(self._sessions_dir) / session_folder_name(self.start_ns, self._trainee))
        )
        self.bag_path = folder.resolve()
        custom = {
            "arash_format": ARASH_FORMAT,
            "trainee": self._trainee,
            "trainer": self._trainer,
            "note": self._note,
            "namespace": self._namespace,
            "software_version": self._software_version or "unknown",
            "start_time": utc_iso(self.start_ns),
            "start_time_ns": str(self.start_ns),
            "controller_config": "",
            "topics_requested": to_yaml(self.topics).strip(),
        }
        if training is not None:
            custom[TRAINING_KEY] = to_yaml(training).strip()
        if eye_task is not None:
            custom[EYE_TASK_KEY] = to_yaml(eye_task).strip()
        self.writer = ThreadedBagWriter(
            BagWriter(
                self.bag_path,
                storage=self._storage,
                custom_data=custom,
                flush_period=self._flush_period,
            ),
            fail_after_messages=self._fail_after if self._fail_after >= 0 else None,
        )
        #: Done when the recorder must stop on its own (write error); result = exit code.
        self.finished = Future()
        self.stop_reason = ""
        self._recorded: dict[str, tuple[Any, QoSProfile, tuple]] = {}
        self._declared_topics: set[str] = set()
        self._last_sequence: dict[str, int] = {}
        self._single_publisher: dict[str, bool] = {}
        #: Messages missing between a topic's publisher and the recorder, from the publisher's
        #: sequence numbers (topics with a single publisher only).
        self.sequence_gaps: dict[str, int] = {}
        #: Pauses longer than STALL_S between two messages taken (while messages flow: a pause
        #: that is only a quiet topic counts too, so read it together with the gaps above).
        self.stalls = 0
        self.longest_stall = 0.0
        self._last_take = 0.0
        self._warned: set[str] = set()
        self._controller_config: dict[str, Any] | None = None
        self._config_text = ""
        self._config_request: Future | None = None
        self._controller_seen = False
        # Two clients rather than rclpy's AsyncParameterClient (six): see above.
        self._list_client = self.create_client(
            ListParameters, f"{self.controller_name}/list_parameters"
        )
        self._get_client = self.create_client(
            GetParameters, f"{self.controller_name}/get_parameters"
        )
        self._last_status = time.monotonic()
        self._timer = None
        #: Topics written from the core's sample ring (not subscribed), and their counts.
        self.core_topics: dict[str, str] = {}
        self.core_counts: dict[str, int] = {}
        self.core_samples = 0
        self._core_qos: Any = None

    def attach_core_stream(self, qos: Any, *, eye: bool = False) -> None:
        """Before :meth:`start`: ``measured_js``, ``servo_jf`` and ``setpoint_js`` of this
        console (and with ``eye`` the virtual eye's ``eye/tissue_wrench`` and
        ``eye/rendered_wrench``) come from :meth:`record_batch` (the core's sample ring)
        instead of DDS.

        Args:
            qos: the rclpy QoSProfile their publishers offer (for the bag's metadata).
            eye: the core renders the virtual eye.
        """
        for name in CORE_STREAM_TOPICS + (tuple(CORE_EYE_TOPICS) if eye else ()):
            topic = resolve_topic(name, self._namespace)
            self.core_topics[name] = topic
            self.core_counts[topic] = 0
            if topic not in self.topics:
                self.topics.append(topic)
        self._core_qos = qos

    def record_batch(self, batch: Any) -> None:
        """Write one batch of the core's sample records (a ``_native.SampleBatch``): a
        ``measured_js`` per record, and the in-core controller's ``servo_jf`` and
        ``setpoint_js`` where it commanded. Log time = the sample's stamp. Called from one
        thread (the driver's consumer thread for this recorder)."""
        stamps = batch.stamp_ns.tolist()
        counts = self.core_counts
        submit_many = self.writer.submit_many
        streams = [
            (self.core_topics[TOPIC_MEASURED_JS], batch.measured_js_cdr()),
            (self.core_topics[TOPIC_SERVO_JF], batch.servo_jf_cdr()),
            (self.core_topics[TOPIC_SETPOINT_JS], batch.setpoint_js_cdr()),
        ]
        for name, which in CORE_EYE_TOPICS.items():
            if name in self.core_topics:
                streams.append((self.core_topics[name], batch.eye_wrench_cdr(which, EYE_FRAME)))
        for topic, messages in streams:
            # one queue item per topic and batch (the writer's cost was per message)
            if None in messages:
                kept = [(stamp, data) for stamp, data in zip(stamps, messages) if data is not None]
                times, messages = [s for s, _ in kept], [d for _, d in kept]
            else:
                times = stamps
            counts[topic] += submit_many(topic, times, messages)
        self.core_samples += len(stamps)

    # ------------------------------------------------------------------ start / stop
    def start(self) -> None:
        """Open the bag and start discovering topics.

        Raises:
            BagError: the bag cannot be created (folder exists, unwritable, bad storage).
        """
        self.writer.start()
        if self.core_topics:
            qos = [qos_from_profile(self._core_qos)]
            for name, topic in self.core_topics.items():
                self._declared_topics.add(topic)
                kind = WRENCH_STAMPED_TYPE if name in CORE_EYE_TOPICS else JOINT_STATE_TYPE
                self.writer.add_topic(topic, kind, qos)
            self.writer.set_custom_data(
                "core_stream",
                to_yaml(
                    {
                        "topics": sorted(self.core_topics.values()),
                        "source": "the real-time core's sample ring (every STATE received, in order)",
                    }
                ).strip(),
            )
        self.create_subscription(
            ParameterEvent,
            "/parameter_events",
            self._on_parameter_event,
            qos_profile_parameter_events,
        )
        self._timer = self.create_timer(self._discovery_period, self._discover)
        self.get_logger().info(
            f"recording {len(self.topics)} topics into {self.bag_path} ({self._storage}); "
            f"controller config from {self.controller_name}"
        )
        print(f"{READY_LINE} bag={self.bag_path}", flush=True)
        self._discover()

    def stop(self, reason: str) -> BagWriteError | None:
        """Stop receiving, write what is queued, close the bag; returns a write error if any."""
        for subscription, _, _ in self._recorded.values():
            self.destroy_subscription(subscription)
        self._recorded.clear()
        if not self.stop_reason:
            self.stop_reason = reason
        if self.writer.accepting:
            self.writer.set_custom_data("stop_reason", self.stop_reason)
            self.writer.set_custom_data("end_time", utc_iso(time.time_ns()))
            self.writer.set_custom_data(
                "publisher_sequence_gaps", to_yaml(dict(self.sequence_gaps)).strip()
            )
            if self.core_topics:
                self.writer.set_custom_data(
                    "core_stream_counts",
                    to_yaml(
                        {"samples": self.core_samples, **dict(sorted(self.core_counts.items()))}
                    ).strip(),
                )
        return self.writer.close()

    def summary(self) -> str:
        """One line per topic: received and written counts."""
        stats = self.writer.stats
        lines = [f"bag {self.bag_path}:"]
        for topic in sorted(set(stats.submitted) | set(stats.written)):
            lines.append(
                f"  {topic}: received {stats.submitted.get(topic, 0)}, written {stats.written.get(topic, 0)}"
            )
        if self.core_topics:
            lines.append(
                f"  from the core's ring: {self.core_samples} samples; {dict(sorted(self.core_counts.items()))}"
            )
        lines.append(f"  queue high-water mark {stats.queue_high_water}, refused {stats.refused}")
        lines.append(
            f"  pauses between messages over {STALL_S * 1e3:.0f} ms: {self.stalls}, longest {self.longest_stall * 1e3:.0f} ms"
        )
        gaps = sum(self.sequence_gaps.values())
        lines.append(
            f"  publisher sequence gaps (lost before the recorder) {gaps}: {dict(sorted(self.sequence_gaps.items()))}"
        )
        return "\n".join(lines)

    # ------------------------------------------------------------------ discovery
    def _discover(self) -> None:
        if self.writer.error is not None:
            # The writer thread stopped on a write error (polled here, at the discovery period:
            # simpler than a guard condition, and the writer keeps nothing more in the meantime).
            self._report_write_error()
            return
        types = dict(self.get_topic_names_and_types())
        core = set(self.core_topics.values())
        for topic in self.topics:
            if topic in types and topic not in core:
                self._update_subscription(topic, types[topic])
        self._check_controller()
        now = time.monotonic()
        if now - self._last_status >= self._status_period:
            self._last_status = now
            stats = self.writer.stats
            self.get_logger().info(
                f"{sum(stats.written.values())} messages written, queue {self.writer.queue_size()}"
            )

    def _update_subscription(self, topic: str, type_names: list[str]) -> None:
        publishers = self.get_publishers_info_by_topic(topic)
        if not publishers:
            return
        msgtype = type_names[0]
        if len(type_names) > 1 and topic not in self._warned:
            self._warned.add(topic)
            self.get_logger().warning(
                f"{topic} has several types {type_names}: recording {msgtype}"
            )
        qos = adapted_qos(publishers, self._depth)
        self._single_publisher[topic] = len(publishers) == 1
        offered = tuple(sorted(str(p.qos_profile) for p in publishers))
        current = self._recorded.get(topic)
        if current is not None:
            _, old_qos, old_offered = current
            if (old_qos.reliability, old_qos.durability) == (qos.reliability, qos.durability):
                return
            if old_offered != offered:
                self.get_logger().warning(
                    f"{topic}: publishers changed, re-subscribing with reliability={qos.reliability.name}, "
                    f"durability={qos.durability.name}"
                )
            self.destroy_subscription(current[0])
            del self._recorded[topic]
        try:
            msg_class = ros_message_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            if topic not in self._warned:
                self._warned.add(topic)
                self.get_logger().error(
                    f"{topic}: type {msgtype} is not installed here: not recorded"
                )
            return
        if msgtype not in TYPESTORE.fielddefs:
            if topic not in self._warned:
                self._warned.add(topic)
                self.get_logger().error(
                    f"{topic}: type {msgtype} is not in the Jazzy typestore: not recorded"
                )
            return
        if topic not in self._declared_topics:
            self._declared_topics.add(topic)
            self.writer.add_topic(
                topic, msgtype, [qos_from_profile(p.qos_profile) for p in publishers]
            )
        callback = functools.partial(self._on_message, topic)
        subscription = self.create_subscription(msg_class, topic, callback, qos, raw=True)
        self._recorded[topic] = (subscription, qos, offered)
        self.get_logger().info(
            f"subscribed {topic} ({msgtype}, {len(publishers)} publisher(s), "
            f"{qos.reliability.name.lower()}, {qos.durability.name.lower()})"
        )

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        self._accept(topic, data, info)
        # Drain what else is waiting on this subscription here: one executor round per message
        # costs ~200 us in rclpy 7.1 (the wait set is rebuilt each time), a direct take ~10 us.
        # take_message is what the executor itself calls (rclpy 7.1 Subscription.handle).
        subscription = self._recorded[topic][0]
        handle = subscription.handle
        for _ in range(DRAIN_BATCH):
            with handle:
                taken = handle.take_message(subscription.msg_type, True)
            if taken is None:
                break
            self._accept(topic, taken[0], taken[1])

    def _accept(self, topic: str, data: bytes, info: dict) -> None:
        now = time.monotonic()
        if now - self._last_take > STALL_S and self._last_take:
            self.stalls += 1
            self.longest_stall = max(self.longest_stall, now - self._last_take)
        self._last_take = now
        stamp = info.get("received_timestamp") or time.time_ns()
        self.writer.submit(topic, stamp, data)
        # The publisher's sequence number shows messages lost before they reached us (meaningful
        # with one publisher per topic: the number is per publisher).
        sequence = info.get("publication_sequence_number")
        if sequence:
            last = self._last_sequence.get(topic)
            if (
                last is not None
                and sequence > last + 1
                and self._single_publisher.get(topic, False)
            ):
                self.sequence_gaps[topic] = self.sequence_gaps.get(topic, 0) + (
                    sequence - last - 1
                )
            self._last_sequence[topic] = sequence

    # ------------------------------------------------------------------ controller configuration
    def _check_controller(self) -> None:
        present = self.controller_name in self.get_fully_qualified_node_names()
        if not present:
            if self._controller_seen:
                self.get_logger().info(
                    f"{self.controller_name} is gone; its configuration will be fetched again"
                )
            self._controller_seen = False
            return
        if self._controller_seen or self._config_request is not None:
            return
        if not (self._list_client.service_is_ready() and self._get_client.service_is_ready()):
            return
        self._config_request = self._list_client.call_async(ListParameters.Request())
        self._config_request.add_done_callback(self._on_parameter_list)

    def _on_parameter_list(self, future: Future) -> None:
        result = future.result()
        if result is None:
            self._config_request = None
            return
        names = list(result.result.names)
        request = self._get_client.call_async(GetParameters.Request(names=names))
        request.add_done_callback(functools.partial(self._on_parameter_values, names))
        self._config_request = request

    def _on_parameter_values(self, names: list[str], future: Future) -> None:
        self._config_request = None
        result = future.result()
        if result is None:
            return
        self._controller_seen = True
        config = {
            name: _plain(parameter_value_to_python(value))
            for name, value in zip(names, result.values)
        }
        self._store_controller_config(dict(sorted(config.items())), "fetched")

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        if event.node != self.controller_name:
            return
        config = dict(self._controller_config or {})
        for parameter in list(event.new_parameters) + list(event.changed_parameters):
            config[parameter.name] = _plain(parameter_value_to_python(parameter.value))
        for parameter in event.deleted_parameters:
            config.pop(parameter.name, None)
        if not self._controller_seen:
            # The controller is starting (one event per declared parameter): collect, and write
            # the complete set once the fetch has answered.
            self._controller_config = config
            return
        self._store_controller_config(dict(sorted(config.items())), "changed")

    def _store_controller_config(self, config: dict[str, Any], how: str) -> None:
        text = to_yaml(config)
        if text == self._config_text:
            return
        first = not self._config_text
        self._controller_config = config
        self._config_text = text
        if first:
            self.writer.add_topic(self.config_topic, STRING_TYPE, [qos_from_profile(LATCHED_QOS)])
            self.writer.set_custom_data("controller_config", text)
        self.writer.submit(self.config_topic, time.time_ns(), serialize_string(text))
        self.get_logger().info(
            f"controller configuration {how}: mode={config.get('mode')!r}, control_law={config.get('control_law')!r}"
        )

    # ------------------------------------------------------------------ errors
    def _report_write_error(self) -> None:
        if self.finished.done():
            return
        error = self.writer.error
        self.get_logger().error(f"{error}")
        self.stop_reason = str(error)
        self.finished.set_result(EXIT_WRITE_ERROR)


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The CLI of ``ros_ws/record.sh`` (ROS arguments already removed)."""
    parser = argparse.ArgumentParser(
        prog="record.sh", description="Record a trainee session as a rosbag2 bag."
    )
    parser.add_argument(
        "topics",
        nargs="*",
        metavar="TOPIC",
        help="topics to record (default: the console's + /diagnostics)",
    )
    parser.add_argument(
        "--output", "-o", help="bag folder (default: a dated folder under --sessions-dir)"
    )
    parser.add_argument(
        "--sessions-dir",
        help="where dated session folders go (default: $ARASH_SESSIONS_DIR or ./sessions)",
    )
    parser.add_argument("--trainee", help="trainee ID")
    parser.add_argument("--trainer", help="trainer ID")
    parser.add_argument("--note", help="free-text note")
    parser.add_argument(
        "--training-metadata",
        metavar="JSON",
        help="a dual-user training session's metadata (scenario, authority_schedule, "
        "arrangement, coupling) as a JSON object",
    )
    parser.add_argument(
        "--eye-task",
        metavar="JSON",
        help="a task session on the virtual eye: the task's name, targets, radius, hold, "
        "force_band and hands as a JSON object (docs/eye.md)",
    )
    parser.add_argument("--storage", choices=STORAGE_CHOICES, help="storage plugin (default mcap)")
    parser.add_argument("--ns", help=f"console namespace (default {DEFAULT_NAMESPACE})")
    parser.add_argument("--queue-depth", type=int, help="subscription queue depth (default 1000)")
    parser.add_argument(
        "--flush-period", type=float, help="longest time data stays in memory, s (default 0.5)"
    )
    parser.add_argument(
        "--test-fail-after",
        type=int,
        metavar="N",
        help="test hook: the writer thread fails with ENOSPC instead of writing message N+1",
    )
    return parser.parse_args(list(argv))


def _overrides(args: argparse.Namespace) -> list[Parameter]:
    pairs = {
        "output": args.output,
        "sessions_dir": args.sessions_dir,
        "trainee": args.trainee,
        "trainer": args.trainer,
        "note": args.note,
        "training_metadata": args.training_metadata,
        "eye_task": args.eye_task,
        "storage": args.storage,
        "console_namespace": args.ns,
        "queue_depth": args.queue_depth,
        "flush_period": args.flush_period,
        "test_fail_after_messages": args.test_fail_after,
    }
    out = [Parameter(name, value=value) for name, value in pairs.items() if value is not None]
    if args.topics:
        out.append(Parameter("topics", Parameter.Type.STRING_ARRAY, list(args.topics)))
    out.append(Parameter("software_version", value=software_version()))
    return out


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros_ws/record.sh``; returns the exit code (0, 1 write error, 2 setup)."""
    argv = sys.argv if args is None else args
    cli = parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:  # before rclpy: its threads (and the writer's) inherit the CPUs
        placement.place_this_process("recorder")
    except ConfigError as exc:
        print(f"record: error: {exc}", file=sys.stderr)
        return EXIT_BAD_SETUP
    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        node = BagRecorder(parameter_overrides=_overrides(cli))
        node.start()
        placement.report("recorder", say=node.get_logger().info)
        # A full garbage collection over everything imported (rclpy, rosbags, numpy) takes
        # 80-160 ms here: longer than a 1 kHz publisher's 100-sample history, so messages were
        # lost during it. Freezing the start-up objects leaves the collector only the new ones.
        gc.freeze()
        # SingleThreadedExecutor: rclpy 7.1's EventsExecutor passes no message info (receive time,
        # publisher sequence number) and, with this node, spun at full CPU ignoring SIGINT.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin_until_future_complete(node.finished)
        code = node.finished.result() or 0
    except BagError as exc:
        print(f"record: error: {exc}", file=sys.stderr)
        code = EXIT_BAD_SETUP
    except KeyboardInterrupt:
        if node is not None:
            node.stop_reason = "SIGINT"
    except ExternalShutdownException:
        if node is not None:
            node.stop_reason = "shutdown (SIGINT or SIGTERM)"
    finally:
        if node is not None:
            error = node.stop("stopped")
            if error is not None:
                print(f"record: error: {error}", file=sys.stderr)
                code = EXIT_WRITE_ERROR
            print(node.summary(), flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
