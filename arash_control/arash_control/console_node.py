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

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

from arash_driver.driver_node import DriverNode

from .controller_node import ControllerNode


def main(args: list[str] | None = None) -> int:
    """Run driver and controller in one executor; 0 on a clean stop, 1 if start-up failed."""
    rclpy.init(args=args)
    parser = argparse.ArgumentParser(prog="console_node", description=__doc__.split("\n")[0])
    parser.parse_args(rclpy.utilities.remove_ros_args(args)[1:])
    driver = DriverNode()
    controller = ControllerNode(subscribe_measured=False)
    # Two threads: services and parameter changes of one node never wait behind the other's
    # timers; the 1 kHz path runs on the driver's own receive thread, not in the executor.
    executor = MultiThreadedExecutor(num_threads=2)
    code = 0
    try:
        driver.attach_controller(controller)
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
        executor.shutdown(timeout_sec=1.0)
        controller.destroy_node()
        driver.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
