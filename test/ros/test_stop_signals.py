"""Issue 26 item 11: no second signal cuts the safe stop short, in every process that owns motors.

Real processes (the driver node; the console node, driver and in-core controller in one
process; the training node, two consoles in one process) against real scripted boards over UDP
(test/fixtures/scripted_board.py, lock-step). After the amplifiers are on, the first signal
starts the stop and a storm of further signals (every 5 ms: SIGTERM and SIGINT after a SIGINT,
as a supervisor escalates; or SIGHUP from the first) goes on until the process has exited. The
verdicts are what the board saw and what the process left, not times: the last COMMAND at each
board clears ENABLE with zero current (the driver sent it, the watchdog did not trip), the exit
code is 0, the stats file is complete JSON, and the log says how many signals the stop ignored
(so the storm really landed during it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
import yaml
from std_srvs.srv import Trigger

from fixtures.driver import TEST_LINK_TIMEOUT, driver_cmd
from fixtures.scripted_board import board, enable
from support import managed, python_module_cmd, wait_for

pytestmark = [
    pytest.mark.ros,
    pytest.mark.slow,
    pytest.mark.skipif(
        "ROS_DOMAIN_ID" not in os.environ,
        reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
    ),
]

STORM_INTERVAL = 0.005  # s between the signals of a storm (the reproduction's 5 ms)

#: The storm, a process of its own. As a thread of this test process it shared CPU 0 and the
#: GIL with the scripted board, the probe's executor and whatever earlier tests of the phase
#: left, and in two fresh-clone realtime phases the driver counted none of its 56-64 signals
#: (never in 40 runs of this module alone). It sends the first signal itself, then the storm,
#: and prints the time of every signal sent (JSON) once the target is gone.
STORM_PROGRAM = """
import json, os, signal, sys, time
pid, first, storm, interval = int(sys.argv[1]), sys.argv[2], sys.argv[3].split(","), float(sys.argv[4])
sent = []
try:
    os.kill(pid, signal.Signals[first])
    sent.append((first, time.time()))
    while True:
        time.sleep(interval)
        name = storm[(len(sent) - 1) % len(storm)]
        os.kill(pid, signal.Signals[name])
        sent.append((name, time.time()))
except ProcessLookupError:
    pass
print(json.dumps(sent))
"""


class Storm:
    """``first`` to ``pid``, then ``signals`` in turn every STORM_INTERVAL until the process is
    gone (reaped), from a process of its own. ``sent``: the storm's signals after the first,
    ``times``: (name, time.time()) of every signal sent, the first included."""

    def __init__(self, pid: int, first: signal.Signals, signals: tuple[signal.Signals, ...]):
        self._proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                STORM_PROGRAM,
                str(pid),
                first.name,
                ",".join(sig.name for sig in signals),
                str(STORM_INTERVAL),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        self.times: list[tuple[str, float]] = []

    @property
    def sent(self) -> int:
        return max(len(self.times) - 1, 0)

    def __enter__(self) -> "Storm":
        return self

    def __exit__(self, *exc) -> None:
        try:
            out, _ = self._proc.communicate(timeout=10.0)
            self.times = [tuple(item) for item in json.loads(out)]
        except (subprocess.TimeoutExpired, ValueError):
            self._proc.kill()
            self._proc.wait()

    def describe(self) -> str:
        """When the storm's signals went, for a failed verdict (compare the log's times)."""
        if not self.times:
            return "the storm sent nothing"
        return (
            f"first {self.times[0][0]} at {self.times[0][1]:.6f}; {self.sent} more, "
            f"{self.times[1][1] if self.sent else 0:.6f} to {self.times[-1][1]:.6f}"
        )


def with_options(cmd: list[str], *options: str) -> list[str]:
    """``cmd`` with ``options`` put before its ``--ros-args``."""
    at = cmd.index("--ros-args")
    return cmd[:at] + list(options) + cmd[at:]


def stop_in_a_storm(proc, first: signal.Signals, storm: tuple[signal.Signals, ...]) -> Storm:
    """The first signal, then the storm until the process exited; the storm, once it ended."""
    with Storm(proc.pid, first, storm) as run:
        assert wait_for(lambda: not proc.alive(), 60), proc.output()
    return run


def check_the_stop(brd, mark: int, proc, stats_path, storm: Storm) -> dict:
    """The board's last COMMAND clears ENABLE, exit 0, the stats file is whole, and the log
    counted signals ignored during the safe stop. Returns the stats."""
    output = proc.output()
    after = brd.commands_after(mark)
    assert after, output
    last = after[-1][1]
    assert not last.enable and last.dac == (0, 0, 0), (last, output)
    assert not brd.tripped and not brd.watchdog_trip_ticks, (
        "the watchdog, not the driver, stopped it"
    )
    assert proc.proc.returncode == 0, output
    for sign in ("Fatal Python error", "terminate called", "Traceback"):
        assert sign not in output, output
    assert storm.sent > 0, storm.describe()
    assert "ignored during the safe stop" in output, (storm.describe(), output)
    return json.loads(stats_path.read_text())


@pytest.mark.parametrize(
    "first, storm",
    [
        # a supervisor's escalation, over and over: SIGTERM (and SIGINT) during the SIGINT stop
        (signal.SIGINT, (signal.SIGTERM, signal.SIGINT)),
        # repeated SIGHUP every 5 ms (exit 129, no stats file, before)
        (signal.SIGHUP, (signal.SIGHUP,)),
    ],
    ids=["sigint-then-sigterm", "sighup"],
)
def test_a_signal_storm_never_cuts_the_drivers_safe_stop_short(probe, tmp_path, first, storm):
    stats_path = tmp_path / "stats.json"
    with board(lockstep=True) as brd:
        cmd = with_options(driver_cmd(brd.port, "lockstep:=true"), "--stats-out", str(stats_path))
        with managed(cmd, tmp_path / "driver.log") as proc:
            brd.start()
            enable(probe, brd)
            mark = len(brd.commands)
            storm_run = stop_in_a_storm(proc, first, storm)
            assert wait_for(lambda: not brd.enabled, 5)
            stats = check_the_stop(brd, mark, proc, stats_path, storm_run)
    assert stats["driver"]["commands_sent"]


def console_cmd(brd, tmp_path, stats_path) -> list[str]:
    """The combined arrangement against ``brd``: driver and in-core controller (gravity) in one
    process, lock-step, its stats into ``stats_path``."""
    params = tmp_path / "params.yaml"
    params.write_text(
        yaml.safe_dump(
            {
                "/arash/driver": {
                    "ros__parameters": {
                        "board_port": brd.port,
                        "lockstep": True,
                        "link_timeout": TEST_LINK_TIMEOUT,
                    }
                },
                "/arash/controller": {"ros__parameters": {"mode": "gravity"}},
            }
        )
    )
    return python_module_cmd(
        "arash_control.console_node",
        "--stats-out",
        str(stats_path),
        "--ros-args",
        "-r",
        "__ns:=/arash",
        "--params-file",
        str(params),
    )


def test_a_signal_storm_never_cuts_the_console_nodes_safe_stop_short(probe, tmp_path):
    """The combined arrangement: driver and in-core controller (gravity) in one process."""
    stats_path = tmp_path / "stats.json"
    with board(lockstep=True) as brd:
        with managed(console_cmd(brd, tmp_path, stats_path), tmp_path / "console.log") as proc:
            brd.start()
            enable(probe, brd, timeout=60.0)
            mark = len(brd.commands)
            storm = stop_in_a_storm(proc, signal.SIGINT, (signal.SIGTERM, signal.SIGINT))
            assert wait_for(lambda: not brd.enabled, 5)
            stats = check_the_stop(brd, mark, proc, stats_path, storm)
    assert stats["driver"]["commands_sent"].get("control", 0) > 0  # the in-core controller ran


def test_one_sigint_stops_the_console_node_without_an_alarming_line(probe, tmp_path):
    """A clean stop (one SIGINT, as Ctrl-C) logs nothing alarming: rclpy's signal handler shuts
    the context down before main's ``finally`` runs, and a line logged through a node's logger
    then also went to /rosout through an invalid publisher ("Failed to publish log message to
    rosout: publisher's context is invalid")."""
    stats_path = tmp_path / "stats.json"
    with board(lockstep=True) as brd:
        with managed(console_cmd(brd, tmp_path, stats_path), tmp_path / "console.log") as proc:
            brd.start()
            enable(probe, brd, timeout=60.0)
            proc.proc.send_signal(signal.SIGINT)
            assert wait_for(lambda: not proc.alive(), 60), proc.output()
            assert wait_for(lambda: not brd.enabled, 5)
            output = proc.output()
    assert proc.proc.returncode == 0, output
    assert "commands" in output and "samples" in output, output  # the summary is still there
    for sign in ("Failed to publish", "context is invalid", "[ERROR]", "[WARN]", "Traceback"):
        assert sign not in output, (sign, output)


def test_a_signal_storm_never_cuts_the_training_nodes_safe_stop_short(probe, tmp_path):
    """Two consoles in one process (cores linked): both boards see ENABLE clear last."""
    stats_dir = tmp_path / "stats"
    roles = ("trainer", "trainee")
    with board(lockstep=True) as trainer, board(lockstep=True) as trainee:
        boards = dict(zip(roles, (trainer, trainee)))
        content = {}
        for role, brd in boards.items():
            content[f"/{role}/driver"] = {
                "ros__parameters": {
                    "board_port": brd.port,
                    "lockstep": True,
                    "link_timeout": TEST_LINK_TIMEOUT,
                }
            }
            content[f"/{role}/controller"] = {
                "ros__parameters": {"mode": "couple", "coupling_role": role}
            }
        params = tmp_path / "params.yaml"
        params.write_text(yaml.safe_dump(content))
        cmd = python_module_cmd(
            "arash_control.training.training_node",
            "--stats-dir",
            str(stats_dir),
            "--ros-args",
            "--params-file",
            str(params),
        )
        clients = {role: probe.node.create_client(Trigger, f"/{role}/enable") for role in roles}

        def call_enable(role: str) -> bool:
            client = clients[role]
            if not client.wait_for_service(timeout_sec=1.0):
                return False
            future = client.call_async(Trigger.Request())
            if not wait_for(future.done, 5.0):
                client.remove_pending_request(future)
                return False
            return future.result().success

        with managed(cmd, tmp_path / "training.log") as proc:
            for role, brd in boards.items():
                brd.start()
            for role, brd in boards.items():
                assert wait_for(lambda: call_enable(role), 60, poll=0.2), proc.output()
                assert wait_for(lambda: brd.enabled, 20), proc.output()
            marks = {role: len(brd.commands) for role, brd in boards.items()}
            storm = stop_in_a_storm(proc, signal.SIGINT, (signal.SIGTERM, signal.SIGINT))
            for role, brd in boards.items():
                assert wait_for(lambda: not brd.enabled, 5), role
            for role, brd in boards.items():
                after = brd.commands_after(marks[role])
                assert after and not after[-1][1].enable and after[-1][1].dac == (0, 0, 0), role
                assert not brd.tripped and not brd.watchdog_trip_ticks, role
            output = proc.output()
    assert proc.proc.returncode == 0, output
    for sign in ("Fatal Python error", "terminate called", "Traceback"):
        assert sign not in output, output
    assert storm.sent > 0, storm.describe()
    assert "ignored during the safe stop" in output, (storm.describe(), output)
    for role in roles:
        assert json.loads((stats_dir / f"{role}_stats.json").read_text())["driver"]
