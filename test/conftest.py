"""pytest configuration: make test/support.py importable, register markers."""

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

# `python -m pytest` from the repository root puts the root on sys.path, where the project folders
# (arash_dynamics/ holding the package arash_dynamics/arash_dynamics) shadow the installed packages
# as empty namespace packages (`from arash_dynamics import ConsoleModel` then fails): drop it.
_REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [entry for entry in sys.path if Path(entry or ".").resolve() != _REPO_ROOT]


# The fixtures several test modules share (pytest finds them through this conftest).
from fixtures.probe import probe  # noqa: E402,F401
from fixtures.ros_node import ros_node  # noqa: E402,F401


def _keep_the_suite_off_the_boards_cpu() -> None:
    """The test process (its probes, clients and scripted boards) on the plan's general CPUs, as
    a `tool`: an emulator's tick thread started by a test has the board's CPU to itself, as it
    does under the launchers (sharing it, the suite's emulators stalled on 6-27 % of their ticks,
    against 0.001-0.07 % in the benchmark). Its children still take their own plan: the
    narrowed affinity they inherit is the suite's, not a user's taskset."""
    from arash_dynamics.placement import place_as_tool

    os.environ.update(
        place_as_tool(say=lambda text: print(f"test suite: {text}", file=sys.stderr))
    )


def pytest_configure(config):
    _keep_the_suite_off_the_boards_cpu()
    config.addinivalue_line(
        "markers", "ros: uses real DDS (rclpy) with the run's own ROS_DOMAIN_ID"
    )
    config.addinivalue_line(
        "markers",
        "slow: real time, real processes or more than a few seconds; left out of ros_ws/test.sh --fast",
    )
