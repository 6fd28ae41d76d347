"""The console for RViz and Foxglove: ``robot_description``, ``/tf_static`` and ``/tf``.

``python -m arash_dynamics.state_publisher_node --ros-args [-r __ns:=/arash]
[-p publish_rate:=50.0] [-p frame_prefix:=] [-p urdf_file:=]`` (entry point
``state_publisher``; ``ros_ws/console.sh --visualise`` starts it beside the console). What
``robot_state_publisher`` (C++, not available here) does, from the same URDF, in Python
(:class:`~arash_dynamics.urdf_tree.UrdfTree`):

- ``robot_description`` (``std_msgs/String``, in the node's namespace, reliable, transient local,
  depth 1): the URDF text of ``urdf_file`` (default: ``config/arash.urdf``), once;
- ``/tf_static`` (``tf2_msgs/TFMessage``, transient local, depth 1): every fixed joint, once
  (stamped at start-up);
- ``/tf`` (``tf2_msgs/TFMessage``, reliable, depth 100): every moving joint (the mimic couplers
  at ``-psi``) for the newest ``measured_js``, at most ``publish_rate`` times a second and only
  when a new sample came, stamped with that sample's stamp (so a tip pose looked up at the stamp
  is the forward kinematics of that very sample).

Frames are the URDF's links, ``frame_prefix`` in front (``robot_state_publisher``'s parameter:
``arash2/`` for a second console), following REP-103 (SI units, right-handed, ``world`` and
``base_link`` z up) and REP-105 (``base_link`` the robot's base, under ``world``); the tool tip
is ``instrument_tip``.

Load: ``measured_js`` comes at 1 kHz, more than a Python callback sustains on a loaded machine,
and a TF consumer needs far fewer. So it is not handed to the executor: a subscription of depth 1
(the reader keeps only the newest sample) on a side node that no executor spins is read by the
publish timer with one ``take`` per tick. A sample that fails to parse is skipped and counted.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import rclpy
from geometry_msgs.msg import TransformStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from .config import JOINT_NAMES, ConfigError, config_dir
from .ros_common import (
    DEFAULT_NAMESPACE,
    TOPIC_MEASURED_JS,
    JointStateError,
    ns_to_stamp,
    parse_joint_state,
    run_node,
    stamp_to_ns,
)
from .urdf_tree import Joint, UrdfError, UrdfTree, quaternion_xyzw

TOPIC_ROBOT_DESCRIPTION = "robot_description"
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"
DEFAULT_PUBLISH_RATE = 50.0  # Hz
#: Latched: a late subscriber (RViz, Foxglove, a recorder) gets it (robot_state_publisher's QoS).
DESCRIPTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: tf2_ros' TransformBroadcaster (/tf) and StaticTransformBroadcaster (/tf_static) QoS.
TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE
)
TF_STATIC_QOS = DESCRIPTION_QOS
#: Only the newest sample matters: depth 1, best effort (matches the reliable publisher).
NEWEST_SAMPLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT
)


def transform_message(joint: Joint, matrix: Any, stamp_ns: int, prefix: str) -> TransformStamped:
    """``joint``'s parent -> child transform (4x4) as a ``TransformStamped`` (frames prefixed)."""
    out = TransformStamped()
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.header.frame_id = prefix + joint.parent
    out.child_frame_id = prefix + joint.child
    out.transform.translation.x = float(matrix[0, 3])
    out.transform.translation.y = float(matrix[1, 3])
    out.transform.translation.z = float(matrix[2, 3])
    x, y, z, w = quaternion_xyzw(matrix[:3, :3])
    rotation = out.transform.rotation
    rotation.x, rotation.y, rotation.z, rotation.w = x, y, z, w
    return out


class StatePublisherNode(Node):
    """Publishes ``robot_description``, ``/tf_static`` once, ``/tf`` from ``measured_js``."""

    def __init__(self, **kwargs):
        """Declare the parameters, read the URDF, publish the latched topics, start the timer.

        Raises:
            ConfigError: a bad ``publish_rate`` or ``frame_prefix``, or a URDF that cannot be
                read or used (the reason).
        """
        super().__init__("state_publisher", **kwargs)
        rate = self.declare_parameter(
            "publish_rate",
            DEFAULT_PUBLISH_RATE,
            ParameterDescriptor(description="/tf publications per second at most [Hz]"),
        ).value
        prefix = self.declare_parameter(
            "frame_prefix",
            "",
            ParameterDescriptor(description="put in front of every frame name, e.g. arash2/"),
        ).value
        urdf_file = self.declare_parameter(
            "urdf_file",
            "",
            ParameterDescriptor(description="the URDF (default: config/arash.urdf)"),
        ).value
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 0 < rate <= 1000):
            raise ConfigError(f"publish_rate must be in (0, 1000] Hz, got {rate!r}")
        if not isinstance(prefix, str) or prefix.startswith("/") or " " in prefix:
            raise ConfigError(f"frame_prefix must be a name without '/' in front, got {prefix!r}")
        path = urdf_file or str(config_dir() / "arash.urdf")
        try:
            self.tree = UrdfTree.from_file(path)
        except UrdfError as exc:
            raise ConfigError(f"urdf_file {path}: {exc}") from exc
        with open(path, encoding="utf-8") as handle:
            self.description = handle.read()
        self.prefix = prefix
        self.urdf_file = path
        namespace = self.get_namespace()
        self.console_namespace = DEFAULT_NAMESPACE if namespace == "/" else namespace
        base = self.console_namespace.rstrip("/")
        self.published = 0
        self.skipped = 0
        self._last_stamp_ns: int | None = None

        self._description_pub = self.create_publisher(
            String, f"{base}/{TOPIC_ROBOT_DESCRIPTION}", DESCRIPTION_QOS
        )
        self._static_pub = self.create_publisher(TFMessage, TOPIC_TF_STATIC, TF_STATIC_QOS)
        self._tf_pub = self.create_publisher(TFMessage, TOPIC_TF, TF_QOS)
        self._description_pub.publish(String(data=self.description))
        now_ns = self.get_clock().now().nanoseconds
        self._static_pub.publish(
            TFMessage(
                transforms=[
                    transform_message(joint, joint.origin, now_ns, prefix)
                    for joint in self.tree.fixed_joints
                ]
            )
        )
        # The side node: its subscription is never handed to an executor (module docstring).
        self._tap = rclpy.create_node(
            "state_publisher_tap", namespace=self.get_namespace(), context=self.context
        )
        self._samples = self._tap.create_subscription(
            JointState, f"{base}/{TOPIC_MEASURED_JS}", lambda _msg: None, NEWEST_SAMPLE_QOS
        )
        self._timer = self.create_timer(1.0 / float(rate), self._publish)
        self.get_logger().info(
            f"robot_description ({len(self.description)} bytes, {path}), /tf_static "
            f"({len(self.tree.fixed_joints)} fixed joints), /tf at up to {rate} Hz from "
            f"{base}/{TOPIC_MEASURED_JS}, frame prefix {prefix!r}"
        )

    def _take_newest(self) -> JointState | None:
        taken = None
        with self._samples.handle:
            while True:
                result = self._samples.handle.take_message(JointState, False)
                if result is None:
                    return taken
                taken = result[0]

    def _publish(self) -> None:
        msg = self._take_newest()
        if msg is None:
            return
        try:
            q = parse_joint_state(msg)["position"]
        except JointStateError:
            self.skipped += 1
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if stamp_ns == self._last_stamp_ns:
            return
        self._last_stamp_ns = stamp_ns
        positions = dict(zip(JOINT_NAMES, (float(v) for v in q)))
        self._tf_pub.publish(
            TFMessage(
                transforms=[
                    transform_message(joint, matrix, stamp_ns, self.prefix)
                    for joint, matrix in self.tree.moving_transforms(positions)
                ]
            )
        )
        self.published += 1

    def summary(self) -> str:
        return f"{self.published} /tf messages published, {self.skipped} samples skipped"

    def destroy_node(self) -> None:
        self._tap.destroy_node()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0, or 2 for a bad parameter)."""
    return run_node(
        "state_publisher",
        "Publish the console's robot_description, /tf_static and /tf.",
        "state_publisher",
        StatePublisherNode,
        args,
    )


if __name__ == "__main__":
    sys.exit(main())
