"""Driver and controller in one process: the controller runs inside the real-time core.

``python -m arash_control.console_node [--sample-log F.csv] [--stats-out F.json]
[--record-output DIR [--trainee ID] [--trainer ID] [--note TEXT] [--storage mcap|sqlite3]
[--eye-task JSON]]
[--executor single] --ros-args -r __ns:=/arash --params-file P.yaml`` (entry point
``console_node``; ``ros_ws/console.sh`` starts it and writes ``P.yaml`` keyed by
``/arash/driver`` and ``/arash/controller``: a ``-p`` override cannot name a node inside a
namespace).

The driver's native core owns the 1 kHz path: for each STATE its thread runs the controller
(``arash::control::Controller``, the same code as the separate arrangement's controller node)
and sends the COMMAND, without Python. This process's Python side is only faces:

* the driver node (topics, services, diagnostics; it publishes the controller's ``servo_jf``
  and ``setpoint_js`` from the core's sample records);
* the controller node (its parameters: checked here, forwarded to the core, refused with the
  core's reason; its ``servo_jp`` goes into the core's follow ring);
* optionally the session recorder, which writes ``measured_js``, ``servo_jf`` and
  ``setpoint_js`` from its own sample ring (every STATE, in order) and the other topics
  through DDS; and the sample log of ``ros_ws/demo.sh``'s summary.
"""

from __future__ import annotations

import argparse
import gc
import sys
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from arash_driver.driver_node import DriverNode, place_driver_process, write_stats
from arash_driver.run_log import SampleLog
from arash_dynamics import placement
from arash_dynamics.config import ConfigError
from arash_dynamics.ros_common import (
    EXECUTOR_NAMES,
    STREAM_PUBLISHER_QOS,
    make_executor,
    qos_with_depth,
    spin,
    install_stop_signals,
    log_line,
)

from .controller_node import ControllerNode
from .session.bag_metadata import STORAGE_CHOICES, BagError, software_version
from .session.bag_recorder import BagRecorder


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="console_node", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--sample-log", type=Path, default=None, help="CSV of every sample (run_log.COLUMNS)"
    )
    parser.add_argument(
        "--stats-out", type=Path, default=None, help="JSON with the driver's counters at exit"
    )
    parser.add_argument(
        "--executor",
        choices=EXECUTOR_NAMES,
        default="single",
        help="rclpy executor of the faces' services, parameters and timers (default: single)",
    )
    parser.add_argument(
        "--record-output",
        type=Path,
        default=None,
        metavar="DIR",
        help="record a session bag into DIR (the 1 kHz streams from the core's ring)",
    )
    parser.add_argument("--trainee", default=None, help="trainee ID (bag metadata)")
    parser.add_argument("--trainer", default=None, help="trainer ID (bag metadata)")
    parser.add_argument("--note", default=None, help="free-text note (bag metadata)")
    parser.add_argument(
        "--storage", choices=STORAGE_CHOICES, default=None, help="bag storage (default mcap)"
    )
    parser.add_argument(
        "--eye-task",
        default=None,
        metavar="JSON",
        help="a task session on the virtual eye (bag metadata eye_task; docs/eye.md): the bag "
        "also records the eye's wrenches",
    )
    return parser


def _recorder(options: argparse.Namespace, namespace: str) -> BagRecorder:
    values = {
        "output": str(options.record_output),
        "console_namespace": namespace,
        "trainee": options.trainee,
        "trainer": options.trainer,
        "note": options.note,
        "storage": options.storage,
        "software_version": software_version(),
        "eye_task": options.eye_task,
    }
    overrides = [
        Parameter(name, value=value) for name, value in values.items() if value is not None
    ]
    return BagRecorder(parameter_overrides=overrides)


def build_console(namespace: str | None = None) -> tuple[DriverNode, ControllerNode]:
    """A driver whose core hosts the controller, and the controller's face, in ``namespace``
    (None: from the command line's remapping): the combined arrangement's pair of nodes."""
    kwargs = {} if namespace is None else {"namespace": namespace}
    driver = DriverNode(**kwargs)
    controller = ControllerNode(
        in_core=(
            lambda request, check_only: driver.control(request, check_only=check_only),
            lambda q, qd: driver.core is not None and driver.core.submit_follow(q, qd),
        ),
        **kwargs,
    )
    driver.attach_controller(controller.core.core_arguments)
    driver.controller_report = controller.report_from_core
    driver.add_sample_consumer("controller", controller.observe)
    return driver, controller


def main(args: list[str] | None = None) -> int:
    """Run driver and controller (and the recorder) in one process; 0 on a clean stop, 1 if
    start-up failed."""
    argv = sys.argv if args is None else args
    options = build_parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    stop_signals = install_stop_signals()  # before rclpy.init: its handlers chain to these
    rclpy.init(args=argv)
    driver, controller = build_console()
    try:
        place_driver_process("console", driver)
    except ConfigError as exc:
        driver.get_logger().error(f"placement: {exc}")
        rclpy.try_shutdown()
        return 1
    sample_log = SampleLog(options.sample_log) if options.sample_log else None
    if sample_log is not None:
        driver.add_sample_consumer(
            "sample-log",
            lambda batch: sample_log.append_batch(batch, controller.core.segment_name),
        )
    recorder = None
    namespace = driver.get_namespace()
    executor = make_executor(options.executor)
    try:
        if options.record_output is not None:
            recorder = _recorder(options, namespace if namespace != "/" else "/arash")
            history = driver.get_parameter("measured_js_history").value
            recorder.attach_core_stream(
                qos_with_depth(STREAM_PUBLISHER_QOS, history),
                eye=bool(driver.get_parameter("eye_task").value),
            )
            driver.add_sample_consumer("recorder", recorder.record_batch)
            recorder.start()
        if driver.get_parameter("autostart").value:
            if driver.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                driver.get_logger().error("configure failed (see above)")
                return 1
            if driver.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                driver.get_logger().error("activate failed (see above)")
                return 1
            placement.report("console", say=driver.get_logger().info)
        executor.add_node(driver)
        executor.add_node(controller)
        if recorder is not None:
            executor.add_node(recorder)
        # The 1 kHz path needs no Python; this only keeps the faces' own pauses short.
        gc.collect()
        gc.freeze()
        stop_signals.interrupt = False  # from here a signal ends the spin by the shutdown alone
        spin(executor, options.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:
        driver.get_logger().error(f"recorder: {exc}")
        return 1
    finally:
        # Torque off first, whatever happened above (and no second signal cuts it short);
        # then the core stops and the consumer threads finish (everything received is
        # published, logged, recorded).
        try:
            stop_signals.shield()
        except KeyboardInterrupt:  # the first signal, landing as the stop began: it is the stop
            pass
        driver.safe_stop()
        log_line(controller, "info", controller.summary())
        if recorder is not None:
            error = recorder.stop("console stopped")
            if error is not None:
                log_line(driver, "error", f"recorder: {error}")
            print(recorder.summary(), flush=True)
        if sample_log is not None:
            sample_log.close()
        if options.stats_out is not None:
            extra = (
                None
                if recorder is None
                else {
                    "recorder": {
                        "core_samples": recorder.core_samples,
                        "core_counts": dict(recorder.core_counts),
                        "bag": str(recorder.bag_path),
                    }
                }
            )
            write_stats(str(options.stats_out), driver, extra)
        executor.shutdown(timeout_sec=1.0)
        for node in (recorder, controller, driver):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown()
        if stop_signals.summary():  # last: the signals that came during the shutdown count too
            log_line(driver, "warning", stop_signals.summary())
        stop_signals.ignore_until_exit()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
