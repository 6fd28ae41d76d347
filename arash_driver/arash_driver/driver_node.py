"""ROS 2 lifecycle driver of the console board: the ROS face of the native real-time core.

    python -m arash_driver.driver_node [--executor single|multi|events] \
        --ros-args -r __ns:=/arash [-p board_host:=... -p board_port:=...] [--params-file config/driver.yaml]

The 1 kHz path (UDP receive, decode, tracking, velocity filter, safety path, COMMAND) runs in
the native core's own thread (``arash_driver._native.Core``), which never takes the GIL. This
node only configures it and talks to it through its rings:

* a publisher thread takes the core's sample records and publishes ``measured_js`` (and, with
  an in-core controller, its ``servo_jf`` and ``setpoint_js``) pre-serialised, plus ``buttons``
  on change;
* an event thread turns the core's log lines into ROS log messages and its operating-state
  changes into ``operating_state``;
* the executor runs the ``servo_jf`` subscription (each effort goes into the core's effort
  ring; the core sends it with the next STATE it answers) and the services ``enable`` /
  ``disable`` / ``reset_fault`` (requests with replies);
* a diagnostics thread builds and publishes ``/diagnostics`` (milliseconds of Python each
  second that must not delay a ``servo_jf`` waiting in the executor).

Topics (relative to the namespace): ``measured_js`` (JointState, STREAM_PUBLISHER_QOS with a
history of ``measured_js_history``), ``servo_jf`` (in: JointState, efforts only, STREAM_QOS),
``operating_state`` (crtk_msgs/OperatingState, LATCHED_QOS), ``buttons`` (Joy, buttons =
[handle, pedal], EVENT_QOS), ``/diagnostics``. Services: ``enable``, ``disable``, ``reset_fault``
(std_srvs/Trigger). The CRTK face (:mod:`arash_driver.crtk_face`, docs/crtk.md):
``operating_state``, ``state_command``, ``measured_cp``/``cv``/``cf``, ``servo_cf``; a
``servo_jf`` without names is a CRTK effort, taken by arrival.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import traceback
import time
from typing import Any, Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import Joy
from std_srvs.srv import Trigger

from arash_dynamics import placement
from arash_dynamics.config import ConfigError, ConsoleConfig
from arash_dynamics.crtk import interval_statistics
from arash_dynamics.realtime_plan import Placement
from arash_dynamics.ros_common import (
    histogram_percentiles_us,
    raise_dds_threads,
    hand_over_gil_often,
    EVENT_QOS,
    EXECUTOR_NAMES,
    STREAM_QOS,
    TOPIC_BUTTONS,
    TOPIC_DIAGNOSTICS,
    TOPIC_MEASURED_JS,
    TOPIC_MEASURED_JS_CONTROL,
    TOPIC_SERVO_JF,
    TOPIC_SETPOINT_JS,
    TOPIC_RENDERED_WRENCH,
    TOPIC_TISSUE_WRENCH,
    EYE_FRAME,
    make_executor,
    ns_to_stamp,
    spin,
    install_stop_signals,
    log_line,
)

from . import _native
from .crtk_face import CrtkFace
from .protocol import BUTTON_HANDLE, BUTTON_PEDAL
from .run_log import SampleLog
from .settings import (
    PARAMETER_DESCRIPTIONS,
    DriverCoreError,
    DriverSettings,
    core_config,
    default_parameters,
    spec_notes,
)

#: period_statistics (dVRK): the core's own period and compute-time figures, at diagnostics_period.
TOPIC_PERIOD_STATISTICS = "period_statistics"
#: Sample records a ring holds: 65 s at 1 kHz, longer than any Python stall worth surviving.
SAMPLE_RING_CAPACITY = 1 << 16
_BATCH = 1024  # records taken from a ring at once
_POLL = 0.05  # s: how long a consumer thread waits for records (sees a stop)
#: s: a Python consumer with nothing on the 1 kHz path (buttons, figures, sample consumers) lets
#: records gather this long after a short batch: one wake-up and one GIL hand-over per 10 ms
#: instead of per STATE. Per-STATE wake-ups of three such threads in each of two training
#: processes took a CPU's worth on this machine, and the peer's state aged past peer_timeout.
_COALESCE = 0.01
_CALL_TIMEOUT = 2.0  # s: a request the core does not answer in this time fails
_LATENCY_WINDOW = 4096  # recent samples kept for the latency and freshness percentiles
COMMAND_KINDS = (
    "none",
    "control",
    "zero",
    "zero_rejected",
    "zero_lockstep",
    "keepalive",
    "hello",
    "stop",
)

SampleConsumer = Callable[[Any], None]


class _RecentValues:
    """The last ``size`` values of a stream (numpy ring), for percentiles over recent samples."""

    def __init__(self, size: int):
        self._values = np.zeros(size)
        self._count = 0
        self._next = 0
        self._lock = threading.Lock()

    def extend(self, values: np.ndarray) -> None:
        size = self._values.size
        values = np.asarray(values, dtype=float)[-size:]
        count = values.size
        with self._lock:
            end = self._next + count
            if end <= size:
                self._values[self._next : end] = values
            else:
                first = size - self._next
                self._values[self._next :] = values[:first]
                self._values[: count - first] = values[first:]
            self._next = end % size
            self._count = min(size, self._count + count)

    def values(self) -> np.ndarray:
        with self._lock:
            return (
                self._values[: self._count].copy()
                if self._count < self._values.size
                else self._values.copy()
            )


class DriverNode(LifecycleNode):
    """Lifecycle node: the ROS face of the native real-time core (module docstring)."""

    def __init__(self, *, node_name: str = "driver", **kwargs: Any):
        """
        Args:
            node_name: the node's name (``<ns>/driver`` names its diagnostics).
            kwargs: passed to :class:`rclpy.node.Node` (context, namespace, parameter_overrides).

        Raises:
            ConfigError: the configuration files under ``config/`` are missing or malformed.
        """
        super().__init__(node_name, **kwargs)
        # Read-only: a value that reads back is the value in force (the core is configured once;
        # a change means a restart, or deactivate/cleanup/configure with a new params file).
        # Every value is checked at configure, which refuses a bad one naming it.
        for name, value in default_parameters().items():
            self.declare_parameter(
                name,
                value,
                ParameterDescriptor(
                    description=PARAMETER_DESCRIPTIONS.get(name, ""),
                    read_only=True,
                    dynamic_typing=isinstance(value, list),
                ),
            )
        self._core: Any = None
        self._settings: DriverSettings | None = None
        self._controller_factory: Callable[[DriverSettings], tuple] | None = None
        self._peer_mailboxes: tuple[Any, Any] | None = None
        #: ``callback(level, text)`` for the in-core controller's reports (default: this node's log).
        self.controller_report: Callable[[str, str], None] | None = None
        self._consumers: list[tuple[str, SampleConsumer]] = []
        self._rings: dict[str, int] = {}  # reader -> the core's sample ring (after configure)
        self._drops_reported: dict[str, int] = {}  # reader -> drops already logged
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._last_buttons: int | None = None
        self._latest: dict[str, Any] = {}
        self._pub_buttons = self._pub_diag = self._pub_period = None
        self._crtk: CrtkFace | None = None
        self._entities: list[Any] = []
        self._dds: Any = None  # _native.dds.DriverDds, after configure
        # efforts the native servo_jf thread could not queue (reported)
        self._effort_queue_full = 0
        #: The core's counters and latency histograms when it stopped (None before).
        self.final_stats: dict[str, Any] | None = None
        self.final_latency: tuple | None = None
        # The core's slow answers (settings.slow_answer_threshold), each with its phases [us].
        self.final_slow_answers: dict[str, Any] | None = None
        self._recent = {
            name: _RecentValues(_LATENCY_WINDOW)
            for name in ("receive_to_send", "wakeup", "receive_to_publish", "freshness", "period")
        }
        self._rate_mark: tuple[float, int] = (time.monotonic(), 0)
        #: This process's CPU plan (``use_placement``); None: the parameters alone.
        self._placement: Placement | None = None

    # ------------------------------------------------------------------ public API
    def use_placement(self, placement: Placement | None) -> None:
        """Before configure: the core thread and the DDS threads run where ``placement`` (this
        process's, :func:`arash_dynamics.placement.place_this_process`) says: the core on the
        plan's CPU unless ``core_cpu`` names one, and at normal scheduling where the plan
        cannot give real-time priority (the parameters' priorities otherwise)."""
        if self._core is not None:
            raise RuntimeError("use_placement must be called before configure")
        self._placement = placement

    def _planned(self, kind: str, priority: int) -> int:
        """``priority`` for a thread kind, or 0 where the plan gives it normal scheduling."""
        if self._placement is None or self._placement.thread(kind) is None:
            return priority
        return priority if self._placement.priority(kind) > 0 else 0

    @property
    def core(self) -> Any:
        """The native core (None before configure): ``stats()``, ``operating_state``, ..."""
        return self._core

    @property
    def settings(self) -> DriverSettings | None:
        return self._settings

    @property
    def local_port(self) -> int | None:
        """The UDP port the driver sends from (after configure)."""
        return None if self._core is None else self._core.local_port

    def attach_controller(self, factory: Callable[[DriverSettings], tuple]) -> None:
        """Run a controller inside the core (the combined arrangement): at configure,
        ``factory(settings)`` returns the in-core controller's construction values ``(model,
        controller_config, mode, gains, feedforward, trajectory_or_None)`` (native values, see
        ``arash_control.control.controller``); its efforts go through the same safety path as a
        ``servo_jf`` and the node publishes its ``servo_jf`` and ``setpoint_js``. The node then
        does not subscribe to ``servo_jf``."""
        if self._core is not None:
            raise RuntimeError("attach_controller must be called before configure")
        self._controller_factory = factory

    def set_peer_mailboxes(self, out: Any, in_: Any) -> None:
        """Dual-user training in one process, before configure: the core writes each sample's
        state into ``out`` (a ``_native.PeerMailbox``) and couples its controller to the
        newest state in ``in_`` (the other console's ``out``)."""
        if self._core is not None:
            raise RuntimeError("set_peer_mailboxes must be called before configure")
        self._peer_mailboxes = (out, in_)

    def peer_transport(self) -> dict[str, float] | None:
        """Dual-user training over DDS: the peer's measured_js, DDS source -> received
        (p50/p99/max [us], count), or None without a peer topic."""
        if not self._settings or not self._settings.peer_topic:
            return None
        if self._dds is not None:
            return histogram_percentiles_us(self._dds.histograms()["peer_delay"])
        if self.final_stats is not None and "native_dds_us" in self.final_stats:
            return self.final_stats["native_dds_us"].get("peer_delay")  # after the stop
        return None

    def add_sample_consumer(self, name: str, consumer: SampleConsumer) -> None:
        """Before configure: ``consumer(batch)`` gets every sample record (a
        ``_native.SampleBatch``, in order, none lost while its ring holds: 65 s) in a thread of
        its own, e.g. a session recorder or a run log."""
        if self._core is not None:
            raise RuntimeError("add_sample_consumer must be called before configure")
        self._consumers.append((name, consumer))

    def ring_drops(self) -> dict[str, int]:
        """Samples each of the core's rings dropped because its reader fell a whole ring behind,
        by reader: ``publisher`` (measured_js), ``python_publisher``, ``control_stream`` and each
        :meth:`add_sample_consumer` by its name (a recorder, the sample log, a controller)."""
        core = self._core
        if core is None:
            return {}
        return {name: int(core.samples_dropped(ring)) for name, ring in self._rings.items()}

    def control(
        self, request: Any, *, check_only: bool = False, timeout: float = _CALL_TIMEOUT
    ) -> tuple[bool, str]:
        """Send an in-core controller request (a ``_native.control.Request``) and wait for its
        reply; ``check_only``: checked against the newest measurement, not applied."""
        core = self._core
        if core is None:
            return False, "driver is not configured"
        return core.control(request, check_only, timeout)

    def request(
        self, kind: Any, payload: bytes = b"", timeout: float = _CALL_TIMEOUT
    ) -> tuple[bool, str]:
        """Send a request to the core and wait for its reply ``(success, message)``."""
        core = self._core
        if core is None:
            return False, "driver is not configured"
        return core.call(kind, payload, timeout)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            return self._configure()
        except Exception as exc:  # noqa: BLE001 - rclpy's lifecycle would swallow it unsaid
            self.get_logger().error(
                f"configure failed: {type(exc).__name__}: {exc}\n{traceback.format_exc()}"
            )
            return TransitionCallbackReturn.FAILURE

    def _configure(self) -> TransitionCallbackReturn:
        params = {name: self.get_parameter(name).value for name in default_parameters()}
        try:
            settings = DriverSettings.from_parameters(params)
            config = core_config(settings)
            config.priority = self._planned("core", config.priority)
            if settings.core_cpu < 0 and self._placement is not None:
                config.cpu = self._placement.pinned_cpu("core")
            controller = (
                self._controller_factory(settings)
                if self._controller_factory is not None
                else None
            )
            core = (
                _native.Core(config) if controller is None else _native.Core(config, *controller)
            )
        except (DriverCoreError, ConfigError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        except (RuntimeError, ValueError) as exc:  # the native core: socket, bind
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        if self._peer_mailboxes is None and settings.peer_topic:
            # the peer in another process: its measured_js, taken by the native DDS thread
            self._peer_mailboxes = (None, _native.PeerMailbox())
        if self._peer_mailboxes is not None:
            core.set_peer_mailboxes(*self._peer_mailboxes)
        if settings.eye_task:
            try:
                self._attach_eye(core, settings)
            except (ConfigError, ValueError) as exc:  # EyeConfigError is a ConfigError
                self.get_logger().error(f"configure failed: eye_task {settings.eye_task!r}: {exc}")
                return TransitionCallbackReturn.FAILURE
        self._settings = settings
        self._core = core
        self._stop.clear()
        # before_command: an external controller computes from what this publishes
        publisher_ring = core.add_sample_consumer(SAMPLE_RING_CAPACITY, before_command=True)
        # The publisher ring is the native DDS thread's; Python's publish loop (buttons, latency
        # figures) takes a ring of its own, after the COMMAND.
        python_ring = core.add_sample_consumer(SAMPLE_RING_CAPACITY)
        # The control stream (control/measured_js: newest sample only, a thread at dds_priority):
        # for an external controller, and for a peer console in another process, which couples
        # to it. measured_js itself is every sample for every reader, at normal scheduling: on a
        # busy CPU its backlog grew to 0.9 s and the peer's state aged past peer_timeout.
        control_ring = (
            core.add_sample_consumer(SAMPLE_RING_CAPACITY, before_command=True)
            if (settings.control_stream and not core.has_controller) or settings.peer_topic
            else -1
        )
        consumer_rings = [
            (name, fn, core.add_sample_consumer(SAMPLE_RING_CAPACITY))
            for name, fn in self._consumers
        ]
        crtk_ring = core.add_sample_consumer(SAMPLE_RING_CAPACITY) if settings.crtk_rate else -1
        try:
            self._crtk = CrtkFace(self, core, settings, crtk_ring)
        except ConfigError as exc:  # the model of model_params
            self.get_logger().error(f"configure failed: model_params: {exc}")
            self._close()
            return TransitionCallbackReturn.FAILURE
        # Every ring by what reads it: its drops are reported (diagnostics, stats.json).
        self._rings = {"publisher": publisher_ring, "python_publisher": python_ring}
        if control_ring >= 0:
            self._rings["control_stream"] = control_ring
        for name, _fn, ring in consumer_rings:
            self._rings[name] = ring
        if crtk_ring >= 0:
            self._rings["crtk"] = crtk_ring
        self._create_ros_entities(settings)
        try:
            self._dds = self._native_dds(core, settings, publisher_ring, control_ring)
        except RuntimeError as exc:  # rcl refused an entity: nothing runs yet
            self.get_logger().error(f"configure failed: native DDS: {exc}")
            self._close()
            return TransitionCallbackReturn.FAILURE
        core.start()
        self._crtk.start()
        self._dds.start()
        # Fast DDS's reception threads carry a control path only with an external
        # controller or a peer console; with the in-core controller alone they stay normal.
        control_path = not core.has_controller or bool(settings.peer_topic)
        if control_path and not settings.lockstep:
            refused = raise_dds_threads(self._planned("dds", settings.dds_priority))
            if refused:
                self.get_logger().warning(f"{refused}; running with what was granted")
        self._threads = [
            threading.Thread(
                target=self._publish_loop,
                args=(python_ring,),
                name="arash-driver-pub",
                daemon=True,
            ),
            threading.Thread(target=self._event_loop, name="arash-driver-events", daemon=True),
            threading.Thread(
                target=self._diagnostics_loop,
                args=(settings.diagnostics_period,),
                name="arash-driver-diagnostics",
                daemon=True,
            ),
        ] + [
            threading.Thread(
                target=self._consumer_loop,
                args=(ring, fn, name),
                name=f"arash-{name}",
                daemon=True,
            )
            for name, fn, ring in consumer_rings
        ]
        for thread in self._threads:
            thread.start()
        self.get_logger().info(
            f"configured: board {config.board_host}:{config.board_port}, local UDP {config.local_host}:{core.local_port}, "
            f"lockstep={settings.lockstep}, encoder_scale={settings.encoder_scale}, "
            f"in-core controller={'yes' if core.has_controller else 'no'}"
        )
        if settings.encoder_scale != 1:
            self.get_logger().warning(
                f"encoder_scale {settings.encoder_scale}: counts_per_motor_rev x {settings.encoder_scale}, "
                "for an emulator started with the same --encoder-scale only (allowed on loopback)"
            )
        for note in spec_notes(ConsoleConfig.load()):
            self.get_logger().warning(note)
        self._report_thread_setup(settings)
        return TransitionCallbackReturn.SUCCESS

    def _attach_eye(self, core: Any, settings: DriverSettings) -> None:
        """The virtual eye of task ``settings.eye_task`` rendered in the core (docs/eye.md).

        eye.yaml and tasks.yaml are read by :mod:`arash_dynamics.eye_config` (their one reader),
        through :mod:`.eye_settings`.

        Raises:
            ConfigError: the task is unknown, or eye.yaml / tasks.yaml / the model malformed.
            ValueError: the core refuses the settings.
        """
        from .eye_settings import renderer_arguments  # Pinocchio's import only when asked for

        core.set_renderer(*renderer_arguments(settings.eye_task, settings.model_params))
        self.get_logger().info(
            f"virtual eye: task {settings.eye_task!r} rendered in the core; "
            f"{TOPIC_TISSUE_WRENCH} and {TOPIC_RENDERED_WRENCH} every tick"
        )

    def _report_thread_setup(self, settings: DriverSettings) -> None:
        refused = self._core.thread_setup_refusals()  # known once start() returned
        priority = 0 if settings.lockstep else self._planned("core", settings.core_priority)
        wanted = f"SCHED_FIFO {priority}" if priority else "normal scheduling"
        if refused:
            self.get_logger().warning(
                f"real-time core thread: {refused}; running with what was granted"
            )
        else:
            cpu = settings.core_cpu
            if cpu < 0 and self._placement is not None:
                cpu = self._placement.pinned_cpu("core")
            cpu = cpu if cpu >= 0 else "any"
            memory = "locked" if settings.lock_memory else "not locked"
            self.get_logger().info(f"real-time core thread: {wanted}, cpu {cpu}, memory {memory}")
        if (
            self._dds is not None and self._dds.thread_setup_refusals()
        ):  # known once start() returned
            self.get_logger().warning(
                f"native DDS threads: {self._dds.thread_setup_refusals()}; "
                "running with what was granted"
            )

    def _native_dds(
        self, core: Any, settings: DriverSettings, ring: int, control_ring: int = -1
    ) -> Any:
        """The native measured_js publisher (and servo_jf subscriber, or the in-core
        controller's publishers) on this node's rcl handle, the QoS of ``arash_driver.qos``."""
        config = _native.dds.DriverDdsConfig()
        config.node = self.handle.pointer
        config.context = self.context.handle.pointer
        config.measured_topic = TOPIC_MEASURED_JS
        config.servo_topic = TOPIC_SERVO_JF
        config.setpoint_topic = TOPIC_SETPOINT_JS
        config.history = settings.measured_js_history
        config.servo_depth = STREAM_QOS.depth
        if settings.peer_topic:
            config.peer_topic = settings.peer_topic
            config.peer_mailbox = self._peer_mailboxes[1]
        config.sample_consumer = ring
        if control_ring >= 0:
            config.control_topic = TOPIC_MEASURED_JS_CONTROL
            config.control_consumer = control_ring
        config.publish_eye = core.has_renderer
        config.tissue_wrench_topic = TOPIC_TISSUE_WRENCH
        config.rendered_wrench_topic = TOPIC_RENDERED_WRENCH
        config.eye_frame_id = EYE_FRAME
        config.subscribe_servo = not core.has_controller
        config.publish_controller = core.has_controller
        config.priority = 0 if settings.lockstep else self._planned("dds", settings.dds_priority)
        # Real time: a BEST_EFFORT reader skips a lost servo_jf instead of holding the next back
        # for a repair; lock-step answers every STATE, so every servo_jf must arrive.
        config.servo_reliable = settings.lockstep
        return _native.dds.DriverDds(core, config)

    def _create_ros_entities(self, settings: DriverSettings) -> None:
        # The native DDS threads own the three 1 kHz topics (measured_js, servo_jf, setpoint_js).
        self._pub_buttons = self.create_publisher(Joy, TOPIC_BUTTONS, EVENT_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
        self._pub_period = self.create_publisher(DiagnosticStatus, TOPIC_PERIOD_STATISTICS, 10)
        self._entities = [
            *self._crtk.entities,
            self._pub_buttons,
            self._pub_diag,
            self._pub_period,
            self.create_service(Trigger, "enable", self._on_enable),
            self.create_service(Trigger, "disable", self._on_disable),
            self.create_service(Trigger, "reset_fault", self._on_reset_fault),
        ]
        if self._core.has_controller:
            self.get_logger().info(f"in-core controller: not subscribing to {TOPIC_SERVO_JF}")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ok, message = self.request(_native.RequestKind.ACTIVATE)
        if not ok:
            self.get_logger().error(f"activate failed: {message}")
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info("active: streaming; amplifiers stay off until 'enable'")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._amplifiers_off_and_stop_streaming()
        self.get_logger().info("inactive: amplifiers off, streaming stopped")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.safe_stop()
        # A shut-down driver has nothing left to do: the process ends (the launcher sees it
        # gone), once this transition's answer is out.
        threading.Timer(0.2, lambda: self.context.try_shutdown()).start()
        self.get_logger().info("shut down: amplifiers off; the process ends")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.safe_stop()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        """Node.destroy_node, then the lifecycle state machine, which holds the rcl node and
        its five services. rclpy's LifecycleNode leaves the machine to the garbage collector,
        which may finalise it after the context is shut down: once, in the suite's process, a
        collection long after an in-process driver's test did so holding the GIL and waited for
        ever inside Fast DDS (unregister_timer), the whole suite with it."""
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    def safe_stop(self) -> None:
        """Zero torque and amplifiers off, then stop the core and close; safe at any time and
        more than once (``main``'s ``finally`` calls it). The core itself also sends an
        amplifiers-off COMMAND as its loop ends, whatever ended it."""
        self._amplifiers_off_and_stop_streaming()
        self._close()

    def _amplifiers_off_and_stop_streaming(self) -> None:
        if self._core is None or not self._core.running:
            return
        ok, message = self.request(_native.RequestKind.DEACTIVATE)
        if not ok:
            self.get_logger().error(f"deactivate: {message}")

    def _close(self) -> None:
        core = self._core
        if core is not None:
            core.stop()  # the loop's last act: a COMMAND with ENABLE clear
            self.final_stats = core.stats()
            self.final_stats["samples_dropped"] = self.ring_drops()
            self.final_stats["events_dropped"] = core.events_dropped()
            self.final_latency = (*core.latency_histograms(), core.awake_to_send_histogram())
            self.final_slow_answers = {
                "threshold_us": self._settings.slow_answer_threshold * 1e6
                if self._settings
                else None,
                "dropped": core.slow_answers_dropped,
                "answers": core.take_slow_answers(),
            }
        if self._dds is not None:
            self._dds.close()  # its rcl entities live on this node: before rclpy destroys it
            if self.final_stats is not None:
                self.final_stats["native_dds"] = self._dds.stats()
                self.final_stats["native_dds_us"] = {
                    name: histogram_percentiles_us(counts)
                    for name, counts in self._dds.histograms().items()
                }
            self._dds = None
        self._stop.set()
        if self._crtk is not None:
            self._crtk.stop()
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(2.0)  # what was received is still published
        self._threads = []
        for entity in self._entities:
            self._destroy_entity(entity)
        self._entities = []
        self._pub_buttons = self._pub_diag = self._pub_period = None
        self._crtk = None
        self._core = None

    def _destroy_entity(self, entity: Any) -> None:
        if isinstance(entity, Publisher):
            self.destroy_publisher(entity)
        elif isinstance(entity, Subscription):
            self.destroy_subscription(entity)
        elif isinstance(entity, Service):
            self.destroy_service(entity)
        elif isinstance(entity, Timer):
            self.destroy_timer(entity)

    # ------------------------------------------------------------------ consumer threads
    def _publish_loop(self, ring: int) -> None:
        """Buttons and the latency figures, in STATE order (the native DDS threads publish the
        1 kHz topics)."""
        core = self._core
        while True:
            batch = core.take_samples(ring, _BATCH, _POLL)
            count = len(batch)
            if count == 0:
                if self._stop.is_set():
                    return
                continue
            try:
                self._publish_batch(batch)
            except Exception as exc:  # noqa: BLE001 - e.g. RCLError: the context shut down under us
                if not self.context.ok():
                    return
                self.get_logger().error(
                    f"buttons publish: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0
                )
            if count < _BATCH:  # no control path here (the native threads publish): coalesce
                self._stop.wait(_COALESCE)

    def _publish_batch(self, batch: Any) -> None:
        if not self.context.ok():
            return
        published_ns = time.time_ns()
        receive = batch.receive_ns
        sent = batch.sent_ns
        answered = sent > 0
        self._recent["receive_to_send"].extend((sent[answered] - receive[answered]) * 1e-3)
        if len(receive) > 1:  # the core's period: between successive STATEs' receive times
            self._recent["period"].extend(np.diff(receive) * 1e-3)
        self._recent["wakeup"].extend((batch.wake_ns - receive) * 1e-3)
        self._recent["receive_to_publish"].extend((published_ns - receive) * 1e-3)
        freshness = batch.freshness
        self._recent["freshness"].extend(freshness[freshness >= 0])
        buttons = batch.buttons
        stamps = batch.stamp_ns
        changes = np.flatnonzero(
            np.diff(
                np.concatenate(
                    ([-1 if self._last_buttons is None else self._last_buttons], buttons)
                )
            )
        )
        for index in changes:
            self._publish_buttons(int(stamps[index]), int(buttons[index]))
        self._last_buttons = int(buttons[-1])
        self._latest = {
            "stamp_ns": int(stamps[-1]),
            "buttons": int(buttons[-1]),
            # the in-core coupling's refused peer states so far (0 without one)
            "peer_rejected": int(batch.peer_rejected[-1]),
        }

    def _consumer_loop(self, ring: int, consumer: SampleConsumer, name: str) -> None:
        core = self._core
        while True:
            batch = core.take_samples(ring, _BATCH, _POLL)
            if len(batch) == 0:
                if self._stop.is_set():
                    return
                continue
            try:
                consumer(batch)
            except Exception as exc:  # noqa: BLE001 - a consumer's bug must not stop the others
                self.get_logger().error(
                    f"sample consumer {name}: {type(exc).__name__}: {exc}",
                    throttle_duration_sec=1.0,
                )
            if len(batch) < _BATCH:
                self._stop.wait(_COALESCE)

    def _event_loop(self) -> None:
        """The core's log lines and operating-state changes. Nothing one event does ends this
        thread: without it no operating-state change reaches ROS (it is logged, and the loop
        goes on)."""
        core = self._core
        while True:
            try:
                events = core.take_events(256, _POLL)
            except Exception as exc:  # noqa: BLE001 - the events must keep flowing
                self._event_failed("take_events", exc)
                self._stop.wait(_POLL)  # not a busy loop should it fail again at once
                continue
            if not events:
                if self._stop.is_set() and not core.running:
                    return
                continue
            for kind, level, text in events:
                try:
                    self._on_event(kind, level, text)
                except Exception as exc:  # noqa: BLE001 - one event's failure is not the next one's
                    if not self.context.ok():
                        return
                    self._event_failed(kind, exc)

    def _on_event(self, kind: str, level: str, text: str) -> None:
        if kind == "state":
            face = self._crtk
            if face is not None:
                face.on_core_state(level)
        elif kind == "controller" and self.controller_report is not None:
            self.controller_report(level, text)
        else:
            self._log(level, text)

    def _event_failed(self, what: str, exc: Exception) -> None:
        self.get_logger().error(
            f"core event ({what}): {type(exc).__name__}: {exc}", throttle_duration_sec=1.0
        )

    def _log(self, level: str, text: str) -> None:
        log_line(self, level, text)  # the safe stop's lines come after a SIGINT's shutdown

    def _publish_buttons(self, stamp_ns: int, buttons: int) -> None:
        publisher = self._pub_buttons
        if publisher is None or not self.context.ok():
            return
        msg = Joy()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.buttons = [int(bool(buttons & BUTTON_HANDLE)), int(bool(buttons & BUTTON_PEDAL))]
        publisher.publish(msg)

    # ------------------------------------------------------------------ executor callbacks
    def _service(self, kind: Any, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.request(kind)
        return response

    def _on_enable(
        self, _request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        return self._service(_native.RequestKind.ENABLE, response)

    def _on_disable(
        self, _request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        return self._service(_native.RequestKind.DISABLE, response)

    def _on_reset_fault(
        self, _request: Trigger.Request, response: Trigger.Response
    ) -> Trigger.Response:
        return self._service(_native.RequestKind.RESET_FAULT, response)

    def diagnostics(self) -> tuple[int, str, list[tuple[str, str]]]:
        """``(level, message, key/values)`` of the driver: level 0 OK, 1 WARN, 2 ERROR."""
        core, settings = self._core, self._settings
        if core is None or settings is None:
            return 1, "not configured", []
        stats = core.stats()
        status = core.board_status
        now = time.monotonic()
        # STATEs per second since the previous diagnostics (the core's own count)
        last_time, last_states = self._rate_mark
        rate = (stats["states"] - last_states) / (now - last_time) if now > last_time else 0.0
        self._rate_mark = (now, stats["states"])
        values: list[tuple[str, str]] = [
            ("operating_state", core.operating_state),
            ("fault_reason", core.fault_reason),
            ("link_up", str(core.link_up)),
            ("rate_hz", f"{rate:.1f}"),
        ]
        for key in ("states", "lost", "duplicated", "reordered", "resyncs"):
            values.append((key, str(stats[key])))
        values.append(("invalid", str(sum(stats["invalid"].values()))))
        values += [
            (f"invalid_{reason}", str(count)) for reason, count in sorted(stats["invalid"].items())
        ]
        values += [
            ("foreign", str(stats["foreign"])),
            ("board_rx_errors", str(stats["board_rx_errors"])),
            ("board_status", f"0x{status:04x}"),
            ("amplifiers_enabled", str(bool(status & 1))),
            ("watchdog_tripped", str(bool(status & 2))),
            ("estop_pressed", str(bool(status & 4))),
            ("encoder_fault", str(bool(status & 8))),
        ]
        for key in (
            "watchdog_trips",
            "estop_presses",
            "effort_clamped",
            "joint_guard",
            "rated_cap",
            "speed_guard_trips",
            "command_timeouts",
            "lockstep_timeouts",
            "silence_disables",
            "send_errors",
            "poll_errors",
            "recv_errors",
            "eventfd_errors",
            "backlog_skipped",
            "external_reused",
            "external_waits",
            "external_wait_timeouts",
            "crtk_efforts",
            "reclaims",
            "contention_backoffs",
        ):
            values.append((key, str(stats[key])))
        face = self._crtk
        if face is not None:
            values.append(("crtk_servo_cf_moments_dropped", str(face.moments_dropped)))
            values.append(("crtk_servo_cf_rejected", str(face.wrenches_rejected)))
        dds = self._dds
        if dds is not None:
            dds_stats = dds.stats()
            values += [(f"native_dds_{key}", str(value)) for key, value in dds_stats.items()]
            if dds_stats["effort_queue_full"] > self._effort_queue_full:
                self._effort_queue_full = dds_stats["effort_queue_full"]
                self.get_logger().error(
                    f"servo_jf: the core's effort queue is full; {self._effort_queue_full} "
                    "effort(s) dropped so far"
                )
        values += [
            (f"sent_{kind}", str(count)) for kind, count in sorted(stats["commands_sent"].items())
        ]
        values += [
            (f"dropped_{reason}", str(count))
            for reason, count in sorted(stats["commands_dropped"].items())
        ]
        for name in ("receive_to_send", "wakeup", "receive_to_publish"):
            data = self._recent[name].values()
            values.append(
                (f"{name}_p50_us", f"{np.percentile(data, 50):.1f}" if data.size else "")
            )
            values.append(
                (f"{name}_p99_us", f"{np.percentile(data, 99):.1f}" if data.size else "")
            )
        fresh = self._recent["freshness"].values()
        if fresh.size:
            values.append(("freshness_p50", f"{np.percentile(fresh, 50):.0f}"))
            values.append(("freshness_p99", f"{np.percentile(fresh, 99):.0f}"))
            for k in (0, 1, 2, 3):
                values.append((f"freshness_{k}_fraction", f"{np.mean(fresh == k):.4f}"))
            values.append(("freshness_over_3_fraction", f"{np.mean(fresh > 3):.4f}"))
        values.append(("freshness_histogram", str(dict(sorted(stats["freshness"].items())))))
        values.append(("samples_dropped_for_publishing", str(core.samples_dropped(0))))
        drops = self.ring_drops()
        values += [(f"samples_dropped_{name}", str(count)) for name, count in drops.items()]
        for name, count in drops.items():
            if count > self._drops_reported.get(name, 0):
                self._drops_reported[name] = count
                self.get_logger().warning(
                    f"sample ring {name}: {count} sample(s) dropped so far (its reader fell a "
                    "whole ring behind)"
                )
        values.append(("events_dropped", str(core.events_dropped())))
        if core.has_controller:  # dual-user training: peer states the coupling refused
            values.append(("coupling_peer_rejected", str(self._latest.get("peer_rejected", 0))))
        if core.operating_state == "FAULT":
            return 2, f"FAULT: {core.fault_reason}", values
        if not core.link_up:
            return 1, "no STATEs from the board", values
        return 0, core.operating_state, values

    def _diagnostics_loop(self, period: float) -> None:
        while not self._stop.wait(period):
            try:
                self._on_diagnostics()
            except Exception as exc:  # noqa: BLE001 - e.g. RCLError: the context shut down under us
                if not self.context.ok():
                    return
                self.get_logger().error(
                    f"diagnostics: {type(exc).__name__}: {exc}", throttle_duration_sec=10.0
                )

    def _on_diagnostics(self) -> None:
        core, settings = self._core, self._settings
        if core is None or settings is None or self._pub_diag is None:
            return
        level, message, values = self.diagnostics()
        namespace = self.get_namespace().rstrip("/")
        status = DiagnosticStatus(
            level=bytes([level]),
            name=f"{namespace}/driver",
            message=message,
            hardware_id=f"{settings.board_host}:{settings.board_port}",
            values=[KeyValue(key=key, value=value) for key, value in values],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(array)
        # period_statistics (the dVRK's figures, by the names of cisst_msgs/IntervalStatistics)
        figures = interval_statistics(
            self._recent["period"].values() * 1e-6,
            self._recent["receive_to_send"].values() * 1e-6,
            settings.period,
        )
        period_status = DiagnosticStatus(
            level=bytes([0]),
            name=f"{namespace}/period_statistics",
            message="s; the core's STATE period and compute time over the last "
            f"{int(figures['number_of_samples'])} samples",
            hardware_id=status.hardware_id,
            values=[KeyValue(key=key, value=f"{value:.9g}") for key, value in figures.items()],
        )
        self._pub_period.publish(period_status)
        latest = self._latest
        if latest and core.link_up:
            self._publish_buttons(latest["stamp_ns"], latest["buttons"])


def write_stats(path: str, node: DriverNode, extra: dict[str, Any] | None = None) -> None:
    """The core's counters and timing when it stopped (``DriverNode.final_stats``), as JSON:
    what ros_ws/demo.sh's summary and the real-time benchmark read."""
    out: dict[str, Any] = {"driver": node.final_stats}
    if node.final_latency is not None:
        out["command_latency_us"] = histogram_percentiles_us(node.final_latency[0])
        out["wakeup_us"] = histogram_percentiles_us(node.final_latency[1])
        out["awake_to_send_us"] = histogram_percentiles_us(node.final_latency[2])
    if node.final_slow_answers is not None:
        out["slow_answers"] = node.final_slow_answers
    out.update(extra or {})
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(out, handle, indent=2, default=str)


def place_driver_process(role: str, node: DriverNode, *others: DriverNode) -> Placement | None:
    """Place this process (``role``: driver, console, training) where the CPU plan says, with
    the board local when any of the drivers' ``board_host`` is loopback, and hand the
    placement to every driver (before configure). Call it in ``main``, never in a library:
    it pins the whole process.

    Raises:
        ConfigError: config/realtime.yaml or the environment is malformed.
    """
    drivers = (node, *others)
    hosts = [d.get_parameter("board_host").value for d in drivers]
    local = [h for h in hosts if placement.is_loopback(h)]
    planned = placement.place_this_process(
        role,
        board_host=local[0] if local else hosts[0],
        lockstep=all(d.get_parameter("lockstep").value for d in drivers),
        say=node.get_logger().info,
        warn=node.get_logger().warning,
    )
    for driver in drivers:
        driver.use_placement(planned)
    return planned


#: The receive path does not depend on the executor (it is native); the executor serves
#: servo_jf, services and timers.
DEFAULT_EXECUTOR = "events"


def main(args: list[str] | None = None) -> None:
    """Run the driver (``--executor`` picks the rclpy executor)."""
    stop_signals = install_stop_signals()  # before rclpy.init: its handlers chain to these
    rclpy.init(args=args)
    parser = argparse.ArgumentParser(prog="driver_node", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--executor",
        choices=EXECUTOR_NAMES,
        default=DEFAULT_EXECUTOR,
        help=f"rclpy executor for subscriptions, services and timers (default: {DEFAULT_EXECUTOR})",
    )
    parser.add_argument(
        "--sample-log",
        default=None,
        metavar="FILE.csv",
        help="CSV of every STATE taken (run_log.COLUMNS; the controller columns empty)",
    )
    parser.add_argument(
        "--stats-out",
        default=None,
        metavar="FILE.json",
        help="JSON with the core's counters and latency figures at exit",
    )
    options = parser.parse_args(
        rclpy.utilities.remove_ros_args(args if args is not None else sys.argv)[1:]
    )
    hand_over_gil_often()  # the executor takes a servo_jf sooner when the publisher is busy
    try:
        node = DriverNode()
        place_driver_process("driver", node)
    except ConfigError as exc:
        rclpy.try_shutdown()
        raise SystemExit(f"driver_node: {exc}") from None
    sample_log = None
    if options.sample_log:
        sample_log = SampleLog(options.sample_log)
        node.add_sample_consumer(
            "sample-log", lambda batch: sample_log.append_batch(batch, lambda _code: "")
        )
    executor = make_executor(options.executor)
    try:
        if node.get_parameter("autostart").value:
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise SystemExit("driver_node: configure failed (see the log)")
            if node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                raise SystemExit("driver_node: activate failed (see the log)")
            placement.report("driver", say=node.get_logger().info)
        executor.add_node(node)
        stop_signals.interrupt = False  # from here a signal ends the spin by the shutdown alone
        spin(executor, options.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            stop_signals.shield()  # a second signal must not cut the safe stop short
        except KeyboardInterrupt:  # the first signal, landing as the stop began: it is the stop
            pass
        node.safe_stop()
        if sample_log is not None:
            sample_log.close()
        if options.stats_out:
            write_stats(options.stats_out, node)
        node.destroy_node()
        rclpy.try_shutdown()
        if stop_signals.summary():  # last: the signals that came during the shutdown count too
            log_line(node, "warning", stop_signals.summary())
        stop_signals.ignore_until_exit()


if __name__ == "__main__":
    main()
