"""The launchers' watch loop (ros_ws/launch_console.py ``watch``): a duration does not end a run
while ``hold()`` still names what it waits for, and ends it at ``hold_limit`` all the same.
A stand-in for the supervisor (no children) and for the launch (its stop request): the loop's
own rule is under test, not processes."""

from __future__ import annotations

import sys

from support import REPO

sys.path.insert(0, str(REPO / "ros_ws"))
from launch_console import watch  # noqa: E402


class _Launch:
    def __init__(self) -> None:
        self.stop_reason = ""

    def request_stop(self, reason: str) -> None:
        self.stop_reason = self.stop_reason or reason


class _Supervisor:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def dead_children(self) -> list:
        return []

    def say(self, text: str) -> None:
        self.lines.append(text)


def test_the_duration_waits_for_what_the_run_holds_for():
    launch, sup = _Launch(), _Supervisor()
    asked = []

    def hold() -> str:
        asked.append(1)
        return "" if len(asked) >= 3 else "the schedule"  # satisfied at the third look

    assert watch(sup, launch, lambda _t: "", 0.0, hold=hold, hold_limit=60.0) == 0
    assert launch.stop_reason == "duration 0 s reached" and len(asked) == 3


def test_a_hold_that_never_comes_ends_at_its_limit_saying_so():
    launch, sup = _Launch(), _Supervisor()
    assert watch(sup, launch, lambda _t: "", 0.0, hold=lambda: "the schedule", hold_limit=0.3) == 0
    assert launch.stop_reason == "duration 0 s reached and 0.3 s more without the schedule"
    assert sup.lines[-1] == f"stopping: {launch.stop_reason}"


def test_the_monitor_takes_its_own_drivers_diagnostics_not_a_longer_namespaces():
    """Two consoles in one domain (the eye task sessions run three at once): the monitor of
    /eye_peel_trainer must not take /eye_peel_trainer2's driver status for its own."""
    from console_monitor import ConsoleMonitor
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    def status(name: str, value: str) -> DiagnosticStatus:
        return DiagnosticStatus(name=name, values=[KeyValue(key="states", value=value)])

    with ConsoleMonitor("/eye_peel_trainer", log=lambda _line: None) as monitor:
        monitor._on_diagnostics(DiagnosticArray(status=[status("/eye_peel_trainer2/driver", "7")]))
        assert monitor.diagnostics_count == 0 and monitor.diagnostics == {}
        monitor._on_diagnostics(DiagnosticArray(status=[status("/eye_peel_trainer/driver", "9")]))
        assert monitor.diagnostics_count == 1 and monitor.diagnostics["states"] == "9"
