"""A lab's colcon workspace: ``ros_ws/colcon_check.sh`` on a fresh clone (minutes: opt-in).

``ARASH_COLCON_CHECK=1 ros_ws/test.sh -k colcon`` runs it; without the variable it is skipped
(a fresh venv and a native build take longer than the suite's budget allows on 2 cores).
"""

from __future__ import annotations

import os
import re
import subprocess

import pytest

from support import REPO

pytestmark = pytest.mark.skipif(
    os.environ.get("ARASH_COLCON_CHECK") != "1",
    reason="the colcon workspace check takes minutes: ARASH_COLCON_CHECK=1 runs it",
)


def test_a_fresh_clone_builds_with_colcon_and_its_entry_points_run(tmp_path):
    done = subprocess.run(
        [str(REPO / "ros_ws" / "colcon_check.sh"), "--workdir", str(tmp_path / "colcon")],
        capture_output=True,
        text=True,
        timeout=3600,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    match = re.search(r"COLCON CHECK OK build=(\d+)s total=(\d+)s", done.stdout)
    assert match, done.stdout
    print(f"colcon build {match[1]} s, the whole check {match[2]} s")
