"""The launcher's window on the console over ROS 2: operating state, diagnostics, enable/disable.

Light on purpose (it shares the machine with the 1 kHz loop): it subscribes only to the latched
``operating_state`` and the 1 Hz ``/diagnostics``, never to the 1 kHz streams.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from crtk_msgs.msg import OperatingState
from lifecycle_msgs.msg import State
from lifecycle_msgs.srv import GetState
from std_srvs.srv import Trigger

from arash_dynamics.ros_common import (
    LATCHED_QOS,
    MODEL_QOS,
    TOPIC_DIAGNOSTICS,
    TOPIC_OPERATING_STATE,
    call_service,
    call_trigger,
)


class ConsoleMonitor:
    """A small rclpy node in the launcher process (context manager: always shut down)."""

    def __init__(self, namespace: str, *, log: Callable[[str], None]):
        self.namespace = namespace.rstrip("/") or "/"
        self._say = log
        self.operating_state: str | None = None
        self.state_history: list[tuple[float, str]] = []
        self.diagnostics: dict[str, str] = {}
        self.diagnostics_count = 0
        self._context = rclpy.Context()
        rclpy.init(args=[], context=self._context)  # not sys.argv: those are the launcher's
        self.node = Node("launch_monitor", namespace=self.namespace, context=self._context)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self.node.create_subscription(
            OperatingState, TOPIC_OPERATING_STATE, self._on_state, LATCHED_QOS
        )
        self.node.create_subscription(
            DiagnosticArray, TOPIC_DIAGNOSTICS, self._on_diagnostics, MODEL_QOS
        )
        self._clients = {
            name: self.node.create_client(Trigger, name)
            for name in ("enable", "disable", "reset_fault")
        }
        self._lifecycle = self.node.create_client(GetState, "driver/get_state")
        # The executor spins in its own thread; the launcher's loop only reads what it stored
        # (a spin_once from that loop was seen to block for a minute in a long test run).
        self._spinner = threading.Thread(target=self._spin, name="launch-monitor", daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception:  # noqa: BLE001 - the context was shut down under it: the monitor ends
            pass

    def __enter__(self) -> "ConsoleMonitor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        try:
            rclpy.try_shutdown(context=self._context)  # ends the spinner's spin()
            self._spinner.join(timeout=2.0)
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self._context)

    # ------------------------------------------------------------------ callbacks
    def _on_state(self, msg: OperatingState) -> None:
        if msg.state != self.operating_state:
            self._say(f"operating_state: {msg.state}")
            self.state_history.append((time.time(), msg.state))
        self.operating_state = msg.state

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        # this console's driver exactly: a prefix would take /eye_peel_trainer2's for
        # /eye_peel_trainer's (two consoles in one domain, as the eye task sessions run them)
        name = f"{self.namespace.strip('/')}/driver".strip("/")
        for status in msg.status:
            if status.name.strip("/") == name:
                self.diagnostics_count += 1
                self.diagnostics = {kv.key: kv.value for kv in status.values}
                self.diagnostics["_level"] = str(
                    int.from_bytes(status.level, "little")
                    if isinstance(status.level, bytes)
                    else status.level
                )
                self.diagnostics["_message"] = status.message

    # ------------------------------------------------------------------ use
    def wait_operating_state(
        self,
        timeout: float,
        *,
        abandon: Callable[[], bool] = lambda: False,
        state: str | None = None,
    ) -> bool:
        """Wait for the driver's first operating_state (``state``: until it is that one); False
        after ``timeout`` s or as soon as ``abandon()`` is true (e.g. a process died during
        start-up)."""

        def reached() -> bool:
            return self.operating_state is not None and state in (None, self.operating_state)

        deadline = time.monotonic() + timeout
        while not reached() and time.monotonic() < deadline and not abandon():
            time.sleep(0.05)
        return reached()

    def wait_active(self, timeout: float, *, abandon: Callable[[], bool] = lambda: False) -> bool:
        """Wait until the driver's lifecycle state is active (streaming: an enable is taken at
        once); False after ``timeout`` s or once ``abandon()`` is true. Two consoles enabled
        together then start their boards' hands together: a trainee's driver that became active
        1.2 s after the trainer's took its enable 1.3 s later on a loaded machine."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not abandon():
            answer = call_service(self._lifecycle, GetState.Request(), 2.0)
            if answer is not None and answer.current_state.id == State.PRIMARY_STATE_ACTIVE:
                return True
            time.sleep(0.1)
        return False

    def enable(self, timeout: float) -> tuple[bool, str]:
        """Call ``enable`` until the driver accepts (the link may still be coming up)."""
        deadline = time.monotonic() + timeout
        while True:
            ok, message = self.call_trigger("enable")
            if ok or time.monotonic() > deadline:
                return ok, message
            time.sleep(0.2)

    def call_trigger(self, name: str, timeout: float = 5.0) -> tuple[bool, str]:
        """Call ``<ns>/<name>`` (std_srvs/Trigger); (False, reason) if it does not answer."""
        return call_trigger(self._clients[name], timeout)  # this node is spun by its own executor

    def progress_line(self, elapsed: float, duration: float | None) -> str:
        d = self.diagnostics
        total = f"/{duration:.0f}" if duration else ""
        parts = [f"t={elapsed:5.1f}{total} s", f"state={self.operating_state}"]
        for key, label in (
            ("rate_hz", "rate"),
            ("states", "states"),
            ("lost", "lost"),
            ("fresh_fraction", "fresh"),
            ("command_latency_p99_us", "cmd p99 us"),
        ):
            if key in d:
                parts.append(f"{label}={d[key]}")
        return "  ".join(parts)

    def write_summary(self, path: Path) -> None:
        path.write_text(
            json.dumps(
                {
                    "operating_states": self.state_history,
                    "last_diagnostics": self.diagnostics,
                    "diagnostics_messages": self.diagnostics_count,
                },
                indent=2,
            )
        )
