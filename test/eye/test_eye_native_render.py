"""The native rendering of the virtual eye (arash_driver/native/control/eye_render.cpp) against
its oracle, the Python law (arash_control.eye.forces.render), and against an independent
derivation.

Oracle: both are fed the same seeded random joint states, placed by the model's inverse
kinematics at tips inside the globe, beyond the retina, 1 nm either side of the wall, in the lens, in the
no-fly margin and outside the retina's cap, with random joint velocities; every fixture
combination. Tolerance: 1e-9 (absolute, in N, N m, m) plus 1e-9 relative. Both run Pinocchio on
the same URDF, so they agree to rounding; the tolerance leaves room only for that.

Independent: the tip from the spec's closed form (mechanism.md eqs. 1-4) and its velocity by
central differences of it; the Jacobian transpose by virtual work (tau . qd = F . v_tip) and per
joint (tau_i = F . dp/dq_i); the sphere's distance and normal from the spherical coordinates the
test placed the tip at.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from arash_dynamics.eye_config import EyeConfig, EyeConfigError, Fixtures, TasksConfig
from arash_control.eye.forces import render
from arash_driver.eye_settings import eye_settings, task_settings
from arash_driver.native_model import native_model
from arash_driver import _native
from arash_dynamics.config import MechanismConfig
from arash_dynamics.model import ConsoleModel
from oracles.spec_dynamics import spec_tip_pose

MECH = MechanismConfig.load()
EYE = EyeConfig.load(mechanism=MECH)
MODEL = ConsoleModel.load("cad", mechanism=MECH)
NATIVE_MODEL = native_model(MODEL)
FIXTURES = [Fixtures(lens=a, no_fly=b) for a in (False, True) for b in (False, True)]
ATOL = 1e-9
RTOL = 1e-9


def spec_tip(q) -> np.ndarray:
    """The tip position of mechanism.md eqs. 1-4: the suite's oracle (oracles.spec_dynamics)."""
    return spec_tip_pose(q)[0]


def basis(axis: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) whose third axis is ``axis`` (Gram-Schmidt on Y)."""
    seed = np.array([0.0, 1.0, 0.0])
    x = seed - np.dot(seed, axis) * axis
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])


def point_about(centre: np.ndarray, axis: np.ndarray, rho: float, polar: float, azimuth: float):
    direction = basis(axis) @ np.array(
        [math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth), math.cos(polar)]
    )
    return centre + rho * direction


def joints_at(p: np.ndarray) -> np.ndarray:
    return MODEL.inverse_kinematics(p, check_workspace=False)


def states(seed: int, count: int = 30) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``count`` states of each kind: (kind, q, qd), tips placed in the eye as named."""
    rng = np.random.default_rng(seed)
    R, m = EYE.radius, EYE.no_fly_margin
    posterior = -EYE.anterior_axis
    cap = EYE.retina_cap_half_angle
    out = []
    for _ in range(count):
        polar_in = rng.uniform(0.0, 0.9 * cap)  # over the retina, off its edge
        az = rng.uniform(-math.pi, math.pi)
        kinds = {
            "inside": (EYE.centre, posterior, rng.uniform(0.001, R - 1.5 * m), polar_in),
            "retina": (EYE.centre, posterior, R + rng.uniform(1e-6, 6e-4), polar_in),
            # 1 nm either side of the wall: the contact's onset is a step of the damping term
            # (b delta_dot at delta = 0+), so a state exactly on it would test the rounding of r
            "wall": (EYE.centre, posterior, R + rng.choice([-1e-9, 1e-9]), polar_in),
            "margin": (EYE.centre, posterior, R - rng.uniform(0.0, m), polar_in),
            "off_cap": (
                EYE.centre,
                posterior,
                R + rng.uniform(0.0, 5e-4),
                rng.uniform(1.1 * cap, 0.5 * math.pi + cap * 0.6),
            ),
            "lens": (
                EYE.lens_centre,
                EYE.anterior_axis,
                rng.uniform(0.0, 1.2 * EYE.lens_radius),
                rng.uniform(0.0, math.pi),
            ),
        }
        for kind, (centre, axis, rho, polar) in kinds.items():
            q = joints_at(point_about(centre, axis, rho, polar, az))
            # slow and fast (the damping's sign flips the unilateral branch at k delta / b)
            scale = 10.0 ** rng.uniform(-4, 0)
            qd = rng.normal(size=3) * np.array([1.0, 1.0, 0.05]) * scale
            out.append((kind, q, qd))
    return out


def renderer(fixtures: Fixtures, eye: EyeConfig = EYE):
    return _native.eye.EyeRenderer(NATIVE_MODEL, eye_settings(eye, fixtures))


def close(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(np.abs(a - b) <= ATOL + RTOL * np.abs(b)))


# ------------------------------------------------------------------------------ the oracle
@pytest.mark.parametrize("fixtures", FIXTURES, ids=lambda f: f"lens={f.lens},no_fly={f.no_fly}")
@pytest.mark.parametrize("seed", range(3))
def test_native_rendering_matches_the_oracle(seed, fixtures):
    native = renderer(fixtures)
    kinds_with_force = set()
    clipped = 0
    for kind, q, qd in states(seed):
        expected = render(MODEL, EYE, fixtures, q, qd)
        got = native.render(q, qd)
        where = f"{kind} q={q.tolist()} qd={qd.tolist()}"
        assert close(got["tip"], expected.tip), where
        assert close(got["tip_velocity"], expected.tip_velocity), where
        assert close(got["tissue"], expected.tissue_wrench[:3]), where
        assert close(got["retina"], expected.retina_force), where
        assert close(got["predicted"], expected.predicted_penetration), where
        assert close(got["fixture"], expected.fixture_force), where
        assert close(got["rendered"], expected.rendered_wrench[:3]), where
        assert close(got["effort"], expected.joint_effort), where
        assert got["clipped"] == expected.clipped, where
        g = expected.geometry
        assert close(got["penetration"], g.penetration) and got["over_retina"] == g.over_retina
        assert close(got["lens_distance"], g.lens_distance), where
        if np.linalg.norm(expected.rendered_wrench) > 0:
            kinds_with_force.add(kind)
        clipped += expected.clipped
    # the states did reach every branch they were placed for
    assert "retina" in kinds_with_force
    assert ("lens" in kinds_with_force) == fixtures.lens
    assert ("margin" in kinds_with_force) == fixtures.no_fly
    assert "inside" not in kinds_with_force and "off_cap" not in kinds_with_force
    assert clipped > 0


def test_a_contact_sequence_matches_the_oracle_tick_by_tick():
    """A seeded sequence of STATEs through the retina's wall: the tip oscillating along the
    normal at 66 Hz, 150 um peak to peak about the wall (the uncompensated contact's limit
    cycle at twice the gain), plus seeded noise, joint velocities from the sequence's own tip speed; one STATE
    lost (a 2 ms step: the prediction across it) and one 20 ms gap (beyond 10 ms: the history
    starts again). The native renderer keeps its previous STATEs, the oracle is handed them. The same tolerance as
    above (1e-9 absolute + 1e-9 relative: rounding only)."""
    fixtures = Fixtures(lens=True, no_fly=False)
    native = renderer(fixtures)
    rng = np.random.default_rng(24)
    normal = EYE.insertion_direction  # the push's direction: over the retina's cap
    ticks = np.arange(240)
    ticks[120:] += 1  # a lost STATE
    ticks[200:] += 19  # a gap of 20 ms
    t = ticks * 0.001
    omega = 2 * math.pi * 66.0
    depth = 25e-6 + 75e-6 * np.sin(omega * t) + rng.normal(0.0, 2e-6, t.size)
    speed = 75e-6 * omega * np.cos(omega * t)
    previous: list[tuple[float, int]] = []
    entered = predicted = 0
    for k, (depth_k, speed_k) in enumerate(zip(depth, speed)):
        q = joints_at(EYE.centre + (EYE.radius + depth_k) * normal)
        qd = np.linalg.lstsq(MODEL.jacobian(q)[:3], speed_k * normal, rcond=None)[0]
        time_ns = int(ticks[k]) * 1_000_000
        expected = render(MODEL, EYE, fixtures, q, qd, time_ns, previous)
        got = native.render(q, qd, time_ns)
        for key, value in (
            ("tissue", expected.tissue_wrench[:3]),
            ("retina", expected.retina_force),
            ("radial_rate", expected.radial_rate),
            ("radial_acceleration", expected.radial_acceleration),
            ("predicted", expected.predicted_penetration),
            ("rendered", expected.rendered_wrench[:3]),
            ("effort", expected.joint_effort),
        ):
            assert close(got[key], value), (key, k, depth_k, speed_k)
        # no history at the start and after the long gap; linear one STATE after either
        assert (expected.radial_rate == 0.0) == (k in (0, 200)), k
        assert (expected.radial_acceleration == 0.0) == (k in (0, 1, 200, 201)), k
        previous = [(expected.geometry.r, time_ns)] + previous[:1]
        entered += expected.geometry.penetration > 0
        predicted += expected.predicted_penetration != expected.geometry.penetration
    assert 0 < entered < t.size  # it crossed the wall both ways
    assert predicted > 0.4 * entered


def test_the_retina_is_rendered_at_the_predicted_penetration():
    """In closed form, by the settings alone: after two STATEs of a motion at a radial rate
    (and acceleration a), the rendered retina is ``gain max(0, k (delta + ahead) + b
    delta_dot)`` along the inward normal, ``ahead = rate h + a h^2 / 2`` (Newton's quadratic
    continues a quadratic motion exactly); at rest (the same STATE three times) it is the
    tissue force exactly; alone (no previous STATE) and with h = 0 it is the tissue force
    whatever the velocity."""
    fixtures = Fixtures(lens=False, no_fly=False)
    native = renderer(fixtures)
    h, T = EYE.prediction_horizon, 1e-3
    assert h == pytest.approx(1e-3)  # eye.yaml's figure: one tick
    k, b, g = EYE.retina_stiffness, EYE.retina_damping, EYE.force_gain
    outward = EYE.insertion_direction
    depth = 1e-4
    point = EYE.centre + (EYE.radius + depth) * outward
    q = joints_at(point)
    jv = MODEL.jacobian(q)[:3]
    for rate, accel in ((0.0, 0.0), (0.01, 0.0), (-0.01, 0.0), (-0.5, 0.0), (0.01, 20.0)):
        qd = np.linalg.lstsq(jv, rate * outward, rcond=None)[0]
        native.reset()
        # the distances of a motion at `rate` with `accel` ending at `depth`
        for n, back in ((1, 2), (2, 1)):
            t = -back * T
            offset = rate * t + 0.5 * accel * t * t
            native.render(joints_at(point + offset * outward), qd, n * 1_000_000)
        got = native.render(q, qd, 3_000_000)
        # the backward difference of that motion is rate - a T / 2, the second one a; Newton's
        # quadratic continues a quadratic motion exactly: ahead = rate h + a h^2 / 2
        assert got["radial_rate"] == pytest.approx(rate - 0.5 * accel * T, rel=1e-5, abs=1e-9)
        assert got["radial_acceleration"] == pytest.approx(accel, rel=1e-3, abs=1e-4)
        ahead = rate * h + 0.5 * accel * h * h
        assert got["predicted"] == pytest.approx(depth + ahead, rel=1e-6, abs=1e-12)
        magnitude = max(0.0, k * (depth + ahead) + b * rate)
        np.testing.assert_allclose(got["retina"], -magnitude * outward, rtol=1e-5, atol=1e-12)
        np.testing.assert_allclose(
            got["rendered"], -g * magnitude * outward, rtol=1e-5, atol=1e-12
        )
        tissue = max(0.0, k * depth + b * rate)
        np.testing.assert_allclose(got["tissue"], -tissue * outward, rtol=1e-7, atol=1e-12)
        alone = native.render(q, qd)
        assert alone["radial_rate"] == 0.0 and list(alone["retina"]) == list(alone["tissue"])
    native.reset()
    for n in range(3):
        at_rest = native.render(q, np.zeros(3), n * 1_000_000)
    assert at_rest["predicted"] == at_rest["penetration"]
    assert list(at_rest["retina"]) == list(at_rest["tissue"])  # at rest: exactly the law
    unpredicted = renderer(fixtures, replace(EYE, prediction_horizon=0.0))
    for n, (kind, q, qd) in enumerate(states(5, 10)):
        got = unpredicted.render(q, qd, n * 1_000_000)
        assert list(got["retina"]) == list(got["tissue"]), kind
        if not got["clipped"]:
            assert close(got["rendered"], EYE.force_gain * np.asarray(got["tissue"])), kind


def test_the_task_settings_switch_the_fixtures_of_tasks_yaml():
    tasks = TasksConfig.load(EYE)
    for name, task in tasks.tasks.items():
        settings = task_settings(name, eye=EYE, tasks=tasks)
        assert (settings.lens, settings.no_fly) == (task.fixtures.lens, task.fixtures.no_fly)
        assert settings.force_gain == EYE.force_gain and settings.radius == EYE.radius
    with pytest.raises(EyeConfigError, match="unknown task"):
        task_settings("juggling", eye=EYE, tasks=tasks)


def test_settings_the_core_cannot_render_are_refused_naming_them():
    settings = eye_settings(EYE, Fixtures())
    settings.anterior_axis = [1.0, 1.0, 0.0]
    assert "anterior_axis" in _native.eye.settings_problem(settings)
    with pytest.raises(ValueError, match="anterior_axis"):
        _native.eye.EyeRenderer(NATIVE_MODEL, settings)
    settings = eye_settings(EYE, Fixtures())
    settings.force_clip = float("nan")
    with pytest.raises(ValueError, match="force_clip"):
        _native.eye.EyeRenderer(NATIVE_MODEL, settings)
    for horizon in (-1e-4, 0.011, float("nan")):
        settings = eye_settings(EYE, Fixtures())
        settings.prediction_horizon = horizon
        assert "prediction_horizon" in _native.eye.settings_problem(settings)
    settings = eye_settings(EYE, Fixtures())
    assert settings.prediction_horizon == EYE.prediction_horizon


# ------------------------------------------------------------------- independent derivation
@pytest.mark.parametrize("seed", range(3))
def test_joint_efforts_by_virtual_work_with_the_spec_closed_form(seed):
    native = renderer(Fixtures(lens=True, no_fly=True))
    h = 1e-7
    checked = 0
    for kind, q, qd in states(seed, 10):
        got = native.render(q, qd)
        force, tau = np.asarray(got["rendered"]), np.asarray(got["effort"])
        v = (spec_tip(q + h * qd) - spec_tip(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(got["tip"], spec_tip(q), atol=1e-12)
        np.testing.assert_allclose(got["tip_velocity"], v, atol=1e-8 * max(1.0, np.abs(v).max()))
        # virtual work: the power at the joints is the power at the tip
        assert float(tau @ qd) == pytest.approx(float(force @ v), abs=1e-8)
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            dp = (spec_tip(q + e) - spec_tip(q - e)) / (2 * h)
            assert tau[i] == pytest.approx(float(force @ dp), abs=1e-8), (kind, i)
        checked += np.linalg.norm(force) > 0
    assert checked >= 10


def test_sphere_distance_and_normal_in_closed_form():
    native = renderer(Fixtures(lens=False, no_fly=False))
    rng = np.random.default_rng(11)
    posterior = -EYE.anterior_axis
    for _ in range(60):
        rho = rng.uniform(0.002, 0.0125)
        polar = rng.uniform(0.0, math.pi)
        azimuth = rng.uniform(-math.pi, math.pi)
        p = point_about(EYE.centre, posterior, rho, polar, azimuth)
        got = native.render(joints_at(p), np.zeros(3))
        assert got["r"] == pytest.approx(rho, abs=1e-12)
        assert got["wall_distance"] == pytest.approx(EYE.radius - rho, abs=1e-12)
        np.testing.assert_allclose(got["normal"], (p - EYE.centre) / rho, atol=1e-9)
        assert got["over_retina"] == (polar <= EYE.retina_cap_half_angle)
        over = polar <= EYE.retina_cap_half_angle
        assert got["penetration"] == pytest.approx(
            max(0.0, rho - EYE.radius) if over else 0.0, abs=1e-12
        )
        # at rest the tissue force is k delta along the inward normal
        expected = -EYE.retina_stiffness * got["penetration"] * (p - EYE.centre) / rho
        np.testing.assert_allclose(got["tissue"], expected, atol=1e-12)


def test_rendering_allocates_nothing(tmp_path):
    """The renderer's own loop under the counting malloc (test/fixtures/alloc_shim.py)."""
    import json
    import os
    import subprocess
    import sys
    import textwrap

    from fixtures.alloc_shim import build_shim

    script = tmp_path / "renders.py"
    script.write_text(
        textwrap.dedent(
            """
            import json, numpy as np
            from arash_dynamics.eye_config import EyeConfig, Fixtures
            from arash_driver.eye_settings import eye_settings
            from arash_driver.native_model import native_model
            from arash_driver import _native
            from arash_dynamics.model import ConsoleModel
            model = ConsoleModel.load("cad")
            eye = EyeConfig.load(mechanism=model.mechanism)
            r = _native.eye.EyeRenderer(native_model(model), eye_settings(eye, Fixtures(True, True)))
            rng = np.random.default_rng(1)
            q = [list(model.inverse_kinematics(eye.centre + rng.uniform(-0.013, 0.013, 3) * [1, 0.3, 1],
                                               check_workspace=False)) for _ in range(200)]
            qd = [list(rng.normal(size=3) * 0.05) for _ in range(200)]
            print(json.dumps([r._allocations_during_renders(q, qd, False),
                              r._allocations_during_renders(q, qd, True)]))
            """
        )
    )
    shim = build_shim(tmp_path)
    done = subprocess.run(
        [sys.executable, str(script)],
        env={**os.environ, "LD_PRELOAD": str(shim)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    renders, probe_check = json.loads(done.stdout.strip().splitlines()[-1])
    assert renders == 0 and probe_check >= 1
