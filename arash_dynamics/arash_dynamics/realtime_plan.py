"""The CPU and priority plan: where each of the console's processes and real-time threads runs.

One pure function, :func:`plan`, that every process applies to itself at start
(:mod:`arash_dynamics.placement` does the applying), whoever starts it: a launcher, a per-node
script in a terminal, a test. Each process computes its own placement from the same inputs (the
machine's CPUs, its role, whether the board is emulated on this host, the priorities of
``config/realtime.yaml``), so processes started one by one, in any order, agree without talking
to each other. No rclpy, no system calls here: the tests table-drive it.

The layout (``docs/design/realtime.md``, "The CPU plan"), over the machine's CPUs c[0] < ... < c[n-1]:

* **board**: with the board emulated on this host, c[n-1] is the board's: its tick thread at
  SCHED_FIFO ``board_tick``, as a real board is separate hardware. A board on another machine
  leaves every CPU to the host.
* **core**: the first host CPU, c[0], holds the console's real-time core thread (SCHED_FIFO
  ``core``) and, with two host CPUs or more, nothing else of the console.
* **general**: the other host CPUs hold every other thread of every process (Python, the DDS
  threads at SCHED_FIFO ``dds``, the controller's loop at ``loop``, the emulator's Python, the
  dynamics node, the recorder). With one host CPU (2 CPUs and a local board) that is c[0] too:
  the core, the DDS threads and the loop take turns on it (they are one chain: STATE -> sample
  -> loop -> effort -> COMMAND, tens of microseconds each). Nothing but the tick thread goes on
  the board's CPU: on this kernel (``preempt=none``) and VM, a normal task's kernel work (page
  faults, file writes, freeing memory) holds a waking real-time thread off its CPU, and the
  board's ticks stalled more with the recorder and the dynamics node beside them
  (docs/design/realtime.md, issue 26).

Where the plan cannot be honoured it says so in :attr:`Placement.notes` and takes the safe choice:
with one CPU and a local board, the board's tick thread runs at normal scheduling (it would share
the only CPU with the core: no real-time thread shares a CPU with the other side's); a priority
the process may not take runs at normal scheduling.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from .config import ConfigError, config_dir, load_yaml

__all__ = [
    "BOARD_CHOICES",
    "INHERITED_AFFINITY_CHOICES",
    "ROLES",
    "Placement",
    "Priorities",
    "RealtimeConfig",
    "ThreadPlacement",
    "layout",
    "plan",
]

#: The processes the plan knows, and the real-time threads each has (by kind).
ROLES: Mapping[str, tuple[str, ...]] = {
    "emulator": ("board_tick",),  # the emulated board: its tick thread
    "driver": ("core", "dds"),  # separate arrangement's driver node
    "console": ("core", "dds"),  # combined: driver + controller in one process
    "training": ("core", "dds"),  # dual-user training: one or both consoles' cores
    "controller": (
        "loop",
    ),  # separate arrangement's controller node (its loop and Fast DDS threads)
    "floor_host": ("core",),  # the benchmark's compiled host with no ROS, where the core would be
    "dynamics": (),
    "recorder": (),
    "state_publisher": (),  # robot_description and /tf (docs/visualisation.md)
    "foxglove": (),  # the Foxglove bridge
    # Anything else of the console's machine that should stay off the board's CPU: a test
    # runner, a monitor, `ros2 topic echo` through `python -m arash_dynamics.placement`.
    "tool": (),
}
#: Roles whose threads are the board's, the rest are the host's.
BOARD_ROLES = ("emulator",)
BOARD_CHOICES = ("auto", "local", "remote")
#: What a process does with an affinity narrower than its plan, inherited from its parent.
INHERITED_AFFINITY_CHOICES = ("respect", "replace")
#: The highest priority a configuration may give (99 is the kernel's migration threads').
MAX_PRIORITY = 98


@dataclass(frozen=True)
class Priorities:
    """SCHED_FIFO priorities of the real-time thread kinds (0: normal scheduling)."""

    core: int = 80
    dds: int = 60
    loop: int = 50
    board_tick: int = 60

    def of(self, kind: str) -> int:
        return int(getattr(self, kind))


@dataclass(frozen=True)
class RealtimeConfig:
    """The ``realtime:`` section of ``config/realtime.yaml``.

    ``cpus``: None = auto (the machine's), () = no placement ("none"), else the CPUs to divide.
    ``inherited_affinity``: respect (a narrower affinity from the parent is the user's
    ``taskset``: stay there) or replace (the parent narrowed only itself: take the plan).
    ``idle_latency_us``: the wake-up latency from idle [us] a process with real-time threads
    asks of the kernel while it runs (PM QoS, ``/dev/cpu_dma_latency``); None: no request.
    """

    cpus: tuple[int, ...] | None = None
    board: str = "auto"
    inherited_affinity: str = "respect"
    idle_latency_us: int | None = 0
    priorities: Priorities = field(default_factory=Priorities)
    source: str = "<defaults>"

    @property
    def placement_off(self) -> bool:
        return self.cpus == ()

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RealtimeConfig":
        """Read ``config/realtime.yaml`` (default: the one of :func:`config_dir`).

        Raises:
            ConfigError: missing file or a malformed entry (named).
        """
        path = Path(path) if path is not None else config_dir() / "realtime.yaml"
        raw = load_yaml(path)
        section = raw.get("realtime")
        if not isinstance(section, Mapping):
            raise ConfigError(f"{path}: missing section 'realtime'")
        return cls.from_mapping(section, str(path))

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str) -> "RealtimeConfig":
        """Raises: ConfigError naming the key."""
        where = f"{source}: realtime"
        cpus = parse_cpus(raw.get("cpus", "auto"), f"{where}.cpus")
        board = raw.get("board", "auto")
        if board not in BOARD_CHOICES:
            raise ConfigError(f"{where}.board must be one of {list(BOARD_CHOICES)}, got {board!r}")
        inherited = raw.get("inherited_affinity", "respect")
        if inherited not in INHERITED_AFFINITY_CHOICES:
            raise ConfigError(
                f"{where}.inherited_affinity must be one of {list(INHERITED_AFFINITY_CHOICES)}, "
                f"got {inherited!r}"
            )
        given = raw.get("priorities", {})
        if not isinstance(given, Mapping):
            raise ConfigError(f"{where}.priorities must be a mapping")
        unknown = sorted(set(given) - set(Priorities.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"{where}.priorities: unknown key(s) {unknown}")
        values = {}
        for key in Priorities.__dataclass_fields__:
            value = given.get(key, getattr(Priorities(), key))
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where}.priorities.{key} must be an integer, got {value!r}")
            if not 0 <= value <= MAX_PRIORITY:
                raise ConfigError(
                    f"{where}.priorities.{key} must be in 0..{MAX_PRIORITY}, got {value}"
                )
            values[key] = value
        priorities = Priorities(**values)
        # The core preempts everything else of the console and the board's stand-in: what it
        # waits for (an effort, a STATE) never holds it up (docs/design/realtime.md).
        if priorities.core:
            for key in ("dds", "loop", "board_tick"):
                if priorities.of(key) >= priorities.core:
                    raise ConfigError(
                        f"{where}.priorities.{key} ({priorities.of(key)}) must be below core "
                        f"({priorities.core})"
                    )
        idle = raw.get("idle_latency_us", 0)
        if idle is not None and (isinstance(idle, bool) or not isinstance(idle, int) or idle < 0):
            raise ConfigError(
                f"{where}.idle_latency_us must be an integer >= 0 (us) or null, got {idle!r}"
            )
        return cls(
            cpus=cpus,
            board=str(board),
            inherited_affinity=str(inherited),
            idle_latency_us=idle,
            priorities=priorities,
            source=source,
        )


def parse_cpus(value: Any, what: str) -> tuple[int, ...] | None:
    """``auto`` -> None, ``none`` -> (), a list or ``"0,1,2"`` -> the sorted distinct CPUs.

    Raises:
        ConfigError: anything else (named ``what``).
    """
    if value == "auto":
        return None
    if value == "none":
        return ()
    items: Any = value
    if isinstance(value, str):
        try:
            items = [int(part) for part in value.split(",") if part.strip()]
        except ValueError:
            items = None
    if (
        not isinstance(items, (list, tuple))
        or not items
        or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in items)
    ):
        raise ConfigError(f"{what} must be auto, none or a list of CPU numbers, got {value!r}")
    return tuple(sorted(set(items)))


@dataclass(frozen=True)
class ThreadPlacement:
    """Where one kind of real-time thread runs: its CPUs and SCHED_FIFO priority (0: normal)."""

    kind: str
    cpus: frozenset[int]
    priority: int


@dataclass(frozen=True)
class Placement:
    """One process's placement: the CPUs of all its threads but the real-time ones listed in
    ``threads``, which run where those say. ``notes``: what could not be honoured, each with the
    safe choice taken (one line each)."""

    role: str
    cpus: frozenset[int]
    threads: tuple[ThreadPlacement, ...]
    board_is_local: bool
    machine_cpus: tuple[int, ...]
    notes: tuple[str, ...] = ()

    def thread(self, kind: str) -> ThreadPlacement | None:
        for thread in self.threads:
            if thread.kind == kind:
                return thread
        return None

    def pinned_cpu(self, kind: str) -> int:
        """The CPU a thread kind is pinned to, -1 if it runs on several (the process's)."""
        thread = self.thread(kind)
        return min(thread.cpus) if thread is not None and len(thread.cpus) == 1 else -1

    def priority(self, kind: str) -> int:
        thread = self.thread(kind)
        return 0 if thread is None else thread.priority

    def describe(self) -> str:
        """One line: the plan for this process."""
        parts = [
            f"{self.role}: {len(self.machine_cpus)} CPU(s) {list(self.machine_cpus)}, board "
            f"{'on this host' if self.board_is_local else 'elsewhere'}; process on CPU(s) "
            f"{sorted(self.cpus)}"
        ]
        for thread in self.threads:
            policy = f"SCHED_FIFO {thread.priority}" if thread.priority else "normal scheduling"
            parts.append(f"{thread.kind} on CPU(s) {sorted(thread.cpus)} at {policy}")
        return "; ".join(parts)


@dataclass(frozen=True)
class Layout:
    """The machine's CPUs divided (see the module docstring)."""

    board: int | None  # the board's CPU; None: no CPU of its own (remote board, or 1 CPU)
    core: int
    general: tuple[int, ...]
    notes: tuple[str, ...]


def layout(cpus: Sequence[int], board_is_local: bool) -> Layout:
    """Divide ``cpus`` into the board's, the core's and the general CPUs.

    Raises:
        ValueError: no CPU.
    """
    ordered = tuple(sorted(set(int(c) for c in cpus)))
    if not ordered:
        raise ValueError("the plan needs at least one CPU")
    notes: list[str] = []
    board: int | None = None
    host = ordered
    if board_is_local:
        if len(ordered) >= 2:
            board, host = ordered[-1], ordered[:-1]
        else:
            notes.append(
                f"1 CPU ({ordered[0]}): the emulated board cannot have a CPU of its own and "
                "shares it with the console"
            )
    general = host[1:] if len(host) >= 2 else host
    return Layout(board=board, core=host[0], general=general, notes=tuple(notes))


def plan(
    cpus: Sequence[int],
    role: str,
    *,
    board_is_local: bool,
    priorities: Priorities | None = None,
    max_priority: int = MAX_PRIORITY,
    lockstep: bool = False,
) -> Placement:
    """The placement of one process.

    Args:
        cpus: the machine's CPUs (the same set for every process: not this process's affinity).
        role: one of :data:`ROLES`.
        board_is_local: the board is emulated on this host (the emulator: always).
        priorities: of ``config/realtime.yaml`` (default: :class:`Priorities`).
        max_priority: the highest SCHED_FIFO priority this process may take (0: none; root or
            CAP_SYS_NICE: 98, else RLIMIT_RTPRIO); a thread above it runs at normal scheduling.
        lockstep: lock-step is not real time: every thread at normal scheduling (the CPUs as
            planned).

    Raises:
        ValueError: an unknown role or no CPU.
    """
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; known: {sorted(ROLES)}")
    priorities = priorities or Priorities()
    local = board_is_local or role in BOARD_ROLES
    split = layout(cpus, local)
    notes = list(split.notes)
    threads: list[ThreadPlacement] = []
    process = (split.core,) if role == "floor_host" else split.general
    for kind in ROLES[role]:
        where: tuple[int, ...]
        priority = priorities.of(kind)
        if kind == "board_tick":
            if split.board is not None:
                where = (split.board,)
            else:
                where = process
                if priority:
                    notes.append(
                        f"the board's tick thread at normal scheduling, not SCHED_FIFO {priority}: "
                        "at real-time priority it would share the console's CPU with the core "
                        "(real-time figures are not valid; --lockstep is deterministic)"
                    )
                    priority = 0
        elif kind == "core":
            where = (split.core,)
        else:  # dds, loop: the console's other real-time threads, on its general CPUs
            where = split.general
        if lockstep:
            priority = 0
        elif priority > max_priority:
            notes.append(
                f"{kind} thread at normal scheduling: SCHED_FIFO {priority} not permitted "
                f"(highest allowed {max_priority}; needs root, CAP_SYS_NICE or an rtprio limit)"
            )
            priority = 0
        threads.append(ThreadPlacement(kind=kind, cpus=frozenset(where), priority=priority))
    return Placement(
        role=role,
        cpus=frozenset(process),
        threads=tuple(threads),
        board_is_local=local,
        machine_cpus=tuple(sorted(set(int(c) for c in cpus))),
        notes=tuple(notes),
    )
