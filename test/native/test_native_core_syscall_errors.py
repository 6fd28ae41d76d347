"""The real-time loop's failed system calls are counted, logged, and the loop goes on.

A fresh interpreter with a shim preloaded (test/fixtures/syscall_fault_shim.py) that fails, on
the core's loop thread only, a given number of poll(2), recvmmsg(2) and read(2) calls (the
wake-up eventfd's drain). A real core answers a raw board over real UDP on loopback. Each
failure must appear once in ``stats()`` (``poll_errors``, ``recv_errors``, ``eventfd_errors``,
which /diagnostics carries) and as an error log line, and the loop must keep receiving STATEs
and answering them afterwards. The kernel cannot be made to fail these calls on demand, hence
the shim (a fake of the kernel's failure only: every other call is the real one).
"""

from __future__ import annotations

import textwrap

from fixtures.alloc_shim import run_preloaded
from fixtures.syscall_fault_shim import build_shim

POLLS, RECEIVES, READS = 3, 4, 2

SCENARIO = textwrap.dedent(r"""
    import ctypes, json, sys, time
    from arash_driver import _native
    from arash_driver.settings import DriverSettings, core_config
    from fixtures.raw_board import RawBoard

    POLLS, RECEIVES, READS = (int(v) for v in sys.argv[1:4])
    Kind = _native.RequestKind
    shim = ctypes.CDLL(None)  # the preloaded shim's functions

    def wait(predicate, timeout=60.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            time.sleep(0.01)
        return predicate()

    board = RawBoard(); board.start()
    settings = DriverSettings.from_parameters({"board_port": board.port, "link_timeout": 5.0,
                                               "core_priority": 0, "lock_memory": False})
    core = _native.Core(core_config(settings))
    core.start()
    assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
    assert wait(lambda: core.stats()["states"] >= 200), core.stats()["states"]
    before = core.stats()
    shim.arash_fail_core_calls(POLLS, RECEIVES, READS)
    # the eventfd is read after a wake-up: requests post one
    assert wait(lambda: core.call(Kind.DISABLE, b"", 2.0) is not None
                and shim.arash_core_failures_left() == 0), shim.arash_core_failures_left()
    failed = core.stats()
    mark_states, mark_sent = failed["states"], sum(failed["commands_sent"].values())
    assert wait(lambda: core.stats()["states"] >= mark_states + 200), "the loop stopped receiving"
    after = core.stats()
    events = []
    while True:
        batch = core.take_events(256, 0.0)
        if not batch:
            break
        events += [list(e) for e in batch]
    core.stop(); board.stop = True; board.join()
    keys = ("poll_errors", "recv_errors", "eventfd_errors")
    print(json.dumps({"before": {k: before[k] for k in keys}, "after": {k: after[k] for k in keys},
                      "states": [mark_states, after["states"]],
                      "sent": [mark_sent, sum(after["commands_sent"].values())], "events": events}))
""")


def test_failed_poll_recv_and_eventfd_reads_are_counted_and_the_loop_goes_on(tmp_path):
    outcome = run_preloaded(
        build_shim(tmp_path), SCENARIO, tmp_path, str(POLLS), str(RECEIVES), str(READS)
    )
    assert outcome["before"] == {"poll_errors": 0, "recv_errors": 0, "eventfd_errors": 0}, outcome
    assert outcome["after"] == {
        "poll_errors": POLLS,
        "recv_errors": RECEIVES,
        "eventfd_errors": READS,
    }, outcome["after"]
    # the loop carried on: STATEs received and answered after the failures
    assert outcome["states"][1] >= outcome["states"][0] + 200, outcome["states"]
    assert outcome["sent"][1] > outcome["sent"][0], outcome["sent"]
    logs = [text for kind, level, text in outcome["events"] if kind == "log" and level == "error"]
    for what in ("(poll) failed", "(recvmmsg) failed", "eventfd failed"):
        assert any(what in text for text in logs), (what, logs)
