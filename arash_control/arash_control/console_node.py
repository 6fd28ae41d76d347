"""Driver and controller in one process: the 1 kHz path calls the control law directly.

``python -m arash_control.console_node [--sample-log F.csv] [--stats-out F.json] [--executor single]
--ros-args -r __ns:=/arash --params-file P.yaml`` (entry point ``console_node``; ``ros_ws/console.sh``
starts it and writes ``P.yaml`` keyed by ``/arash/driver`` and ``/arash/controller``: a ``-p``
override cannot name a node inside a namespace).

The driver's receive thread decodes each STATE, calls :meth:`ControllerNode.compute` with the
measurement, sends the resulting COMMAND through the driver's safety path, and then hands
``measured_js`` and the controller's ``servo_jf``/``setpoint_js`` to its publisher thread: every
topic is still published for monitoring and bags, with no DDS hop between the sample and the
command (README: both arrangements measured). The driver does not subscribe to ``servo_jf``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import TransitionCallbackReturn

from arash_driver.driver_core import COMMAND_LATENCY_HISTORY
from arash_driver.driver_node import DriverNode
from arash_dynamics.ros_common import EXECUTOR_NAMES, make_executor, spin

from .controller_node import ControllerNode
from .run_log import SampleLog


class LoggedController:
    """The in-process controller as the driver's consumer, plus a per-sample log and timing.

    ``on_sample`` runs only the control law (the COMMAND goes out right after it); publishing
    ``servo_jf``/``setpoint_js`` and logging happen in ``after_command``, which the driver's
    publisher thread calls later (by then the receive thread may have computed newer samples,
    so each sample's results are kept by seq until then).
    """

    def __init__(self, controller: ControllerNode, sample_log: SampleLog | None):
        self.controller = controller
        self.sample_log = sample_log
        self.step_ns: deque[int] = deque(maxlen=COMMAND_LATENCY_HISTORY)
        self._results: dict[int, tuple] = {}   # seq -> (effort, setpoint, segment) until published

    def on_sample(self, sample):
        started = time.perf_counter_ns()
        controller = self.controller
        effort = controller.compute(sample)
        self.step_ns.append(time.perf_counter_ns() - started)
        self._results[sample.seq] = (effort, controller.last_setpoint, controller.last_segment)
        return effort

    def after_command(self, sample) -> None:
        result = self._results.pop(sample.seq, None)
        if result is None:
            return
        effort, setpoint, segment = result
        self.controller.publish_command(sample.stamp_ns, effort, setpoint)
        if self.sample_log is not None:
            self.sample_log.append(sample, setpoint, effort, segment)


def _percentiles_us(values_ns) -> dict[str, float] | None:
    if len(values_ns) == 0:
        return None
    values = np.asarray(values_ns, dtype=float) * 1e-3
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(values.max()), "n": int(values.size)}


def write_stats(path: Path, driver: DriverNode, consumer: LoggedController) -> None:
    """Driver counters and timing of the run, for ros_ws/demo.sh's summary."""
    core = driver.core
    stats = {
        "driver": None if core is None else core.stats.as_dict(),
        "command_latency_us": None if core is None else _percentiles_us(core.command_latency_ns),
        "controller_step_us": _percentiles_us(consumer.step_ns),
    }
    path.write_text(json.dumps(stats, indent=2, default=str))


def _process_priority(argv: list[str]) -> None:
    """``--process-priority N`` (read before rclpy starts its threads, which inherit it)."""
    for index, item in enumerate(argv):
        value = item.split("=", 1)[1] if item.startswith("--process-priority=") else (
            argv[index + 1] if item == "--process-priority" and index + 1 < len(argv) else None)
        if value is not None and value.isdigit() and int(value) > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(value)))
            except OSError as exc:
                print(f"console_node: SCHED_FIFO {value} refused ({exc}); normal scheduling", file=sys.stderr)
            return


def main(args: list[str] | None = None) -> int:
    """Run driver and controller in one executor; 0 on a clean stop, 1 if start-up failed."""
    _process_priority(list(sys.argv if args is None else args))
    rclpy.init(args=args)
    parser = argparse.ArgumentParser(prog="console_node", description=__doc__.split("\n")[0])
    parser.add_argument("--sample-log", type=Path, default=None, help="CSV of every sample (run_log.COLUMNS)")
    parser.add_argument("--stats-out", type=Path, default=None, help="JSON with the driver's counters at exit")
    parser.add_argument("--executor", choices=EXECUTOR_NAMES, default="single",
                        help="rclpy executor of both nodes' services, parameters and timers (default: single; "
                             "README: the numbers)")
    parser.add_argument("--process-priority", type=int, default=0, metavar="N",
                        help="SCHED_FIFO priority of every thread of the process (DDS, executor), below the receive "
                             "thread's: a GIL holder must not be starved by other processes (priority inversion)")
    parser.add_argument("--gc-period", type=float, default=30.0, metavar="S",
                        help="seconds between explicit garbage collections (automatic collection is off)")
    parser.add_argument("--switch-interval", type=float, default=0.0005, metavar="S",
                        help="sys.setswitchinterval: how long the 1 kHz thread may wait for the GIL (default 0.0005 s)")
    options = parser.parse_args(rclpy.utilities.remove_ros_args(args)[1:])
    driver = DriverNode(message_info=options.executor != "events")
    controller = ControllerNode(subscribe_measured=False)
    sample_log = SampleLog(options.sample_log) if options.sample_log else None
    consumer = LoggedController(controller, sample_log)
    # The 1 kHz path runs on the driver's own receive thread, not in the executor; the executor
    # has only services, parameters and slow timers.
    executor = make_executor(options.executor)
    try:
        driver.attach_controller(consumer)
        if driver.get_parameter("autostart").value:
            if driver.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                driver.get_logger().error("configure failed (see above)")
                return 1
            if driver.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                driver.get_logger().error("activate failed (see above)")
                return 1
        executor.add_node(driver)
        executor.add_node(controller)
        # The start-up objects (rclpy, Pinocchio, numpy) go out of the collector's way: a full
        # collection over them holds the GIL for tens of ms, long enough for the board's
        # 20-tick watchdog. A shorter GIL switch interval lets the receive thread (SCHED_FIFO)
        # take the GIL from an executor thread sooner.
        gc.collect()
        gc.freeze()
        # Automatic collections found nothing to collect here (the 1 kHz path's garbage has no
        # cycles) yet each one held the GIL for up to 16 ms when its thread was preempted: off,
        # with an explicit young-generation collection every gc_period s instead.
        gc.disable()
        driver.create_timer(options.gc_period, lambda: gc.collect(1))
        sys.setswitchinterval(options.switch_interval)
        spin(executor, options.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Torque off first, whatever happened above.
        driver.safe_stop()
        driver.detach_controller()
        controller.get_logger().info(controller.summary())
        if sample_log is not None:
            sample_log.close()
        if options.stats_out is not None:
            write_stats(options.stats_out, driver, consumer)
        executor.shutdown(timeout_sec=1.0)
        controller.destroy_node()
        driver.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
