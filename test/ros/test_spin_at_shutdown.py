"""``ros_common.spin`` ends quietly when the shutdown itself makes the executor fail, and only
then; and a first stop signal ends the spin even when its KeyboardInterrupt is dropped.

rclpy's SIGINT handler shuts the context down from its own thread; an executor that passed its
``context.ok()`` check and builds its next wait set then raises RCLError ("the given context is
not valid") in the main thread before KeyboardInterrupt arrives. A signal storm in CI hit it:
the console node's safe stop ran, but the process left a traceback and exit code 1. Here the
race is made certain, with real rclpy: the executor shuts its context down just after that
check, as the signal thread did.
"""

from __future__ import annotations

import os
import threading

import pytest
from arash_dynamics.ros_common import StopSignals, spin

pytestmark = [
    pytest.mark.ros,
    pytest.mark.skipif(
        "ROS_DOMAIN_ID" not in os.environ,
        reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
    ),
]


def executor_shut_down_mid_loop(context):
    """A SingleThreadedExecutor whose context goes down between its ok() check and its wait."""
    from rclpy.executors import SingleThreadedExecutor

    class ShutDownMidLoop(SingleThreadedExecutor):
        def spin_once(self, timeout_sec=None):
            self.context.try_shutdown()
            super().spin_once(timeout_sec)

    return ShutDownMidLoop(context=context)


def spin_once_at_shutdown(through_spin: bool) -> bool:
    """Spin a fresh context's node on :func:`executor_shut_down_mid_loop`, with rclpy's own
    ``spin`` or (``through_spin``) ours; whether the context is down afterwards."""
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("spin_at_shutdown", context=context)
    executor = executor_shut_down_mid_loop(context)
    executor.add_node(node)
    try:
        if through_spin:
            spin(executor, "single")
        else:
            executor.spin()
        return not context.ok()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_shutdowns_own_rclerror_ends_the_spin_quietly():
    # the race is real: rclpy itself raises it
    with pytest.raises(RuntimeError, match="context is not valid"):
        spin_once_at_shutdown(through_spin=False)
    # and spin() returns: the context is down, the error was the shutdown's
    assert spin_once_at_shutdown(through_spin=True)


def test_an_rclpy_error_while_the_context_is_up_propagates():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("spin_real_error", context=context)

    def fail():
        raise RuntimeError("a real error in a callback")

    node.create_timer(0.01, fail)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        with pytest.raises(RuntimeError, match="a real error"):
            spin(executor, "single")
        assert context.ok()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def spin_until_a_sighup(interrupt: bool) -> tuple[StopSignals, bool]:
    """A node spins on a fresh context; its timer's first tick calls the stop handler (with
    ``interrupt`` as given) for a SIGHUP, and drops the KeyboardInterrupt if one is raised, as a
    ``__del__`` does. Returns the handler and whether it raised; fails if only a 30 s guard
    (a shutdown of its own) ended the spin."""
    import signal

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    signals = StopSignals(shutdown=context.try_shutdown)
    signals.interrupt = interrupt
    node = Node("stop_signal_in_a_spin", context=context)
    raised = []

    def signal_once():
        if signals.first is None:
            try:
                signals.handle(signal.SIGHUP, None)
            except KeyboardInterrupt:
                raised.append(True)  # "Exception ignored in: <function Future.__del__>"

    node.create_timer(0.01, signal_once)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    guarded = threading.Event()
    guard = threading.Timer(30.0, lambda: (guarded.set(), context.try_shutdown()))
    guard.start()
    try:
        spin(executor, "single")
        assert not guarded.is_set(), "only the guard ended the spin"
        assert signals.first == "SIGHUP"
        return signals, bool(raised)
    finally:
        guard.cancel()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_first_signal_whose_keyboardinterrupt_is_dropped_still_ends_the_spin():
    """Python runs a signal's handler between any two bytecodes, also inside a ``__del__``
    (rclpy's Future.__del__, seen under load), which prints "Exception ignored" and drops the
    KeyboardInterrupt; for a SIGHUP, which rclpy does not handle, nothing else would end the
    spin. The first signal also shuts the context down: the spin returns. (Start-up mode, where
    the handler still raises: the worst case.)"""
    _, raised = spin_until_a_sighup(interrupt=True)
    assert raised


def test_while_spinning_the_first_signal_raises_nothing_and_ends_the_spin():
    """From the spin on (``interrupt`` cleared) the handler raises nothing, so no traceback of a
    dropped KeyboardInterrupt, and the shutdown alone ends the spin."""
    _, raised = spin_until_a_sighup(interrupt=False)
    assert not raised
