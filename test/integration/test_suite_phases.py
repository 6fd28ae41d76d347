"""ros_ws/test.sh's two phases with a marker expression of the caller's (real script, real pytest).

pytest keeps only the last ``-m``: test.sh put the phase's expression first and the caller's
after it, so ``ros_ws/test.sh -m "not slow"`` ran the realtime tests in the parallel phase too
(beside another worker, without the right to real-time priority). The caller's expression now
joins the phase's (and the tier's) with ``and``. Collect-only: the phases' selections, no test run.
"""

from __future__ import annotations

import os
import re
import subprocess

import pytest

from support import REPO

pytestmark = pytest.mark.slow

REALTIME_MODULE = "test/native/test_native_core.py"  # in conftest.REALTIME, most tests not slow
PARALLEL_MODULE = "test/unit/test_realtime_plan.py"  # pure, not slow


def _phases(*marker: str) -> dict[str, set[str]]:
    """Each phase's collected test ids for ``ros_ws/test.sh <marker> --collect-only -q``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    # two phases whatever this process's affinity (placed as a tool, nproc would answer 1)
    env["ARASH_TEST_WORKERS"] = "2"
    done = subprocess.run(
        [str(REPO / "ros_ws" / "test.sh"), *marker, "--collect-only", "-q",
         REALTIME_MODULE, PARALLEL_MODULE],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    # the phase headers are on stderr; each phase's ids on stdout, ended by its summary line
    names = [m.group(1) for m in re.finditer(r"phase '([^']+)'", done.stderr)]
    assert names == ["not realtime", "realtime"], done.stderr
    blocks = re.split(r"^\d+(?:/\d+)? tests? collected.*$", done.stdout, flags=re.MULTILINE)
    phases = {
        name: {line for line in block.splitlines() if "::" in line}
        for name, block in zip(names, blocks)
    }
    return phases


@pytest.mark.parametrize(
    "marker", [("-m", "not slow"), ("-mnot slow",)], ids=["-m EXPR", "-mEXPR"]
)
def test_a_callers_marker_expression_narrows_each_phase_and_moves_no_test(marker):
    phases = _phases(*marker)
    parallel, realtime = phases["not realtime"], phases["realtime"]
    # the realtime module's tests only in the realtime phase, the pure module's only in the other
    assert parallel and all(t.startswith(PARALLEL_MODULE) for t in parallel), sorted(parallel)[:5]
    assert realtime and all(t.startswith(REALTIME_MODULE) for t in realtime), sorted(realtime)[:5]
    # and the caller's expression holds in both: the realtime module's one slow test is left out
    slow = "test_core_answers_every_state_while_python_holds_the_gil"
    assert not any(slow in t for t in realtime), sorted(realtime)
