"""The virtual eye's geometry and force law against an independent derivation.

Independent here means: the tip from the spec's closed form (mechanism.md eqs. 1-4), not the
model; the sphere's distance, normal and regions from spherical coordinates built on a basis of
this file's own; the tip velocity by central differences of that closed form; the Jacobian
transpose checked by virtual work ``tau . qd = F . v``. Real Pinocchio model, real config files.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from arash_dynamics.eye_config import EyeConfig, EyeConfigError, Fixtures, TasksConfig
from arash_control.eye.forces import clip_norm, render
from arash_control.eye.geometry import tip_geometry, tip_geometry_many
from arash_dynamics.config import MechanismConfig, config_dir, load_yaml
from arash_dynamics.model import ConsoleModel
from oracles.spec_dynamics import spec_tip_pose

MECH = MechanismConfig.load()
EYE = EyeConfig.load(mechanism=MECH)
MODEL = ConsoleModel.load("cad", mechanism=MECH)
RAW_EYE = load_yaml(config_dir() / "eye.yaml")
ALL_ON = Fixtures(lens=True, no_fly=True)
ALL_OFF = Fixtures(lens=False, no_fly=False)


def spec_tip(q) -> np.ndarray:
    """The tip position of mechanism.md eqs. 1-4: the suite's oracle (oracles.spec_dynamics)."""
    return spec_tip_pose(q)[0]


def spec_velocity(q, qd, h: float = 1e-6) -> np.ndarray:
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    return (spec_tip(q + h * qd) - spec_tip(q - h * qd)) / (2.0 * h)


def own_basis(posterior: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) with its third axis ``posterior`` (Gram-Schmidt on Y)."""
    seed = np.array([0.0, 1.0, 0.0])
    x = seed - np.dot(seed, posterior) * posterior
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(posterior, x), posterior])


def sphere_point(rho: float, polar: float, azimuth: float) -> np.ndarray:
    centre = np.array(RAW_EYE["globe"]["centre"], dtype=float)
    posterior = -np.array(RAW_EYE["globe"]["anterior_axis"], dtype=float)
    direction = own_basis(posterior) @ np.array(
        [math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth), math.cos(polar)]
    )
    return centre + rho * direction


# ------------------------------------------------------------------------------ the frame
def test_the_port_is_the_rcm_and_on_the_globe():
    port = spec_tip([0.3, 0.2, 0.0])  # d = 0: the RCM whatever phi, psi
    np.testing.assert_allclose(EYE.port, port, atol=1e-15)
    np.testing.assert_allclose(MODEL.rcm_position(), port, atol=1e-15)
    assert EYE.radius == pytest.approx(0.012)
    # the centre one radius from the port along the insertion direction: the port is on the globe
    assert np.linalg.norm(EYE.centre - port) == pytest.approx(0.012, abs=1e-9)
    direction = (EYE.centre - port) / np.linalg.norm(EYE.centre - port)
    np.testing.assert_allclose(direction, EYE.insertion_direction, atol=1e-9)


def test_the_insertion_direction_is_the_inward_tool_axis_at_the_initial_pose():
    # d < 0 at (phi, psi) = (0, 15 deg): the tip moves along the insertion direction
    q0 = [0.0, math.radians(15.0), 0.0]
    q1 = [0.0, math.radians(15.0), -0.001]
    np.testing.assert_allclose(
        (spec_tip(q1) - spec_tip(q0)) / 0.001, EYE.insertion_direction, atol=1e-12
    )
    # and the tip at d = -24 mm along it reaches the far wall (the globe's diameter)
    far = tip_geometry(EYE, spec_tip([0.0, math.radians(15.0), -0.024]))
    assert far.wall_distance == pytest.approx(0.0, abs=1e-9)


def test_the_port_lies_48_deg_from_the_anterior_pole():
    # limbus at asin(6/12) = 30 deg plus 3.75 mm of arc on a 12 mm globe (eye.yaml's comment)
    expected = math.radians(30.0) + 0.00375 / 0.012
    to_port = (EYE.port - EYE.centre) / EYE.radius
    assert math.acos(float(np.dot(to_port, EYE.anterior_axis))) == pytest.approx(
        expected, abs=1e-9
    )


def test_every_task_target_is_on_or_above_the_retina_and_reachable():
    tasks = TasksConfig.load(EYE)
    for task in tasks.tasks.values():
        for target, height in zip(task.targets, task.heights):
            g = tip_geometry(EYE, target)
            assert g.over_retina
            assert g.wall_distance == pytest.approx(height, abs=1e-12)
            q = MODEL.inverse_kinematics(target)  # raises WorkspaceError if unreachable
            np.testing.assert_allclose(spec_tip(q), target, atol=1e-12)


# --------------------------------------------------------------------------- the geometry
@pytest.mark.parametrize("seed", range(5))
def test_sphere_distance_normal_and_regions_in_closed_form(seed):
    rng = np.random.default_rng(seed)
    R = float(RAW_EYE["globe"]["radius"])
    cap = float(RAW_EYE["retina"]["cap_half_angle"])
    for _ in range(40):
        rho = rng.uniform(0.001, 0.0135)
        polar = rng.uniform(0.0, math.pi)
        azimuth = rng.uniform(-math.pi, math.pi)
        p = sphere_point(rho, polar, azimuth)
        g = tip_geometry(EYE, p)
        centre = np.array(RAW_EYE["globe"]["centre"], dtype=float)
        assert g.r == pytest.approx(rho, abs=1e-15)
        assert g.wall_distance == pytest.approx(R - rho, abs=1e-15)
        np.testing.assert_allclose(g.normal, (p - centre) / rho, atol=1e-12)
        assert g.retina_angle == pytest.approx(polar, abs=1e-7)
        assert g.over_retina == (polar <= cap)
        expected = max(0.0, rho - R) if polar <= cap else 0.0
        assert g.penetration == pytest.approx(expected, abs=1e-15)


def test_the_normal_is_the_gradient_of_the_distance():
    h = 1e-7
    for p in (sphere_point(0.0119, 0.3, 1.0), sphere_point(0.005, 2.0, -2.0)):
        gradient = np.array(
            [
                (tip_geometry(EYE, p + h * e).r - tip_geometry(EYE, p - h * e).r) / (2 * h)
                for e in np.eye(3)
            ]
        )
        np.testing.assert_allclose(tip_geometry(EYE, p).normal, gradient, atol=1e-7)


def test_the_lens_region_and_the_vectorised_geometry_agree():
    # the lens' centre is depth behind the anterior pole along the anterior axis
    a = np.array(RAW_EYE["globe"]["anterior_axis"], dtype=float)
    centre = np.array(RAW_EYE["globe"]["centre"], dtype=float)
    lens_centre = centre + (0.012 - float(RAW_EYE["lens"]["depth"])) * a
    inside = lens_centre + 0.004 * own_basis(a)[:, 0]
    assert tip_geometry(EYE, inside).lens_distance == pytest.approx(0.004 - 0.0045, abs=1e-15)
    points = np.array([sphere_point(0.0122, 0.2, 0.3), inside, sphere_point(0.0125, 2.5, 0.0)])
    many = tip_geometry_many(EYE, points)
    for k, p in enumerate(points):
        one = tip_geometry(EYE, p)
        assert many["penetration"][k] == pytest.approx(one.penetration, abs=1e-15)
        assert many["lens_distance"][k] == pytest.approx(one.lens_distance, abs=1e-15)
        assert bool(many["over_retina"][k]) == one.over_retina
    # beyond the wall outside the retina (out through the port's side): no tissue
    assert many["penetration"][2] == 0.0


# --------------------------------------------------------------------------- the force law
def _state_in_contact(rng, depth: float):
    """A joint state whose tip is ``depth`` into the retina at a random spot near the pole."""
    p = sphere_point(0.012 + depth, rng.uniform(0.0, 0.5), rng.uniform(-math.pi, math.pi))
    return MODEL.inverse_kinematics(p), p


@pytest.mark.parametrize("seed", range(4))
def test_tissue_force_is_stiffness_times_penetration_along_the_inward_normal(seed):
    rng = np.random.default_rng(100 + seed)
    k = float(RAW_EYE["retina"]["stiffness"])
    depth = rng.uniform(1e-5, 3e-4)
    q, p = _state_in_contact(rng, depth)
    out = render(MODEL, EYE, ALL_OFF, q, np.zeros(3))
    inward = -(p - EYE.centre) / np.linalg.norm(p - EYE.centre)
    np.testing.assert_allclose(out.tissue_wrench[:3], k * depth * inward, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(out.tissue_wrench[3:], 0.0)
    gain = float(RAW_EYE["render"]["force_gain"])
    np.testing.assert_allclose(out.rendered_wrench[:3], gain * k * depth * inward, rtol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_jacobian_transpose_by_virtual_work(seed):
    # tau . qd = F . v, with v from the spec's closed form by central differences
    rng = np.random.default_rng(200 + seed)
    q, _ = _state_in_contact(rng, rng.uniform(1e-5, 3e-4))
    qd = rng.normal(size=3) * np.array([0.05, 0.05, 0.002])
    out = render(MODEL, EYE, ALL_ON, q, qd)
    v = spec_velocity(q, qd)
    np.testing.assert_allclose(out.tip_velocity, v, rtol=1e-6, atol=1e-12)
    power_joint = float(out.joint_effort @ qd)
    power_tip = float(out.rendered_wrench[:3] @ v)
    assert power_joint == pytest.approx(power_tip, rel=1e-6, abs=1e-12)
    # and per joint: tau_i = F . dp/dq_i (finite differences of the closed form)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        assert out.joint_effort[i] == pytest.approx(
            float(out.rendered_wrench[:3] @ spec_velocity(q, e)), rel=1e-6, abs=1e-12
        )


def test_damping_opposes_penetration_and_the_retina_never_pulls():
    rng = np.random.default_rng(7)
    depth = 1e-4
    q, p = _state_in_contact(rng, depth)
    k, b = float(RAW_EYE["retina"]["stiffness"]), float(RAW_EYE["retina"]["damping"])
    jv = MODEL.jacobian(q)[:3]
    n = (p - EYE.centre) / np.linalg.norm(p - EYE.centre)
    qd_in = np.linalg.solve(jv, 0.001 * n)  # 1 mm/s deeper
    push_in = np.linalg.norm(render(MODEL, EYE, ALL_OFF, q, qd_in).tissue_wrench[:3])
    push_out = np.linalg.norm(render(MODEL, EYE, ALL_OFF, q, -qd_in).tissue_wrench[:3])
    assert push_in == pytest.approx(k * depth + b * 0.001, rel=1e-6)
    assert push_out == pytest.approx(k * depth - b * 0.001, rel=1e-6)
    # rendered: the same law at the penetration predicted h ahead through the two STATEs
    # before, 1 and 2 ms earlier at the same rate (the logged tissue force is the measured law)
    g, h = float(RAW_EYE["render"]["force_gain"]), float(RAW_EYE["render"]["prediction_horizon"])
    r = float(np.linalg.norm(p - EYE.centre))
    for sign in (1.0, -1.0):
        rate = sign * 0.001
        before = [(r - rate * 1e-3, 1_000_000), (r - rate * 2e-3, 0)]
        out = render(MODEL, EYE, ALL_OFF, q, sign * qd_in, 2_000_000, before)
        assert out.radial_rate == pytest.approx(rate, rel=1e-6)
        assert out.radial_acceleration == pytest.approx(0.0, abs=1e-6)
        assert out.predicted_penetration == pytest.approx(depth + h * rate, rel=1e-6)
        assert np.linalg.norm(out.rendered_wrench[:3]) == pytest.approx(
            g * (k * (depth + h * rate) + b * rate), rel=1e-6
        )
        assert np.linalg.norm(out.tissue_wrench[:3]) == pytest.approx(k * depth + b * rate)
    # no STATE before, or one more than 10 ms earlier: no prediction
    for before in ([], [(r - 1e-6, -20_000_000)], [(r - 1e-6, 2_000_000)]):
        out = render(MODEL, EYE, ALL_OFF, q, qd_in, 2_000_000, before)
        assert out.radial_rate == 0.0
        assert out.predicted_penetration == out.geometry.penetration
    # withdrawn fast (b v > k delta): zero, not a pull
    fast_out = render(MODEL, EYE, ALL_OFF, q, -qd_in * (2 * k * depth / (b * 0.001)))
    np.testing.assert_array_equal(fast_out.tissue_wrench, np.zeros(6))


def test_the_rendered_force_is_clipped_the_tissue_force_is_not():
    rng = np.random.default_rng(9)
    depth = 0.002  # 2 mm: 100 mN of tissue, 10 N at gain 100
    q, p = _state_in_contact(rng, depth)
    out = render(MODEL, EYE, ALL_OFF, q, np.zeros(3))
    clip = float(RAW_EYE["render"]["force_clip"])
    assert out.clipped
    assert np.linalg.norm(out.rendered_wrench[:3]) == pytest.approx(clip, rel=1e-12)
    tissue = out.tissue_wrench[:3]
    assert np.linalg.norm(tissue) == pytest.approx(50.0 * depth, rel=1e-9)
    np.testing.assert_allclose(
        out.rendered_wrench[:3] / clip, tissue / np.linalg.norm(tissue), atol=1e-12
    )
    np.testing.assert_allclose(out.joint_effort, MODEL.jacobian(q).T @ out.rendered_wrench)
    small, was = clip_norm(np.array([0.1, 0.0, 0.0]), clip)
    assert not was and small[0] == 0.1


def test_the_lens_fixture_pushes_out_of_the_lens_only_when_on():
    a = EYE.anterior_axis
    lens_centre = EYE.lens_centre
    # a tip 1 mm inside the lens' sphere, toward the port's side (reachable from the port)
    toward = EYE.port - lens_centre
    toward -= np.dot(toward, a) * a
    toward /= np.linalg.norm(toward)
    p = lens_centre + (EYE.lens_radius - 0.001) * toward
    q = MODEL.inverse_kinematics(p)
    on = render(MODEL, EYE, Fixtures(lens=True, no_fly=False), q, np.zeros(3))
    off = render(MODEL, EYE, ALL_OFF, q, np.zeros(3))
    kf = float(RAW_EYE["fixtures"]["stiffness"])
    np.testing.assert_allclose(on.rendered_wrench[:3], kf * 0.001 * toward, rtol=1e-9)
    np.testing.assert_array_equal(on.tissue_wrench, np.zeros(6))  # a fixture is no tissue
    np.testing.assert_array_equal(off.rendered_wrench, np.zeros(6))


def test_the_no_fly_margin_pushes_away_from_the_retina_only_when_on():
    margin = float(RAW_EYE["fixtures"]["no_fly_margin"])
    kf = float(RAW_EYE["fixtures"]["stiffness"])
    p = sphere_point(0.012 - margin / 4, 0.2, 0.5)  # 3/4 of the margin deep into the layer
    q = MODEL.inverse_kinematics(p)
    inward = -(p - EYE.centre) / np.linalg.norm(p - EYE.centre)
    on = render(MODEL, EYE, Fixtures(lens=False, no_fly=True), q, np.zeros(3))
    np.testing.assert_allclose(on.rendered_wrench[:3], kf * 0.75 * margin * inward, rtol=1e-9)
    off = render(MODEL, EYE, ALL_OFF, q, np.zeros(3))
    np.testing.assert_array_equal(off.rendered_wrench, np.zeros(6))
    # above the margin: nothing
    high = MODEL.inverse_kinematics(sphere_point(0.012 - 2 * margin, 0.2, 0.5))
    np.testing.assert_array_equal(render(MODEL, EYE, ALL_ON, high, np.zeros(3)).rendered_wrench, 0)


# ---------------------------------------------------------------------------- config errors
def _write(tmp_path: Path, name: str, data: dict) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))  # JSON is YAML
    return path


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda d: d["insertion"].update(direction=[1.0, 0.1, 0.0]), "insertion.direction"),
        (lambda d: d["globe"].update(centre=[0.22, 0.0, 0.26]), "globe.centre"),
        (lambda d: d["retina"].pop("stiffness"), "retina.stiffness"),
        (lambda d: d["render"].update(force_gain=-1.0), "render.force_gain"),
        (lambda d: d["globe"].update(radius="12 mm"), "globe.radius"),
        (lambda d: d["retina"].update(cap_half_angle=2.5), "retina.cap_half_angle"),
        (lambda d: d["render"].pop("prediction_horizon"), "render.prediction_horizon"),
        (lambda d: d["render"].update(prediction_horizon=0.05), "render.prediction_horizon"),
        (lambda d: d["render"].update(prediction_horizon=-1e-3), "render.prediction_horizon"),
    ],
)
def test_a_bad_eye_config_names_the_key(tmp_path, edit, key):
    data = json.loads(json.dumps(RAW_EYE))
    edit(data)
    with pytest.raises(EyeConfigError, match=key.replace(".", r"\.")):
        EyeConfig.load(_write(tmp_path, "eye.yaml", data), mechanism=MECH)


def test_a_target_off_the_retina_is_refused(tmp_path):
    text = (config_dir() / "tasks.yaml").read_text()
    # (edited as text: pyyaml reads JSON's 2e-05 as a string)
    second = "{polar: 0.3490658503988659, azimuth: 1.5707963267948966"
    assert second in text
    path = tmp_path / "tasks.yaml"
    path.write_text(text.replace(second, "{polar: 2.0, azimuth: 1.5707963267948966"))
    with pytest.raises(EyeConfigError, match=r"tasks\.navigation\.targets\[1\]\.polar"):
        TasksConfig.load(EYE, path)
    path.write_text(
        text.replace(
            "scales: {time_s: 60.0, out_of_band_s",
            "scales: {speed: 1.0, time_s: 60.0, out_of_band_s",
        )
    )
    with pytest.raises(EyeConfigError, match=r"tasks\.peel\.scales\.speed"):
        TasksConfig.load(EYE, path)


def test_outside_the_eye_and_at_the_port_nothing_is_rendered():
    # withdrawn through the port (d > 0), at the port (d = 0), at the centre (d = -12 mm)
    for d in (0.005, 0.0, -0.012):
        q = [0.0, math.radians(15.0), d]
        out = render(MODEL, EYE, ALL_ON, q, [0.1, -0.1, 0.01])
        np.testing.assert_array_equal(out.tissue_wrench, np.zeros(6))
        np.testing.assert_array_equal(out.rendered_wrench, np.zeros(6))
        np.testing.assert_array_equal(out.joint_effort, np.zeros(3))
