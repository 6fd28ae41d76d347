"""Real-time rules of the native controller: no heap allocation in step() or the setters.

A counting malloc (test/fixtures/alloc_shim.py, preloaded with LD_PRELOAD into a fresh interpreter)
counts the calling thread's malloc/calloc/realloc/memalign calls. The native probes
(_allocations_during_steps/_requests) read that counter around C++ loops that run step() and
the setters with no Python in between, over every path: entering each mode (the start-up move
planned and checked, a refused one falling back), cross-fades, follow fresh/stale/resumed,
reports of every kind, saturation, NaN, stale and gapped samples, disabled periods. The probe
proves it sees allocations (one deliberate new[] in its window).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
from fixtures.alloc_shim import build_shim

SCENARIO = textwrap.dedent(r"""
    import json, math
    import numpy as np
    from arash_dynamics import ConsoleModel
    from arash_control.control.controller import (NativeController, NativeSample, native_gains, native_trajectory,
                                                 native_mode, operating_state_code)
    from arash_driver._native import control

    model = ConsoleModel.load("cad")
    wrapper = NativeController(model=model, mode="hold", law="idc", gain_set="tuned", friction_feedforward=True)
    core = wrapper.native
    rest = np.array([0.0, math.radians(15.0), 0.0])
    tick = {"k": 0}

    def samples(count, q=rest, state="ENABLED", qd=(0.0, 0.0, 0.0), jump_ms=0, bad=False, stale=False):
        out = []
        for i in range(count):
            tick["k"] += 1 + (jump_ms if i == 0 else 0)
            k = tick["k"]
            position = list(q)
            if bad and i == 0:
                position[1] = math.nan
            stamp = (k - 5 if stale and i == 0 else k) * 1_000_000
            wobble = 1e-4 * math.sin(0.01 * k)
            position = [position[0] + wobble, position[1] - wobble, position[2] + 0.01 * wobble]
            out.append(NativeSample(stamp, stamp, position, list(qd), operating_state_code(state)))
        return out

    def requests(mode, law=None, trajectory=None, feedforward=True, target=(0.05, 0.3, 0.002), received=None):
        gains = native_gains(wrapper.check_law(*(law or ("idc", "tuned"))))
        spec = None if trajectory is None else native_trajectory(wrapper.prepare_trajectory(trajectory))
        received_ns = tick["k"] * 1_000_000 if received is None else received
        return control._allocations_during_requests(core, native_mode(mode), gains, spec, feedforward, list(target),
                                                    [0.0, 0.0, 0.0], received_ns)

    steps = control._allocations_during_steps
    counts = {}
    counts["hold entry and fade-in"] = steps(core, samples(400))
    counts["saturated"] = steps(core, samples(20, q=rest + [0.3, 0.3, 0.01]))
    saturated = core.saturations
    counts["track request"] = requests("track", trajectory="tracking")
    counts["track: move planned and checked, tracking"] = steps(core, samples(1500))
    reached = {"tracking": core.segment_name}
    counts["excitation request"] = requests("track", law=("slotine_li", "tuned"), trajectory="excitation")
    counts["excitation"] = steps(core, samples(300))
    counts["follow request"] = requests("follow", received=10**15)
    counts["follow fresh"] = steps(core, samples(300))
    counts["follow stale request"] = requests("follow", received=0)
    counts["follow stale"] = steps(core, samples(100))
    reached["follow"] = core.segment_name
    counts["follow resumed"] = requests("follow", received=10**15) + steps(core, samples(100))
    counts["gravity"] = requests("gravity", feedforward=False) + steps(core, samples(300))
    counts["disabled fade to zero"] = requests("disabled") + steps(core, samples(300))
    reached["disabled"] = (core.commanding, core.status)
    counts["bad, stale, gap, not enabled"] = (
        requests("hold") + steps(core, samples(50, bad=True)) + steps(core, samples(50, stale=True))
        + steps(core, samples(50, jump_ms=200)) + steps(core, samples(50, state="DISABLED"))
        + steps(core, samples(50, state="FAULT")) + steps(core, samples(50)))
    counts["refused start outside the workspace, fallback"] = (
        steps(core, samples(50, q=[0.0, math.radians(62.0), 0.0])) + requests("track", trajectory="tracking")
        + steps(core, samples(100, q=[0.0, math.radians(62.0), 0.0])))
    counts["refused start moving fast"] = (
        requests("track", trajectory="tracking") + steps(core, samples(100, qd=(2.0, 0.0, 0.0))))
    counts["probe self-test"] = steps(core, samples(10), self_test=True)
    counts["mode at the end"] = core.mode.name
    counts["reports dropped"] = core.reports_dropped
    print(json.dumps({"counts": counts, "reached": reached, "saturated": saturated}))
""")


@pytest.mark.slow
def test_step_and_setters_never_allocate(tmp_path):
    shim = build_shim(tmp_path)
    script = tmp_path / "scenario.py"
    script.write_text(SCENARIO)
    env = {**os.environ, "LD_PRELOAD": str(shim)}
    done = subprocess.run(
        [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    print(outcome)
    counts = outcome["counts"]
    assert outcome["reached"] == {
        "tracking": "tracking",
        "follow": "follow",
        "disabled": [False, "disabled"],
    }
    assert outcome["saturated"] >= 10
    assert counts.pop("probe self-test") >= 1, "the probe must see an allocation it makes"
    assert counts.pop("mode at the end") == "hold", "the refused starts fell back to hold"
    assert counts.pop("reports dropped") == 0
    allocating = {name: count for name, count in counts.items() if count != 0}
    assert not allocating, f"heap allocations on the 1 kHz path: {allocating}"
    assert all(count == 0 for count in counts.values())


def test_the_probe_says_when_no_counter_is_loaded():
    from arash_control.control.controller import NativeController
    from arash_driver._native import control
    from arash_dynamics import ConsoleModel

    if "arash_alloc_count" in os.environ.get("LD_PRELOAD", ""):
        pytest.skip("run under the shim")
    core = NativeController(model=ConsoleModel.load("cad"), mode="gravity").native
    assert control._allocations_during_steps(core, [], True) == -1
