"""Driver and controller in one process: the 1 kHz path calls the control law directly.

``python -m arash_control.console_node --ros-args -r __ns:=/arash [-p driver:board_port:=7701]
[-p controller:mode:=track] ...`` (entry point ``console_node``; ``ros_ws/console.sh`` starts it).

The driver's receive thread decodes each STATE, calls :meth:`ControllerNode.on_sample` with the
measurement, sends the resulting COMMAND through the driver's safety path, and only then
publishes ``measured_js``; the controller still publishes ``servo_jf`` and ``setpoint_js`` for
monitoring and bags, and the driver ignores ``servo_jf`` from the topic while a controller is
attached. No DDS hop lies between the sample and the command (README: both arrangements measured).

Node-specific parameters use ROS 2's ``node_name:param:=value`` form (``driver:board_port:=7702``,
``controller:mode:=hold``); ``--params-file`` works with the node names ``driver`` and
``controller``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

from arash_driver.driver_node import DriverNode

from .controller_node import ControllerNode
from .run_log import SampleLog


class LoggedController:
    """The in-process controller, plus a per-sample log and timing of the 1 kHz path."""

    def __init__(self, controller: ControllerNode, sample_log: SampleLog | None):
        self.controller = controller
        self.sample_log = sample_log
        self.step_ns: list[int] = []

    def on_sample(self, sample):
        started = time.perf_counter_ns()
        effort = self.controller.on_sample(sample)
        self.step_ns.append(time.perf_counter_ns() - started)
        if self.sample_log is not None:
            self.sample_log.append(sample, self.controller.last_setpoint, effort, self.controller.last_segment)
        return effort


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
        "command_latency_us": None if core is None else _percentiles_us(getattr(core, "command_latency_ns", [])),
        "controller_step_us": _percentiles_us(consumer.step_ns),
    }
    path.write_text(json.dumps(stats, indent=2, default=str))


def main(args: list[str] | None = None) -> int:
    """Run driver and controller in one executor; 0 on a clean stop, 1 if start-up failed."""
    rclpy.init(args=args)
    parser = argparse.ArgumentParser(prog="console_node", description=__doc__.split("\n")[0])
    parser.add_argument("--sample-log", type=Path, default=None, help="CSV of every sample (run_log.COLUMNS)")
    parser.add_argument("--stats-out", type=Path, default=None, help="JSON with the driver's counters at exit")
    options = parser.parse_args(rclpy.utilities.remove_ros_args(args)[1:])
    driver = DriverNode()
    controller = ControllerNode(subscribe_measured=False)
    sample_log = SampleLog(options.sample_log) if options.sample_log else None
    consumer = LoggedController(controller, sample_log)
    # Two threads: services and parameter changes of one node never wait behind the other's
    # timers; the 1 kHz path runs on the driver's own receive thread, not in the executor.
    executor = MultiThreadedExecutor(num_threads=2)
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
        executor.spin()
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
