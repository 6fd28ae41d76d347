"""pytest configuration: make test/support.py importable, register markers."""

import os
import sys
from pathlib import Path

import pytest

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


#: What needs the machine to itself (marked `realtime` here, one list, so that what runs beside
#: the parallel phase is decided in one place): a module ("dir/test_x.py") or one test of it, all
#: its parameters ("dir/test_x.py::test_name"). A real-time emulated or scripted board whose host
#: must answer within the 20-tick watchdog, DDS at 1 kHz counted, the GIL held against a clock,
#: what the CPU plan placed, or a real-time priority the test reads back. Everything else (pure,
#: lock-step, bags, DDS without a clock) runs in test.sh's parallel phase, without the right to
#: real-time priority.
REALTIME = frozenset(
    {
        "eye/test_eye_console.py",  # the eye in a real-time console, over DDS
        "integration/test_bag_recorder.py",  # three 1 kHz topics, every message
        "integration/test_bag_safety.py",  # the recorder killed under a 1 kHz stream
        # the console launcher enabled in real time
        "integration/test_console_launch.py::test_realtime_run_starts_tracks_and_stops_cleanly",
        "integration/test_emulator.py",  # the real-time board's watchdog and clock
        # the training launcher runs in real time (the one-console sessions are lock-step)
        "integration/test_eye_task_sessions.py::test_a_training_task_session_scores_and_indexes_both_consoles",
        "integration/test_placement.py",  # where the plan put each thread
        "native/test_native_controller_realtime.py",
        "native/test_native_core.py",  # the core over UDP, the GIL held
        "native/test_native_core_realtime.py",
        "native/test_native_core_syscall_errors.py",  # a core answering a board in real time
        # the CRTK client against a real-time console (the virtual box is lock-step)
        "ros/test_crtk_console.py::test_crtk_calls_from_an_rclpy_client",
        "ros/test_crtk_console.py::test_crtk_python_client_drives_the_console",
        "ros/test_crtk_console.py::test_move_jp_move_cp_servo_cp_from_an_rclpy_client",
        "ros/test_crtk_console.py::test_crtk_python_client_moves",
        "ros/test_dds_hostile_messages.py",
        # the driver against a real-time emulator, or a lock-step one that waits 50 ms at most
        "ros/test_driver_emulated.py::test_emulator_wire_faults_counted_and_never_measured",
        "ros/test_driver_emulated.py::test_emulator_watchdog_on_sigkill_and_sigstop_and_restart",
        "ros/test_driver_emulated.py::test_a_second_driver_waits_while_the_first_keeps_the_board",
        "ros/test_driver_emulated.py::test_emulator_estop_and_encoder_fault",
        "ros/test_driver_emulated.py::test_a_second_driver_on_the_same_board_is_refused_and_disturbs_nothing",
        # the driver against a paced scripted board, or its threads' real-time priorities read back
        "ros/test_driver_node.py::test_realtime_keepalive_zero_current_and_command_timeout",
        "ros/test_driver_node.py::test_a_controller_that_dies_leaves_the_amplifiers_off_after_silence_disable",
        "ros/test_driver_node.py::test_dds_priority_raises_the_control_path_never_the_publisher",
        "ros/test_driver_node.py::test_every_rings_drops_are_reported",
        # lock-step, but its bound (every zero a lock-step timeout) needs a responder that keeps
        # up: starved beside the parallel phase, late answers zeroed 761 ticks against 139
        "ros/test_driver_node.py::test_a_flood_of_malformed_servo_jf_does_not_zero_the_real_controllers_current",
        # three 1 kHz topics, every message, through the bridge to a websocket client (the
        # latched and 3D-panel tests judge content only, as test_bag_player.py's do)
        "ros/test_foxglove_bridge.py::test_three_1khz_topics_reach_a_websocket_client_every_message",
        "ros/test_native_dds.py",
        "ros/test_stop_signals.py",
        "ros/test_training_graph.py",
    }
)
_TEST_ROOT = Path(__file__).resolve().parent


def _realtime_keys(item) -> tuple[str, str] | None:
    """The item's module and module::test as REALTIME spells them, None outside test/."""
    path = Path(str(item.fspath)).resolve()
    if not path.is_relative_to(_TEST_ROOT):
        return None
    module = path.relative_to(_TEST_ROOT).as_posix()
    name = getattr(item, "originalname", None) or item.name.split("[", 1)[0]
    return module, f"{module}::{name}"


def pytest_collection_modifyitems(config, items):
    module_objects = {}
    for item in items:
        keys = _realtime_keys(item)
        if keys is None:
            continue
        module_objects.setdefault(keys[0], getattr(item, "module", None))
        if REALTIME.intersection(keys):
            item.add_marker("realtime")
    # a misspelt test name would silently move that test into the parallel phase
    stale = sorted(
        entry
        for entry in REALTIME
        if "::" in entry
        and entry.split("::")[0] in module_objects
        and not hasattr(module_objects[entry.split("::")[0]], entry.split("::")[1])
    )
    if stale:
        raise pytest.UsageError(f"test/conftest.py REALTIME names no test of its module: {stale}")


def _worker_index() -> int | None:
    """This process's index among pytest-xdist's workers (gw0: 0), None outside them."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    return int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else None


def _a_domain_of_its_own(index: int) -> None:
    """A worker of the parallel phase talks DDS in a domain of its own (1..101, as test.sh picks
    them): two workers' drivers, probes and topics of the same names must not meet."""
    base = int(os.environ.get("ROS_DOMAIN_ID", "1") or "1")
    os.environ["ROS_DOMAIN_ID"] = str((base - 1 + 50 * (index + 1)) % 101 + 1)


def _leave_the_placement_to_the_kernel() -> None:
    """A worker's children (consoles, emulators, drivers it starts) pin nothing
    (``ARASH_CPUS=none``): the parallel phase judges no placement and no real-time figure, and
    with the plan each child put everything but the board's tick thread on the general CPU, so
    two workers' lock-step consoles shared one CPU while the board's idled (a lock-step console
    test 5.5 s alone, 19 s in the parallel phase)."""
    from arash_dynamics.placement import ENV_CPUS

    os.environ[ENV_CPUS] = "none"


def pytest_configure(config):
    index = _worker_index()
    if index is not None:
        _a_domain_of_its_own(index)
        _leave_the_placement_to_the_kernel()
    elif not getattr(config.option, "numprocesses", None):
        _keep_the_suite_off_the_boards_cpu()
    # (else pytest-xdist's controller: test.sh's parallel phase runs no `realtime` test, so its
    # workers share both CPUs, the board's too; what they start takes its own plan as ever)
    config.addinivalue_line(
        "markers", "ros: uses real DDS (rclpy) with the run's own ROS_DOMAIN_ID"
    )
    config.addinivalue_line(
        "markers",
        "slow: real time, real processes or more than a few seconds; left out of ros_ws/test.sh --fast",
    )
    config.addinivalue_line(
        "markers",
        "realtime: a verdict that needs the board's CPU and the host's to itself (a real-time "
        "emulated or scripted board, DDS timing, a GIL hold): ros_ws/test.sh runs these alone, "
        "after the others ran two at a time",
    )
