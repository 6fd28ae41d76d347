"""The README's per-node scripts, started one by one as a user would in terminals (real
processes, real DDS, each through its own script, none a child of a launcher), each put where
the CPU plan says: every thread's CPUs, policy and priority read back from /proc and the
scheduler, in several start orders. No timing verdicts: where the threads are, not how fast."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from support import REPO, ManagedProcess, wait_for

from arash_dynamics.placement import (
    CPU_DMA_LATENCY,
    ENV_BOARD,
    ENV_CPUS,
    ENV_INHERITED,
    load_config,
    machine_cpus,
    threads_of,
)
from arash_dynamics.realtime_plan import plan

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCRIPTS = REPO / "ros_ws"
#: The real-time threads each role names (pthread names) and the plan's thread kind of each.
NAMED = {
    "emulator": {"arash-emu-tick": "board_tick"},
    "driver": {"arash-core": "core", "arash-dds-servo": "dds", "arash-dds-ctl": "dds"},
    "controller": {"arash-ctl-loop": "loop"},
    "dynamics": {},
    "recorder": {},
}
#: Fast DDS's own threads: raised to this kind's priority by the process (those that exist then).
FAST_DDS = {"driver": "dds", "controller": "loop"}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _command(role: str, port: int, tmp: Path) -> list[str]:
    return {
        "emulator": [str(SCRIPTS / "emulator.sh"), "--port", str(port), "--quiet"],
        "driver": [str(SCRIPTS / "driver_node.sh"), "--board", f"127.0.0.1:{port}"],
        "controller": [str(SCRIPTS / "controller_node.sh"), "--mode", "hold"],
        "dynamics": [str(SCRIPTS / "dynamics_node.sh")],
        "recorder": [str(SCRIPTS / "record.sh"), "--output", str(tmp / "bag")],
    }[role]


def _check(role: str, pid: int) -> list[str]:
    """What in process ``pid`` is not where the plan puts ``role`` (empty: all of it is)."""
    expected = plan(machine_cpus(load_config()), role, board_is_local=True)
    wrong = []
    seen = set()
    for thread in threads_of(pid):
        kind = NAMED[role].get(thread.name)
        if kind is None and thread.name.startswith("dds.") and thread.policy == "SCHED_FIFO":
            kind = FAST_DDS.get(role)  # raised at start-up; later ones stay normal
        if kind is None:
            want = (expected.cpus, "normal", 0)
        else:
            seen.add(thread.name)
            planned = expected.thread(kind)
            want = (planned.cpus, "SCHED_FIFO" if planned.priority else "normal", planned.priority)
        got = (thread.cpus, thread.policy, thread.priority)
        if got != want:
            wrong.append(f"{role} thread {thread.name} ({thread.tid}): {got}, plan {want}")
    required = {"arash-emu-tick", "arash-core", "arash-dds-servo", "arash-ctl-loop"}
    missing = (set(NAMED[role]) & required) - seen
    if missing:
        wrong.append(f"{role}: no thread named {sorted(missing)}")
    return wrong


def _holds_file(pid: int, path: str) -> bool:
    """Whether process ``pid`` has ``path`` open (/proc/pid/fd)."""
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            if os.readlink(fd) == path:
                return True
        except OSError:
            continue
    return False


ORDERS = [
    ("emulator", "driver", "controller", "dynamics", "recorder"),
    ("recorder", "dynamics", "controller", "driver", "emulator"),
    ("controller", "emulator", "recorder", "driver", "dynamics"),
]


@pytest.mark.parametrize("order", ORDERS, ids=["-".join(o) for o in ORDERS])
def test_per_node_scripts_started_by_hand_go_where_the_plan_says(tmp_path, order, monkeypatch):
    for key in (ENV_BOARD, ENV_CPUS):  # a terminal's environment: nothing says where to go
        monkeypatch.delenv(key, raising=False)
    # ENV_INHERITED=replace stays (conftest): a terminal's shell has every CPU, the suite only one
    port = _free_port()
    started: dict[str, ManagedProcess] = {}
    try:
        for role in order:
            process = ManagedProcess(_command(role, port, tmp_path), tmp_path / f"{role}.log")
            started[role] = process
            # Each logs one line read back from /proc once its real-time threads run.
            pattern = re.compile(rf"placement: {role} \(pid {process.pid}\)")
            assert wait_for(
                lambda: bool(pattern.search(process.output())) or not process.alive(),
                timeout=180,
                poll=0.2,
            ), f"{role} did not report its placement:\n{process.output()[-3000:]}"
            assert process.alive(), f"{role} exited:\n{process.output()[-3000:]}"
        wrong = []
        for role, process in started.items():
            wrong += _check(role, process.pid)
        assert not wrong, "\n".join(wrong)
        # and each said so itself, in one line
        for role, process in started.items():
            assert f"placement plan: {role}:" in process.output(), role
        # a process with real-time threads holds the idle-latency request while it runs (as
        # root, this machine's test user); the others do not
        if os.access(CPU_DMA_LATENCY, os.W_OK):
            for role, process in started.items():
                holds = _holds_file(process.pid, CPU_DMA_LATENCY)
                assert holds == bool(NAMED[role]), (role, holds)
    finally:
        for role in ("driver", "controller", "dynamics", "recorder", "emulator"):
            if role in started:
                started[role].stop()


def test_placement_none_leaves_the_kernel_to_place_everything(tmp_path):
    """``ARASH_CPUS=none``: no pinning (the experiment that shows the pile-up of issue 21)."""
    port = _free_port()
    process = ManagedProcess(
        _command("emulator", port, tmp_path), tmp_path / "emulator.log", env={ENV_CPUS: "none"}
    )
    try:
        assert wait_for(
            lambda: "placement: emulator (pid" in process.output() or not process.alive(),
            timeout=120,
            poll=0.2,
        ), process.output()
        allowed = frozenset(os.sched_getaffinity(0))
        tick = [t for t in threads_of(process.pid) if t.name == "arash-emu-tick"]
        assert tick and tick[0].cpus == allowed, tick
        assert "placement: emulator: none" in process.output()
    finally:
        process.stop()


def test_without_the_right_to_real_time_priority_it_says_so_and_runs_normal(tmp_path):
    """No CAP_SYS_NICE and RLIMIT_RTPRIO 0: one line saying what cannot be honoured, and the
    tick thread on its CPU at normal scheduling (not a refused call the process ignores)."""
    cmd = [
        "setpriv", "--inh-caps", "-sys_nice", "--bounding-set", "-sys_nice", "--",
        "prlimit", "--rtprio=0", "--",
        *_command("emulator", _free_port(), tmp_path),
    ]  # fmt: skip
    process = ManagedProcess(cmd, tmp_path / "emulator.log")
    try:
        assert wait_for(
            lambda: "placement: emulator (pid" in process.output() or not process.alive(),
            timeout=120,
            poll=0.2,
        ), process.output()
        out = process.output()
        notes = [line for line in out.splitlines() if "cannot honour the plan" in line]
        assert len(notes) == 1 and "SCHED_FIFO 60 not permitted" in notes[0], out
        expected = plan(machine_cpus(load_config()), "emulator", board_is_local=True)
        tick = [t for t in threads_of(process.pid) if t.name == "arash-emu-tick"]
        assert tick and (tick[0].cpus, tick[0].policy) == (
            expected.thread("board_tick").cpus,
            "normal",
        ), tick
    finally:
        process.stop()


def test_a_narrower_affinity_than_the_plan_is_kept_with_normal_scheduling(tmp_path, monkeypatch):
    """Started under ``taskset`` on a CPU the plan does not give it: it says so, stays there,
    and runs every thread at normal scheduling (it cannot know what it would share)."""
    monkeypatch.delenv(ENV_INHERITED, raising=False)  # the suite's own: a user's taskset here
    expected = plan(machine_cpus(load_config()), "emulator", board_is_local=True)
    others = set(os.sched_getaffinity(0)) - expected.thread("board_tick").cpus
    if not others:
        pytest.skip("one CPU: no CPU outside the board's")
    other = min(others)
    cmd = ["taskset", "-c", str(other), *_command("emulator", _free_port(), tmp_path)]
    process = ManagedProcess(cmd, tmp_path / "emulator.log")
    try:
        assert wait_for(
            lambda: "placement: emulator (pid" in process.output() or not process.alive(),
            timeout=120,
            poll=0.2,
        ), process.output()
        assert "not this process's" in process.output()
        for thread in threads_of(process.pid):
            assert (thread.cpus, thread.policy) == (frozenset({other}), "normal"), thread
    finally:
        process.stop()


@pytest.mark.skipif(shutil.which("strace") is None, reason="needs strace")
def test_a_real_time_thread_locks_memory_before_it_takes_its_priority(tmp_path):
    """mlockall faults in the whole process (about 100 ms of kernel time here): at SCHED_FIFO
    that time is taken from every real-time thread of equal or lower priority on the CPU (an
    emulator starting beside a running one held the running board off its CPU for 96 ms). The
    order of the system calls of the thread that locks, from strace: the lock, then the
    priority. (rt::configure_this_thread serves the core, the loop and the tick thread.)"""
    trace = tmp_path / "strace.txt"
    subprocess.run(
        ["strace", "-f", "-e", "trace=mlockall,sched_setscheduler", "-o", str(trace),
         sys.executable, "-m", "arash_driver.emulator", "--port", "0", "--quiet",
         "--duration", "0.2"],
        check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    calls = [line.split(None, 1) for line in trace.read_text().splitlines()]
    locking = [tid for tid, call in calls if call.startswith("mlockall(")]
    assert len(locking) == 1, trace.read_text()
    order = [
        "lock" if call.startswith("mlockall(") else "fifo"
        for tid, call in calls
        if tid == locking[0] and (call.startswith("mlockall(") or "SCHED_FIFO" in call)
    ]
    assert order == ["lock", "fifo"], trace.read_text()
