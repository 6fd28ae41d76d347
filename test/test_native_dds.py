"""The 1 kHz topics over rcl from native threads (arash_driver/native/dds.cpp, dds_bridge.cpp,
controller_loop.cpp).

- The native JointState decoder against rclpy's serializer and parse_joint_state (the oracle):
  seeded random messages, valid and malformed, give the same verdict, reason and values.
- The controller node's native loop over real DDS answers every measured_js while Python in its
  process holds the GIL for 50 ms at a time (the rclpy-executor path answers none of those:
  the test shows the difference, so it can fail).
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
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
HOLDS = 12  # GIL holds of HOLD_S each, one every 150 ms
HOLD_S = 0.05
EDGE_NS = 5_000_000  # the first and last 5 ms of a hold are not counted (thread hand-over)


def hold_the_gil(seconds: float) -> None:
    """Pure-Python work: with one other Python thread wanting it, CPython hands the GIL over
    every switch interval, so a sole thread in a tight loop keeps it; set a long interval."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def answered_inside_holds(engine_params: list, tmp_path) -> tuple[float, int, float]:
    """(fraction of the samples sent inside the GIL holds that got a servo_jf, how many such
    samples, fraction answered overall)."""
    from arash_control.controller_node import ControllerNode

    tmp_path.mkdir(parents=True, exist_ok=True)
    context = Context()
    rclpy.init(context=context)
    node = ControllerNode(
        context=context,
        namespace=NS,
        parameter_overrides=[Parameter("mode", value="gravity"), *engine_params],
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    holds: list[tuple[int, int]] = []
    old_interval = sys.getswitchinterval()
    try:
        cmd = [
            sys.executable,
            "-P",
            str(REPO / "test" / "dds_probe.py"),
            "--ns",
            NS,
            "--samples",
            "2500",
        ]
        with managed(cmd, tmp_path / "probe.log") as probe:
            assert wait_for(lambda: '"ready"' in probe.output(), 60.0), probe.output()
            time.sleep(0.3)  # the probe is publishing now
            sys.setswitchinterval(1.0)  # the executor thread must not take the GIL mid-hold
            for _ in range(HOLDS):
                start = time.time_ns()
                hold_the_gil(HOLD_S)
                holds.append((start, time.time_ns()))
                time.sleep(0.1)
            sys.setswitchinterval(old_interval)
            assert wait_for(lambda: '"sent"' in probe.output() or not probe.alive(), 60.0), (
                probe.output()
            )
            line = [text for text in probe.output().splitlines() if text.startswith('{"sent"')]
            assert line, probe.output()
            result = json.loads(line[0])
    finally:
        sys.setswitchinterval(old_interval)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    sent = np.array(result["sent"], dtype=np.int64)
    answered = set(result["answered"])
    inside = np.zeros(sent.size, dtype=bool)
    for start, end in holds:
        inside |= (sent >= start + EDGE_NS) & (sent <= end - EDGE_NS)
    got = np.array([int(s) in answered for s in sent])
    return float(got[inside].mean()), int(inside.sum()), float(got.mean())


@pytest.mark.ros
@pytest.mark.skipif(
    "ROS_DOMAIN_ID" not in os.environ,
    reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
)
def test_the_native_loop_answers_while_python_holds_the_gil(tmp_path):
    native_inside, count, native_all = answered_inside_holds([], tmp_path / "native")
    executor_inside, _, executor_all = answered_inside_holds(
        [Parameter("native_loop", value=False)], tmp_path / "rclpy"
    )
    print(
        f"answered inside {HOLDS} GIL holds of {HOLD_S * 1e3:.0f} ms ({count} samples): native loop "
        f"{native_inside:.1%}, rclpy executor {executor_inside:.1%}; overall {native_all:.1%} / {executor_all:.1%}"
    )
    assert count > HOLDS * 20
    assert executor_inside < 0.5, (
        "the rclpy path answered through the GIL holds: the test would not show a difference"
    )
    assert native_inside >= 0.8
