"""The 1 kHz topics over rcl from native threads (arash_driver/native/ros/dds.cpp, dds_bridge.cpp,
controller_loop.cpp).

- The native JointState decoder against rclpy's serializer and parse_joint_state (the oracle):
  seeded random messages, valid and malformed, give the same verdict, reason and values.
- The controller node's native loop over real DDS answers measured_js while Python in its
  process holds the GIL (the rclpy-executor path answers none meanwhile: the test shows the
  difference, so it can fail); each hold ends on a count of answers or samples, not a time.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from arash_driver import _native  # noqa: E402
from arash_dynamics.ros_common import JointStateError, parse_joint_state  # noqa: E402
from fixtures.ros_node import Spinner  # noqa: E402
from support import REPO, managed, wait_for  # noqa: E402

NAMES = ("phi", "psi", "d")
FIELDS = ("position", "velocity", "effort")
FLAGS = {
    "position": _native.dds.POSITION,
    "velocity": _native.dds.VELOCITY,
    "effort": _native.dds.EFFORT,
}


def random_joint_state(rng: np.random.Generator) -> JointState:
    msg = JointState()
    msg.header.stamp.sec = int(rng.integers(0, 2**31 - 1))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
    msg.header.frame_id = "" if rng.random() < 0.7 else "base" * int(rng.integers(1, 5))
    names = list(rng.permutation(NAMES))
    kind = rng.random()
    if kind < 0.08:
        names[int(rng.integers(0, 3))] = "x"
    elif kind < 0.12:
        names = names[:2]
    elif kind < 0.15:
        names = names + ["phi"]
    elif kind < 0.18:
        names[1] = names[0]
    elif kind < 0.26:
        names = []  # as CRTK clients send commands
    msg.name = [str(n) for n in names]
    for field in FIELDS:
        length = int(rng.choice([0, 3, 3, 3, 3, 2, 4]))
        values = rng.normal(size=length)
        if length and rng.random() < 0.05:
            values[int(rng.integers(0, length))] = float(
                rng.choice([math.nan, math.inf, -math.inf])
            )
        setattr(msg, field, values.tolist())
    return msg


@pytest.mark.slow
@pytest.mark.parametrize("allow_unnamed", [False, True])
def test_native_decoder_agrees_with_parse_joint_state(allow_unnamed):
    """The native decoder and parse_joint_state agree on 3000 random messages, with and without
    CRTK's unnamed commands allowed (servo_jf allows them)."""
    rng = np.random.default_rng(20261216)
    verdicts = {"ok": 0, "refused": 0, "unnamed": 0}
    for _ in range(3000):
        msg = random_joint_state(rng)
        required = tuple(f for f in FIELDS if rng.random() < 0.4)
        flags = sum(FLAGS[f] for f in required)
        ok, error, fields = _native.dds.decode_joint_state(
            serialize_message(msg), flags, allow_unnamed
        )
        try:
            expected = parse_joint_state(msg, require=required, allow_unnamed=allow_unnamed)
        except JointStateError as exc:
            verdicts["refused"] += 1
            assert not ok, f"native accepted what parse_joint_state refused ({exc}): {msg}"
            # same reason; the values in a non-finite report are formatted differently
            assert error.split(":")[0] == str(exc).split(":")[0], (error, str(exc))
            continue
        verdicts["ok"] += 1
        assert ok, f"native refused ({error}) what parse_joint_state accepted: {msg}"
        assert fields["named"] == bool(msg.name)
        verdicts["unnamed"] += not msg.name
        assert fields["stamp_ns"] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        for name in FIELDS:
            assert (name in fields) == (name in expected), name
            if name in expected:
                np.testing.assert_array_equal(fields[name], expected[name])
    assert min(verdicts["ok"], verdicts["refused"]) > 300, verdicts  # both branches exercised
    assert (verdicts["unnamed"] > 50) == allow_unnamed, verdicts


def test_native_decoder_refuses_undecodable_bytes():
    good = serialize_message(JointState(name=list(NAMES), position=[0.0, 1.0, 2.0]))
    for data in (b"", good[:3], b"\x00\x00" + good[2:], good[:40], good[: len(good) - 16]):
        ok, error, _ = _native.dds.decode_joint_state(data, 0)
        assert not ok and "undecodable" in error, (data, error)


# ------------------------------------------------------------------------------ over DDS
NS = "/gilprobe"
HOLDS = 5  # GIL holds, each ended by a count (below), not by a time
ANSWERS_PER_HOLD = (
    20  # native loop: a hold ends once this many samples sent during it got an answer
)
SAMPLES_PER_HOLD = 300  # rclpy path: a hold ends once the probe has sent this many samples
HOLD_GIVE_UP = 30.0  # s: a hold that reached neither count ends here (a failure of the test)


def hold_the_gil_until(done, give_up_s: float) -> bool:
    """Pure-Python work until ``done()`` (itself pure Python: it reads the probe's shared counters,
    which releases nothing) or ``give_up_s``. With a switch interval longer than the hold, a sole
    thread in a tight loop keeps the GIL: no other Python thread of this process runs meanwhile.
    Returns whether ``done()`` ended it."""
    end = time.perf_counter() + give_up_s
    while time.perf_counter() < end:
        if done():
            return True
    return False


def answers_during_holds(engine_params: list, tmp_path) -> list[tuple[int, int, bool]]:
    """Per GIL hold: (answers received for samples sent during the hold, samples sent during
    it, whether the hold ended by its count). A hold of the native loop ends after
    ANSWERS_PER_HOLD answers, one of the rclpy path after SAMPLES_PER_HOLD samples sent: the
    verdict is counts, whatever the machine's speed."""
    from arash_control.controller_node import ControllerNode

    from fixtures import dds_probe

    native = not engine_params
    tmp_path.mkdir(parents=True, exist_ok=True)
    counters_path = str(tmp_path / "counters")
    dds_probe.Counters.create(counters_path)
    counters = dds_probe.Counters(counters_path)
    context = Context()
    rclpy.init(context=context)
    node = ControllerNode(
        context=context,
        namespace=NS,
        parameter_overrides=[Parameter("mode", value="gravity"), *engine_params],
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = Spinner(executor).start()
    holds: list[tuple[int, int, bool]] = []
    old_interval = sys.getswitchinterval()
    try:
        cmd = [
            sys.executable,
            "-P",
            str(REPO / "test" / "fixtures" / "dds_probe.py"),
            "--ns",
            NS,
            "--counters",
            counters_path,
        ]
        with managed(cmd, tmp_path / "probe.log") as probe:
            assert wait_for(lambda: '"ready"' in probe.output(), 60.0), probe.output()
            # the loop answers (this process is not holding the GIL yet)
            counters.set("mark", 0)
            assert wait_for(lambda: counters.get("answered") >= 10, 60.0), probe.output()
            # No hand-over of the GIL mid-hold. Set once for all holds: a thread already waiting
            # for the GIL keeps the interval it read when it began to wait, so restoring the
            # short one between holds let the executor take one slice at the next hold's start
            # (a CI run counted 2 answers in a hold). Between holds this thread sleeps, which
            # releases the GIL whatever the interval.
            sys.setswitchinterval(HOLD_GIVE_UP + 10.0)
            for _ in range(HOLDS):
                first = counters.get("sent") + 1  # samples published from now on
                counters.set("mark", first)
                before = counters.get("answered")
                if native:
                    done = lambda: counters.get("answered") - before >= ANSWERS_PER_HOLD  # noqa: E731
                else:
                    done = lambda: counters.get("sent") - first >= SAMPLES_PER_HOLD  # noqa: E731
                ended = hold_the_gil_until(done, HOLD_GIVE_UP)
                holds.append(
                    (counters.get("answered") - before, counters.get("sent") - first, ended)
                )
                time.sleep(0.1)  # the executor catches up between holds
            sys.setswitchinterval(old_interval)
            counters.set("stop", 1)
            assert wait_for(lambda: not probe.alive(), 60.0), probe.output()
    finally:
        sys.setswitchinterval(old_interval)
        counters.close()
        try:
            spinner.stop()
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    return holds


@pytest.mark.ros
@pytest.mark.skipif(
    "ROS_DOMAIN_ID" not in os.environ,
    reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
)
@pytest.mark.slow
def test_the_native_loop_answers_while_python_holds_the_gil(tmp_path):
    """While a thread of the controller's process holds the GIL, the native loop goes on
    answering (every hold ends on ANSWERS_PER_HOLD answers to samples sent during it), and the
    rclpy executor's path answers none (SAMPLES_PER_HOLD samples sent, no answer): the test
    tells the two apart by counts, so it fails if the native loop needed the GIL, on a machine
    of any speed."""
    native = answers_during_holds([], tmp_path / "native")
    executor = answers_during_holds([Parameter("native_loop", value=False)], tmp_path / "rclpy")
    print(
        f"per GIL hold (answers, samples sent, ended by its count): native {native}, rclpy {executor}"
    )
    # rclpy: with the GIL held nothing is computed; at most one answer to a sample from before
    # the hold may be counted (the probe read the previous mark just before it moved)
    assert all(ended and answers <= 1 for answers, _sent, ended in executor), (
        "the rclpy path answered through the GIL holds: the test would not show a difference"
    )
    assert all(ended and answers >= ANSWERS_PER_HOLD for answers, _sent, ended in native), (
        "the native loop stopped answering while Python held the GIL"
    )
