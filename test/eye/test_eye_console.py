"""The virtual eye through the console's launcher: ``--driver-param eye_task:=...`` switches the
core's rendering on, and the session bag carries ``eye/tissue_wrench`` and
``eye/rendered_wrench`` (geometry_msgs/WrenchStamped, frame base), one per answered STATE in the
combined arrangement (from the core's ring). Real processes, real UDP, real DDS, lock-step.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import os
from pathlib import Path

import numpy as np
import pytest
from arash_control.session.bag_reader import bag_info, iter_raw
from arash_dynamics.ros_common import stamp_to_ns
from rclpy.serialization import deserialize_message
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from support import REPO

LAUNCHER = REPO / "ros_ws" / "launch_console.py"
pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _stamps(bag: Path, topic: str, msgtype) -> list[int]:
    """The header stamps [ns] of ``topic``'s messages in the bag, in the bag's order."""
    return [
        stamp_to_ns(deserialize_message(raw.data, msgtype).header.stamp)
        for raw in iter_raw(bag, topics=[topic])
    ]


def _run(run_dir: Path, *extra: str, ns: str, timeout: float) -> str:
    cmd = [sys.executable, "-P", str(LAUNCHER), "--ns", ns, "--run-dir", str(run_dir)]
    cmd += ["--emulator-port", "0", *extra]
    log_path = run_dir.parent / f"{run_dir.name}_launch.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
            raise
    text = log_path.read_text(errors="replace")
    assert code == 0, text[-4000:]
    return text


@pytest.mark.parametrize("task", ["", "anti_tremor"])
def test_a_recorded_session_carries_the_eye_wrenches_when_a_task_is_set(tmp_path, task):
    run_dir = tmp_path / f"eye_{task or 'off'}"
    run_dir.mkdir()
    ns = f"/arash_eye_{task or 'off'}"
    _run(
        run_dir,
        "--lockstep",
        "--enable",
        "--states",
        "3000",
        "--no-dynamics",
        "--record",
        # held at rest until the enable (lock-step runs free before it and the console falls;
        # a counted run that FAULTs at its enable ends with exit 1)
        "--emulator-arg=--hold-until-enabled",
        "--emulator-arg=--quiet",
        "--mode",
        "gravity",
        *(["--driver-param", f"eye_task:={task}"] if task else []),
        timeout=240,
        ns=ns,
    )
    stats = json.loads((run_dir / "stats.json").read_text())
    info = bag_info(run_dir / "session_bag")
    topics = (f"{ns}/eye/tissue_wrench", f"{ns}/eye/rendered_wrench")
    if not task:  # off: the console as before, no eye topic anywhere
        assert not any(t in info.topics for t in topics), sorted(info.topics)
        return
    states = stats["driver"]["states"]
    measured = info.topics[f"{ns}/measured_js"].count
    assert states > 2000 and measured == states
    for topic in topics:
        assert info.topics[topic].msgtype == "geometry_msgs/msg/WrenchStamped"
        # every STATE in lock-step is answered, so rendered: one wrench per measured_js
        assert info.topics[topic].count == measured, (topic, info.topics[topic].count, measured)
    first = next(iter_raw(run_dir / "session_bag", topics=[topics[1]]))
    message = deserialize_message(first.data, WrenchStamped)
    assert message.header.frame_id == "base"
    assert np.isfinite(
        [message.wrench.force.x, message.wrench.force.y, message.wrench.force.z]
    ).all()
    driver_log = (run_dir / "console.log").read_text(errors="replace")
    assert "virtual eye: task 'anti_tremor'" in driver_log


def test_the_separate_arrangement_publishes_the_eye_wrenches_over_dds(tmp_path):
    """Driver and controller as two processes: the driver's native DDS thread publishes the
    wrenches beside measured_js; the recorder (a process of its own) takes them over DDS, and
    the eye's efforts ride on the external controller's servo_jf."""
    run_dir = tmp_path / "eye_separate"
    run_dir.mkdir()
    ns = "/arash_eye_sep"
    _run(
        run_dir,
        "--lockstep",
        "--arrangement",
        "separate",
        "--enable",
        "--commanded",
        "3000",
        "--no-dynamics",
        "--record",
        "--emulator-arg=--hold-until-enabled",  # (the free console falls before the enable)
        "--emulator-arg=--quiet",
        "--mode",
        "gravity",
        "--driver-param",
        "eye_task:=navigation",
        timeout=300,
        ns=ns,
    )
    info = bag_info(run_dir / "session_bag")
    bag = run_dir / "session_bag"
    measured = _stamps(bag, f"{ns}/measured_js", JointState)
    for topic in (f"{ns}/eye/tissue_wrench", f"{ns}/eye/rendered_wrench"):
        assert info.topics[topic].msgtype == "geometry_msgs/msg/WrenchStamped"
        # each wrench goes with a measured_js (its stamp); the recorder matches each topic's
        # publisher in its own time, and lock-step runs thousands of STATEs a second before
        # the controller commands (677 of 4 806 samples before the first wrench once), so
        # the count is judged over the span both topics were recorded in, not the whole bag
        wrenches = _stamps(bag, topic, WrenchStamped)
        # (over DDS the recorder may miss a sample of either topic, and it stops between
        # topics: most wrenches, not all, carry a recorded measured_js's stamp)
        matched = set(wrenches) & set(measured)
        assert wrenches and len(matched) >= 0.9 * len(wrenches), (topic, len(matched))
        span = [t for t in measured if wrenches[0] <= t <= wrenches[-1]]
        assert len(span) > 1000 and len(wrenches) >= 0.9 * len(span), (topic, len(span))
    assert "virtual eye: task 'navigation'" in (run_dir / "driver.log").read_text(errors="replace")
