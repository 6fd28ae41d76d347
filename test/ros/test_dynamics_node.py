"""The dynamics node as a real process over real DDS (the run's own ROS_DOMAIN_ID, localhost).

The test publishes synthetic measured_js samples, subscribes the node's outputs with the QoS that
`ros2 topic echo` would choose (support.echo_qos), and checks every value against the library.
Waiting is by counts (a sample is sent only after the previous one's outputs arrived), never by
wall-clock timing; timeouts are generous upper bounds for a loaded machine.
"""

from __future__ import annotations

import os
import re
import signal
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import pytest

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from arash_dynamics import ConsoleModel  # noqa: E402
from arash_dynamics.dynamics_node import matrix_from_message  # noqa: E402
from arash_dynamics.ros_common import STREAM_QOS, make_joint_state, stamp_to_ns  # noqa: E402
from support import REPO, managed, python_module_cmd, wait_for  # noqa: E402

pytestmark = [
    pytest.mark.ros,
    pytest.mark.skipif(
        "ROS_DOMAIN_ID" not in os.environ,
        reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
    ),
]

STARTUP_TIMEOUT = 60.0  # s: a loaded 2-core machine, a cold import of rclpy and Pinocchio
MESSAGE_TIMEOUT = 20.0  # s
OUTPUTS = {
    "gravity_js": JointState,
    "mass_matrix": Float64MultiArray,
    "coriolis_matrix": Float64MultiArray,
    "jacobian": Float64MultiArray,
    "measured_cp": PoseStamped,
}


@dataclass
class Probe:
    """The test's side of the graph: a publisher of measured_js, subscribers of every output."""

    node: object
    executor: SingleThreadedExecutor
    namespace: str
    received: dict = field(default_factory=lambda: {name: [] for name in OUTPUTS})

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.02)

    def topic(self, name: str) -> str:
        return f"{self.namespace}/{name}"

    def wait(self, predicate, timeout: float = MESSAGE_TIMEOUT) -> bool:
        return wait_for(predicate, timeout, spin=self.spin)

    def connect(self) -> None:
        """Wait for the node's publishers and subscription, then subscribe like `ros2 topic echo`."""
        from support import echo_qos

        assert self.wait(
            lambda: (
                all(self.node.count_publishers(self.topic(name)) == 1 for name in OUTPUTS)
                and self.node.count_subscribers(self.topic("measured_js")) == 1
            ),
            STARTUP_TIMEOUT,
        ), "the dynamics node did not come up"
        self.subscriptions = []
        for name, msg_type in OUTPUTS.items():
            qos = echo_qos(self.node, self.topic(name))
            assert qos.reliability == ReliabilityPolicy.RELIABLE  # the node offers reliable
            self.subscriptions.append(
                self.node.create_subscription(
                    msg_type, self.topic(name), self.received[name].append, qos
                )
            )
        self.publisher = self.node.create_publisher(
            JointState, self.topic("measured_js"), STREAM_QOS
        )
        assert self.wait(lambda: self.publisher.get_subscription_count() == 1)

    def count(self) -> int:
        return min(len(v) for v in self.received.values())

    def handshake(self, model: ConsoleModel) -> None:
        """Send marker samples until every output topic's latest message is the current marker's.

        Delivery per topic is in order, so nothing older can arrive afterwards; then clear. (The
        matrices carry no stamp: each marker has its own q and qd, recognised by value.)
        """
        for attempt in range(1, 200):
            q = np.array([0.001 * attempt, 0.3, 0.0001 * attempt])
            qd = np.array([1.0, 1.0, 0.01 * attempt])
            expected = {
                "mass_matrix": model.mass_matrix(q),
                "coriolis_matrix": model.coriolis_matrix(q, qd),
                "jacobian": model.jacobian(q),
            }

            def current() -> bool:
                if any(not values for values in self.received.values()):
                    return False
                stamped = all(
                    stamp_to_ns(self.received[n][-1].header.stamp) == attempt
                    for n in ("gravity_js", "measured_cp")
                )
                return stamped and all(
                    np.array_equal(matrix_from_message(self.received[n][-1]), value)
                    for n, value in expected.items()
                )

            self.publisher.publish(make_joint_state(attempt, position=q, velocity=qd))
            if self.wait(current, timeout=0.5):
                for values in self.received.values():
                    values.clear()
                return
        raise AssertionError("no output from the dynamics node")


@pytest.fixture
def probe_factory():
    context = Context()
    rclpy.init(context=context)
    made = []

    def make(namespace: str) -> Probe:
        node = rclpy.create_node("dynamics_node_probe", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        probe = Probe(node, executor, namespace)
        made.append(probe)
        return probe

    try:
        yield make
    finally:
        for probe in made:
            probe.executor.shutdown()
            probe.node.destroy_node()
        rclpy.try_shutdown(context=context)


def check_outputs(
    probe: Probe, model: ConsoleModel, index: int, stamp_ns: int, q, qd, frame_id="arash_base"
):
    """The index-th set of outputs against the library."""
    gravity = probe.received["gravity_js"][index]
    assert list(gravity.name) == ["phi", "psi", "d"]
    assert stamp_to_ns(gravity.header.stamp) == stamp_ns
    np.testing.assert_allclose(gravity.position, q, atol=0, rtol=0)
    np.testing.assert_allclose(gravity.effort, model.gravity(q), atol=1e-14)
    np.testing.assert_allclose(
        matrix_from_message(probe.received["mass_matrix"][index]), model.mass_matrix(q), atol=1e-15
    )
    np.testing.assert_allclose(
        matrix_from_message(probe.received["coriolis_matrix"][index]),
        model.coriolis_matrix(q, qd),
        atol=1e-15,
    )
    jacobian = probe.received["jacobian"][index]
    assert [(d.label, d.size, d.stride) for d in jacobian.layout.dim] == [
        ("rows", 6, 18),
        ("cols", 3, 3),
    ]
    np.testing.assert_allclose(matrix_from_message(jacobian), model.jacobian(q), atol=1e-15)
    pose = probe.received["measured_cp"][index]
    assert pose.header.frame_id == frame_id
    assert stamp_to_ns(pose.header.stamp) == stamp_ns
    position, rotation = model.forward_kinematics(q)
    p = pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], position, atol=1e-15)
    o = pose.pose.orientation
    np.testing.assert_allclose(
        pin.Quaternion(o.w, o.x, o.y, o.z).toRotationMatrix(), rotation, atol=1e-12
    )


@pytest.mark.slow
def test_node_serves_the_model_skips_malformed_samples_and_ends_on_sigint(probe_factory, tmp_path):
    """Default namespace (/arash), rate_hz 0 (every sample), parameter set cad."""
    model = ConsoleModel.load("cad")
    rng = np.random.default_rng(5)
    log = tmp_path / "dynamics_node.log"
    with managed(
        python_module_cmd("arash_dynamics.dynamics_node", "--ros-args", "-p", "rate_hz:=0"), log
    ) as node:
        probe = probe_factory("/arash")
        probe.connect()
        probe.handshake(model)
        # valid samples, one at a time: each one's outputs before the next (counts, not timing)
        samples = []
        for index in range(12):
            q = rng.uniform(model.workspace_lower, model.workspace_upper)
            qd = rng.uniform(-2.0, 2.0, 3) * np.array([1.0, 1.0, 0.05])
            stamp_ns = 1_700_000_000_000_000_000 + index * 1_000_000
            msg = make_joint_state(stamp_ns, position=q, velocity=qd, effort=[0.0, 0.0, 0.0])
            if index == 3:  # names in another order: valid
                msg.name = ["d", "phi", "psi"]
                msg.position = [float(q[2]), float(q[0]), float(q[1])]
                msg.velocity = [float(qd[2]), float(qd[0]), float(qd[1])]
            if index == 4:  # no velocity: C(q, 0) = 0
                msg.velocity = []
                qd = np.zeros(3)
            probe.publisher.publish(msg)
            assert probe.wait(lambda: probe.count() == index + 1), f"no outputs for sample {index}"
            samples.append((stamp_ns, q, qd))
        for index, (stamp_ns, q, qd) in enumerate(samples):
            check_outputs(probe, model, index, stamp_ns, q, qd)

        # malformed samples: skipped, counted, the node stays alive and serves the next valid one
        bad = [
            make_joint_state(1, position=[0.1, 0.2]),  # wrong length
            make_joint_state(2, position=[0.1, float("nan"), 0.0]),  # NaN
            make_joint_state(3, position=[0.1, 0.2, 0.0], velocity=[1.0]),  # wrong velocity length
            make_joint_state(4),  # no position
        ]
        wrong_names = make_joint_state(5, position=[0.1, 0.2, 0.0])
        wrong_names.name = ["phi", "psi", "insertion"]
        bad.append(wrong_names)
        for msg in bad:
            probe.publisher.publish(msg)
        q_last = np.array([0.05, 0.4, -0.01])
        probe.publisher.publish(make_joint_state(99, position=q_last))
        assert probe.wait(lambda: probe.count() == len(samples) + 1)
        probe.wait(lambda: False, timeout=0.5)  # a grace period: nothing else may arrive
        assert (
            probe.count() == len(samples) + 1
            and max(len(v) for v in probe.received.values()) == len(samples) + 1
        )
        check_outputs(probe, model, len(samples), 99, q_last, np.zeros(3))
        assert node.alive()

        node.signal(signal.SIGINT)
        assert node.proc.wait(30.0) == 0, log.read_text(errors="replace")
    output = log.read_text(errors="replace")
    assert "serving /arash/{gravity_js" in output
    assert "skipped a malformed measured_js" in output
    expected_samples = len(samples) + len(bad) + 1
    summary = re.search(
        r"(\d+) measured_js samples received, (\d+) skipped \(malformed\), (\d+) published", output
    )
    assert summary is not None, output
    received, skipped, published = map(int, summary.groups())
    assert skipped == len(bad)
    assert received - published == len(bad)  # every valid sample was published (rate 0)
    assert (
        published >= len(samples) + 1 and received >= expected_samples
    )  # plus the handshake samples
    assert "Traceback" not in output


@pytest.mark.slow
def test_launcher_with_namespace_parameter_set_and_rate(probe_factory, tmp_path):
    """ros_ws/dynamics_node.sh --ns /console_b --params identified --rate 50: at most one output per
    sample, in order, and the latest sample is always served."""
    model = ConsoleModel.load("identified")
    log = tmp_path / "dynamics_node.log"
    cmd = [
        str(REPO / "ros_ws" / "dynamics_node.sh"),
        "--ns",
        "/console_b",
        "--params",
        "identified",
        "--rate",
        "50",
    ]
    with managed(cmd, log) as node:
        probe = probe_factory("/console_b")
        probe.connect()
        probe.handshake(model)
        assert probe.node.count_publishers("/arash/gravity_js") == 0
        rng = np.random.default_rng(9)
        burst = []
        for index in range(30):  # a burst, faster than the node publishes
            q = rng.uniform(model.workspace_lower, model.workspace_upper)
            burst.append((10_000 + index, q))
            probe.publisher.publish(
                make_joint_state(10_000 + index, position=q, velocity=[0.1, -0.1, 0.0])
            )
        assert probe.wait(
            lambda: (
                probe.received["gravity_js"]
                and stamp_to_ns(probe.received["gravity_js"][-1].header.stamp) == burst[-1][0]
            )
        )
        assert probe.wait(lambda: probe.count() == len(probe.received["gravity_js"]))
        stamps = [stamp_to_ns(m.header.stamp) for m in probe.received["gravity_js"]]
        assert stamps == sorted(set(stamps)), "each sample is published at most once, in order"
        assert 1 <= len(stamps) <= len(burst)
        index = len(stamps) - 1
        check_outputs(probe, model, index, burst[-1][0], burst[-1][1], np.array([0.1, -0.1, 0.0]))
        probe.wait(lambda: False, timeout=0.3)
        assert len(probe.received["gravity_js"]) == len(stamps), (
            "no republication of a stale sample"
        )
        node.signal(signal.SIGINT)
        assert node.proc.wait(30.0) == 0, log.read_text(errors="replace")
    output = log.read_text(errors="replace")
    assert (
        "serving /console_b/{gravity_js" in output
        and "parameter set 'identified', 50 Hz" in output
    )


@pytest.mark.slow
def test_root_namespace_falls_back_to_arash(probe_factory, tmp_path):
    """An explicit __ns:=/ (e.g. from a launch file without namespace) still serves /arash/..."""
    model = ConsoleModel.load("cad")
    log = tmp_path / "dynamics_node.log"
    cmd = python_module_cmd(
        "arash_dynamics.dynamics_node", "--ros-args", "-r", "__ns:=/", "-p", "frame_id:=world"
    )
    with managed(cmd, log) as node:
        probe = probe_factory("/arash")
        probe.connect()
        probe.handshake(model)
        probe.publisher.publish(make_joint_state(42, position=[0.0, 0.3, 0.01]))
        assert probe.wait(lambda: probe.count() == 1)
        assert probe.received["measured_cp"][0].header.frame_id == "world"
        node.signal(signal.SIGINT)
        assert node.proc.wait(30.0) == 0, log.read_text(errors="replace")


@pytest.mark.parametrize(
    "ros_args, message",
    [
        (["-p", "params:=cda"], "unknown parameter set 'cda'"),
        (["-p", "rate_hz:=-5.0"], "parameter rate_hz must be a number >= 0"),
        (["-p", "rate_hz:=fast"], "parameter rate_hz must be a number >= 0"),
    ],
)
@pytest.mark.slow
def test_bad_parameters_end_the_node_with_a_clear_error(tmp_path, ros_args, message):
    log = tmp_path / "dynamics_node.log"
    with managed(
        python_module_cmd("arash_dynamics.dynamics_node", "--ros-args", *ros_args), log
    ) as node:
        assert node.proc.wait(STARTUP_TIMEOUT) == 2
    output = log.read_text(errors="replace")
    assert message in output and "Traceback" not in output
