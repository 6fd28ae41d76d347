"""What every arash node shares on the ROS side: QoS profiles, topic names, JointState helpers.

This is the thin-bridge side of the project (it imports ROS message types and rclpy.qos); the
library core (kinematics, dynamics, control laws, protocol, emulator physics) does not import it.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from typing import Any, Callable

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSPresetProfiles,
    QoSProfile,
    ReliabilityPolicy,
)
from sensor_msgs.msg import JointState

from .config import JOINT_NAMES, ConfigError
from .operating_state import STATE_DISABLED, STATE_ENABLED, STATE_FAULT  # noqa: F401 (re-exported)
from .percentiles import histogram_percentiles_us  # noqa: F401 (re-exported)
from .placement import place_this_process

#: 1 kHz streams (measured_js, servo_jf, setpoint_js, ...): reliable so that a recorder loses
#: nothing, volatile (a late subscriber wants the next sample, not old ones), and a queue deep
#: enough for 100 ms of samples when a subscriber is briefly late. `ros2 topic echo` and
#: `ros2 bag record` adapt to what publishers offer, so they match it.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def qos_with_depth(profile: QoSProfile, depth: int) -> QoSProfile:
    """``profile`` (history kind, reliability, durability) with a history of ``depth`` messages:
    the driver's ``measured_js_history``, the benchmarks' ``--depth``/``--history``."""
    return QoSProfile(
        history=profile.history,
        depth=depth,
        reliability=profile.reliability,
        durability=profile.durability,
    )


#: What a 1 kHz publisher (measured_js, servo_jf, setpoint_js) offers: STREAM_QOS with a 1 s
#: history. A reader's receive queue holds about 512 messages while its process is not
#: scheduled; what overflows it is repaired by a reliable KEEP_LAST writer only while the writer
#: still holds it, so a reader stalled longer than the history loses those for good (README,
#: section bags). Subscriptions keep STREAM_QOS: a controller should not work through a second
#: of stale samples.
STREAM_PUBLISHER_QOS = qos_with_depth(STREAM_QOS, 1000)

#: Slow model outputs (gravity_js, mass_matrix, measured_cp, ... at 100 Hz by default).
MODEL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Latched state (operating_state, buttons, controller configuration): a late subscriber gets
#: the last value at once.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Events that must all reach a recorder (button changes): latched, with a small history.
EVENT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

DEFAULT_NAMESPACE = "/arash"

# CRTK names (https://crtk-robotics.readthedocs.io): measured_js, setpoint_js, servo_jf, servo_jp,
# measured_cp, operating_state.
TOPIC_MEASURED_JS = "measured_js"
#: The external controller's own copy of measured_js (same messages; a writer no other reader
#: joins, so `ros2 topic echo measured_js` starting never blocks the control path).
TOPIC_MEASURED_JS_CONTROL = "control/measured_js"
TOPIC_SETPOINT_JS = "setpoint_js"
TOPIC_SERVO_JF = "servo_jf"
TOPIC_SERVO_JP = "servo_jp"
TOPIC_MEASURED_CP = "measured_cp"
TOPIC_OPERATING_STATE = "operating_state"
TOPIC_BUTTONS = "buttons"
TOPIC_GRAVITY_JS = "gravity_js"
TOPIC_MASS_MATRIX = "mass_matrix"
TOPIC_CORIOLIS_MATRIX = "coriolis_matrix"
TOPIC_JACOBIAN = "jacobian"
TOPIC_DIAGNOSTICS = "/diagnostics"
#: The virtual eye (docs/eye.md): the tissue force a tool would feel (unscaled) and the force the
#: console renders, geometry_msgs/WrenchStamped at the tool tip in EYE_FRAME, every tick.
TOPIC_TISSUE_WRENCH = "eye/tissue_wrench"
TOPIC_RENDERED_WRENCH = "eye/rendered_wrench"
EYE_FRAME = "base"


def echo_qos(node, topic: str):
    """The QoS `ros2 topic echo` (Jazzy, default arguments) would subscribe ``topic`` with.

    ros2cli's echo starts from the ``sensor_data`` preset and adapts reliability and durability
    to what the publishers offer: RELIABLE only if every publisher is reliable, TRANSIENT_LOCAL
    only if every publisher is (ros2topic/api: choose_qos). Call after the publishers exist.
    """
    preset = QoSPresetProfiles.SENSOR_DATA.value  # a shared object: copy it, never modify it
    profile = QoSProfile(
        history=preset.history,
        depth=preset.depth,
        reliability=preset.reliability,
        durability=preset.durability,
    )
    publishers = node.get_publishers_info_by_topic(topic)
    if publishers:
        reliable = sum(
            1 for p in publishers if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        )
        transient = sum(
            1 for p in publishers if p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        )
        profile.reliability = (
            ReliabilityPolicy.RELIABLE
            if reliable == len(publishers)
            else ReliabilityPolicy.BEST_EFFORT
        )
        profile.durability = (
            DurabilityPolicy.TRANSIENT_LOCAL
            if transient == len(publishers)
            else DurabilityPolicy.VOLATILE
        )
    return profile


class JointStateError(ValueError):
    """A JointState message is not a valid ``[phi, psi, d]`` state; the message says why."""


def stamp_to_ns(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    """A new ``builtin_interfaces/Time`` for nanoseconds (>= 0)."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def make_joint_state(
    stamp_ns: int,
    position=None,
    velocity=None,
    effort=None,
    *,
    frame_id: str = "",
) -> JointState:
    """A new JointState with names ``[phi, psi, d]`` (a fresh message object on every call)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(JOINT_NAMES)
    if position is not None:
        msg.position = [float(v) for v in position]
    if velocity is not None:
        msg.velocity = [float(v) for v in velocity]
    if effort is not None:
        msg.effort = [float(v) for v in effort]
    return msg


def parse_joint_state(
    msg: JointState, require: tuple[str, ...] = ("position",), *, allow_unnamed: bool = False
) -> dict[str, np.ndarray]:
    """Validate a JointState of the console and return its fields in ``[phi, psi, d]`` order.

    Names may come in any order but must be exactly ``phi, psi, d``; every field in ``require``
    must have three finite entries; other non-empty fields must too. ``allow_unnamed``: a message
    without names (as CRTK clients send their commands) has its entries in ``[phi, psi, d]``
    order.

    Returns:
        ``{"position": (3,), "velocity": (3,), "effort": (3,)}`` for the fields present.

    Raises:
        JointStateError: wrong or duplicate names, wrong lengths, missing field, NaN or inf.
    """
    names = list(msg.name)
    if allow_unnamed and not names:
        names = list(JOINT_NAMES)
    if sorted(names) != sorted(JOINT_NAMES) or len(names) != len(JOINT_NAMES):
        raise JointStateError(f"names must be {list(JOINT_NAMES)}, got {names}")
    order = [names.index(joint) for joint in JOINT_NAMES]
    out: dict[str, np.ndarray] = {}
    for field in ("position", "velocity", "effort"):
        values = getattr(msg, field)
        if len(values) == 0:
            if field in require:
                raise JointStateError(f"{field} is required and empty")
            continue
        if len(values) != len(JOINT_NAMES):
            raise JointStateError(
                f"{field} has {len(values)} entries, expected {len(JOINT_NAMES)}"
            )
        array = np.array([values[i] for i in order], dtype=float)
        if not all(math.isfinite(v) for v in array):
            raise JointStateError(f"{field} has a non-finite entry: {array.tolist()}")
        out[field] = array
    return out


# ---------------------------------------------------------------------- logging
_CONSOLE_LEVELS = {
    "debug": "DEBUG",
    "info": "INFO",
    "warn": "WARN",
    "warning": "WARN",
    "error": "ERROR",
}


def log_line(node: Any, level: str, text: str) -> None:
    """Log ``text`` at ``level`` (``debug``, ``info``, ``warn`` or ``warning``, ``error``; any
    other is ``info``) as ``node``, from any thread, also once the context is shut down.

    While the context is up: ``node``'s logger (console and /rosout). Once it is down (rclpy's
    signal handler shuts it down at the first SIGINT, before ``KeyboardInterrupt`` reaches
    ``main``, so the whole safe stop runs after it): stderr, in the console's format, without
    the debug lines. The logger would also publish to /rosout through a publisher the shutdown
    invalidated, and rcl then adds "Failed to publish log message to rosout: publisher's
    context is invalid" to a clean stop. Stderr too from the moment a stop signal reached
    :class:`StopSignals`: rclpy shuts the context down from its own thread, so a line of the safe
    stop (the driver's event thread logs the disable) could pass ``context.ok()`` and reach rcl
    as the context went down.
    """
    if _stop_signalled or not node.context.ok():
        console_level = _CONSOLE_LEVELS.get(level, "INFO")
        if console_level != "DEBUG":
            name = node.get_logger().name
            print(f"[{console_level}] [{time.time():.9f}] [{name}]: {text}", file=sys.stderr)
        return
    logger = node.get_logger()
    # one call site per severity: rclpy refuses a severity change at one call site
    if level == "error":
        logger.error(text)
    elif level in ("warn", "warning"):
        logger.warning(text)
    elif level == "debug":
        logger.debug(text)
    else:
        logger.info(text)


class ThrottledLog:
    """Per-key log throttle: at most one message per key every ``period`` s (counting the rest)."""

    def __init__(self, period: float):
        self.period_ns = int(period * 1e9)
        self._last: dict[str, int] = {}
        self._suppressed: Counter = Counter()
        self.pending: list[tuple[str, str]] = []  # (level, text) for the node to log

    def log(self, level: str, key: str, text: str, now_ns: int) -> None:
        last = self._last.get(key)
        if last is not None and now_ns - last < self.period_ns:
            self._suppressed[key] += 1
            return
        self._last[key] = now_ns
        skipped = self._suppressed.pop(key, 0)
        self.pending.append(
            (level, text + (f" ({skipped} more since the last report)" if skipped else ""))
        )

    def drain(self) -> list[tuple[str, str]]:
        out, self.pending = self.pending, []
        return out


# ---------------------------------------------------------------------- services
def call_service(client: Any, request: Any, timeout: float, *, node: Any = None) -> Any | None:
    """Call a service client with ``request``: its response, or None when the service is not
    there or does not answer within ``timeout`` [s] each (waiting for it, then for the answer).
    With ``node``, spins it while waiting (a node nobody else spins); without, waits for the
    executor that spins the client's node."""
    if not client.wait_for_service(timeout_sec=timeout):
        return None
    future = client.call_async(request)
    if node is not None:
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    else:
        answered = threading.Event()
        future.add_done_callback(lambda _future: answered.set())
        answered.wait(timeout)
    return future.result() if future.done() else None


def call_trigger(client: Any, timeout: float, *, node: Any = None) -> tuple[bool, str]:
    """Call a ``std_srvs/Trigger`` client (``enable``, ``disable``, ``reset_fault``):
    ``(success, message)``, or ``(False, why)`` when the service is not there or does not answer
    within ``timeout`` [s] (:func:`call_service`)."""
    from std_srvs.srv import Trigger

    result = call_service(client, Trigger.Request(), timeout, node=node)
    if result is None:
        return False, f"{client.srv_name} not available or no answer within {timeout:.0f} s"
    return bool(result.success), result.message


# ---------------------------------------------------------------------- real-time priority
def set_thread_priority(priority: int) -> str:
    """SCHED_FIFO ``priority`` for the calling thread (0: leave it normal). Returns "" when
    granted, else the refusal with its reason (the caller logs it and runs on): without the
    privilege (root, CAP_SYS_NICE or an rtprio limit) a node still works, less promptly."""
    if priority <= 0:
        return ""
    try:  # Linux: pid 0 is the calling thread
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"SCHED_FIFO {priority} refused ({exc})"
    return ""


#: Name prefix of Fast DDS's own threads (reception per transport port: ``dds.shm.N``,
#: ``dds.udp.N``; events ``dds.ev.N``; the SHM watchdog), as Fast DDS 2.13+ names them.
DDS_THREAD_PREFIX = "dds."


def raise_dds_threads(priority: int) -> str:
    """SCHED_FIFO ``priority`` for this process's Fast DDS threads, so that a 1 kHz message is
    delivered to a real-time reader without waiting behind normal-priority work: for processes
    on a DDS control path (the driver with an external controller or a peer, the controller's
    native loop). They only deliver; a real-time thread that sends through a backlog would keep
    the CPU's ``ksoftirqd`` from running (docs/design/realtime.md). Threads the participant
    creates later keep normal scheduling. Returns "" when granted (or priority 0), else the
    refusals (the caller logs them and runs on)."""
    if priority <= 0:
        return ""
    refused: list[str] = []
    raised = 0
    for tid in sorted(os.listdir("/proc/self/task")):
        try:
            with open(f"/proc/self/task/{tid}/comm", encoding="ascii", errors="replace") as comm:
                name = comm.read().strip()
        except OSError:  # the thread ended meanwhile
            continue
        if not name.startswith(DDS_THREAD_PREFIX):
            continue
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
            raised += 1
        except (OSError, AttributeError) as exc:
            refused.append(f"{name}: {exc}")
    if refused:
        return f"SCHED_FIFO {priority} for DDS threads refused ({'; '.join(refused[:3])})"
    return (
        ""
        if raised
        else f"SCHED_FIFO {priority} for DDS threads: no thread named {DDS_THREAD_PREFIX}* found"
    )


#: s: how long a Python thread keeps the GIL while another waits (CPython's default is 5 ms).
#: A node whose executor must take a 1 kHz message while a log writer or publisher thread is
#: busy hands it over every 0.5 ms instead.
GIL_SWITCH_INTERVAL = 0.0005


def hand_over_gil_often() -> None:
    """Set the interpreter's switch interval to :data:`GIL_SWITCH_INTERVAL`."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)


#: Set by the first stop signal (:meth:`StopSignals.handle`): from then on :func:`log_line`
#: writes stderr, since rclpy is shutting the context down concurrently.
_stop_signalled = False

#: The signals that stop a process owning motors the way Ctrl-C does.
STOP_SIGNALS: tuple[signal.Signals, ...] = (
    signal.SIGINT,
    signal.SIGTERM,
    signal.SIGHUP,
    signal.SIGQUIT,
)


class StopSignals:
    """The first of :data:`STOP_SIGNALS` stops the process (KeyboardInterrupt in the main thread,
    so ``main``'s ``finally`` runs the safe stop); every later one is counted and does nothing
    else, so that no second signal (a supervisor's SIGTERM after its SIGINT, a storm of SIGHUP)
    can cut the safe stop short: the amplifiers-off COMMAND, the stats file, the bag.

    Without this, a second SIGINT raised KeyboardInterrupt inside the driver's ``safe_stop``
    (in ``_dds.close()``: ``terminate called without an active exception``, abort), and by default
    Python dies on SIGHUP and SIGQUIT at once. Use :func:`install_stop_signals`.

    The first signal shuts the rclpy context down from a thread of its own (``shutdown``), as
    rclpy's own SIGINT handler does, which ends the spin. It raises KeyboardInterrupt only
    while :attr:`interrupt` is true (start-up: nothing moves yet, and the start-up code stops
    where it is); ``main`` clears it as the spin begins, because Python runs the handler between
    any two bytecodes of the running node, also inside a ``__del__`` (rclpy's
    ``Future.__del__``, seen under load), where the exception is printed as "Exception ignored"
    with a traceback and dropped: a SIGHUP's stop was lost with it.
    """

    def __init__(self, shutdown: Callable[[], None] = rclpy.try_shutdown) -> None:
        #: The name of the signal that started the stop (None: none yet).
        self.first: str | None = None
        #: Signals received after it, by name (counted in the handler; a storm stays bounded).
        self.later: Counter[str] = Counter()
        self._shutdown = shutdown
        #: Whether the first signal raises KeyboardInterrupt (True until the spin begins).
        self.interrupt = True

    def handle(self, signum: int, _frame: Any) -> None:
        """The Python-level handler (it runs in the main thread, between bytecodes).

        Raises:
            KeyboardInterrupt: at the first signal, while :attr:`interrupt` is true.
        """
        if self.first is not None:
            self.later[signal.Signals(signum).name] += 1
            return
        global _stop_signalled
        _stop_signalled = True
        self.first = signal.Signals(signum).name
        # not here: the main thread may hold the context's lock at this bytecode
        threading.Thread(target=self._shutdown, name="arash-stop-signal", daemon=True).start()
        if self.interrupt:
            raise KeyboardInterrupt(self.first)

    def shield(self) -> None:
        """From now on no signal interrupts: the stop has begun, whatever began it (an exception,
        the end of the run). Call first thing in ``main``'s ``finally``, inside a
        ``try: ... except KeyboardInterrupt: pass``: a first signal whose handler runs as this
        call begins raises there once (never again), and must not skip the safe stop after it."""
        if self.first is None:
            self.first = "(none: the run ended)"

    def ignore_until_exit(self) -> None:
        """Ignore the stop signals for the rest of the process (call last in ``main``): rclpy's
        shutdown puts its saved handlers back (SIGTERM's default kills), and the interpreter's
        finalisation restores the default of every Python handler, which would end a clean stop
        with a signal's exit status (129 for SIGHUP)."""
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    def summary(self) -> str | None:
        """A line about the signals that came during the stop, or None."""
        if not self.later:
            return None
        names = ", ".join(f"{count} {name}" for name, count in sorted(self.later.items()))
        return f"stop began with {self.first}; ignored during the safe stop: {names}"


def install_stop_signals() -> StopSignals:
    """Install :class:`StopSignals` for :data:`STOP_SIGNALS`. Call it before ``rclpy.init``:
    rclpy's own SIGINT and SIGTERM handlers (they wake the executor and shut the context down)
    then chain to this one.

    Raises:
        RuntimeError: rclpy's signal handlers are installed already (they would be replaced, and
            the executor would not wake on a signal).
    """
    from rclpy.signals import SignalHandlerOptions, get_current_signal_handlers_options

    if get_current_signal_handlers_options() != SignalHandlerOptions.NO:
        raise RuntimeError("install_stop_signals() must come before rclpy.init()")
    signals = StopSignals()
    for sig in STOP_SIGNALS:
        signal.signal(sig, signals.handle)
    return signals


# ---------------------------------------------------------------------- executors
def _events_executor() -> Any:
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


_EXECUTORS: dict[str, Callable[[], Any]] = {
    "single": SingleThreadedExecutor,
    "multi": lambda: MultiThreadedExecutor(num_threads=2),
    "events": _events_executor,
}
#: Executor names for ``--executor`` options. ``events`` (rclpy.experimental.EventsExecutor, a
#: C++ event queue) costs far less Python time per message than the wait-set executors (README).
EXECUTOR_NAMES = tuple(sorted(_EXECUTORS))


def make_executor(name: str) -> Any:
    """An rclpy executor by name (``single``, ``multi``, ``events``)."""
    return _EXECUTORS[name]()


def shut_down_under_us(node: Any) -> bool:
    """Whether a RuntimeError (rclpy's RCLError) just caught in a node's main is the shutdown:
    a SIGINT shuts the context down from the signal handler, and a take or publish in flight
    then fails inside rclpy (ros/joint_state_publisher#117) before KeyboardInterrupt arrives.
    False while the context is up (a real error: re-raise it) or before the node exists.
    ``node``: a node or an executor (anything with the ``context`` it runs in)."""
    return node is not None and not node.context.ok()


def spin(executor: Any, name: str) -> None:
    """Spin until shutdown. This rclpy's EventsExecutor.spin() runs no timers (spin_once does),
    and its callbacks cannot take MessageInfo: with it, loop on spin_once.

    Returns when the context is shut down, also when the shutdown itself made the executor
    fail: rclpy's SIGINT handler shuts the context down from its own thread, and the executor
    building its next wait set meanwhile raises RCLError ("the given context is not valid")
    before KeyboardInterrupt reaches the main thread (seen in a signal storm, exit 1).

    Raises:
        RuntimeError: an rclpy error while the context is still up (a real error).
    """
    try:
        if name == "events":
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        else:
            executor.spin()
    except RuntimeError:
        if not shut_down_under_us(executor):
            raise


def run_node(
    prog: str,
    description: str,
    role: str,
    make_node: Callable[[], Any],
    args: list[str] | None = None,
    *,
    on_start: Callable[[Any], None] | None = None,
) -> int:
    """The ``main`` of a node that spins one executor until shutdown; its exit code.

    The process is placed for ``role`` (config/realtime.yaml) before rclpy starts (its threads
    inherit the CPUs), rclpy is initialised, ``--executor`` picks the executor, then
    :func:`spin_node`, then the context is shut down.

    Returns:
        0, or 2 after a ``ConfigError`` (a bad parameter or configuration file), printed as
        ``prog: error: ...`` on stderr.
    """
    try:  # before rclpy: its threads inherit the CPUs
        place_this_process(role)
    except ConfigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=args)
    try:
        parser = argparse.ArgumentParser(prog=prog, description=description)
        parser.add_argument(
            "--executor",
            choices=EXECUTOR_NAMES,
            default="events",
            help="rclpy executor (default events: a 1 kHz measured_js costs ~10x less Python time "
            "than with the wait-set executors; README)",
        )
        options = parser.parse_args(rclpy.utilities.remove_ros_args(args)[1:])
        return spin_node(prog, make_node, options.executor, on_start=on_start)
    finally:
        rclpy.try_shutdown()  # the signal handler may have shut it down already


def spin_node(
    prog: str,
    make_node: Callable[[], Any],
    executor_name: str,
    *,
    on_start: Callable[[Any], None] | None = None,
) -> int:
    """Make the node, call ``on_start(node)``, spin it on the executor ``executor_name`` until
    shutdown; then print its ``summary()`` and destroy it, whatever ended the spin. The
    caller initialised rclpy and shuts it down.

    Jazzy's shutdown idiom (ros2/demos): KeyboardInterrupt and ExternalShutdownException end
    the spin quietly, and so does an RCLError raised by the shutdown itself
    (:func:`shut_down_under_us`); any other error propagates.

    Returns:
        0, or 2 after a ``ConfigError`` (printed as ``prog: error: ...`` on stderr).
    """
    node = None
    try:
        node = make_node()
        if on_start is not None:
            on_start(node)
        executor = make_executor(executor_name)
        executor.add_node(node)
        gc.collect()
        gc.freeze()  # start-up objects out of the collector's way: no long pauses later
        spin(executor, executor_name)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if not shut_down_under_us(node):
            raise
    except ConfigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            print(f"{prog}: {node.summary()}", flush=True)
            node.destroy_node()
    return 0
