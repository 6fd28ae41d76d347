"""``robot_description``, ``/tf_static`` and ``/tf``: the console as RViz and Foxglove see it.

The node as a real process over real DDS (the URDF tree it uses: test_urdf_tree.py): the tip
frame composed from
the received ``/tf_static`` and ``/tf`` messages (composed here, from the messages alone) equals
the spec's forward kinematics of the ``measured_js`` sample with the same stamp within 1 um, and
``robot_description`` parses in Pinocchio.
"""

from __future__ import annotations

import time

import math
import os
import threading

import numpy as np
import pinocchio as pin
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from arash_dynamics.ros_common import STREAM_QOS, make_joint_state, qos_with_depth, stamp_to_ns
from oracles.spec_dynamics import ry, spec_tip_pose
from support import REPO, ManagedProcess, python_module_cmd, wait_for

URDF = REPO / "config" / "arash.urdf"
#: World from the paper's base frame B (URDF: world = base_link, base_link -> B is Ry(-pi/2)).
R_WORLD_B = ry(-math.pi / 2)
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def random_joints(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-0.78, -0.52, -0.027], [0.78, 1.04, 0.016], size=(n, 3))


# ------------------------------------------------------------------------------ over real DDS
class Listener:
    """The test's node: publishes measured_js, keeps what arrives on /tf, /tf_static and
    robot_description."""

    def __init__(self, ns: str):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"tf_listener_{os.getpid()}", context=self.context)
        self.lock = threading.Lock()
        self.tf: list[TFMessage] = []
        self.static: list[TFMessage] = []
        self.description: list[str] = []
        self.measured = self.node.create_publisher(
            JointState, f"{ns}/measured_js", qos_with_depth(STREAM_QOS, 1000)
        )
        self.node.create_subscription(TFMessage, "/tf", self._keep(self.tf), 1000)
        self.node.create_subscription(TFMessage, "/tf_static", self._keep(self.static), LATCHED)
        self.node.create_subscription(
            String, f"{ns}/robot_description", self._keep(self.description, "data"), LATCHED
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _keep(self, into: list, field: str | None = None):
        def callback(msg):
            with self.lock:
                into.append(getattr(msg, field) if field else msg)

        return callback

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(5)


def compose(transforms: dict[str, tuple[str, np.ndarray]], frame: str, root: str) -> np.ndarray:
    """``frame`` in ``root`` from child -> (parent, 4x4) transforms."""
    out = np.eye(4)
    while frame != root:
        parent, matrix = transforms[frame]
        out = matrix @ out
        frame = parent
    return out


def as_matrix(transform) -> np.ndarray:
    out = np.eye(4)
    r = transform.transform.rotation
    out[:3, :3] = pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix()
    t = transform.transform.translation
    out[:3, 3] = (t.x, t.y, t.z)
    return out


@pytest.fixture
def listener():
    ns = f"/tf_{os.getpid()}"
    listener = Listener(ns)
    yield ns, listener
    listener.close()


def start_publisher(tmp_path, ns: str, *params: str) -> ManagedProcess:
    args = ["--ros-args", "-r", f"__ns:={ns}"]
    for param in params:
        args += ["-p", param]
    return ManagedProcess(
        python_module_cmd("arash_dynamics.state_publisher_node", *args),
        tmp_path / "state_publisher.log",
    )


@pytest.mark.slow
@pytest.mark.parametrize("prefix", ["", "arash2/"])
def test_the_tip_frame_from_tf_is_the_forward_kinematics_of_its_sample(tmp_path, listener, prefix):
    ns, probe = listener
    params = ["publish_rate:=100.0"] + ([f"frame_prefix:={prefix}"] if prefix else [])
    process = start_publisher(tmp_path, ns, *params)
    try:
        assert wait_for(lambda: probe.description and probe.static, 60), process.output()
        # robot_description: the URDF of config/, and Pinocchio builds a model from it.
        assert probe.description[0] == URDF.read_text(encoding="utf-8")
        model = pin.buildModelFromXML(probe.description[0])
        assert model.getFrameId("instrument_tip") < model.nframes
        assert wait_for(lambda: probe.measured.get_subscription_count() > 0, 30)
        rng = np.random.default_rng(17)
        samples = {}
        stamp0 = 1_800_000_000_000_000_000
        # At least 1500 samples, and more until ten /tf came back: on a loaded machine the
        # probe's /tf subscription may match the publisher after the first 1500 were taken
        # (its /tf of them then lost, volatile): a count, not a clock, ends the stream.
        deadline = time.monotonic() + 60.0
        k = 0
        while k < 1500 or (len(probe.tf) < 10 and time.monotonic() < deadline):
            for q in random_joints(rng, 50):
                stamp = stamp0 + k * 1_000_000
                samples[stamp] = q
                probe.measured.publish(make_joint_state(stamp, position=tuple(q)))
                k += 1
            # Give the publisher's 100 Hz timer a chance to take some of them.
            wait_for(lambda: False, 0.02)
        assert wait_for(lambda: len(probe.tf) >= 10, 30), process.output()
        wait_for(lambda: False, 0.3)
    finally:
        assert process.stop() == 0, process.output()
    with probe.lock:
        static, tf = list(probe.static), list(probe.tf)
    fixed = {t.child_frame_id: (t.header.frame_id, as_matrix(t)) for t in static[-1].transforms}
    assert set(fixed) == {
        prefix + c
        for c in (
            "base_link",
            "arash_base",
            "mechanism_base",
            "rcm",
            "counterweight_arm",
            "parallelogram_link_2",
            "tool_holder",
            "instrument_tip",
        )
    }
    worst = 0.0
    stamps = []
    for message in tf:
        moving = {t.child_frame_id: (t.header.frame_id, as_matrix(t)) for t in message.transforms}
        assert len(moving) == 5 and all(name.startswith(prefix) for name in moving)
        (stamp,) = {stamp_to_ns(t.header.stamp) for t in message.transforms}
        stamps.append(stamp)
        tip = compose({**fixed, **moving}, prefix + "instrument_tip", prefix + "world")
        position, rotation = spec_tip_pose(samples[stamp])
        worst = max(worst, float(np.abs(tip[:3, 3] - R_WORLD_B @ position).max()))
        np.testing.assert_allclose(tip[:3, :3], R_WORLD_B @ rotation, atol=1e-9)
    print(f"tip from /tf against the spec's FK: worst {worst:.2e} m over {len(tf)} /tf")
    assert worst < 1e-6, f"tip from /tf off the spec's forward kinematics by {worst * 1e6:.3f} um"
    # Each /tf is one sample (the newest when the timer ran), never the same twice.
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert f"{len(tf)} /tf messages published" in process.output()


@pytest.mark.slow
def test_bad_parameters_exit_2(tmp_path):
    for param, text in (
        ("publish_rate:=0.0", "publish_rate"),
        ("frame_prefix:=/bad", "frame_prefix"),
        (f"urdf_file:={tmp_path / 'missing.urdf'}", "cannot read"),
    ):
        process = start_publisher(tmp_path, "/tf_bad", param)
        assert wait_for(lambda: not process.alive(), 60), process.output()
        assert process.stop() == 2 and text in process.output(), process.output()
