"""A process places itself where the CPU plan says (:mod:`arash_dynamics.realtime_plan`), and
says where it went.

Every process of the console calls :func:`place_this_process` at the start of its ``main`` (before
its real-time threads exist): it computes its own placement from ``config/realtime.yaml``, the
machine's CPUs and whether the board is emulated on this host, pins every thread it has so far
(threads started later inherit the CPUs of the thread that starts them), and keeps the placement
for its real-time threads (the driver's core and DDS threads, the controller's loop, the
emulator's tick thread), which configure themselves from it. Once those run,
:func:`report` prints one line read back from ``/proc``: each thread's CPUs, policy and priority.

Whether the board is emulated on this host (:func:`board_is_local`): ``ARASH_BOARD`` (local |
remote) if set, else ``realtime.board`` of the configuration, else (``auto``) whether the board's
host is a loopback address (the driver's ``board_host``; for a process that does not talk to the
board, ``config/driver.yaml``'s).

Only a process's ``main`` places it: a node built inside another program (a test) leaves that
program where it is. No rclpy here.

An affinity narrower than the plan, inherited from the parent, is the user's ``taskset`` and is
kept (``realtime.inherited_affinity: respect``), unless the parent says it narrowed only itself
(``replace``, or ``ARASH_INHERITED_AFFINITY=replace`` in the environment: the test suite keeps
its own threads off the board's CPU this way, and its children still take their plan).

``python -m arash_dynamics.placement [--role tool] -- COMMAND ...`` places itself and then
executes COMMAND there (a ``ros2 topic echo`` or a monitor kept off the board's CPU).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import resource
import socket
import struct
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable, Mapping

from .config import ConfigError, config_dir, load_yaml
from .realtime_plan import (
    INHERITED_AFFINITY_CHOICES,
    MAX_PRIORITY,
    Placement,
    RealtimeConfig,
    parse_cpus,
    plan,
)

__all__ = [
    "CPU_DMA_LATENCY",
    "ENV_BOARD",
    "ENV_CPUS",
    "ENV_INHERITED",
    "ThreadInfo",
    "board_is_local",
    "current",
    "hold_idle_latency",
    "machine_cpus",
    "max_rt_priority",
    "place_as_tool",
    "place_this_process",
    "release_idle_latency",
    "report",
    "threads_of",
]

ENV_BOARD = "ARASH_BOARD"
ENV_CPUS = "ARASH_CPUS"
ENV_INHERITED = "ARASH_INHERITED_AFFINITY"
#: CAP_SYS_NICE's bit in /proc/<pid>/status CapEff.
_CAP_SYS_NICE = 23

_current: Placement | None = None
#: The PM QoS request's file, held open while this process runs (the kernel drops the request
#: when it is closed, also when the process dies).
_idle_latency_request: int | None = None
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


def current() -> Placement | None:
    """This process's placement, None if it did not place itself (e.g. a node inside a test)."""
    return _current


# ---------------------------------------------------------------------- inputs
def _cgroup_cpuset() -> tuple[int, ...] | None:
    """CPUs of this process's cgroup (v2 ``cpuset.cpus.effective``), None if unknown."""
    try:
        for line in Path("/proc/self/cgroup").read_text().splitlines():
            hierarchy, _, path = line.partition("::")
            if hierarchy == "0" and path:
                text = Path("/sys/fs/cgroup") / path.lstrip("/") / "cpuset.cpus.effective"
                return _cpu_list(text.read_text())
    except (OSError, ValueError):
        return None
    return None


def _cpu_list(text: str) -> tuple[int, ...] | None:
    """``0-3,6`` -> (0, 1, 2, 3, 6); None for an empty list."""
    cpus: set[int] = set()
    for part in text.strip().split(","):
        if not part:
            continue
        low, _, high = part.partition("-")
        cpus.update(range(int(low), int(high or low) + 1))
    return tuple(sorted(cpus)) or None


def machine_cpus(config: RealtimeConfig) -> tuple[int, ...]:
    """The CPUs the plan divides: the configuration's list, else the machine's (this process's
    cgroup cpuset, else the online CPUs, else ``os.cpu_count()``), never this process's own
    affinity, which a parent may have narrowed."""
    if config.cpus:
        return config.cpus
    found = _cgroup_cpuset()
    if found is None:
        try:
            found = _cpu_list(Path("/sys/devices/system/cpu/online").read_text())
        except (OSError, ValueError):
            found = None
    return found or tuple(range(os.cpu_count() or 1))


def max_rt_priority() -> int:
    """The highest SCHED_FIFO priority this process may take: 98 with CAP_SYS_NICE (root has
    it unless it was dropped), else its RLIMIT_RTPRIO (0: none)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:") and int(line.split()[1], 16) >> _CAP_SYS_NICE & 1:
                return MAX_PRIORITY
    except (OSError, ValueError):
        pass
    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return MAX_PRIORITY if soft == resource.RLIM_INFINITY else min(int(soft), MAX_PRIORITY)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or a name) is this machine's loopback. A name that does not
    resolve counts as loopback: the safe side (the plan then keeps the board's CPU free)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except OSError:
        return True
    return all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)


def _configured_board_host() -> str:
    """``board_host`` of ``config/driver.yaml`` (the board this installation talks to)."""
    try:
        raw = load_yaml(config_dir() / "driver.yaml")
        for entry in raw.values():
            host = entry.get("ros__parameters", {}).get("board_host")
            if isinstance(host, str):
                return host
    except (ConfigError, AttributeError):
        pass
    return "127.0.0.1"


def board_is_local(config: RealtimeConfig, board_host: str | None = None) -> bool:
    """Whether the board is emulated on this host (see the module docstring).

    Raises:
        ConfigError: ``ARASH_BOARD`` is neither local nor remote.
    """
    given = os.environ.get(ENV_BOARD, "").strip()
    if given:
        if given not in ("local", "remote"):
            raise ConfigError(f"${ENV_BOARD} must be local or remote, got {given!r}")
        return given == "local"
    if config.board != "auto":
        return config.board == "local"
    return is_loopback(board_host if board_host is not None else _configured_board_host())


def load_config() -> RealtimeConfig:
    """``config/realtime.yaml`` with ``ARASH_CPUS`` and ``ARASH_INHERITED_AFFINITY`` applied.

    Raises:
        ConfigError: a malformed file or variable.
    """
    config = RealtimeConfig.load()
    given = os.environ.get(ENV_CPUS, "").strip()
    if given:
        config = replace(config, cpus=parse_cpus(given, f"${ENV_CPUS}"))
    inherited = os.environ.get(ENV_INHERITED, "").strip()
    if inherited:
        if inherited not in INHERITED_AFFINITY_CHOICES:
            raise ConfigError(
                f"${ENV_INHERITED} must be one of {list(INHERITED_AFFINITY_CHOICES)}, "
                f"got {inherited!r}"
            )
        config = replace(config, inherited_affinity=inherited)
    return config


# ---------------------------------------------------------------------- applying
def hold_idle_latency(latency_us: int, path: str = CPU_DMA_LATENCY) -> str:
    """Ask the kernel to wake every CPU from idle within ``latency_us`` while this process runs
    (PM QoS through ``/dev/cpu_dma_latency``, as cyclictest does): with 0 an idle CPU polls
    instead of halting. In this VM a halted vCPU woke late enough to stall the emulated board
    on 5-16 % of its ticks; polling, 0.1-0.4 % (docs/design/realtime.md, "Waking from idle").
    Idle CPUs then run at 100 %: the price of wake-ups in microseconds. Once per process; ""
    or what was refused."""
    global _idle_latency_request
    if _idle_latency_request is not None:
        return ""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        return f"idle latency of {latency_us} us not requested ({path}: {exc.strerror})"
    try:
        os.write(fd, struct.pack("=i", latency_us))
    except OSError as exc:
        os.close(fd)
        return f"idle latency of {latency_us} us not requested ({path}: {exc.strerror})"
    _idle_latency_request = fd
    return ""


def release_idle_latency() -> None:
    """Drop this process's idle-latency request (closing its file; the kernel drops it too
    when the process ends)."""
    global _idle_latency_request
    if _idle_latency_request is not None:
        os.close(_idle_latency_request)
        _idle_latency_request = None


def _set_all_threads(cpus: Iterable[int]) -> str:
    """Pin every thread of this process to ``cpus``; "" or what was refused."""
    wanted = set(cpus)
    refused = []
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), wanted)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as exc:
            refused.append(f"thread {tid}: {exc.strerror}")
    return "; ".join(refused)


def place_this_process(
    role: str,
    *,
    board_host: str | None = None,
    lockstep: bool = False,
    say: Callable[[str], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> Placement | None:
    """Compute this process's placement and pin its threads; keep it for :func:`current`.

    ``say`` (default: a line on stderr) gets one line with the plan; ``warn`` (default ``say``)
    one with what could not be honoured and the safe choice taken, if anything. Returns None with ``cpus: none`` (no
    placement: the kernel places every thread).

    Where the planned CPUs are not this process's to take (a narrower affinity given by its
    parent, ``taskset``), it stays on the CPUs it has and runs every thread at normal scheduling:
    it cannot know which real-time threads it would share them with; with ``inherited_affinity``
    ``replace`` it takes the plan's CPUs all the same.

    Raises:
        ConfigError: ``config/realtime.yaml`` or the environment is malformed.
    """
    global _current
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    warn = warn or say
    config = load_config()
    if config.placement_off:
        say(f"placement: {role}: none ({config.source} cpus: none or ${ENV_CPUS}=none)")
        _current = None
        return None
    cpus = machine_cpus(config)
    placement = plan(
        cpus,
        role,
        board_is_local=board_is_local(config, board_host),
        priorities=config.priorities,
        max_priority=max_rt_priority(),
        lockstep=lockstep,
    )
    notes = list(placement.notes)
    allowed = set(os.sched_getaffinity(0))
    wanted = set(placement.cpus).union(*(t.cpus for t in placement.threads))
    if not wanted <= allowed and config.inherited_affinity == "respect":
        notes.append(
            f"CPU(s) {sorted(wanted - allowed)} of the plan are not this process's "
            f"(allowed {sorted(allowed)}): it stays there, every thread at normal scheduling"
        )
        placement = replace(
            placement,
            cpus=frozenset(allowed),
            threads=tuple(
                replace(t, cpus=frozenset(allowed), priority=0) for t in placement.threads
            ),
        )
    else:
        refused = _set_all_threads(placement.cpus)
        if refused:
            notes.append(f"CPU affinity refused ({refused})")
    if config.idle_latency_us is not None and not lockstep and placement.threads:
        refused = hold_idle_latency(config.idle_latency_us)
        if refused:
            notes.append(refused)
    placement = replace(placement, notes=tuple(notes))
    _current = placement
    held = (
        f"; wake-up from idle within {config.idle_latency_us} us (PM QoS)"
        if _idle_latency_request is not None
        else ""
    )
    say(f"placement plan: {placement.describe()}{held}")
    if notes:
        warn(f"placement: cannot honour the plan: {' | '.join(notes)}")
    return placement


def place_as_tool(
    overrides: Mapping[str, str] | None = None,
    *,
    say: Callable[[str], None] | None = None,
) -> dict[str, str]:
    """Place this process as a ``tool`` (the plan's general CPUs, off the board's CPU) and
    return what its children's environment needs: ``ARASH_INHERITED_AFFINITY=replace`` when
    this process narrowed only itself (the CPUs it had covered the plan), so that they take
    their own plan; nothing when it was already held narrower (a user's ``taskset``: the
    children keep it too) or placement is off. For the processes that start the console's
    processes (the launchers, the test suite, the command line below). ``overrides``:
    environment values (``ARASH_BOARD``, ``ARASH_CPUS``) this process plans with, as its
    children will.

    Raises:
        ConfigError: ``config/realtime.yaml`` or the environment is malformed.
    """
    saved = {key: os.environ.get(key) for key in (overrides or {})}
    os.environ.update(overrides or {})
    try:
        before = set(os.sched_getaffinity(0))
        placed = place_this_process("tool", say=say)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    if placed is None or not placed.cpus <= before or placed.notes:
        return {}
    return {ENV_INHERITED: "replace"} if set(placed.cpus) != before else {}


# ---------------------------------------------------------------------- reading back
_POLICIES = {os.SCHED_OTHER: "normal", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
for _name in ("SCHED_BATCH", "SCHED_IDLE"):
    if hasattr(os, _name):
        _POLICIES[getattr(os, _name)] = _name


@dataclass(frozen=True)
class ThreadInfo:
    """One thread as the kernel has it."""

    tid: int
    name: str
    cpus: frozenset[int]
    policy: str  # normal, SCHED_FIFO, ...
    priority: int


def threads_of(pid: int | str = "self") -> list[ThreadInfo]:
    """Every thread of process ``pid``: name, CPU affinity, policy and priority (from /proc and
    the scheduler). Threads that end while being read are left out."""
    found = []
    base = Path(f"/proc/{pid}/task")
    for entry in sorted(base.iterdir(), key=lambda p: int(p.name)):
        tid = int(entry.name)
        try:
            name = (entry / "comm").read_text().strip()
            cpus = frozenset(os.sched_getaffinity(tid))
            policy = os.sched_getscheduler(tid)
            priority = os.sched_getparam(tid).sched_priority
        except OSError:
            continue
        found.append(ThreadInfo(tid, name, cpus, _POLICIES.get(policy, str(policy)), priority))
    return found


def describe_threads(threads: Iterable[ThreadInfo]) -> str:
    """Threads grouped by (CPUs, policy, priority), the real-time groups with their names."""
    groups: dict[tuple[tuple[int, ...], str, int], list[str]] = {}
    for thread in threads:
        key = (tuple(sorted(thread.cpus)), thread.policy, thread.priority)
        groups.setdefault(key, []).append(thread.name)
    parts = []
    for (cpus, policy, priority), names in sorted(
        groups.items(), key=lambda item: (-item[0][2], item[0][0])
    ):
        where = f"CPU {cpus[0]}" if len(cpus) == 1 else f"CPUs {_ranges(cpus)}"
        how = f"{policy} {priority}" if priority else policy
        if priority:
            distinct = sorted(set(names))
            label = ", ".join(
                n if names.count(n) == 1 else f"{n} x{names.count(n)}" for n in distinct
            )
        else:
            label = f"{len(names)} thread(s)"
        parts.append(f"{label}: {where} {how}")
    return "; ".join(parts)


def _ranges(cpus: tuple[int, ...]) -> str:
    out, start = [], None
    for index, cpu in enumerate(cpus):
        if start is None:
            start = cpu
        if index + 1 == len(cpus) or cpus[index + 1] != cpu + 1:
            out.append(str(start) if start == cpu else f"{start}-{cpu}")
            start = None
    return ",".join(out)


def report(role: str, say: Callable[[str], None] | None = None) -> str:
    """One line: where this process's threads are, read back from /proc; passed to ``say``
    (default: stderr) and returned."""
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    line = f"placement: {role} (pid {os.getpid()}): {describe_threads(threads_of())}"
    say(line)
    return line


# ---------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    """Place this process as a ``tool`` (the general CPUs, nothing real-time), then execute the
    command there: its threads inherit the CPUs, and processes of the console it starts still
    take their own plan (:func:`place_as_tool`). Returns 2 for a malformed
    ``config/realtime.yaml`` or environment (named on stderr), 127 for a command that cannot
    be run."""
    parser = argparse.ArgumentParser(
        prog="python -m arash_dynamics.placement",
        description="Run a command where the CPU plan puts a tool (the general CPUs, off the "
        "board's), e.g. -- ros2 topic echo /arash/measured_js",
    )
    parser.add_argument("--quiet", action="store_true", help="no line with the plan")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS ...]")
    options = parser.parse_args(argv)
    command = options.command[1:] if options.command[:1] == ["--"] else options.command
    if not command:
        parser.error("no command given (after --)")
    say = (lambda _text: None) if options.quiet else None
    try:
        os.environ.update(place_as_tool(say=say))
    except ConfigError as exc:
        print(f"placement: {exc}", file=sys.stderr)
        return 2
    try:
        os.execvp(command[0], command)
    except OSError as exc:
        print(f"placement: cannot run {command[0]!r}: {exc.strerror}", file=sys.stderr)
        return 127
    return 0  # not reached: execvp replaces this process


if __name__ == "__main__":
    sys.exit(main())
