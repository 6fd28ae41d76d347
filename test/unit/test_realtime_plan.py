"""The CPU and priority plan (arash_dynamics.realtime_plan): given the machine's CPUs, whether
the board is emulated here and a set of processes, who goes where. Pure, table-driven; the
placement read back from real processes is test_placement.py's."""

from __future__ import annotations

import json
import struct
import os
import random
import subprocess
import sys

import pytest

from arash_dynamics import placement
from arash_dynamics.config import ConfigError
from arash_dynamics.realtime_plan import (
    ROLES,
    Priorities,
    RealtimeConfig,
    layout,
    parse_cpus,
    plan,
)

HOST_ROLES = ("driver", "console", "training", "controller", "floor_host")


@pytest.fixture(autouse=True)
def _the_plan_of_this_machine(monkeypatch):
    """These tests place real processes by the plan and read back where they went: not under
    the ``ARASH_CPUS=none`` the parallel phase's workers give what they start (test/conftest.py)."""
    monkeypatch.delenv(placement.ENV_CPUS, raising=False)


def _where(cpus, role, local, **kw):
    """(process CPUs, {thread kind: (CPUs, priority)}) of one role, as plain values."""
    p = plan(cpus, role, board_is_local=local, **kw)
    return (
        sorted(p.cpus),
        {t.kind: (sorted(t.cpus), t.priority) for t in p.threads},
    )


# (machine CPUs, board local?, role) -> (process CPUs, real-time threads)
TABLE = [
    # 2 CPUs, an emulator here: the board's CPU 1 holds its tick thread alone; everything else
    # on CPU 0 (the core, its DDS threads and the controller's loop take turns there).
    ((0, 1), True, "emulator", ([0], {"board_tick": ([1], 60)})),
    ((0, 1), True, "driver", ([0], {"core": ([0], 80), "dds": ([0], 60)})),
    ((0, 1), True, "console", ([0], {"core": ([0], 80), "dds": ([0], 60)})),
    ((0, 1), True, "training", ([0], {"core": ([0], 80), "dds": ([0], 60)})),
    ((0, 1), True, "controller", ([0], {"loop": ([0], 50)})),
    ((0, 1), True, "floor_host", ([0], {"core": ([0], 80)})),
    ((0, 1), True, "dynamics", ([0], {})),
    ((0, 1), True, "recorder", ([0], {})),
    # 2 CPUs, a real board elsewhere: both CPUs the host's, the core's CPU its own.
    ((0, 1), False, "driver", ([1], {"core": ([0], 80), "dds": ([1], 60)})),
    ((0, 1), False, "controller", ([1], {"loop": ([1], 50)})),
    ((0, 1), False, "dynamics", ([1], {})),
    ((0, 1), False, "recorder", ([1], {})),
    # 4 CPUs, an emulator here: board 3 alone, core 0 alone, everything else on 1-2.
    ((0, 1, 2, 3), True, "emulator", ([1, 2], {"board_tick": ([3], 60)})),
    ((0, 1, 2, 3), True, "driver", ([1, 2], {"core": ([0], 80), "dds": ([1, 2], 60)})),
    ((0, 1, 2, 3), True, "controller", ([1, 2], {"loop": ([1, 2], 50)})),
    ((0, 1, 2, 3), True, "recorder", ([1, 2], {})),
    # 8 CPUs (a lab PC), a real board: core 0 alone, the rest 1-7.
    ((*range(8),), False, "console", ([*range(1, 8)], {"core": ([0], 80), "dds": ([*range(1, 8)], 60)})),
    ((*range(8),), False, "dynamics", ([*range(1, 8)], {})),
    # A cpuset that is not 0..n-1: the same rules over the CPUs given.
    ((2, 5, 7), True, "emulator", ([5], {"board_tick": ([7], 60)})),
    ((2, 5, 7), True, "driver", ([5], {"core": ([2], 80), "dds": ([5], 60)})),
    # 1 CPU, a real board: everything there, at the planned priorities.
    ((0,), False, "driver", ([0], {"core": ([0], 80), "dds": ([0], 60)})),
    # 1 CPU, an emulator here: the board's tick thread at normal scheduling (it cannot have a
    # CPU of its own, and at SCHED_FIFO it would share the core's).
    ((0,), True, "emulator", ([0], {"board_tick": ([0], 0)})),
    ((0,), True, "driver", ([0], {"core": ([0], 80), "dds": ([0], 60)})),
]  # fmt: skip


@pytest.mark.parametrize(("cpus", "local", "role", "expected"), TABLE)
def test_who_goes_where(cpus, local, role, expected):
    assert _where(cpus, role, local) == expected


def test_one_cpu_with_a_local_board_says_so_and_takes_the_safe_choice():
    emulator = plan((0,), "emulator", board_is_local=True)
    driver = plan((0,), "driver", board_is_local=True)
    assert any("cannot have a CPU of its own" in note for note in emulator.notes)
    assert any("tick thread at normal scheduling" in note for note in emulator.notes)
    assert any("cannot have a CPU of its own" in note for note in driver.notes)
    # nothing to say where the plan is honoured
    assert plan((0, 1), "emulator", board_is_local=True).notes == ()
    assert plan((0,), "driver", board_is_local=False).notes == ()


@pytest.mark.parametrize(
    ("max_priority", "expected"),
    [
        (98, {"core": 80, "dds": 60}),
        (70, {"core": 0, "dds": 60}),
        (55, {"core": 0, "dds": 0}),
        (0, {"core": 0, "dds": 0}),
    ],
)
def test_a_priority_the_process_may_not_take_is_normal_scheduling_with_a_note(
    max_priority, expected
):
    p = plan((0, 1), "driver", board_is_local=True, max_priority=max_priority)
    assert {t.kind: t.priority for t in p.threads} == expected
    refused = [kind for kind, priority in expected.items() if priority == 0]
    assert len(p.notes) == len(refused)
    for kind, note in zip(refused, p.notes):
        assert note.startswith(f"{kind} thread at normal scheduling")


def test_lockstep_is_not_real_time_every_thread_normal_the_cpus_as_planned():
    for role in ROLES:
        real = plan((0, 1), role, board_is_local=True)
        step = plan((0, 1), role, board_is_local=True, lockstep=True)
        assert step.cpus == real.cpus
        assert [t.cpus for t in step.threads] == [t.cpus for t in real.threads]
        assert all(t.priority == 0 for t in step.threads)
        assert step.notes == real.notes


def test_priorities_come_from_the_configuration():
    p = plan((0, 1), "driver", board_is_local=True, priorities=Priorities(core=70, dds=40))
    assert (p.priority("core"), p.priority("dds")) == (70, 40)
    assert (
        plan((0, 1), "controller", board_is_local=True, priorities=Priorities(loop=0)).priority(
            "loop"
        )
        == 0
    )


@pytest.mark.parametrize(
    ("cpus", "local"), [(tuple(range(n)), local) for n in range(1, 17) for local in (True, False)]
)
def test_invariants_on_every_machine_size(cpus, local):
    # (an emulator always plans for a board here: with a board elsewhere there is none)
    placements = {
        role: plan(cpus, role, board_is_local=local)
        for role in ROLES
        if local or role != "emulator"
    }
    split = layout(cpus, local)
    used = set()
    for p in placements.values():
        used |= set(p.cpus)
        for t in p.threads:
            used |= set(t.cpus)
            assert t.cpus and t.cpus <= set(cpus)
        assert p.cpus and p.cpus <= set(cpus)
    # every process agrees where the core is, whoever plans first
    cores = {p.pinned_cpu("core") for r, p in placements.items() if p.thread("core")}
    assert cores == {min(cpus)}
    host_rt = {
        cpu
        for role in HOST_ROLES
        for t in placements[role].threads
        if t.priority
        for cpu in t.cpus
    }
    board = placements["emulator"].thread("board_tick") if local else None
    if len(cpus) >= 2 and local:
        # the board's CPU: its tick thread at real time and nothing else of any process
        assert board.cpus == {max(cpus)} and board.priority > 0
        assert max(cpus) not in host_rt
        for role, p in placements.items():
            assert max(cpus) not in p.cpus, role
    if local and len(cpus) == 1:
        assert board.priority == 0  # no real-time thread shares a CPU with the other side's
    host = [c for c in cpus if c != split.board]
    if len(host) >= 2:
        # the core's CPU is the core's alone (the floor host stands where the core would be)
        for role, p in placements.items():
            if role == "floor_host":
                continue
            assert min(cpus) not in p.cpus, role
            for t in p.threads:
                assert t.kind == "core" or min(cpus) not in t.cpus, (role, t)
    if not local:
        assert used == set(cpus)  # a board elsewhere leaves every CPU to the host


def test_the_plan_is_the_same_in_any_order():
    """Each process plans alone: what the others planned before it changes nothing."""
    cpus = (0, 1, 2)
    alone = {role: plan(cpus, role, board_is_local=True) for role in ROLES}
    # Every rotation of the roles, each reversed too, and seeded shuffles: every role first and
    # last, and a spread of the 11! orders between (stepping through all 40 million of them to
    # take every 997th cost seconds for nothing more).
    roles = list(ROLES)
    orders = [roles[k:] + roles[:k] for k in range(len(roles))]
    orders += [order[::-1] for order in orders]
    rng = random.Random(26)
    orders += [rng.sample(roles, len(roles)) for _ in range(200)]
    for order in orders:
        assert {role: plan(cpus, role, board_is_local=True) for role in order} == alone


def test_unknown_role_and_no_cpu_are_refused():
    with pytest.raises(ValueError, match="unknown role"):
        plan((0, 1), "viewer", board_is_local=True)
    with pytest.raises(ValueError, match="at least one CPU"):
        plan((), "driver", board_is_local=True)


# ---------------------------------------------------------------------- configuration
def test_the_shipped_configuration_loads():
    config = RealtimeConfig.load()
    assert config.cpus is None and config.board == "auto"
    assert config.inherited_affinity == "respect"  # a user's taskset is kept
    assert config.idle_latency_us == 0  # idle CPUs poll while a real-time process runs
    assert RealtimeConfig.from_mapping({"idle_latency_us": None}, "x").idle_latency_us is None
    assert config.priorities == Priorities(core=80, dds=60, loop=50, board_tick=60)


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"cpus": "some"}, "cpus must be auto, none or a list"),
        ({"cpus": [0, -1]}, "cpus must be auto, none or a list"),
        ({"board": "nearby"}, "board must be one of"),
        ({"inherited_affinity": "ignore"}, "inherited_affinity must be one of"),
        ({"idle_latency_us": -1}, r"idle_latency_us must be an integer >= 0"),
        ({"idle_latency_us": 0.5}, r"idle_latency_us must be an integer >= 0"),
        ({"priorities": {"core": 99}}, r"core must be in 0\.\.98"),
        ({"priorities": {"core": True}}, "core must be an integer"),
        ({"priorities": {"dds": 80}}, r"dds \(80\) must be below core \(80\)"),
        ({"priorities": {"board_tick": 85}}, "board_tick .* must be below core"),
        ({"priorities": {"softirq": 10}}, "unknown key"),
    ],
)
def test_a_malformed_configuration_is_refused_naming_the_key(raw, message):
    with pytest.raises(ConfigError, match=message):
        RealtimeConfig.from_mapping(raw, "realtime.yaml")


def test_cpu_lists():
    assert parse_cpus("auto", "x") is None
    assert parse_cpus("none", "x") == ()
    assert parse_cpus([3, 1, 1], "x") == (1, 3)
    assert parse_cpus("0,2", "x") == (0, 2)


# ---------------------------------------------------------------------- where the board is
@pytest.mark.parametrize(
    ("host", "local"),
    [("127.0.0.1", True), ("127.0.1.1", True), ("::1", True), ("localhost", True),
     ("192.168.1.10", False), ("10.0.0.2", False)],
)  # fmt: skip
def test_a_loopback_board_host_means_an_emulator_here(host, local, monkeypatch):
    monkeypatch.delenv(placement.ENV_BOARD, raising=False)
    assert placement.board_is_local(RealtimeConfig(), host) is local


def test_the_environment_and_the_configuration_override_the_address(monkeypatch):
    monkeypatch.setenv(placement.ENV_BOARD, "remote")
    assert placement.board_is_local(RealtimeConfig(), "127.0.0.1") is False
    monkeypatch.setenv(placement.ENV_BOARD, "local")
    assert placement.board_is_local(RealtimeConfig(), "192.168.1.10") is True
    monkeypatch.setenv(placement.ENV_BOARD, "maybe")
    with pytest.raises(ConfigError, match="ARASH_BOARD"):
        placement.board_is_local(RealtimeConfig())
    monkeypatch.delenv(placement.ENV_BOARD)
    assert placement.board_is_local(RealtimeConfig(board="remote"), "127.0.0.1") is False
    # a process that does not talk to the board: config/driver.yaml's board_host (loopback)
    assert placement.board_is_local(RealtimeConfig()) is True


def test_the_machines_cpus_do_not_depend_on_an_inherited_affinity():
    """A parent that narrowed the affinity (taskset, a placed process) must not change the
    plan: every process plans over the same CPUs."""
    everyone = placement.machine_cpus(RealtimeConfig())
    assert set(everyone) >= set(os.sched_getaffinity(0))
    narrowed = subprocess.run(
        [
            sys.executable,
            "-c",
            "from arash_dynamics import placement, realtime_plan as r;"
            "print(list(placement.machine_cpus(r.RealtimeConfig())))",
        ],
        preexec_fn=lambda: os.sched_setaffinity(0, {min(everyone)}),
        capture_output=True,
        text=True,
        check=True,
    )
    assert narrowed.stdout.strip() == str(list(everyone))


def _placed_affinity(
    inherited: str | None, narrowed_to: int, *command: str
) -> subprocess.CompletedProcess:
    """``python -m arash_dynamics.placement`` as a child whose parent narrowed its affinity to
    one CPU, running a command that prints its own affinity."""
    env = {k: v for k, v in os.environ.items() if k != placement.ENV_INHERITED}
    if inherited is not None:
        env[placement.ENV_INHERITED] = inherited
    return subprocess.run(
        [sys.executable, "-m", "arash_dynamics.placement", *command],
        preexec_fn=lambda: os.sched_setaffinity(0, {narrowed_to}),
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )


PRINT_AFFINITY = ("--", sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))")


@pytest.mark.skipif(len(placement.machine_cpus(RealtimeConfig())) < 2, reason="needs 2 CPUs")
def test_an_inherited_affinity_is_kept_unless_the_parent_says_replace():
    """A tool placed under a parent's one-CPU affinity that is not the plan's: kept and said
    (respect, a user's taskset), or replaced by the plan (the test suite narrows only itself).
    The command runs where the placement put the process."""
    config = placement.load_config()
    expected = plan(placement.machine_cpus(config), "tool", board_is_local=True)
    outside = max(placement.machine_cpus(config))  # the board's CPU: not the tool's
    assert outside not in expected.cpus
    kept = _placed_affinity(None, outside, *PRINT_AFFINITY)
    assert kept.returncode == 0, kept.stderr
    assert kept.stdout.strip() == str([outside])
    assert "not this process's" in kept.stderr
    replaced = _placed_affinity("replace", outside, *PRINT_AFFINITY)
    assert replaced.returncode == 0, replaced.stderr
    assert replaced.stdout.strip() == str(sorted(expected.cpus))
    assert "cannot honour" not in replaced.stderr


def test_the_placement_command_lets_a_console_it_starts_take_its_plan():
    """A command run as a tool from a shell with every CPU (a launcher, say) is told that the
    narrowed affinity it inherits is not a user's taskset."""
    everyone = set(placement.machine_cpus(RealtimeConfig()))
    env = {k: v for k, v in os.environ.items() if k != placement.ENV_INHERITED}
    done = subprocess.run(
        [sys.executable, "-m", "arash_dynamics.placement", "--quiet", "--", sys.executable,
         "-c", f"import os; print(os.environ.get({placement.ENV_INHERITED!r}))"],
        preexec_fn=lambda: os.sched_setaffinity(0, everyone),
        capture_output=True, text=True, env=env, timeout=60, check=True,
    )  # fmt: skip
    expected = "replace" if len(everyone) > 1 else "None"
    assert done.stdout.strip() == expected, done.stderr


#: Runs the placement command's entry point (``placement.main``) on each case of argv[1] (JSON:
#: ``[ARASH_INHERITED_AFFINITY or null, [args]]``) in this one process, and prints, as JSON, each
#: run's exit code (its return value or SystemExit's) and its stderr. A case that places the
#: process goes last: the ones before it see the affinity the parent gave.
REFUSALS = """
import contextlib, io, json, os, sys
from arash_dynamics import placement

results = []
for inherited, args in json.loads(sys.argv[1]):
    os.environ.pop(placement.ENV_INHERITED, None)
    if inherited is not None:
        os.environ[placement.ENV_INHERITED] = inherited
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = placement.main(args)
        except SystemExit as exc:
            code = exc.code
    results.append([code, err.getvalue()])
print(json.dumps(results))
"""


def test_the_placement_command_names_what_is_wrong():
    """A malformed environment, no command, a command that cannot run: each named, with its
    exit code (the three through the command's entry point in one child process)."""
    cases = [
        ("sometimes", list(PRINT_AFFINITY)),
        (None, []),
        (None, ["--", "/nonexistent/echo"]),
    ]
    env = {k: v for k, v in os.environ.items() if k != placement.ENV_INHERITED}
    done = subprocess.run(
        [sys.executable, "-c", REFUSALS, json.dumps(cases)],
        preexec_fn=lambda: os.sched_setaffinity(0, {0}),
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    (bad, bad_err), (empty, empty_err), (missing, missing_err) = json.loads(
        done.stdout.strip().splitlines()[-1]
    )
    assert bad == 2 and "ARASH_INHERITED_AFFINITY must be one of" in bad_err
    assert empty == 2 and "no command given" in empty_err
    assert missing == 127 and "cannot run '/nonexistent/echo'" in missing_err


def _place_as_tool_in_a_child(cpus: set[int]) -> tuple[dict, list[int]]:
    """place_as_tool in a fresh process started on ``cpus`` (no ARASH_INHERITED_AFFINITY):
    what it hands its children, and where it went."""
    env = {k: v for k, v in os.environ.items() if k != placement.ENV_INHERITED}
    done = subprocess.run(
        [sys.executable, "-c",
         "import json, os; from arash_dynamics.placement import place_as_tool;"
         "e = place_as_tool(say=lambda _t: None);"
         "print(json.dumps([e, sorted(os.sched_getaffinity(0))]))"],
        preexec_fn=lambda: os.sched_setaffinity(0, cpus),
        capture_output=True, text=True, env=env, timeout=60, check=True,
    )  # fmt: skip
    env_for_children, where = json.loads(done.stdout)
    return env_for_children, where


@pytest.mark.skipif(len(placement.machine_cpus(RealtimeConfig())) < 2, reason="needs 2 CPUs")
def test_a_launcher_placed_as_a_tool_tells_its_children_to_take_their_plan():
    """A launcher (or the suite) with every CPU narrows only itself: its children are told to
    replace the affinity they inherit. Held on the board's CPU by a user's taskset, it stays
    there and tells them nothing: they keep the user's choice too."""
    config = placement.load_config()
    everyone = set(placement.machine_cpus(config))
    tool = plan(sorted(everyone), "tool", board_is_local=True)
    assert _place_as_tool_in_a_child(everyone) == (
        {placement.ENV_INHERITED: "replace"},
        sorted(tool.cpus),
    )
    board_cpu = max(everyone)
    assert _place_as_tool_in_a_child({board_cpu}) == ({}, [board_cpu])


def test_the_idle_latency_request_is_a_32_bit_value_held_until_released(tmp_path):
    """What the kernel's PM QoS file takes (a native 32-bit integer, us), written once and
    held; a file that cannot be opened is said, not raised."""
    target = tmp_path / "cpu_dma_latency"
    target.write_bytes(b"")
    try:
        assert placement.hold_idle_latency(7, str(target)) == ""
        assert placement.hold_idle_latency(9, str(target)) == ""  # once per process
        assert target.read_bytes() == struct.pack("=i", 7)
    finally:
        placement.release_idle_latency()
    refused = placement.hold_idle_latency(0, str(tmp_path / "absent" / "file"))
    assert "idle latency of 0 us not requested" in refused and "No such file" in refused
