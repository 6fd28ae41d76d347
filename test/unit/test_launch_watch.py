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
