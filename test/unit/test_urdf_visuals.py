"""The URDF's visual geometry: every body is drawn, from the spec's dimensions, and carries no mass.

Real Pinocchio (its URDF parser and its geometry model, coal shapes) on config/arash.urdf; the
dimensions are checked against docs/spec/mechanism.md's numbers (config/mechanism.yaml), the
dynamics against the same URDF with its visuals stripped.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pinocchio as pin
import pytest

from arash_dynamics import ConsoleModel, MechanismConfig
from arash_dynamics.urdf import (
    BASE_LINK_FRAME,
    INSTRUMENT_SHAFT,
    TIP_FRAME,
    WORLD_FRAME,
)
from oracles.spec_dynamics import spec_tip_pose
from support import REPO

URDF = REPO / "config" / "arash.urdf"
BODIES = (
    "yoke",
    "parallelogram_link",
    "counterweight_arm",
    "parallelogram_link_2",
    "tool_holder",
    "coupler_a",
    "coupler_b",
    "insertion_carriage",
)


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return URDF.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def models(urdf_text):
    model = pin.buildModelFromXML(urdf_text)
    geometry = pin.buildGeomFromUrdfString(model, urdf_text, pin.GeometryType.VISUAL)
    return model, geometry


def tree_q(phi: float, psi: float, d: float) -> np.ndarray:
    """The tree's joint vector [phi, psi, coupler_a, coupler_b, d] (the couplers mimic -psi)."""
    return np.array([phi, psi, -psi, -psi, d])


def placements(model, geometry, q):
    data, gdata = model.createData(), geometry.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    pin.updateGeometryPlacements(model, data, geometry, gdata)
    by_name = {obj.name: (obj, gdata.oMg[k]) for k, obj in enumerate(geometry.geometryObjects)}
    return data, by_name


def test_every_body_has_a_visual_and_pinocchio_builds_its_shapes(models, urdf_text):
    """Before: inertials only, nothing for RViz or Foxglove to draw."""
    model, geometry = models
    drawn = {obj.name.rsplit("_", 1)[0] for obj in geometry.geometryObjects}
    assert set(BODIES) <= drawn
    assert {"arash_base", "rcm"} <= drawn
    kinds = {type(obj.geometry).__name__ for obj in geometry.geometryObjects}
    assert kinds == {"Box", "Cylinder", "Sphere"}
    # Every visual names a material defined once at the top, with a colour.
    defined = re.findall(r'<material name="(\w+)"><color rgba="[^"]+"/></material>', urdf_text)
    used = set(re.findall(r'<material name="(\w+)"/>', urdf_text))
    assert used and used <= set(defined) and len(defined) == len(set(defined))
    assert "<collision>" not in urdf_text


def test_the_visuals_change_nothing_in_the_dynamics(urdf_text):
    """The same URDF without its <visual> elements gives the same model, bit for bit."""
    stripped = re.sub(r"\s*<visual>.*?</visual>", "", urdf_text, flags=re.S)
    assert "<visual>" in urdf_text and "<visual>" not in stripped
    full, bare = pin.buildModelFromXML(urdf_text), pin.buildModelFromXML(stripped)
    assert [f.name for f in full.frames] == [f.name for f in bare.frames]
    for a, b in zip(full.inertias, bare.inertias):
        assert a == b
    for a, b in zip(full.jointPlacements, bare.jointPlacements):
        assert a == b
    for a, b in zip(full.frames, bare.frames):
        assert a.placement == b.placement
    # And the console's model, which the dynamics tests check against the spec, is unchanged.
    model = ConsoleModel.load("cad")
    rng = np.random.default_rng(23)
    for _ in range(20):
        q = rng.uniform([-0.7, -0.5, -0.02], [0.7, 1.0, 0.015])
        mass, _, gravity = model.dynamics_terms(q, np.zeros(3))
        np.testing.assert_allclose(model.mass_matrix(q), mass, rtol=0, atol=0)
        assert np.all(np.isfinite(gravity))


def test_the_shapes_sit_where_the_spec_puts_the_links(models):
    """The bars end at the spec's pivots (l5, (lx46, lz46)), the yoke's column spans l1 ..
    l1 + l2 + l3 of the phi axis, the instrument's shaft lies on the tool axis ending at the tip
    and the RCM marker at the RCM: checked on Pinocchio's placements at random joints."""
    model, geometry = models
    geo = MechanismConfig.load().geometry
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform([-0.7, -0.5, -0.02], [0.7, 1.0, 0.015])
        data, shapes = placements(model, geometry, tree_q(*q))
        link = {name: data.oMf[model.getFrameId(name)] for name in BODIES + ("rcm",)}

        def ends(name: str, axis: int) -> tuple[np.ndarray, np.ndarray]:
            obj, where = shapes[name]
            half = (
                obj.geometry.halfSide[axis]
                if type(obj.geometry).__name__ == "Box"
                else obj.geometry.halfLength
            )
            direction = where.rotation[:, axis]
            return where.translation - half * direction, where.translation + half * direction

        # parallelogram_link: from the psi pivot (its origin) to (l5, 0, 0) in its frame.
        start, end = ends("parallelogram_link_0", 0)
        np.testing.assert_allclose(start, link["parallelogram_link"].translation, atol=1e-12)
        np.testing.assert_allclose(
            end, link["parallelogram_link"].act(np.array([geo.l5, 0, 0])), atol=1e-12
        )
        start, end = ends("parallelogram_link_2_0", 0)
        np.testing.assert_allclose(
            end, link["parallelogram_link_2"].act(np.array([geo.lx46, 0, geo.lz46])), atol=1e-12
        )
        # The yoke's column: along the phi axis, l1 .. l1 + l2 + l3 from the base origin.
        start, end = ends("yoke_0", 2)
        yoke = link["yoke"]
        np.testing.assert_allclose(start, yoke.act(np.array([0, 0, geo.l1])), atol=1e-12)
        np.testing.assert_allclose(
            end, yoke.act(np.array([0, 0, geo.l1 + geo.l2 + geo.l3])), atol=1e-12
        )
        # The RCM marker at the spec's RCM (in the base frame: l1234 along M's z).
        base = data.oMf[model.getFrameId("arash_base")]
        rcm_in_base = base.actInv(shapes["rcm_0"][1].translation)
        np.testing.assert_allclose(rcm_in_base, spec_tip_pose((0.3, 0.2, 0.0))[0], atol=1e-12)
        # The shaft: on the tool axis, its front end at the tip of the spec's forward kinematics.
        tip_position, tip_rotation = spec_tip_pose(q)
        obj, where = shapes["insertion_carriage_1"]
        assert obj.geometry.radius == INSTRUMENT_SHAFT[0]
        axis_in_base = base.rotation.T @ where.rotation[:, 2]
        np.testing.assert_allclose(axis_in_base, tip_rotation[:, 2], atol=1e-12)
        front = where.translation + obj.geometry.halfLength * where.rotation[:, 2]
        np.testing.assert_allclose(base.actInv(front), tip_position, atol=1e-12)


def test_rep105_base_link_is_z_up_under_world_and_the_tip_frame_is_there(models):
    model, _ = models
    names = [f.name for f in model.frames]
    assert {WORLD_FRAME, BASE_LINK_FRAME, TIP_FRAME} <= set(names)
    data = model.createData()
    pin.framesForwardKinematics(model, data, tree_q(0.1, 0.2, 0.005))
    base_link = data.oMf[model.getFrameId(BASE_LINK_FRAME)]
    assert base_link == pin.SE3.Identity()
    # The paper's base frame B has X up: base_link's z (REP-103: z up) is B's X.
    base = data.oMf[model.getFrameId("arash_base")]
    np.testing.assert_allclose(base.rotation[:, 0], [0, 0, 1], atol=1e-15)
    assert math.isclose(np.linalg.det(base.rotation), 1.0)
