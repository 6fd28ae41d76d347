"""The dynamics node: serves the model (g, M, C, J, tip pose) for the latest measured state.

``python -m arash_dynamics.dynamics_node --ros-args [-r __ns:=/arash] [-p params:=cad]
[-p rate_hz:=100.0] [-p frame_id:=arash_base]`` (entry point ``dynamics_node``; launcher
``ros_ws/dynamics_node.sh``).

Subscribes ``measured_js`` (``sensor_msgs/JointState``, names ``phi, psi, d``, ``STREAM_QOS``)
and publishes, for the latest valid sample, with ``MODEL_QOS``:

- ``gravity_js`` (``sensor_msgs/JointState``): position = q, effort = g(q) [N m, N m, N],
  header stamp = the measured_js stamp;
- ``mass_matrix``, ``coriolis_matrix`` (``std_msgs/Float64MultiArray``, 3x3: rows and columns
  the joints phi, psi, d) and ``jacobian`` (6x3: rows vx, vy, vz, wx, wy, wz of the tip in
  ``frame_id``, columns phi, psi, d), row-major, layout dims ``rows``/``cols`` with sizes and
  strides; C uses the sample's velocity (zero when the sample has none);
- ``measured_cp`` (``geometry_msgs/PoseStamped``): tip pose in ``frame_id`` (default
  ``arash_base``, the paper's base frame, X up), header stamp = the measured_js stamp; only
  with ``publish_measured_cp`` (default true; the console launcher sets it false: the driver's
  CRTK face publishes measured_cp from the core's samples, docs/crtk.md).

``rate_hz`` > 0 publishes from a timer at that rate when a new sample arrived since the last
publication; ``rate_hz`` = 0 publishes from the subscription callback, once per sample.

Namespace: topics live in the node's namespace; when that is the root ``/`` (no ``__ns`` given)
they are placed under ``/arash`` instead (absolute topic names built from the namespace), so
``python -m arash_dynamics.dynamics_node`` alone serves ``/arash/...``.

A malformed measured_js (wrong names or lengths, NaN) is skipped and counted, with a throttled
warning; the counts are logged at shutdown.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pinocchio as pin
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .config import ConfigError
from .model import ConsoleModel
from .placement import report
from .ros_common import (
    DEFAULT_NAMESPACE,
    MODEL_QOS,
    STREAM_QOS,
    TOPIC_CORIOLIS_MATRIX,
    TOPIC_GRAVITY_JS,
    TOPIC_JACOBIAN,
    TOPIC_MASS_MATRIX,
    TOPIC_MEASURED_CP,
    TOPIC_MEASURED_JS,
    JointStateError,
    make_joint_state,
    ns_to_stamp,
    parse_joint_state,
    run_node,
    stamp_to_ns,
)
from .urdf import BASE_FRAME

#: Seconds between two warnings about skipped samples.
WARN_THROTTLE_S = 2.0


def matrix_message(matrix: np.ndarray) -> Float64MultiArray:
    """A new row-major ``Float64MultiArray`` with dims ``rows`` and ``cols`` (sizes, strides)."""
    rows, cols = matrix.shape
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label="rows", size=rows, stride=rows * cols),
        MultiArrayDimension(label="cols", size=cols, stride=cols),
    ]
    msg.layout.data_offset = 0
    msg.data = matrix.ravel().tolist()
    return msg


def matrix_from_message(msg: Float64MultiArray) -> np.ndarray:
    """Inverse of :func:`matrix_message` (for subscribers and tests).

    Raises:
        ValueError: the layout is not two dims ``rows``, ``cols`` matching the data.
    """
    dims = list(msg.layout.dim)
    if [d.label for d in dims] != ["rows", "cols"]:
        raise ValueError(f"layout dims must be labelled rows, cols; got {[d.label for d in dims]}")
    rows, cols = dims[0].size, dims[1].size
    if len(msg.data) != rows * cols or dims[0].stride != rows * cols or dims[1].stride != cols:
        raise ValueError(
            f"layout {rows}x{cols} does not match {len(msg.data)} values or its strides"
        )
    return np.asarray(msg.data, dtype=float).reshape(rows, cols)


class DynamicsNode(Node):
    """Publishes g, M, C, J and the tip pose of the latest ``measured_js`` sample."""

    def __init__(self, **kwargs):
        """Declare parameters, build the model once, create the topics.

        Raises:
            ConfigError: bad ``rate_hz``; ``ParameterSetError`` (a ConfigError) for ``params``.
        """
        super().__init__("dynamics_node", **kwargs)
        params = self.declare_parameter(
            "params",
            "cad",
            ParameterDescriptor(
                description="parameter set name (cad, identified) or file path", read_only=True
            ),
        ).value
        rate = self.declare_parameter(
            "rate_hz",
            100.0,
            ParameterDescriptor(
                description="publication rate [Hz]; 0 = once per measured_js sample",
                read_only=True,
                dynamic_typing=True,
            ),
        ).value
        self.publish_measured_cp = self.declare_parameter(
            "publish_measured_cp",
            True,
            ParameterDescriptor(
                description="publish measured_cp (false beside a driver, whose CRTK face "
                "publishes it from the core's samples)",
                read_only=True,
            ),
        ).value
        if not isinstance(self.publish_measured_cp, bool):
            raise ConfigError(
                f"parameter publish_measured_cp must be true or false, got {self.publish_measured_cp!r}"
            )
        self.frame_id = str(
            self.declare_parameter(
                "frame_id",
                BASE_FRAME,
                ParameterDescriptor(
                    description="frame of measured_cp and jacobian", read_only=True
                ),
            ).value
        )
        if (
            isinstance(rate, bool)
            or not isinstance(rate, (int, float))
            or not math.isfinite(rate)
            or rate < 0
        ):
            raise ConfigError(
                f"parameter rate_hz must be a number >= 0 (0 = every sample), got {rate!r}"
            )
        self.rate_hz = float(rate)
        self.model = ConsoleModel.load(str(params))

        namespace = self.get_namespace()
        self.topic_namespace = DEFAULT_NAMESPACE if namespace == "/" else namespace
        self._gravity_pub = self.create_publisher(
            JointState, self._topic(TOPIC_GRAVITY_JS), MODEL_QOS
        )
        self._mass_pub = self.create_publisher(
            Float64MultiArray, self._topic(TOPIC_MASS_MATRIX), MODEL_QOS
        )
        self._coriolis_pub = self.create_publisher(
            Float64MultiArray, self._topic(TOPIC_CORIOLIS_MATRIX), MODEL_QOS
        )
        self._jacobian_pub = self.create_publisher(
            Float64MultiArray, self._topic(TOPIC_JACOBIAN), MODEL_QOS
        )
        self._pose_pub = (
            self.create_publisher(PoseStamped, self._topic(TOPIC_MEASURED_CP), MODEL_QOS)
            if self.publish_measured_cp
            else None
        )

        self.samples_received = 0
        self.samples_skipped = 0
        self.samples_published = 0
        self._latest: tuple[int, np.ndarray, np.ndarray] | None = None  # (stamp ns, q, qd)
        self._fresh = False
        self.create_subscription(
            JointState, self._topic(TOPIC_MEASURED_JS), self._on_measured_js, STREAM_QOS
        )
        if self.rate_hz > 0.0:
            self.create_timer(1.0 / self.rate_hz, self._on_timer)
        rate_text = f"{self.rate_hz:g} Hz" if self.rate_hz > 0.0 else "every sample"
        self.get_logger().info(
            f"serving {self.topic_namespace}/{{{TOPIC_GRAVITY_JS}, {TOPIC_MASS_MATRIX}, {TOPIC_CORIOLIS_MATRIX}, "
            f"{TOPIC_JACOBIAN}, {TOPIC_MEASURED_CP}}} from {self._topic(TOPIC_MEASURED_JS)}: parameter set "
            f"{self.model.params.name!r}, {rate_text}, frame {self.frame_id!r}"
        )

    def _topic(self, name: str) -> str:
        return f"{self.topic_namespace}/{name}"

    def _on_measured_js(self, msg: JointState) -> None:
        self.samples_received += 1
        try:
            fields = parse_joint_state(msg)
        except JointStateError as exc:
            self.samples_skipped += 1
            self.get_logger().warning(
                f"skipped a malformed {TOPIC_MEASURED_JS} ({self.samples_skipped} so far): {exc}",
                throttle_duration_sec=WARN_THROTTLE_S,
            )
            return
        velocity = fields.get("velocity")
        self._latest = (
            stamp_to_ns(msg.header.stamp),
            fields["position"],
            velocity if velocity is not None else np.zeros(3),
        )
        self._fresh = True
        if self.rate_hz == 0.0:
            self._publish_latest()

    def _on_timer(self) -> None:
        if self._fresh:
            self._publish_latest()

    def _publish_latest(self) -> None:
        stamp_ns, q, qd = self._latest
        self._fresh = False
        model = self.model
        mass, coriolis, gravity = model.dynamics_terms(q, qd)
        position, rotation, jacobian = model.forward_kinematics_and_jacobian(q)
        self._gravity_pub.publish(make_joint_state(stamp_ns, position=q, effort=gravity))
        self._mass_pub.publish(matrix_message(mass))
        self._coriolis_pub.publish(matrix_message(coriolis))
        self._jacobian_pub.publish(matrix_message(jacobian))
        self.samples_published += 1
        if self._pose_pub is None:
            return
        pose = PoseStamped()
        pose.header.stamp = ns_to_stamp(stamp_ns)
        pose.header.frame_id = self.frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
            float(v) for v in position
        )
        orientation = pose.pose.orientation
        orientation.x, orientation.y, orientation.z, orientation.w = (
            pin.Quaternion(rotation).coeffs().tolist()
        )
        self._pose_pub.publish(pose)

    def summary(self) -> str:
        """The counts, one line."""
        return (
            f"{self.samples_received} {TOPIC_MEASURED_JS} samples received, {self.samples_skipped} skipped "
            f"(malformed), {self.samples_published} published"
        )


def main(args: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0, or 2 for a bad parameter)."""
    return run_node(
        "dynamics_node",
        "Serve the console's model over ROS 2.",
        "dynamics",
        DynamicsNode,
        args,
        on_start=lambda node: report("dynamics", say=node.get_logger().info),
    )


if __name__ == "__main__":
    sys.exit(main())
