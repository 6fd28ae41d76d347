"""Child processes: the one home of how the launchers, the tests and the benchmarks start and
end the processes they own (each in its own session, so its whole process group can be ended).

No ROS here: ros_ws/supervisor.py (the launchers), test/support.py and the session benchmarks
all use it.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
from typing import Callable

_PR_SET_PDEATHSIG = 1

#: How a process group is ended: SIGINT (the nodes' clean stop: amplifiers off, bags closed),
#: then SIGTERM, then SIGKILL; the first wait is the caller's, the others these [s].
TERM_WAIT = 3.0
KILL_WAIT = 3.0


def die_with_parent() -> None:
    """preexec_fn: ask the kernel to SIGTERM this child when its parent dies (Linux
    ``PR_SET_PDEATHSIG``), so that nothing outlives a killed launcher or test."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def stop_process_group(
    process: subprocess.Popen,
    interrupt_wait: float,
    *,
    term_wait: float = TERM_WAIT,
    kill_wait: float = KILL_WAIT,
    on_late: Callable[[signal.Signals, float], None] | None = None,
) -> int | None:
    """End ``process`` and its process group (it must lead one: ``start_new_session=True``):
    SIGINT, then SIGTERM, then SIGKILL, each followed by a wait [s]; then SIGKILL to the group
    so that no grandchild survives. ``on_late(signal, waited)`` is told of each signal the
    process outlived. Returns the exit code (None if it could not be reaped)."""
    for sig, wait in (
        (signal.SIGINT, interrupt_wait),
        (signal.SIGTERM, term_wait),
        (signal.SIGKILL, kill_wait),
    ):
        if process.poll() is not None:
            break
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            break
        try:
            process.wait(wait)
        except subprocess.TimeoutExpired:
            if on_late is not None:
                on_late(sig, wait)
    try:
        process.wait(1.0)
    except subprocess.TimeoutExpired:
        pass
    try:  # a process group may hold grandchildren
        os.killpg(process.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return process.returncode
