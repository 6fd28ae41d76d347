"""ROS 2 lifecycle driver of the console board: UDP (protocol v1) <-> CRTK topics.

    python -m arash_driver.driver_node [--executor single|multi|events] \
        --ros-args -r __ns:=/arash [-p board_host:=... -p board_port:=...] [--params-file config/driver.yaml]

A thin bridge over :class:`arash_driver.driver_core.DriverCore` (all decisions are there):

* a dedicated receive thread blocks on the UDP socket, hands each datagram to the core, sends
  the COMMAND the core builds for it, and publishes ``measured_js`` (and ``buttons`` on change);
* the executor runs the ``servo_jf`` subscription (a COMMAND is sent from inside its callback),
  the services ``enable``/``disable``/``reset_fault``, a housekeeping timer (hello, link loss)
  and the ``/diagnostics`` timer.

One lock (a condition variable) guards the core, so building and sending a COMMAND is atomic
(COMMAND seqs reach the socket in order: the board drops a COMMAND whose seq is not newer).

Topics (relative to the namespace): ``measured_js`` (JointState, STREAM_PUBLISHER_QOS with a
history of ``measured_js_history``), ``servo_jf`` (JointState, efforts only, STREAM_QOS),
``operating_state`` (String, LATCHED_QOS), ``buttons`` (Joy, buttons = [handle, pedal],
EVENT_QOS), ``/diagnostics``.
Services: ``enable``, ``disable``, ``reset_fault`` (std_srvs/Trigger).
"""

from __future__ import annotations

import argparse
from collections import deque
import select
import array
import os
import socket
import struct
import sys
import threading
import time
from typing import Any, Callable, Protocol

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
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from arash_dynamics.config import ConfigError
from arash_dynamics.ros_common import (
    EXECUTOR_NAMES,
    make_executor,
    spin,
    EVENT_QOS,
    LATCHED_QOS,
    STREAM_PUBLISHER_QOS,
    STREAM_QOS,
    TOPIC_BUTTONS,
    TOPIC_DIAGNOSTICS,
    TOPIC_MEASURED_JS,
    TOPIC_OPERATING_STATE,
    TOPIC_SERVO_JF,
    JointStateError,
    make_joint_state,
    ns_to_stamp,
    parse_joint_state,
    qos_with_depth,
    stamp_to_ns,
)

from .driver_core import (
    DriverCore,
    DriverCoreError,
    DriverSettings,
    MeasuredSample,
    OutgoingCommand,
    default_parameters,
)
from .protocol import BUTTON_HANDLE, BUTTON_PEDAL

_RECV_BUFFER = 2048
_MAX_BATCH = 256             # datagrams taken from the socket at once when the thread fell behind
_SOCKET_POLL = 0.05          # s: receive timeout, so the thread sees a stop request
_HOUSEKEEPING_PERIOD = 0.02  # s: hello and link-loss checks (50 Hz)
_STOP_ANSWER_WAIT = 0.02     # s: on deactivate, how long the final COMMAND may wait for a STATE
_TIMESPEC = struct.Struct("@ll")


class SampleConsumer(Protocol):
    """An in-process controller: joint efforts [N m, N m, N] for a sample, or None."""

    def on_sample(self, sample: MeasuredSample) -> np.ndarray | None: ...


class DriverNode(LifecycleNode):
    """Lifecycle node bridging the console board (UDP) to ROS 2; see the module docstring."""

    def __init__(self, *, node_name: str = "driver", message_info: bool = True, **kwargs: Any):
        """
        Args:
            node_name: the node's name (``<ns>/driver`` names its diagnostics).
            message_info: take ``servo_jf`` with its rmw MessageInfo, for the DDS-reception ->
                send latency; False with this rclpy's EventsExecutor, which cannot deliver it.
            kwargs: passed to :class:`rclpy.node.Node` (context, namespace, parameter_overrides).
        """
        super().__init__(node_name, **kwargs)
        self._message_info = message_info
        for name, value in default_parameters().items():
            self.declare_parameter(
                name, value, ParameterDescriptor(dynamic_typing=isinstance(value, list), read_only=False)
            )
        self._cond = threading.Condition(threading.Lock())
        self._core: DriverCore | None = None
        self._settings: DriverSettings | None = None
        self._sock: socket.socket | None = None
        self._board_address: tuple[str, int] | None = None
        self._thread: threading.Thread | None = None
        self._publisher_thread: threading.Thread | None = None
        self._outbox_samples: deque[tuple[MeasuredSample, int, int, Any]] = deque()
        self._outbox_ready = threading.Event()
        self._stop = threading.Event()
        self._consumer: SampleConsumer | None = None
        self._kernel_stamps = False
        self._last_buttons: int | None = None
        self._pub_measured = self._pub_state = self._pub_buttons = self._pub_diag = None
        self._entities: list[Any] = []

    # ------------------------------------------------------------------ public API
    @property
    def core(self) -> DriverCore | None:
        """The driver core (None before configure); lock-free reads of counters are fine."""
        return self._core

    @property
    def local_port(self) -> int | None:
        """The UDP port the driver sends from (after configure)."""
        return None if self._sock is None else self._sock.getsockname()[1]

    def attach_controller(self, consumer: SampleConsumer) -> None:
        """Run ``consumer.on_sample(sample)`` in the receive thread for every new STATE; its
        efforts go through the same safety path as a ``servo_jf`` and are sent before
        ``measured_js`` is published; then ``consumer.after_command(sample)`` if it has one (its
        own publishing, off the critical path). The node then does not subscribe to ``servo_jf``."""
        if not callable(getattr(consumer, "on_sample", None)):
            raise TypeError(f"{consumer!r} has no on_sample(sample) method")
        with self._cond:
            self._consumer = consumer

    def detach_controller(self) -> None:
        with self._cond:
            self._consumer = None

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        params = {name: self.get_parameter(name).value for name in default_parameters()}
        try:
            settings = DriverSettings.from_parameters(params)
            infos = socket.getaddrinfo(settings.board_host, settings.board_port, socket.AF_INET, socket.SOCK_DGRAM)
        except (DriverCoreError, ConfigError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        except OSError as exc:
            self.get_logger().error(f"configure failed: cannot resolve board_host {settings.board_host!r}: {exc}")
            return TransitionCallbackReturn.FAILURE
        board = infos[0][4][:2]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(("0.0.0.0", settings.local_port))
        except OSError as exc:
            sock.close()
            self.get_logger().error(f"configure failed: cannot bind UDP port {settings.local_port}: {exc}")
            return TransitionCallbackReturn.FAILURE
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_TIMESTAMPNS, 1)
            self._kernel_stamps = True
        except (OSError, AttributeError):
            self._kernel_stamps = False
        sock.settimeout(_SOCKET_POLL)
        self._settings = settings
        self._board_address = board
        self._core = DriverCore(settings, board_address=board)
        self._sock = sock
        self._create_ros_entities(settings)
        self._stop.clear()
        self._thread = threading.Thread(target=self._receive_loop, name="arash-driver-udp", daemon=True)
        self._publisher_thread = threading.Thread(target=self._publish_loop, name="arash-driver-pub", daemon=True)
        self._publisher_thread.start()
        self._thread.start()
        self.get_logger().info(
            f"configured: board {board[0]}:{board[1]}, local UDP port {self.local_port}, "
            f"lockstep={settings.lockstep}, encoder_scale={settings.encoder_scale}"
        )
        return TransitionCallbackReturn.SUCCESS

    def _create_ros_entities(self, settings: DriverSettings) -> None:
        self._pub_measured = self.create_publisher(
            JointState, TOPIC_MEASURED_JS, qos_with_depth(STREAM_PUBLISHER_QOS, settings.measured_js_history))
        self._pub_state = self.create_publisher(String, TOPIC_OPERATING_STATE, LATCHED_QOS)
        self._pub_buttons = self.create_publisher(Joy, TOPIC_BUTTONS, EVENT_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
        self._entities = [
            self._pub_measured,
            self._pub_state,
            self._pub_buttons,
            self._pub_diag,
            self.create_service(Trigger, "enable", self._on_enable),
            self.create_service(Trigger, "disable", self._on_disable),
            self.create_service(Trigger, "reset_fault", self._on_reset_fault),
            self.create_timer(_HOUSEKEEPING_PERIOD, self._on_housekeeping),
            self.create_timer(settings.diagnostics_period, self._on_diagnostics),
        ]
        if self._consumer is None:
            self._entities.append(self.create_subscription(
                JointState, TOPIC_SERVO_JF, self._on_servo_jf_info if self._message_info else self._on_servo_jf, STREAM_QOS
            ))
        else:
            # In-process controller: its own servo_jf (published for monitoring) must not come
            # back through DDS into this process's executor at 1 kHz (GIL time taken from the
            # receive thread); another source of servo_jf is not listened to either.
            self.get_logger().info(f"in-process controller attached: not subscribing to {TOPIC_SERVO_JF}")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._cond:
            if self._core is None:
                return TransitionCallbackReturn.FAILURE
            self._core.set_active(True)
            self._flush()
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
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.safe_stop()
        return TransitionCallbackReturn.SUCCESS

    def safe_stop(self) -> None:
        """Zero torque and amplifiers off, then close the socket; safe to call at any time and
        more than once (``main``'s ``finally`` calls it)."""
        self._amplifiers_off_and_stop_streaming()
        self._close()

    def _amplifiers_off_and_stop_streaming(self) -> None:
        with self._cond:
            core = self._core
            if core is None or self._sock is None:
                return
            core.request_disable(time.monotonic_ns())
            self._flush()
            if core.active and core.latest is not None and core.answered(core.latest.seq) and core.link_up(time.monotonic_ns()):
                # Let the receive thread answer the next STATE with ENABLE clear, so the last
                # COMMAND still answers exactly one STATE; bounded: a dead link must not hold up
                # the shutdown (then stop_command sends one with state_seq 0).
                sent = sum(core.stats.commands_sent.values())
                self._cond.wait_for(lambda: sum(core.stats.commands_sent.values()) > sent, _STOP_ANSWER_WAIT)
                if sum(core.stats.commands_sent.values()) == sent:
                    self._send(core.stop_command(time.monotonic_ns()))
            else:
                self._send(core.stop_command(time.monotonic_ns()))
            core.set_active(False)
            self._flush()

    def _close(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(2.0)
        publisher, self._publisher_thread = self._publisher_thread, None
        self._outbox_ready.set()
        if publisher is not None and publisher is not threading.current_thread():
            publisher.join(2.0)   # what was received is still published
        for entity in self._entities:
            self._destroy_entity(entity)
        self._entities = []
        self._pub_measured = self._pub_state = self._pub_buttons = self._pub_diag = None
        with self._cond:
            sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def _destroy_entity(self, entity: Any) -> None:
        if isinstance(entity, Publisher):
            self.destroy_publisher(entity)
        elif isinstance(entity, Subscription):
            self.destroy_subscription(entity)
        elif isinstance(entity, Service):
            self.destroy_service(entity)
        elif isinstance(entity, Timer):
            self.destroy_timer(entity)

    # ------------------------------------------------------------------ helpers (lock held)
    def _send(self, command: OutgoingCommand | None) -> None:
        if command is None or self._sock is None or self._board_address is None or self._core is None:
            return
        try:
            self._sock.sendto(command.data, self._board_address)
        except OSError as exc:
            self._core.stats.send_errors += 1
            self._core.logs.log("error", "send", f"sending a COMMAND failed: {exc}", time.monotonic_ns())

    def _flush(self) -> None:
        """Log the core's pending messages, publish operating_state if it changed."""
        core = self._core
        if core is None:
            return
        for level, text in core.drain_logs():
            self._log(level, text)
        changed = core.take_state_change()
        if changed is not None and self._pub_state is not None and self.context.ok():
            self._pub_state.publish(String(data=changed))

    def _log(self, level: str, text: str) -> None:
        # one call site per severity: rclpy refuses a severity change at one call site
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warn":
            logger.warning(text)
        elif level == "info":
            logger.info(text)
        else:
            logger.debug(text)

    # ------------------------------------------------------------------ receive thread
    def _receive(self, sock: socket.socket) -> tuple[bytes, Any, int]:
        if not self._kernel_stamps:
            data, source = sock.recvfrom(_RECV_BUFFER)
            return data, source, time.time_ns()
        data, ancillary, _flags, source = sock.recvmsg(_RECV_BUFFER, socket.CMSG_SPACE(_TIMESPEC.size))
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == socket.SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                return data, source, sec * 1_000_000_000 + nsec
        return data, source, time.time_ns()

    def _receive_loop(self) -> None:
        sock = self._sock
        priority = self._settings.receive_thread_priority if self._settings is not None else 0
        if priority > 0:
            try:   # Linux: pid 0 = this thread
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                self.get_logger().info(f"receive thread: SCHED_FIFO priority {priority}")
            except (OSError, AttributeError) as exc:
                self.get_logger().warning(f"receive thread: SCHED_FIFO {priority} refused ({exc}); normal scheduling")
        while sock is not None and not self._stop.is_set():
            try:
                data, source, receive_ns = self._receive(sock)
            except socket.timeout:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    break
                self.get_logger().error(f"UDP receive failed: {exc}", throttle_duration_sec=1.0)
                time.sleep(_SOCKET_POLL)  # e.g. ICMP port unreachable surfacing: do not spin
                continue
            # If this thread fell behind (descheduled, the GIL), more datagrams wait in the
            # socket: take them all now. Each STATE is still tracked and published, but only the
            # newest is controlled, so a backlog never turns into commands from stale samples.
            batch = [(data, source, receive_ns)]
            # (select, not MSG_DONTWAIT: a socket with a timeout waits that long before any recv)
            while len(batch) < _MAX_BATCH and select.select([sock], [], [], 0.0)[0]:
                try:
                    batch.append(self._receive(sock))
                except OSError:
                    break
            try:
                newest = len(batch) - 1
                for index, (data, source, receive_ns) in enumerate(batch):
                    self._on_datagram(data, source, receive_ns, control=index == newest)
            except Exception as exc:  # noqa: BLE001 - never let the receive thread die
                if self._stop.is_set() or not self.context.ok():
                    break    # shutting down: a publish may race the context's end
                self.get_logger().error(f"receive thread: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0)

    def _on_datagram(self, data: bytes, source: Any, receive_ns: int, *, control: bool = True) -> None:
        mono = time.monotonic_ns()
        woken_ns = time.time_ns()
        with self._cond:
            core = self._core
            if core is None:
                return
            sample = core.on_datagram(data, source, receive_ns, mono)
            consumer = self._consumer
            if sample is not None and not control:
                core.stats.backlog_skipped += 1   # a newer STATE is already queued: no command for this one
            elif sample is not None and consumer is None:
                self._send(core.auto_command(sample, mono))
            self._flush()
            self._cond.notify_all()
        if sample is None:
            return
        after = None
        if control and consumer is not None:
            try:
                result: Any = consumer.on_sample(sample)
            except Exception as exc:  # noqa: BLE001 - a controller bug means zero current, not a dead driver
                result = exc
            with self._cond:
                self._send(core.command_from_consumer(sample, result, time.monotonic_ns()))
                core.command_latency_ns.append(time.time_ns() - receive_ns)
                self._flush()
            after = getattr(consumer, "after_command", None)
        # measured_js (and the consumer's servo_jf/setpoint_js) go out from the publisher thread:
        # a publish costs 50-150 us of Python each, which must not delay the next STATE.
        self._outbox_samples.append((sample, receive_ns, woken_ns, after))
        self._outbox_ready.set()
        if control and consumer is None and core.settings.lockstep:
            self._lockstep_answer(core, sample.seq)

    def _publish_loop(self) -> None:
        """Publisher thread: measured_js, buttons and the in-process controller's topics, in order."""
        outbox, ready = self._outbox_samples, self._outbox_ready
        while True:
            ready.wait(_SOCKET_POLL)
            ready.clear()
            while outbox:
                sample, receive_ns, woken_ns, after = outbox.popleft()
                try:
                    self._publish_sample(sample)
                except Exception as exc:  # noqa: BLE001 - e.g. RCLError: context shut down under us
                    if not self.context.ok():
                        return  # SIGINT shut the context down between the check and the publish
                    self.get_logger().error(f"measured_js publish: {type(exc).__name__}: {exc}",
                                            throttle_duration_sec=1.0)
                if after is not None:
                    try:
                        after(sample)
                    except Exception as exc:  # noqa: BLE001 - monitoring must not stop the driver
                        self.get_logger().error(f"controller after_command: {type(exc).__name__}: {exc}",
                                                throttle_duration_sec=1.0)
                core = self._core
                if core is not None:
                    published_ns, now = time.time_ns(), time.monotonic_ns()
                    core.record_latency("receive_to_publish", now, published_ns - receive_ns)
                    core.record_latency("wakeup", now, woken_ns - receive_ns)
                    core.record_latency("process", now, published_ns - woken_ns)
            if self._stop.is_set() and not outbox:
                return

    def _lockstep_answer(self, core: DriverCore, seq: int) -> None:
        with self._cond:
            if core.awaiting_controller(seq, time.monotonic_ns()):
                self._cond.wait_for(lambda: core.answered(seq) or self._stop.is_set(), core.settings.lockstep_wait)
                self._send(core.lockstep_fallback(seq, time.monotonic_ns()))
                self._flush()

    def _publish_sample(self, sample: MeasuredSample) -> None:
        publisher = self._pub_measured
        if publisher is None or not self.context.ok():
            return
        msg = make_joint_state(sample.stamp_ns)
        # array.array('d') fields skip rosidl's per-element checks of a list (20 % of the message)
        msg.position = array.array("d", sample.position)
        msg.velocity = array.array("d", sample.velocity)
        msg.effort = array.array("d", sample.effort)
        publisher.publish(msg)
        if sample.buttons != self._last_buttons:
            self._last_buttons = sample.buttons
            self._publish_buttons(sample.stamp_ns, sample.buttons)

    def _publish_buttons(self, stamp_ns: int, buttons: int) -> None:
        publisher = self._pub_buttons
        if publisher is None or not self.context.ok():
            return
        msg = Joy()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.buttons = [int(bool(buttons & BUTTON_HANDLE)), int(bool(buttons & BUTTON_PEDAL))]
        publisher.publish(msg)

    # ------------------------------------------------------------------ executor callbacks
    def _on_servo_jf_info(self, msg: JointState, info: Any) -> None:
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        self._on_servo_jf(msg, received)

    def _on_servo_jf(self, msg: JointState, received_ns: int | None = None) -> None:
        start = time.monotonic_ns()
        with self._cond:
            core = self._core
            if core is None:
                return
            if not core.active:
                core.stats.commands_dropped["servo_while_inactive"] += 1
                return
            if self._consumer is not None:
                core.count_ignored_servo()
                return
        try:
            effort, error = parse_joint_state(msg, require=("effort",))["effort"], ""
        except JointStateError as exc:
            effort, error = None, str(exc)
        stamp_ns = stamp_to_ns(msg.header.stamp)
        with self._cond:
            command = core.command_from_effort(effort, start, stamp_ns=stamp_ns, error=error)
            self._send(command)
            if command is not None:
                sent = time.monotonic_ns()
                core.record_latency("servo_to_send", sent, sent - start)
                if received_ns:
                    core.record_latency("dds_to_send", sent, time.time_ns() - received_ns)
            self._flush()
            self._cond.notify_all()

    def _service(self, request: Callable[[int], tuple[bool, str]], response: Trigger.Response) -> Trigger.Response:
        with self._cond:
            if self._core is None:
                response.success, response.message = False, "driver is not configured"
                return response
            response.success, response.message = request(time.monotonic_ns())
            self._flush()
        return response

    def _on_enable(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        return self._service(lambda now: self._core.request_enable(now), response)  # type: ignore[union-attr]

    def _on_disable(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        return self._service(lambda now: self._core.request_disable(now), response)  # type: ignore[union-attr]

    def _on_reset_fault(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        return self._service(lambda now: self._core.request_reset_fault(now), response)  # type: ignore[union-attr]

    def _on_housekeeping(self) -> None:
        with self._cond:
            if self._core is None:
                return
            self._send(self._core.housekeeping(time.monotonic_ns()))
            self._flush()

    def _on_diagnostics(self) -> None:
        with self._cond:
            core = self._core
            if core is None or self._pub_diag is None:
                return
            view = core.diagnostics_view()
            latest = core.latest
        level, message, values = view.diagnostics(time.monotonic_ns())
        namespace = self.get_namespace().rstrip("/")
        status = DiagnosticStatus(
            level=bytes([level]),
            name=f"{namespace}/driver",
            message=message,
            hardware_id=f"{core.settings.board_host}:{core.settings.board_port}",
            values=[KeyValue(key=key, value=value) for key, value in values],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(array)
        if latest is not None and core.active:
            self._publish_buttons(latest.stamp_ns, latest.buttons)


#: Chosen from the benchmark (README, section driver): the receive path does not depend on it; the
#: EventsExecutor (C++ event queue) gave the best servo_jf p50 and the freshest commands.
DEFAULT_EXECUTOR = "events"


def main(args: list[str] | None = None) -> None:
    """Run the driver (``--executor`` picks the rclpy executor; see README for the numbers)."""
    rclpy.init(args=args)
    parser = argparse.ArgumentParser(prog="driver_node", description=__doc__.split("\n")[0])
    parser.add_argument("--executor", choices=EXECUTOR_NAMES, default=DEFAULT_EXECUTOR,
                        help=f"rclpy executor for subscriptions, services and timers (default: {DEFAULT_EXECUTOR})")
    parser.add_argument("--switch-interval", type=float, default=None, metavar="S",
                        help="sys.setswitchinterval of this process: how long the receive thread may wait "
                             "for the GIL (default: Python's 0.005)")
    options = parser.parse_args(rclpy.utilities.remove_ros_args(args)[1:])
    if options.switch_interval is not None:
        if not options.switch_interval > 0:
            parser.error(f"--switch-interval must be > 0 s, got {options.switch_interval}")
        sys.setswitchinterval(options.switch_interval)
    try:
        node = DriverNode(message_info=options.executor != "events")
    except ConfigError as exc:
        rclpy.try_shutdown()
        raise SystemExit(f"driver_node: {exc}") from None
    executor = make_executor(options.executor)
    try:
        if node.get_parameter("autostart").value:
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise SystemExit("driver_node: configure failed (see the log)")
            if node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                raise SystemExit("driver_node: activate failed (see the log)")
        executor.add_node(node)
        spin(executor, options.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.safe_stop()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
