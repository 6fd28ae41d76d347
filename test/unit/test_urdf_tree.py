"""The URDF's kinematic tree in numpy (``arash_dynamics.urdf_tree``), what the state publisher
sends on ``/tf``: against the spec's forward kinematics (``spec_dynamics.spec_tip_pose``, written
from mechanism.md) and against Pinocchio's frames of the same URDF. No DDS."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from arash_dynamics.urdf_tree import UrdfError, UrdfTree, quaternion_xyzw
from oracles.spec_dynamics import spec_tip_pose
from support import REPO

URDF = REPO / "config" / "arash.urdf"


def random_joints(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-0.78, -0.52, -0.027], [0.78, 1.04, 0.016], size=(n, 3))


def test_the_tree_tip_is_the_spec_forward_kinematics():
    tree = UrdfTree.from_file(URDF)
    assert tree.actuated_names == ["phi", "psi", "d"]
    assert {j.name for j in tree.moving_joints} == {
        "phi",
        "psi",
        "d",
        "coupler_a_joint",
        "coupler_b_joint",
    }
    worst = 0.0
    for q in random_joints(np.random.default_rng(11), 200):
        pose = tree.pose("instrument_tip", dict(zip(("phi", "psi", "d"), q)), base="arash_base")
        position, rotation = spec_tip_pose(q)
        worst = max(worst, float(np.abs(pose[:3, 3] - position).max()))
        np.testing.assert_allclose(pose[:3, :3], rotation, atol=1e-12)
    assert worst < 1e-12


def test_the_mimic_couplers_do_not_turn_with_psi_and_every_frame_is_pinocchios():
    """Spec body table: the couplers' orientation is Rz(phi) whatever psi (their mimic joint
    turns them back by -psi). Every link's pose equals Pinocchio's frame of the same URDF."""
    tree = UrdfTree.from_file(URDF)
    model = pin.buildModelFromXML(URDF.read_text(encoding="utf-8"))
    data = model.createData()
    for q in random_joints(np.random.default_rng(3), 20):
        positions = dict(zip(("phi", "psi", "d"), q))
        yoke = tree.pose("yoke", positions, base="mechanism_base")
        for coupler in ("coupler_a", "coupler_b"):
            pose = tree.pose(coupler, positions, base="mechanism_base")
            np.testing.assert_allclose(pose[:3, :3], yoke[:3, :3], atol=1e-12)
        pin.framesForwardKinematics(model, data, np.array([q[0], q[1], -q[1], -q[1], q[2]]))
        for link in tree.links:
            expected = data.oMf[model.getFrameId(link)].homogeneous
            np.testing.assert_allclose(tree.pose(link, positions), expected, atol=1e-12)


def test_quaternions_round_trip_every_branch():
    rng = np.random.default_rng(8)
    rotations = [pin.exp3(rng.normal(size=3) * s) for s in (0.1, 1.0, 3.0) for _ in range(50)]
    rotations += [
        np.diag([1.0, -1.0, -1.0]),
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0]),
    ]
    for rotation in rotations:
        x, y, z, w = quaternion_xyzw(rotation)
        assert w >= 0 and math.isclose(x * x + y * y + z * z + w * w, 1.0)
        back = pin.Quaternion(w, x, y, z).toRotationMatrix()
        np.testing.assert_allclose(back, rotation, atol=1e-12)


@pytest.mark.parametrize(
    "urdf, match",
    [
        (
            "<robot name='r'><link name='a'/><joint name='j' type='floating'><parent link='a'/>"
            "<child link='b'/></joint><link name='b'/></robot>",
            "not supported",
        ),
        (
            "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
            "<parent link='a'/><child link='b'/><mimic joint='x'/></joint></robot>",
            "mimics 'x'",
        ),
        ("<robot name='r'><link name='a'/><link name='b'/></robot>", "one root link"),
        ("<urdf/>", "not <robot>"),
    ],
)
def test_a_bad_urdf_is_refused_naming_why(urdf, match):
    with pytest.raises(UrdfError, match=match):
        UrdfTree(urdf)
