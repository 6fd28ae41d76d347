"""/training/coupling on its own, over real rclpy: the authority parameter (forwarded, refused
outside [0, 1] as ``ros2 param set`` would see it), the schedule, automatic authority, and the
topics for people computed from the cores' records.

The records are what ``_native.SampleBatch`` gives the node (columns); here they are written by
the test, so the expected tip distance and forces are derived independently (FK, J^T F = tau).
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from arash_control.training.coupling_node import CouplingNode, automatic_authority
from arash_control.training.hands import HandConfig
from arash_control.training.coupling import CouplingConfig
from arash_dynamics.model import ConsoleModel
from arash_dynamics.ros_common import MODEL_QOS

pytestmark = pytest.mark.ros
HOME = np.array([0.0, 0.2617993877991494, 0.0])


class Batch(SimpleNamespace):
    """The columns of a ``_native.SampleBatch`` the coupling node reads."""

    def __len__(self) -> int:
        return len(self.stamp_ns)


def records(q, tau, authority, *, stamp_ns=1_000_000_000, peer_age=0.001) -> Batch:
    return Batch(
        stamp_ns=np.array([stamp_ns]),
        position=np.array([q]),
        coupling_effort=np.array([tau]),
        authority=np.array([authority]),
        coupled=np.array([True]),
        peer_age=np.array([peer_age]),
    )


def spin_until(executor, condition, timeout=5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
        if condition():
            return True
    return False


def test_automatic_authority_ramps_on_deviation_and_on_the_trainers_force():
    auto = CouplingConfig.load().automatic
    assert automatic_authority(0.0, 0.0, auto) == 0.0
    middle = 0.5 * (auto.deviation_start + auto.deviation_full)
    assert automatic_authority(middle, 0.0, auto) == pytest.approx(0.5)
    assert automatic_authority(auto.deviation_full * 2, 0.0, auto) == 1.0
    assert automatic_authority(0.0, auto.force_full, auto) == 1.0
    assert automatic_authority(
        0.0, 0.5 * (auto.force_start + auto.force_full), auto
    ) == pytest.approx(0.5)


@pytest.fixture
def coupling(ros_node):
    node, executor = ros_node
    calls: list[tuple[str, float, float]] = []
    targets = {
        role: (lambda a, ramp, r=role: calls.append((r, a, ramp)) or None)
        for role in ("trainer", "trainee")
    }
    coupling = CouplingNode(
        targets=targets, schedule=[(0.0, 0.8), (0.3, 0.2)], epoch_monotonic_ns=time.monotonic_ns()
    )
    executor.add_node(coupling)
    try:
        yield node, executor, coupling, calls
    finally:
        executor.remove_node(coupling)
        coupling.destroy_node()


def test_authority_parameter_is_forwarded_and_checked(coupling):
    node, executor, coupling_node, calls = coupling
    client = node.create_client(SetParameters, "/training/coupling/set_parameters")
    assert client.wait_for_service(timeout_sec=5.0)

    def set_authority(value):
        request = SetParameters.Request(
            parameters=[Parameter("authority", value=value).to_parameter_msg()]
        )
        future = client.call_async(request)
        assert spin_until(executor, future.done)
        return future.result().results[0]

    # the schedule plays first (its steps at 0 s and 0.3 s)
    assert spin_until(executor, lambda: any(a == 0.2 for _, a, _ in calls))
    assert [a for r, a, _ in calls if r == "trainer"][:2] == [0.8, 0.2]
    calls.clear()
    result = set_authority(0.35)
    assert result.successful
    ramp = CouplingConfig.load().ramp_time
    assert sorted(calls) == [("trainee", 0.35, ramp), ("trainer", 0.35, ramp)]
    calls.clear()
    result = set_authority(1.5)
    assert not result.successful and "1.5" in result.reason
    assert calls == []
    assert coupling_node.get_parameter("authority").value == pytest.approx(0.35)


@pytest.mark.slow
def test_topics_for_people_from_the_cores_records(coupling):
    node, executor, coupling_node, _ = coupling
    model = ConsoleModel.load("identified")
    got: dict[str, list] = {"distance": [], "authority": [], "trainer": [], "trainee": []}
    node.create_subscription(
        Float64, "/training/tip_distance", lambda m: got["distance"].append(m.data), MODEL_QOS
    )
    node.create_subscription(
        Float64, "/training/authority", lambda m: got["authority"].append(m.data), MODEL_QOS
    )
    for role in ("trainer", "trainee"):
        node.create_subscription(
            WrenchStamped, f"/training/{role}_force", lambda m, r=role: got[r].append(m), MODEL_QOS
        )
    q_r = HOME + np.array([0.02, -0.01, 0.005])
    q_e = HOME + np.array([0.0, 0.01, 0.004])
    tau_r, tau_e = np.array([0.01, -0.02, 0.3]), np.array([-0.01, 0.02, -0.3])
    coupling_node.observe("trainer", records(q_r, tau_r, 0.6))
    coupling_node.observe("trainee", records(q_e, tau_e, 0.6))
    assert spin_until(executor, lambda: all(got[k] for k in got))
    distance = np.linalg.norm(model.tip_position(q_r) - model.tip_position(q_e)) * 1e6
    assert got["distance"][-1] == pytest.approx(distance, rel=1e-9)
    assert got["authority"][-1] == pytest.approx(0.6)
    grip = np.array([0.0, 0.0, HandConfig.load().grip])
    for role, q, tau in (("trainer", q_r, tau_r), ("trainee", q_e, tau_e)):
        f = got[role][-1].wrench.force
        force = np.array([f.x, f.y, f.z])
        # what the hand feels at its grip maps back onto the joint efforts: J_v^T F = tau
        np.testing.assert_allclose(model.jacobian(q - grip)[:3].T @ force, tau, atol=1e-9)
    figures = coupling_node.peer_age_figures()
    assert figures["trainer"]["samples"] == 1 and figures["trainer"]["p50_ms"] == pytest.approx(
        1.0, abs=0.02
    )
