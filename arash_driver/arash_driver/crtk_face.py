"""The driver node's CRTK endpoints (docs/crtk.md): what a CRTK client (the dVRK's and the
Phantom Omni's ``crtk_python_client``) reads and commands, in the driver's namespace.

- ``operating_state`` (``crtk_msgs/OperatingState``, LATCHED_QOS): ``state`` (DISABLED,
  ENABLED, FAULT, PAUSED), ``is_homed`` (the board streams), ``is_busy`` (a planned move runs),
  header stamp = when published; on every change and after every ``state_command``;
- ``state_command`` (in: ``crtk_msgs/StringStamped``): enable, disable, home, pause, resume,
  through the requests the ``enable``/``disable`` Trigger services make (the core's checks and
  messages; a refusal is logged with its reason);
- ``measured_cp`` (``geometry_msgs/PoseStamped``), ``measured_cv`` (``TwistStamped``),
  ``measured_cf`` (``WrenchStamped``), at ``crtk_rate`` from the newest sample (a thread of its
  own; a slow Python lowers the rate, it never queues), stamped with the sample's stamp, in the
  model's base frame at the tip;
- ``servo_cf`` (in: ``geometry_msgs/WrenchStamped``): the force at the tip mapped to joint
  efforts by the Jacobian transpose, plus the model's gravity (a zero wrench leaves the console
  weightless; moments dropped and counted), submitted as a CRTK effort:
  the core's safety path (clamp, guards, rated cap) as every effort, taken by arrival;
- ``servo_cp`` (in: ``PoseStamped``): the inverse kinematics of the RCM mechanism (checked
  against the forward kinematics; the orientation follows from the position) as one
  ``servo_jp`` (named) for the controller's ``follow`` mode;
- ``move_jp`` (in: ``JointState`` positions, names optional), ``move_cp`` (in: ``PoseStamped``,
  through the inverse kinematics): a move to a goal, carried out by the controller's ``follow``
  mode (its acceleration-limited approach) from the goal streamed on ``servo_jp`` at
  ``crtk_rate``; ``is_busy`` from the goal's arrival until the measured joints are within
  ``crtk_move_tolerance`` of it and at rest, or ``crtk_move_timeout`` passed (logged), or the
  console left ENABLED.

The maths is :mod:`arash_dynamics.crtk`'s; this class only moves messages.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from crtk_msgs.msg import OperatingState, StringStamped
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from sensor_msgs.msg import JointState
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from arash_dynamics.crtk import (
    CrtkCommandError,
    crtk_operating_state,
    estimated_tip_force,
    inverse_kinematics_checked,
    state_command_request,
    tip_state,
    wrench_to_effort,
)
from arash_dynamics.model import ConsoleModel, ModelInputError, WorkspaceError
from arash_dynamics.ros_common import (
    LATCHED_QOS,
    MODEL_QOS,
    STREAM_QOS,
    TOPIC_MEASURED_CP,
    TOPIC_OPERATING_STATE,
    TOPIC_SERVO_JP,
    JointStateError,
    make_joint_state,
    ns_to_stamp,
    parse_joint_state,
    stamp_to_ns,
)
from arash_dynamics.urdf import BASE_FRAME

from . import _native

TOPIC_STATE_COMMAND = "state_command"
TOPIC_MEASURED_CV = "measured_cv"
TOPIC_MEASURED_CF = "measured_cf"
TOPIC_SERVO_CF = "servo_cf"
TOPIC_SERVO_CP = "servo_cp"
TOPIC_MOVE_JP = "move_jp"
TOPIC_MOVE_CP = "move_cp"

#: state_command: reliable and VOLATILE, whatever the client offers (CRTK clients latch it): a
#: driver that starts must never replay an old ``enable``.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: Frames a servo_cf wrench may be given in ("" reads as the base frame).
WRENCH_FRAMES = ("", BASE_FRAME)


class CrtkFace:
    """The CRTK endpoints of one driver node (module docstring).

    Args:
        node: the driver node (publishers, subscriptions and its logger).
        core: the native core (``submit_effort``, ``take_samples``, ``operating_state``).
        settings: the driver's settings (``crtk_rate``, ``model_params``).
        ring: a sample consumer ring of the core for the measured_* thread (-1: none).

    Raises:
        ParameterSetError, ConfigError: the model cannot be built.
    """

    def __init__(self, node: Any, core: Any, settings: Any, ring: int):
        self._node = node
        self._core = core
        self._ring = ring
        self._rate = float(settings.crtk_rate)
        # Two models: Pinocchio's data is not shared between the executor (servo_cf) and the
        # measured_* thread.
        self._model_servo = ConsoleModel.load(settings.model_params)
        self._model_measured = self._model_servo.copy()
        self._lock = threading.Lock()
        self._core_state = core.operating_state
        self._paused = False
        self._busy = False
        self._latest_q: np.ndarray | None = None  # newest position the measured thread saw
        self._move_tolerance = np.asarray(settings.crtk_move_tolerance, dtype=float)
        self._move_timeout = float(settings.crtk_move_timeout)
        self._move: tuple[np.ndarray, float] | None = None  # (goal, monotonic start) of a move
        self.moments_dropped = 0  # servo_cf messages whose moment was dropped
        self.wrenches_rejected = 0  # servo_cf messages refused (frame, NaN)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pub_state = node.create_publisher(OperatingState, TOPIC_OPERATING_STATE, LATCHED_QOS)
        self._pub_cp = node.create_publisher(PoseStamped, TOPIC_MEASURED_CP, MODEL_QOS)
        self._pub_cv = node.create_publisher(TwistStamped, TOPIC_MEASURED_CV, MODEL_QOS)
        self._pub_cf = node.create_publisher(WrenchStamped, TOPIC_MEASURED_CF, MODEL_QOS)
        self._pub_servo_jp = node.create_publisher(JointState, TOPIC_SERVO_JP, STREAM_QOS)
        self.entities = [
            self._pub_state,
            self._pub_cp,
            self._pub_cv,
            self._pub_cf,
            self._pub_servo_jp,
            node.create_subscription(
                StringStamped, TOPIC_STATE_COMMAND, self._on_state_command, COMMAND_QOS
            ),
            node.create_subscription(PoseStamped, TOPIC_SERVO_CP, self._on_servo_cp, STREAM_QOS),
            node.create_subscription(JointState, TOPIC_MOVE_JP, self._on_move_jp, COMMAND_QOS),
            node.create_subscription(PoseStamped, TOPIC_MOVE_CP, self._on_move_cp, COMMAND_QOS),
        ]
        if not core.has_controller:  # the in-core controller owns the efforts
            self.entities.append(
                node.create_subscription(
                    WrenchStamped, TOPIC_SERVO_CF, self._on_servo_cf, STREAM_QOS
                )
            )

    # ------------------------------------------------------------------ life
    def start(self) -> None:
        """Publish the first operating_state and start the measured_* thread."""
        self.publish_state()
        if self._ring >= 0 and self._rate > 0.0:
            self._thread = threading.Thread(
                target=self._measured_loop, name="arash-driver-crtk", daemon=True
            )
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(2.0)
        self._thread = None

    # ------------------------------------------------------------------ operating state
    def on_core_state(self, state: str) -> None:
        """The core's operating state changed (the driver's event thread)."""
        with self._lock:
            self._core_state = state
            if state != "DISABLED":
                self._paused = False
            if state != "ENABLED" and self._move is not None:
                self._move = None  # a move ends when the amplifiers go off
                self._busy = False
        self.publish_state()

    def set_busy(self, busy: bool) -> None:
        """A planned move started (True) or ended."""
        with self._lock:
            changed = busy != self._busy
            self._busy = busy
        if changed:
            self.publish_state()

    def operating_state(self) -> OperatingState:
        """The message ``operating_state`` carries now."""
        with self._lock:
            core_state, paused, busy = self._core_state, self._paused, self._busy
        crtk = crtk_operating_state(
            core_state, paused=paused, homed=bool(self._core.link_up), busy=busy
        )
        msg = OperatingState(state=crtk.state, is_homed=crtk.is_homed, is_busy=crtk.is_busy)
        msg.header.stamp = self._node.get_clock().now().to_msg()
        return msg

    def publish_state(self) -> None:
        if self._node.context.ok():
            self._pub_state.publish(self.operating_state())

    def _on_state_command(self, msg: StringStamped) -> None:
        command = msg.string
        try:
            request = state_command_request(command)
        except CrtkCommandError as exc:
            self._node.get_logger().warning(f"state_command: {exc}")
            self.publish_state()  # a waiting client reads the state as it is
            return
        if request == "home":
            # Homed whenever the board streams (protocol.md rule 6): no motion.
            if not self._core.link_up:
                self._node.get_logger().warning(
                    "state_command home: no STATE from the board, the console reads not homed"
                )
        else:
            kind = (
                _native.RequestKind.ENABLE if request == "enable" else _native.RequestKind.DISABLE
            )
            ok, message = self._node.request(kind)
            if not ok:
                self._node.get_logger().warning(f"state_command {command} refused: {message}")
            elif command == "pause" and self._core.operating_state == "DISABLED":
                with self._lock:
                    self._paused = True
            else:
                with self._lock:
                    self._paused = False
            self._node.get_logger().info(f"state_command {command}: {message}")
        with self._lock:
            self._core_state = self._core.operating_state
        self.publish_state()

    # ------------------------------------------------------------------ servo_cf
    def _on_servo_cf(self, msg: WrenchStamped) -> None:
        q = self._latest_q
        force = msg.wrench.force
        moment = msg.wrench.torque
        error = ""
        effort = np.zeros(3)
        if msg.header.frame_id not in WRENCH_FRAMES:
            error = (
                f"servo_cf in frame {msg.header.frame_id!r}: the console takes wrenches in "
                f"{BASE_FRAME!r} (or an empty frame_id)"
            )
        elif q is None:
            error = "servo_cf before the first measurement"
        else:
            try:
                mapped = wrench_to_effort(
                    self._model_servo,
                    q,
                    (force.x, force.y, force.z),
                    (moment.x, moment.y, moment.z),
                    compensate_gravity=True,
                )
                effort = mapped.effort
                if mapped.moment_dropped:
                    self.moments_dropped += 1
                    self._node.get_logger().warning(
                        "servo_cf: a 3-DOF RCM console renders no moment at the tip: dropped "
                        f"({self.moments_dropped} so far)",
                        throttle_duration_sec=1.0,
                    )
            except ModelInputError as exc:
                error = f"servo_cf: {exc}"
        if error:
            self.wrenches_rejected += 1
        if not self._core.submit_effort(
            stamp_to_ns(msg.header.stamp),
            tuple(float(v) for v in effort),
            error,
            by_arrival=True,
        ):
            self._node.get_logger().error(
                "servo_cf: the core's effort queue is full; effort dropped",
                throttle_duration_sec=1.0,
            )

    # ------------------------------------------------------------------ servo_cp, move_jp/cp
    def _joints_of_pose(self, msg: PoseStamped, what: str) -> np.ndarray | None:
        """The inverse kinematics of a pose in the base frame (None, logged, if refused)."""
        if msg.header.frame_id not in WRENCH_FRAMES:
            self._node.get_logger().warning(
                f"{what} in frame {msg.header.frame_id!r} refused: poses are in {BASE_FRAME!r}",
                throttle_duration_sec=1.0,
            )
            return None
        p = msg.pose.position
        try:
            return inverse_kinematics_checked(
                self._model_servo,
                (p.x, p.y, p.z),
                reference=None if self._latest_q is None else self._latest_q[:2],
            )
        except (WorkspaceError, CrtkCommandError, ModelInputError) as exc:
            self._node.get_logger().warning(f"{what} refused: {exc}", throttle_duration_sec=1.0)
            return None

    def _servo_jp(self, q: np.ndarray) -> None:
        self._pub_servo_jp.publish(
            make_joint_state(self._node.get_clock().now().nanoseconds, position=q)
        )

    def _on_servo_cp(self, msg: PoseStamped) -> None:
        q = self._joints_of_pose(msg, "servo_cp")
        if q is not None:
            self._servo_jp(q)

    def _on_move_jp(self, msg: JointState) -> None:
        try:
            goal = parse_joint_state(msg, require=("position",), allow_unnamed=True)["position"]
            self._model_servo.check_workspace(goal, what="move_jp goal")
        except (JointStateError, WorkspaceError) as exc:
            self._node.get_logger().warning(f"move_jp refused: {exc}")
            self.publish_state()
            return
        self.start_move(goal)

    def _on_move_cp(self, msg: PoseStamped) -> None:
        goal = self._joints_of_pose(msg, "move_cp")
        if goal is None:
            self.publish_state()
            return
        self.start_move(goal)

    def start_move(self, goal: np.ndarray) -> None:
        """A move to ``goal`` [rad, rad, m]; refused unless ENABLED."""
        if self._core.operating_state != "ENABLED":
            self._node.get_logger().warning(
                f"move refused: the console is {self._core.operating_state}, not ENABLED"
            )
            self.publish_state()
            return
        with self._lock:
            self._move = (np.asarray(goal, dtype=float), time.monotonic())
            self._busy = True
        self._node.get_logger().info(f"move to {np.round(goal, 6).tolist()}: busy")
        self._servo_jp(goal)
        self.publish_state()

    def _step_move(self, q: np.ndarray, qd: np.ndarray) -> None:
        """One cycle of a move: stream its goal; done at the goal at rest, or timed out."""
        with self._lock:
            move = self._move
        if move is None:
            return
        goal, started = move
        reached = bool(
            np.all(np.abs(q - goal) <= self._move_tolerance)
            and np.all(np.abs(qd) <= 10.0 * self._move_tolerance)
        )
        timed_out = time.monotonic() - started > self._move_timeout
        if not (reached or timed_out):
            self._servo_jp(goal)
            return
        with self._lock:
            if self._move is not move:
                return
            self._move = None
            self._busy = False
        if timed_out and not reached:
            self._node.get_logger().warning(
                f"move to {np.round(goal, 6).tolist()} not reached within crtk_move_timeout "
                f"{self._move_timeout:g} s (at {np.round(q, 6).tolist()}): is the controller in "
                "follow mode? not busy any more"
            )
        else:
            self._node.get_logger().info(f"move reached {np.round(goal, 6).tolist()}")
        self.publish_state()

    # ------------------------------------------------------------------ measured_*
    def _measured_loop(self) -> None:
        period = 1.0 / self._rate
        core = self._core
        homed = None
        while not self._stop.wait(period):
            if bool(core.link_up) != homed:  # is_homed follows the stream
                homed = bool(core.link_up)
                self.publish_state()
            batch = core.take_samples(self._ring, 4096, 0.0)
            if len(batch) == 0:
                continue
            try:
                self._publish_measured(batch)
            except Exception as exc:  # noqa: BLE001 - e.g. RCLError: the context shut down under us
                if not self._node.context.ok():
                    return
                self._node.get_logger().error(
                    f"measured_cp: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0
                )

    def _publish_measured(self, batch: Any) -> None:
        q = np.array(batch.position[-1], dtype=float)
        qd = np.array(batch.velocity[-1], dtype=float)
        effort = np.array(batch.effort[-1], dtype=float)
        stamp = ns_to_stamp(int(batch.stamp_ns[-1]))
        self._latest_q = q
        self._step_move(q, qd)
        model = self._model_measured
        tip = tip_state(model, q, qd)
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, BASE_FRAME
        p = pose.pose.position
        p.x, p.y, p.z = (float(v) for v in tip.position)
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = tip.quaternion
        twist = TwistStamped()
        twist.header.stamp, twist.header.frame_id = stamp, BASE_FRAME
        twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = (
            float(v) for v in tip.linear_velocity
        )
        twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = (
            float(v) for v in tip.angular_velocity
        )
        wrench = WrenchStamped()
        wrench.header.stamp, wrench.header.frame_id = stamp, BASE_FRAME
        force = estimated_tip_force(model, q, qd, effort)
        wrench.wrench.force.x, wrench.wrench.force.y, wrench.wrench.force.z = (
            float(v) for v in force
        )
        if not self._node.context.ok():
            return
        self._pub_cp.publish(pose)
        self._pub_cv.publish(twist)
        self._pub_cf.publish(wrench)
