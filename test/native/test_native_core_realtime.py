"""Real-time rules of the core's loop thread: no heap allocation after its set-up.

A fresh interpreter with the counting malloc preloaded (test/fixtures/alloc_shim.py) runs two cores over
real UDP against a raw board in a thread of that process: one with the in-core controller
(enable, track with the start-up move, law, trajectory, feed-forward and mode changes, follow
targets, disable, fault and reset), one answering external efforts (fresh, stale, rejected,
unknown stamps, a pause past the command timeout), both rendering the virtual eye. The loop
thread's own counter, read by the loop itself (``Core.loop_allocations``), must stay at zero. Board and Python threads allocate as
they like: the counter is per thread.
"""

from __future__ import annotations

import os
import textwrap

import pytest

from fixtures.alloc_shim import build_shim, run_preloaded

SCENARIO = textwrap.dedent(r"""
    import json, math, time
    import numpy as np
    from arash_driver import _native, protocol as P
    from arash_driver.settings import DriverSettings, core_config
    from arash_control.control.controller import InCoreController, native_mode, native_gains, native_trajectory
    from arash_driver._native import control
    from arash_dynamics import ConsoleModel
    from arash_driver.eye_settings import renderer_arguments
    from fixtures.raw_board import RawBoard as Board

    Kind = _native.RequestKind

    def settings(port):
        return DriverSettings.from_parameters({"board_port": port, "link_timeout": 5.0, "core_priority": 0,
                                               "lock_memory": False})

    def wait(predicate, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            time.sleep(0.01)
        return predicate()

    out = {}
    # ---- in-core controller
    board = Board(); board.start()
    config = core_config(settings(board.port))
    model = ConsoleModel.load("cad")
    face = InCoreController(send=lambda r, c: (True, ""), follow=lambda q, qd: True, model=model, mode="hold",
                            law="idc", gain_set="tuned", friction_feedforward=True)
    core = _native.Core(config, *face.core_arguments())
    core.set_renderer(*renderer_arguments("anti_tremor"))  # the virtual eye on the loop too
    ring = core.add_sample_consumer(1 << 16)
    core.start()
    assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
    assert wait(lambda: core.call(Kind.ENABLE, b"", 2.0)[0])

    def run_states(count):
        # count STATEs, not seconds: a loaded machine runs each phase as long as it needs
        mark = core.stats()["states"]
        assert wait(lambda: core.stats()["states"] >= mark + count, 120.0), (mark, count)

    run_states(500)
    steps = [control.Request.set_mode(native_mode("track")),
             control.Request.set_gains(native_gains(face.check_law("slotine_li", "tuned"))),
             control.Request.set_trajectory(native_trajectory(face.prepare_trajectory("excitation"))),
             control.Request.set_feedforward(False),
             control.Request.set_mode(native_mode("follow")),
             control.Request.set_mode(native_mode("gravity")),
             control.Request.set_mode(native_mode("disabled"))]
    replies = []
    for request in steps:
        replies.append(core.control(request, False, 2.0))
        replies.append(core.control(request, True, 2.0))
        for _ in range(20):
            core.submit_follow((0.01, 0.27, 0.001), (0.0, 0.0, 0.0))
        run_states(300)
        core.take_samples(ring, 1 << 16, 0.0)
    core.call(Kind.DISABLE, b"", 2.0)
    board.estop = True; run_states(200); board.estop = False; run_states(100)
    core.call(Kind.RESET_FAULT, b"", 2.0)
    core.call(Kind.DEACTIVATE, b"", 2.0)
    core.call(Kind.ACTIVATE, b"", 2.0)
    run_states(200)
    out["in_core"] = {"allocations": core.loop_allocations, "states": core.stats()["states"],
                      "renderer": core.has_renderer,
                      "control": core.stats()["commands_sent"].get("control", 0), "replies": replies}
    core.stop(); board.stop = True; board.join()

    # ---- external efforts
    board = Board(); board.start()
    core = _native.Core(core_config(settings(board.port)))
    core.set_renderer(*renderer_arguments("anti_tremor"))
    ring = core.add_sample_consumer(1 << 16)
    core.start()
    assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
    assert wait(lambda: core.call(Kind.ENABLE, b"", 2.0)[0])
    start = core.stats()["states"]
    give_up = time.monotonic() + 120.0
    k = 0
    while core.stats()["states"] < start + 2000 and time.monotonic() < give_up:  # STATEs, not seconds
        batch = core.take_samples(ring, 1024, 0.01)
        if len(batch):
            k += 1
            stamp = int(batch.stamp_ns[-1])
            if k % 97 == 0:
                core.submit_effort(stamp, (math.nan, 0.0, 0.0), "")
            elif k % 89 == 0:
                core.submit_effort(stamp + 1, (0.1, 0.1, 1.0), "")         # unknown stamp
            elif k % 83 == 0:
                core.submit_effort(stamp, (0.1, 0.1, 1.0), "bad names")    # rejected by the face
            elif k % 400 < 30:
                pass                                                       # a pause past the timeout
            else:
                core.submit_effort(int(batch.stamp_ns[0]), (0.05, -0.05, 0.5 + 1e-3 * k), "")
    out["external"] = {"allocations": core.loop_allocations, "states": core.stats()["states"],
                       "renderer": core.has_renderer,
                       "control": core.stats()["commands_sent"].get("control", 0),
                       "timeouts": core.stats()["command_timeouts"], "dropped": core.stats()["commands_dropped"]}
    core.stop(); board.stop = True; board.join()
    print(json.dumps(out))
""")


@pytest.mark.slow
def test_the_core_loop_never_allocates_after_its_set_up(tmp_path):
    outcome = run_preloaded(build_shim(tmp_path), SCENARIO, tmp_path)
    print(outcome)
    in_core, external = outcome["in_core"], outcome["external"]
    assert in_core["states"] > 1500 and in_core["control"] > 1000, in_core
    assert all(ok for ok, _message in in_core["replies"]), in_core["replies"]
    assert external["control"] > 500 and external["timeouts"] >= 1, external
    assert {"invalid", "unknown_stamp"} <= set(external["dropped"]), external
    assert in_core["renderer"] and external["renderer"]  # the eye rendered on both loops
    assert in_core["allocations"] == 0 and external["allocations"] == 0, outcome


def test_without_the_shim_the_count_says_so():
    from arash_driver import _native
    from arash_driver.settings import DriverSettings, core_config

    if "count_malloc" in os.environ.get("LD_PRELOAD", ""):
        return
    core = _native.Core(
        core_config(DriverSettings.from_parameters({"core_priority": 0, "lock_memory": False}))
    )
    core.start()
    try:
        core.call(_native.RequestKind.ACTIVATE, b"", 2.0)
        assert core.loop_allocations == -1
    finally:
        core.stop()
