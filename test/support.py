"""Shared test support: process management, `ros2 topic echo`-like QoS, waiting on DDS.

Tests use real processes, real UDP on loopback and real DDS; ros_ws/test.sh gives every run its
own ROS_DOMAIN_ID with localhost-only discovery. Everything started here is ended here.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

from arash_dynamics.ros_common import echo_qos  # noqa: F401 - the tests import it from here

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "test" / "data"
SPEC = REPO / "docs" / "spec"  # the project's copy of the hardware spec

from arash_dynamics.processes import die_with_parent, stop_process_group  # noqa: E402


def python_module_cmd(module: str, *args: str) -> list[str]:
    """Command line that runs ``python -m module args`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


class ManagedProcess:
    """A child process in its own process group, with its output in a log file."""

    def __init__(self, cmd: list[str], log_path: Path, env: dict[str, str] | None = None):
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            cmd,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            start_new_session=True,
            # SIGTERM when this test process dies, however it dies (an OOM kill of pytest left
            # a lock-step emulator and driver running for half an hour, writing 18 GB of truth)
            preexec_fn=die_with_parent,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            os.killpg(self.proc.pid, sig)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        stop_process_group(self.proc, timeout)
        self._log.close()
        return self.proc.returncode

    def output(self) -> str:
        """Everything the process has written so far (also after :meth:`stop`)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")


@contextlib.contextmanager
def managed(
    cmd: list[str], log_path: Path, env: dict[str, str] | None = None
) -> Iterator[ManagedProcess]:
    """Start a process for the duration of a ``with`` block; it is always ended."""
    process = ManagedProcess(cmd, log_path, env)
    try:
        yield process
    finally:
        process.stop()


def wait_for(
    predicate: Callable[[], bool],
    timeout: float,
    poll: float = 0.01,
    spin: Callable[[], None] | None = None,
) -> bool:
    """Poll ``predicate`` (spinning ``spin`` in between) until true or ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if spin is not None:
            spin()
        if predicate():
            return True
        if spin is None:
            time.sleep(poll)
    return predicate()


def wait_while_progressing(
    predicate: Callable[[], bool],
    progress: Callable[[], int],
    stall: float,
    poll: float = 0.05,
) -> bool:
    """Poll ``predicate`` until true, for as long as ``progress()`` (a count: messages taken, say)
    keeps growing: False only once it has not grown for ``stall`` s. A loaded machine makes a
    reader slower, never stop; a fixed timeout would judge its speed."""
    last, since = progress(), time.monotonic()
    while not predicate():
        now_count = progress()
        if now_count != last:
            last, since = now_count, time.monotonic()
        elif time.monotonic() - since > stall:
            return predicate()
        time.sleep(poll)
    return True
