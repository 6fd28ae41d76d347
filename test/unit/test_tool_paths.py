"""The tools that run the tree's launchers find them: their repository root is the checkout's.

A module moved one folder deeper (the house's ``tools/``) kept ``parents[2]`` and ran
``<repo>/arash_control/ros_ws/launch_console.py``; ``ros_ws/benchmark_realtime.sh`` then
failed with a missing file on its first run.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    "module", ["arash_control.tools.realtime_benchmark", "arash_control.training.benchmark"]
)
def test_a_tool_s_repository_root_holds_the_launchers(module: str) -> None:
    tool = importlib.import_module(module)
    assert tool.REPO == REPO
    assert (tool.REPO / "ros_ws" / "launch_console.py").is_file()
    assert (tool.REPO / "ros_ws" / "launch_training.py").is_file()
