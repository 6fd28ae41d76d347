"""Every STATE field at its extremes through the real native core (issue 26, item 2).

A seeded property test: test/fixtures/state_extremes.py draws streams whose seq, tick_us, counts,
cmd_seq, status, buttons and rx_errors jump to 0, 1, 2^31 +- 1, 2^32 - 1, 2^63 +- 1, 2^64 - 1,
random values and jumps either way, and drives them through ``_native.DriverLogic`` and through
``_native.Core`` over real UDP, one datagram at a time (the next once the core has counted the
one before). The worker runs in its own process: a core that hangs (one STATE with tick_us >=
2^63 did, spinning in ClockMapper::map's pruning loop) stops printing its progress and the
worker is ended; the verdict is the count of STATEs it got through, not a time. Each
measurement must be finite, its tick time never go back, and ``lost`` never grow by more than
the sequence window for one STATE (a CRC-valid STATE with seq +2^31-1 added 2 147 483 646).

The specific extremes of the issue are also checked one by one against the rules written in
docs/driver.md (clock mapping and sequence tracking at their extremes).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from arash_driver import _native
from arash_driver.protocol import State, encode_state
from arash_driver.settings import DriverSettings, core_config
from support import REPO

WORKER = REPO / "test" / "fixtures" / "state_extremes.py"
#: A child imports this module (test/native/) and support (test/).
CHILD_PATH = os.pathsep.join(str(path) for path in (REPO / "test" / "native", REPO / "test"))
#: Only a hang guard: a healthy worker takes a few seconds; the verdict is the count it reached.
HANG_GUARD_S = 120.0
SEEDS = (20261221, 7, 11)


def run_worker(mode: str, seed: int, count: int) -> dict:
    """The worker's final line; fails with its last progress if it stopped or broke a rule."""
    env = {**os.environ, "PYTHONPATH": CHILD_PATH}
    try:
        done = subprocess.run(
            [sys.executable, "-P", str(WORKER), mode, str(seed), str(count)],
            capture_output=True,
            text=True,
            timeout=HANG_GUARD_S,
            env=env,
            cwd=REPO,
        )
    except subprocess.TimeoutExpired as exc:
        output = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        lines = output.strip().splitlines()
        pytest.fail(
            f"{mode} seed {seed}: the core stopped after {lines[-1] if lines else 'nothing'} "
            f"of {count} STATEs (hung)"
        )
    lines = done.stdout.strip().splitlines()
    assert done.returncode == 0 and lines, (mode, seed, done.stdout[-2000:], done.stderr[-3000:])
    result = json.loads(lines[-1])
    assert result.get("finished") == count, result
    return result


@pytest.mark.parametrize("seed", SEEDS)
def test_driver_logic_takes_any_state_stream(seed):
    result = run_worker("logic", seed, 6000)
    print(f"logic seed {seed}: {result}")
    assert result["samples"] > 1000 and result["answers"] > 500  # the stream was exercised


@pytest.mark.parametrize("mode", ["core", "core:gravity", "core:track"])
def test_core_over_udp_takes_any_state_stream(mode):
    """The real core over UDP, alone and with its in-core controller (which then steps on every
    extreme sample: its time is the samples' tick time)."""
    result = run_worker(mode, SEEDS[0], 3000)
    print(f"{mode}: {result}")
    assert result["datagrams"] == 3000
    assert result["checked"] > 300


# ------------------------------------------------------------------ the cases, one by one
def make_logic():
    settings = DriverSettings.from_parameters(
        {"board_port": 7701, "link_timeout": 5.0, "core_priority": 0, "lock_memory": False}
    )
    logic = _native.DriverLogic(core_config(settings).driver)
    logic.set_active(True, 10**12)
    return logic


def feed(logic, seq: int, tick_us: int, receive_ns: int, mono_ns: int = 10**12):
    return logic.on_datagram(
        encode_state(State(seq, tick_us, (0, 0, 0), 0, 0, 0, 0)), True, receive_ns, mono_ns, ""
    )


def run_in_child(code: str) -> str:
    """``code`` in its own interpreter (a hang there is a child that never ends, not this run)."""
    env = {**os.environ, "PYTHONPATH": CHILD_PATH}
    try:
        done = subprocess.run(
            [sys.executable, "-P", "-c", code],
            capture_output=True,
            text=True,
            timeout=HANG_GUARD_S,
            env=env,
            cwd=REPO,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"hung: {code}")
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_a_state_with_tick_us_two_to_the_63_returns():
    """The issue's reproduction, verbatim."""
    out = run_in_child(
        "from test_state_extremes import make_logic, feed\n"
        "logic = make_logic()\n"
        "print(feed(logic, 2, 1 << 63, 1_700_000_000 * 10**9) is not None)\n"
    )
    assert out.strip() == "True"


def test_clock_mapping_at_the_tick_extremes():
    run_in_child("from test_state_extremes import check_clock_extremes\ncheck_clock_extremes()\n")


def check_clock_extremes():
    """docs/driver.md, clock mapping: tick_us is unsigned (2^63 and above are ticks like any
    other, as the Python oracle's integers have them); a tick that goes back (2^64-1 -> 0: the
    wrap) restarts the mapping at its receive time; a jump forward is a new minimum offset,
    so its stamp is its receive time (never a stamp centuries ahead); stamps strictly increase
    within a mapping."""
    base = 1_700_000_000 * 10**9
    logic = make_logic()
    a = feed(logic, 1, (1 << 64) - 2000, base)
    b = feed(logic, 2, (1 << 64) - 1000, base + 10**6)
    assert a["stamp_ns"] == base and b["stamp_ns"] == base + 10**6
    c = feed(logic, 3, 0, base + 2 * 10**6)  # the wrap: back -> restart at its receive time
    assert c["stamp_ns"] == base + 2 * 10**6
    d = feed(logic, 4, 1 << 63, base + 3 * 10**6)  # forward 2^63 us: its receive time
    assert d["stamp_ns"] == base + 3 * 10**6
    e = feed(logic, 5, (1 << 63) + 1000, base + 4 * 10**6 + 500)  # 0.5 us late: offset stays
    assert e["stamp_ns"] == base + 4 * 10**6
    assert logic.stats()["states"] == 5


def test_a_seq_jump_of_two_to_the_31_is_not_two_billion_lost():
    """docs/driver.md, sequence tracking: a seq more than the window (1024) ahead of the newest
    is not a measurement and counts nothing lost (``seq_jumps``); eight in a row restart the
    stream there (a resync, as eight behind the window do); the stream it left goes on."""
    base = 1_700_000_000 * 10**9
    logic = make_logic()
    for seq in range(1, 11):
        assert feed(logic, seq, 1000 * seq, base + seq * 10**6) is not None
    jumped = 10 + (1 << 31) - 1
    assert feed(logic, jumped, 11_000, base + 11 * 10**6) is None
    stats = logic.stats()
    assert stats["lost"] == 0 and stats["seq_jumps"] == 1
    assert feed(logic, 11, 11_000, base + 11 * 10**6 + 1) is not None  # the stream goes on
    assert logic.stats()["lost"] == 0
    # a board that really jumped: 8 in a row restart the stream (7 dropped, the 8th taken)
    kinds = [feed(logic, 5000 + k, 12_000 + 1000 * k, base + (12 + k) * 10**6) for k in range(9)]
    assert [k is None for k in kinds] == [True] * 7 + [False, False]
    stats = logic.stats()
    assert stats["resyncs"] == 1 and stats["seq_jumps"] == 8 and stats["lost"] == 0
