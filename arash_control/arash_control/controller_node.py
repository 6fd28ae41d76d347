"""The controller node: measured_js in, servo_jf and setpoint_js out, one effort per sample.

``python -m arash_control.controller_node --ros-args -r __ns:=/arash -p mode:=track
-p trajectory:=tracking`` (entry point ``controller_node``; launcher ``ros_ws/controller_node.sh``).

Topics (in the node's namespace; ``/arash`` when that is the root), all ``sensor_msgs/JointState``
with names ``phi, psi, d`` unless said otherwise:

- subscribes ``measured_js`` (``STREAM_QOS``; position and velocity required), unless the node is
  built with ``subscribe_measured=False`` (in-process use: call :meth:`ControllerNode.on_sample`);
- subscribes ``operating_state`` (``crtk_msgs/OperatingState``, ``LATCHED_QOS``): the
  controller commands only while its ``state`` reads ``ENABLED``;
- subscribes ``servo_jp`` (``STREAM_QOS``; position, optional velocity; without names, as a
  CRTK client sends it, in ``phi, psi, d`` order): the stream ``follow`` tracks;
- publishes ``servo_jf`` (``STREAM_PUBLISHER_QOS``): effort [N m, N m, N], ``header.stamp`` = the stamp of
  the ``measured_js`` it was computed from; one per sample while commanding, none otherwise;
- publishes ``setpoint_js`` (``STREAM_PUBLISHER_QOS``): desired position and velocity, ``header.stamp`` =
  the sample time the setpoint is for (the same sample's stamp); the desired acceleration is not
  published (JointState has no field for it). Not published in ``gravity`` mode (no setpoint).

Parameters (``ros2 param set /arash/controller mode track``):

- ``mode`` (``disabled``, ``gravity``, ``hold``, ``track``, ``follow``), ``trajectory``
  (``tracking``, ``validation``, ``cross_validation``, ``excitation``), ``trajectory_omega``
  (rad/s for the sinusoids with one frequency; 0 = the config's), ``control_law`` (``idc``,
  ``slotine_li``), ``gain_set`` ("" = the law's default), ``friction_feedforward`` (bool): all
  switchable at run time, bumpless; an invalid value or a trajectory beyond the limits is
  rejected with the reason in the ``SetParametersResult``;
- ``position_estimate`` (read-only, default control.yaml's ``count_centre``): where in an
  encoder count the controller takes the joint (``count_edge``: as measured);
- ``model_params`` (``cad``, ``identified`` or a file; read-only), ``subscribe_measured``
  (read-only); the controller is always the native one (:mod:`arash_control.control.controller`: its
  Python oracle cannot be switched on here);
  ``native_loop`` (read-only, default true): measured_js is taken,
  stepped and answered with servo_jf/setpoint_js by a native thread over rcl
  (``_native.dds.ControllerLoop``) that never takes the GIL; false: by the rclpy executor;
  ``measured_best_effort`` (read-only, default true): that thread's measured_js reader is
  BEST_EFFORT, so a lost sample is skipped, not waited for (false: RELIABLE, for lock-step).

At start-up a refused trajectory leaves the node running in the config's ``fallback_mode``
(``hold``; the ``mode`` parameter then says so) with the reason logged; an unknown mode, law or
gain set ends the node with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import sys
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from crtk_msgs.msg import OperatingState


from arash_dynamics import placement
from arash_dynamics.config import ConfigError, check_number
from arash_dynamics.model import ConsoleModel
from arash_dynamics.ros_common import (
    histogram_percentiles_us,
    raise_dds_threads,
    hand_over_gil_often,
    EXECUTOR_NAMES,
    make_executor,
    spin,
    DEFAULT_NAMESPACE,
    LATCHED_QOS,
    STATE_DISABLED,
    STREAM_PUBLISHER_QOS,
    STREAM_QOS,
    TOPIC_MEASURED_JS,
    TOPIC_MEASURED_JS_CONTROL,
    TOPIC_OPERATING_STATE,
    TOPIC_SERVO_JF,
    TOPIC_SERVO_JP,
    TOPIC_SETPOINT_JS,
    JointStateError,
    ThrottledLog,
    log_line,
    make_joint_state,
    parse_joint_state,
    qos_with_depth,
    set_thread_priority,
    stamp_to_ns,
)

from arash_driver import _native

from .control.controller_config import (
    POSITION_ESTIMATES,
    ControllerError,
    ControllerSettings,
    Sample,
)
from .control.trajectories import TrajectorySample
from .control.controller import InCoreController, NativeController, Sender
from .training.coupling import CouplingConfig
from arash_driver.run_log import ControllerLog

#: Seconds between two log lines of the same reason.
LOG_THROTTLE_S = 1.0
#: Control-step durations kept for the timing summary.
TIMING_WINDOW = 20000


class ControllerNode(Node):
    """Thin ROS 2 shell around the controller (native by default; module docstring)."""

    def __init__(
        self,
        *,
        subscribe_measured: bool | None = None,
        node_name: str = "controller",
        in_core: tuple[Sender, Callable[[Any, Any], bool]] | None = None,
        loop_priority: int | None = None,
        **kwargs,
    ):
        """Declare the parameters, build the model and the core, create the topics.

        Args:
            subscribe_measured: False for in-process use (the caller feeds :meth:`on_sample`);
                None: the ``subscribe_measured`` parameter (default true).
            node_name: the node's name; other keyword arguments go to ``rclpy.node.Node``.
            in_core: ``(send, follow)``: the controller runs inside the driver's real-time core
                (console_node): this node only checks and forwards requests
                (:class:`~arash_control.control.controller.InCoreController`); the driver
                publishes servo_jf and setpoint_js. ``send`` is ``DriverNode.control``,
                ``follow`` the core's ``submit_follow``.
            loop_priority: SCHED_FIFO priority of the native loop's thread (0: normal; None:
                control.yaml's ``loop_priority``; a refusal is logged and the loop runs on).

        Raises:
            ConfigError: a malformed configuration or an unknown parameter set.
            ControllerError: an unknown mode, law or gain set.
        """
        super().__init__(node_name, **kwargs)
        settings = ControllerSettings.load()
        #: SCHED_FIFO priority of the native loop (and main's DDS threads).
        self.loop_priority = (
            settings.loop_priority if loop_priority is None else int(loop_priority)
        )

        def declare(name, default, description, **extra):
            return self.declare_parameter(
                name, default, ParameterDescriptor(description=description, **extra)
            ).value

        mode = declare(
            "mode", settings.default_mode, "disabled | gravity | hold | track | follow | couple"
        )
        coupling_role = str(
            declare(
                "coupling_role",
                "none",
                "dual-user training: none | trainer | trainee (couple mode needs one)",
                read_only=True,
            )
        )
        coupling = CouplingConfig.load() if coupling_role != "none" else None
        authority = declare(
            "authority",
            1.0 if coupling is None else coupling.authority_initial,
            "couple mode: the trainer's authority a in [0, 1] (1: the trainer leads), ramped",
        )
        declare(
            "authority_ramp_time",
            1.0 if coupling is None else coupling.ramp_time,
            "s: an authority change ramps linearly over this long",
        )
        trajectory = declare(
            "trajectory",
            settings.default_trajectory,
            "tracking | validation | cross_validation | excitation",
        )
        omega = declare(
            "trajectory_omega",
            0.0,
            "rad/s of a one-frequency sinusoid; 0 = the config's",
            dynamic_typing=True,
        )
        law = declare("control_law", settings.default_law, "idc | slotine_li")
        gain_set = declare(
            "gain_set", "", "gain set of config/control.yaml; empty = the law's default"
        )
        feedforward = declare(
            "friction_feedforward", settings.feedforward_enabled, "joint-loss feed-forward on/off"
        )
        model_params = declare(
            "model_params",
            "cad",
            "controller model: cad, identified or a parameter file",
            read_only=True,
        )
        position_estimate = str(
            declare(
                "position_estimate",
                settings.position_estimate,
                "where in an encoder count the joint is taken: count_centre (q + half a count; "
                "the encoders truncate) | count_edge (q as measured)",
                read_only=True,
            )
        )
        if position_estimate not in POSITION_ESTIMATES:
            raise ConfigError(
                f"parameter position_estimate must be one of {', '.join(POSITION_ESTIMATES)}, "
                f"got {position_estimate!r}"
            )
        settings = dataclasses.replace(settings, position_estimate=position_estimate)
        self._settings = settings
        subscribe = declare(
            "subscribe_measured",
            True if subscribe_measured is None else bool(subscribe_measured),
            "subscribe measured_js (false: in-process on_sample)",
            read_only=True,
        )
        native_loop = bool(
            declare(
                "native_loop",
                True,
                "measured_js -> servo_jf in a native thread (rcl, no GIL); "
                "false: in the rclpy executor",
                read_only=True,
            )
        )
        self._control_stream = bool(
            declare(
                "control_stream",
                True,
                "native loop: take the driver's control/measured_js (a writer no other reader "
                "joins) beside measured_js, whichever copy of a sample comes first",
                read_only=True,
            )
        )
        self._measured_best_effort = bool(
            declare(
                "measured_best_effort",
                True,
                "native loop: a BEST_EFFORT measured_js reader (no wait for a repair of a "
                "lost sample); false: RELIABLE, for lock-step runs where every sample must be answered",
                read_only=True,
            )
        )
        self._future_tolerance = check_number(
            declare(
                "future_stamp_tolerance",
                settings.future_stamp_tolerance,
                "a measured_js stamped more than this after this host's clock is from the future: "
                "dropped, counted, logged, never the newest stamp [s]",
                read_only=True,
            ),
            "parameter future_stamp_tolerance",
            positive=True,
        )
        self._lockstep = bool(
            declare(
                "lockstep",
                False,
                "the samples come from a lock-step board (the driver's lockstep): their stamps are "
                "its emulated time, ahead of the wall clock, so none is judged from the future",
                read_only=True,
            )
        )
        if subscribe_measured is not None and bool(subscribe) != bool(subscribe_measured):
            self.get_logger().warning(
                f"subscribe_measured:={subscribe} overridden by the constructor: {subscribe_measured}"
            )
            subscribe = bool(subscribe_measured)
        self._throttle = ThrottledLog(LOG_THROTTLE_S)
        self._lock = threading.Lock()
        self.model = ConsoleModel.load(str(model_params))
        choices = dict(
            model=self.model,
            settings=settings,
            mode=mode,
            law=law,
            gain_set=gain_set or None,
            trajectory=trajectory,
            trajectory_omega=self._omega_value(omega),
            friction_feedforward=feedforward,
            report=self._report,
        )
        if coupling_role != "none":
            choices["coupling_role"] = coupling_role
            # the parameter's value (a params file may set it) is the one the core starts with
            choices["coupling_authority"] = check_number(authority, "parameter authority")
            if not 0.0 <= authority <= 1.0:
                raise ConfigError(f"parameter authority must be in [0, 1], got {authority!r}")
        self.in_core = in_core is not None
        #: A :class:`~arash_control.run_log.ControllerLog` of every sample (main's --sample-log).
        self.controller_log: ControllerLog | None = None
        #: The native measured_js -> servo_jf thread (``_native.dds.ControllerLoop``), or None.
        self.loop: Any = None
        if in_core is not None:
            engine = "in-core (native)"
            subscribe = False
            self.core = InCoreController(send=in_core[0], follow=in_core[1], **choices)
        elif native_loop and bool(subscribe):
            engine = "native loop"
            self.core = InCoreController(
                send=self._loop_control, follow=self._loop_follow, **choices
            )
        else:
            engine = "native"
            self.core = NativeController(**choices)
        if self.core.mode != mode:  # refused at start-up: the parameter tells the mode it runs
            self.set_parameters([Parameter("mode", value=self.core.mode)])

        namespace = self.get_namespace()
        self.topic_namespace = DEFAULT_NAMESPACE if namespace == "/" else namespace
        self._operating_state = STATE_DISABLED
        self._last_stamp_ns = 0
        self._last_sample_wall = None
        self.last_setpoint = None  # TrajectorySample of the last sample (None: no setpoint)
        self.last_effort = None  # effort of the last sample (None: not commanding)
        self.last_segment = ""
        self.samples = 0
        self.commands = 0
        self.skipped = 0
        self.future_stamps = 0  # measured_js stamped from the future (dropped)
        self.step_durations: deque[float] = deque(maxlen=TIMING_WINDOW)
        control = MutuallyExclusiveCallbackGroup()  # the 1 kHz path, apart from parameter services
        if engine == "native loop":
            self.loop = self._start_loop()
        elif not self.in_core:  # in the core, the driver publishes them
            self._servo_jf_pub = self.create_publisher(
                JointState, self._topic(TOPIC_SERVO_JF), STREAM_PUBLISHER_QOS
            )
            self._setpoint_pub = self.create_publisher(
                JointState, self._topic(TOPIC_SETPOINT_JS), STREAM_PUBLISHER_QOS
            )
        self.create_subscription(
            OperatingState,
            self._topic(TOPIC_OPERATING_STATE),
            self._on_operating_state,
            LATCHED_QOS,
            callback_group=control,
        )
        self.create_subscription(
            JointState,
            self._topic(TOPIC_SERVO_JP),
            self._on_servo_jp,
            STREAM_QOS,
            callback_group=control,
        )
        self.subscribe_measured = bool(subscribe)
        if self.subscribe_measured and self.loop is None:
            # The newest sample only: a controller that fell behind computes from the newest
            # measurement and drops the backlog (the driver uses efforts at most
            # max_command_age samples old).
            self.create_subscription(
                JointState,
                self._topic(TOPIC_MEASURED_JS),
                self._on_measured_js,
                qos_with_depth(STREAM_QOS, 1),
                callback_group=control,
            )
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(0.1, self._on_timer)
        source = (
            self._topic(TOPIC_MEASURED_JS)
            if self.subscribe_measured
            else "the driver's real-time core"
            if self.in_core
            else "on_sample() (in-process)"
        )
        self.get_logger().info(
            f"{engine} controller on {source}: mode {self.core.mode}, law {self.core.law.name}/{self.core.law.gain_set}, "
            f"trajectory {trajectory!r}, model {self.model.params.name!r}, friction feed-forward "
            f"{'on' if self.core.feedforward_enabled else 'off'}; publishes {self._topic(TOPIC_SERVO_JF)}, "
            f"{self._topic(TOPIC_SETPOINT_JS)}"
        )
        self._flush_log()

    def _topic(self, name: str) -> str:
        return f"{self.topic_namespace}/{name}"

    # ---------------------------------------------------------------- the native loop
    def _start_loop(self) -> Any:
        """The measured_js -> servo_jf thread on this node's rcl handle (same topics and QoS)."""
        config = _native.dds.ControllerLoopConfig()
        config.node = self.handle.pointer
        config.context = self.context.handle.pointer
        config.measured_topic = self._topic(TOPIC_MEASURED_JS)
        if self._control_stream:
            config.control_topic = self._topic(TOPIC_MEASURED_JS_CONTROL)
        config.servo_topic = self._topic(TOPIC_SERVO_JF)
        config.setpoint_topic = self._topic(TOPIC_SETPOINT_JS)
        config.history = STREAM_PUBLISHER_QOS.depth
        config.measured_depth = 1  # the newest sample only, as the executor path subscribes
        config.measured_reliable = not self._measured_best_effort
        config.future_tolerance = self._future_tolerance
        config.lockstep = self._lockstep
        config.priority = self.loop_priority
        loop = _native.dds.ControllerLoop(config, *self.core.core_arguments())
        loop.keep_steps(True)
        loop.start()  # returns once the thread's set-up is known
        refused = loop.thread_setup_refusals()
        if refused:
            self.get_logger().warning(
                f"controller loop thread: {refused}; running with what was granted"
            )
        self._loop_samples = (0, time.monotonic())
        return loop

    def _loop_control(self, request: Any, check_only: bool) -> tuple[bool, str]:
        if self.loop is None:
            return False, "the controller loop is not running"
        return self.loop.control(request, check_only, 2.0)

    def _loop_follow(self, position, velocity) -> bool:
        return self.loop is not None and self.loop.submit_follow(position, velocity)

    def _poll_loop(self) -> None:
        """Counters, reports and controller-log rows of the native loop (the 10 Hz timer)."""
        loop = self.loop
        try:
            for level, key, text in loop.take_reports():
                self._report(level, key, text)
        except Exception as exc:  # noqa: BLE001 - one bad report must not end the node's timer
            self.get_logger().error(
                f"native loop report: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0
            )
        if self.controller_log is not None:
            for (
                stamp,
                commanding,
                has_setpoint,
                segment,
                effort,
                position,
                velocity,
            ) in loop.take_steps():
                setpoint = (
                    TrajectorySample(np.array(position), np.array(velocity), np.zeros(3))
                    if has_setpoint
                    else None
                )
                self.controller_log.append(
                    stamp,
                    setpoint,
                    effort if commanding else None,
                    self.core.segment_name(segment),
                )
        stats = loop.stats()
        self.samples, self.commands, self.skipped, self.future_stamps = (
            stats["samples"],
            stats["commands"],
            stats["malformed"],
            stats["future_stamps"],
        )
        self._last_stamp_ns = stats["last_stamp_ns"]
        self.core.commanding = stats["commanding"]
        self.core.segment = self.core.segment_name(stats["segment"])
        count, since = self._loop_samples
        if self.samples != count:
            self._loop_samples = (self.samples, time.monotonic())
        elif self.core.commanding and time.monotonic() - since > self._settings.max_sample_gap:
            self._report(
                "warn",
                "stale_measured",
                f"no {TOPIC_MEASURED_JS} for {time.monotonic() - since:.2f} s (wall clock)",
            )

    def destroy_node(self) -> None:
        """The native loop's rcl entities go first: they live on this node."""
        if self.loop is not None:
            self.loop.close()
        super().destroy_node()

    @staticmethod
    def _omega_value(value) -> float | None:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value < 0
        ):
            raise ControllerError(
                f"parameter trajectory_omega must be a number >= 0 (0 = the config's), got {value!r}"
            )
        return float(value) if value > 0 else None

    # ---------------------------------------------------------------- logging
    def _report(self, level: str, key: str, text: str) -> None:
        self._throttle.log(level, key, text, time.monotonic_ns())

    def _flush_log(self) -> None:
        for level, text in self._throttle.drain():
            log_line(self, level if level in ("error", "warn") else "info", text)

    # ---------------------------------------------------------------- the control path
    def on_sample(self, sample) -> np.ndarray | None:
        """One control cycle: compute, publish ``servo_jf`` and ``setpoint_js``, return the effort.

        ``sample`` has ``stamp_ns`` (int), ``position`` (3,), ``velocity`` (3,) and
        ``operating_state`` (str). Returns the effort (3,) [N m, N m, N] or None (not commanding).
        Thread-safe (one lock with the parameter changes).
        """
        effort = self.compute(sample)
        self.publish_last(sample.stamp_ns)
        if self.controller_log is not None:
            self.controller_log.append(
                sample.stamp_ns, self.last_setpoint, effort, self.last_segment
            )
        return effort

    def compute(self, sample) -> np.ndarray | None:
        """The control law only (no publishing): the in-process 1 kHz path calls this, has the
        driver send the COMMAND, and only then calls :meth:`publish_last` (off the critical path)."""
        started = time.perf_counter()
        with self._lock:
            effort = self.core.step(sample)
            setpoint = self.core.setpoint
            self.last_segment = self.core.segment
        self.last_setpoint = setpoint  # read by an in-process sample log (console_node)
        self.last_effort = effort
        self.samples += 1
        self._last_stamp_ns = int(sample.stamp_ns)
        self._last_sample_wall = time.monotonic()
        self.step_durations.append(time.perf_counter() - started)
        return effort

    def observe(self, batch) -> None:
        """In the core: follow the controller through the core's sample records (counts,
        segment, the last stamp for follow targets)."""
        count = len(batch)
        if count == 0:
            return
        self.core.observe(batch)
        self.samples += count
        self.commands += int(np.count_nonzero(batch.commanding))
        self._last_stamp_ns = int(batch.stamp_ns[-1])

    def report_from_core(self, level: str, text: str) -> None:
        """A report of the in-core controller (already throttled by the core)."""
        self._report(level, text[:40], text)

    def publish_last(self, stamp_ns: int) -> None:
        """Publish ``servo_jf`` and ``setpoint_js`` of the last :meth:`compute` (if it commanded)."""
        self.publish_command(stamp_ns, self.last_effort, self.last_setpoint)

    def publish_command(self, stamp_ns: int, effort, setpoint) -> None:
        """Publish ``servo_jf`` (``effort``; nothing if None) and ``setpoint_js`` for a sample."""
        if effort is not None:
            # Counted first: a SIGINT (KeyboardInterrupt) between a publish and the count would
            # leave a published command uncounted in the exit summary.
            self.commands += 1
            self._servo_jf_pub.publish(make_joint_state(stamp_ns, effort=effort))
            if setpoint is not None:
                self._setpoint_pub.publish(
                    make_joint_state(stamp_ns, position=setpoint.q, velocity=setpoint.qd)
                )
        if self._throttle.pending:
            self._flush_log()

    def _on_measured_js(self, msg: JointState) -> None:
        try:
            fields = parse_joint_state(msg, require=("position", "velocity"))
        except JointStateError as exc:
            self.skipped += 1
            with self._lock:
                self.core.stop(f"malformed {TOPIC_MEASURED_JS}")
            self._report(
                "error",
                "bad_measured_js",
                f"malformed {TOPIC_MEASURED_JS} ({self.skipped} so far): {exc}; not commanding",
            )
            self._flush_log()
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        now_ns = time.time_ns()
        if not self._lockstep and _native.control.stamp_from_future(
            stamp_ns, now_ns, self._future_tolerance
        ):
            # the native loop's rule (control::stamp_from_future): never the newest stamp
            self.future_stamps += 1
            self._report(
                "warn",
                "future_stamp",
                f"{TOPIC_MEASURED_JS} stamped {(stamp_ns - now_ns) * 1e-9:.6g} s after this host's "
                f"clock (future_stamp_tolerance {self._future_tolerance:g} s): dropped, never the "
                f"newest stamp ({self.future_stamps} so far)",
            )
            self._flush_log()
            return
        self.on_sample(
            Sample(stamp_ns, fields["position"], fields["velocity"], self._operating_state)
        )

    def _on_operating_state(self, msg: OperatingState) -> None:
        state = msg.state
        if self.loop is not None:
            self.loop.set_operating_state(state)
        if state != self._operating_state:
            self.get_logger().info(f"console {state} (was {self._operating_state})")
        self._operating_state = state

    def _on_servo_jp(self, msg: JointState) -> None:
        try:
            fields = parse_joint_state(msg, require=("position",), allow_unnamed=True)
            with self._lock:
                self.core.set_follow_target(
                    fields["position"], fields.get("velocity"), self._last_stamp_ns
                )
        except (JointStateError, ControllerError) as exc:
            self._report("warn", "bad_servo_jp", f"malformed {TOPIC_SERVO_JP} ignored: {exc}")
            self._flush_log()

    def _on_timer(self) -> None:
        if self.loop is not None:
            self._poll_loop()
            self._flush_log()
            return
        # Only a report: a gap is handled on the samples' own clock by the core (a lock-step
        # emulator pauses the wall clock's meaning), and the driver zeroes an uncommanded console.
        gap = None if self._last_sample_wall is None else time.monotonic() - self._last_sample_wall
        if (
            not self.in_core
            and gap is not None
            and gap > self._settings.max_sample_gap
            and self.core.commanding
        ):
            self._report(
                "warn", "stale_measured", f"no {TOPIC_MEASURED_JS} for {gap:.2f} s (wall clock)"
            )
        self._flush_log()

    # ---------------------------------------------------------------- parameters
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        core = self.core
        try:
            prepared = None
            if "trajectory" in changes or "trajectory_omega" in changes:
                name = str(changes.get("trajectory", self.get_parameter("trajectory").value))
                omega = self._omega_value(
                    changes.get("trajectory_omega", self.get_parameter("trajectory_omega").value)
                )
                prepared = core.prepare_trajectory(name, omega)  # the slow check, outside the lock
            with self._lock:
                law = None
                if "control_law" in changes or "gain_set" in changes:
                    law_name = str(
                        changes.get("control_law", self.get_parameter("control_law").value)
                    )
                    gains = (
                        str(changes.get("gain_set", self.get_parameter("gain_set").value)) or None
                    )
                    law = core.check_law(law_name, gains)
                mode = str(changes["mode"]) if "mode" in changes else None
                if mode is not None:
                    core.check_mode(mode, prepared)
                elif prepared is not None and core.mode == "track":
                    core.check_mode("track", prepared)
                # everything is valid: apply
                if prepared is not None:
                    core.set_trajectory(prepared)
                if law is not None:
                    core.set_law(law.name, law.gain_set)
                if "friction_feedforward" in changes:
                    core.set_friction_feedforward(bool(changes["friction_feedforward"]))
                if "authority" in changes or "authority_ramp_time" in changes:
                    ramp = changes.get(
                        "authority_ramp_time", self.get_parameter("authority_ramp_time").value
                    )
                    core.set_authority(
                        check_number(
                            changes.get("authority", self.get_parameter("authority").value),
                            "authority",
                        ),
                        check_number(ramp, "authority_ramp_time", nonnegative=True),
                    )
                if mode is not None:
                    core.set_mode(mode)
        except (ControllerError, ConfigError) as exc:
            self.get_logger().warning(f"parameter change {sorted(changes)} rejected: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        if changes.keys() & {
            "mode",
            "trajectory",
            "trajectory_omega",
            "control_law",
            "gain_set",
            "friction_feedforward",
            "authority",
        }:
            self.get_logger().info(f"parameters set: {changes}")
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- summary
    def timing(self) -> tuple[float, float] | None:
        """(median, p99) of :meth:`on_sample` [s] (the native loop: measured_js received to
        servo_jf published), or None before any sample."""
        if self.loop is not None:
            answer = histogram_percentiles_us(self.loop.histograms()["answer_time"])
            return None if answer is None else (answer["p50"] * 1e-6, answer["p99"] * 1e-6)
        if not self.step_durations:
            return None
        values = np.fromiter(self.step_durations, dtype=float)
        return float(np.median(values)), float(np.percentile(values, 99))

    def summary(self) -> str:
        if self.loop is not None:  # the newest counts, not the last timer's
            stats = self.loop.stats()
            self.samples, self.commands, self.skipped, self.future_stamps = (
                stats["samples"],
                stats["commands"],
                stats["malformed"],
                stats["future_stamps"],
            )
        timing = self.timing()
        text = (
            f"{self.samples} samples, {self.commands} commands, {self.skipped} malformed measured_js, "
            f"{self.future_stamps} stamped from the future, {self.core.saturations} saturated"
        )
        if timing is not None:
            text += f"; on_sample median {timing[0] * 1e6:.0f} us, p99 {timing[1] * 1e6:.0f} us"
        if self.loop is not None:
            for name, counts in self.loop.histograms().items():
                figures = histogram_percentiles_us(counts)
                if figures is not None:
                    text += (
                        f"; {name} p50/p99/max {figures['p50']:.0f}/{figures['p99']:.0f}/{figures['max']:.0f} us"
                        f" ({figures['over_2ms']} over 2 ms)"
                    )
        return text


def main(args: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0, or 2 for a bad parameter or configuration)."""
    # Before rclpy: every thread started later (DDS's, the native loop) inherits the CPUs.
    try:
        planned = placement.place_this_process("controller")
    except ConfigError as exc:
        print(f"controller_node: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=args)
    parser = argparse.ArgumentParser(
        prog="controller_node", description="The console's controller over ROS 2."
    )
    parser.add_argument(
        "--executor",
        choices=EXECUTOR_NAMES,
        default="single",
        help="rclpy executor (default single: with multi, a measured_js arriving while the "
        "control group is busy waits for the next wake-up, measured 32 ms median; README)",
    )
    parser.add_argument(
        "--priority",
        type=int,
        default=None,
        metavar="N",
        help="SCHED_FIFO priority of the 1 kHz path: the native loop's thread and this "
        "process's DDS threads (default: control.yaml's loop_priority), or (native_loop "
        "false) the thread that spins the node (default 0 = normal scheduling)",
    )
    parser.add_argument(
        "--sample-log",
        default=None,
        metavar="FILE.csv",
        help="CSV of every sample computed from: stamp, setpoint, effort, segment "
        "(run_log.CONTROLLER_COLUMNS; the run summary joins it with the driver's)",
    )
    options = parser.parse_args(
        rclpy.utilities.remove_ros_args(args if args is not None else sys.argv)[1:]
    )
    node = None
    code = 0
    executor = make_executor(options.executor)
    controller_log = ControllerLog(options.sample_log) if options.sample_log else None
    try:
        priority = options.priority
        if priority is None and planned is not None:
            priority = planned.priority("loop")  # the plan's (0 where it cannot give one)
        node = ControllerNode(loop_priority=priority)  # None: the config's
        node.controller_log = controller_log
        executor.add_node(node)
        # With the native loop the 1 kHz path is its thread (given --priority at start); the
        # executor then serves parameters and slow topics and must not preempt it.
        refused = (
            set_thread_priority(options.priority or 0)
            if node.loop is None
            else raise_dds_threads(node.loop_priority)
        )
        if refused:
            node.get_logger().warning(f"controller thread: {refused}; normal scheduling")
        placement.report("controller", say=node.get_logger().info)
        # The start-up objects (rclpy, Pinocchio, numpy) out of the collector's way: a full
        # collection over them holds this thread for milliseconds, long enough for the
        # driver to find the effort too old.
        gc.collect()
        gc.freeze()
        hand_over_gil_often()  # a measured_js is not kept waiting by the sample-log writer
        spin(executor, options.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, ControllerError) as exc:
        print(f"controller_node: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        executor.shutdown()
        if node is not None:
            print(f"controller_node: {node.summary()}", flush=True)
            node.destroy_node()
        if controller_log is not None:
            controller_log.close()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
