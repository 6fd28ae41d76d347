"""Kinematics of ConsoleModel against the paper's equations written out here (eqs. 3-6).

The equations are typed in from the paper (Sec. III) and docs/spec/mechanism.md, with the
geometry of config/mechanism.yaml; nothing here calls Pinocchio.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from arash_dynamics import ConsoleModel, MechanismConfig, ModelInputError, WorkspaceError

GEO = MechanismConfig.load().geometry
TH, AL, L1234 = GEO.theta, GEO.alpha, GEO.l1234
RNG_SEED = 20240611


@pytest.fixture(scope="module")
def model() -> ConsoleModel:
    return ConsoleModel.load("cad")


@pytest.fixture(scope="module")
def states(model) -> np.ndarray:
    """200 random joint vectors of the workspace (seeded)."""
    rng = np.random.default_rng(RNG_SEED)
    return rng.uniform(model.workspace_lower, model.workspace_upper, size=(200, 3))


# ---------------------------------------------------------------------------- the paper, typed in
def eq3_position(q) -> np.ndarray:
    phi, psi, d = q
    st, ct, sp, cp = math.sin(TH), math.cos(TH), math.sin(phi), math.cos(phi)
    spa, cpa = math.sin(psi + AL), math.cos(psi + AL)
    return np.array(
        [
            d * (ct * cp * spa + st * cpa) + L1234 * st,
            d * sp * spa,
            d * (-st * cp * spa + ct * cpa) + L1234 * ct,
        ]
    )


def eq4_rotation(q) -> np.ndarray:
    phi, psi, _ = q
    st, ct, sp, cp = math.sin(TH), math.cos(TH), math.sin(phi), math.cos(phi)
    spa, cpa = math.sin(psi + AL), math.cos(psi + AL)
    return np.array(
        [
            [ct * cp * cpa - st * spa, -ct * sp, ct * cp * spa + st * cpa],
            [sp * cpa, cp, sp * spa],
            [-st * cp * cpa - ct * spa, st * sp, -st * cp * spa + ct * cpa],
        ]
    )


def eq5_jacobian(q) -> np.ndarray:
    phi, psi, d = q
    st, ct, sp, cp = math.sin(TH), math.cos(TH), math.sin(phi), math.cos(phi)
    spa, cpa = math.sin(psi + AL), math.cos(psi + AL)
    return np.array(
        [
            [-d * ct * sp * spa, -d * (-ct * cp * cpa + st * spa), ct * cp * spa + st * cpa],
            [d * cp * spa, d * sp * cpa, sp * spa],
            [d * st * sp * spa, -d * (st * cp * cpa + ct * spa), -st * cp * spa + ct * cpa],
            [st, -ct * sp, 0.0],
            [0.0, cp, 0.0],
            [ct, st * sp, 0.0],
        ]
    )


def central_difference(function, q, step):
    """d function / dq (columns), central differences."""
    return np.column_stack(
        [(function(q + step * e) - function(q - step * e)) / (2 * step) for e in np.eye(3)]
    )


def unskew(matrix) -> np.ndarray:
    return 0.5 * np.array(
        [matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0], matrix[1, 0] - matrix[0, 1]]
    )


# ---------------------------------------------------------------------------- forward kinematics
def test_forward_kinematics_matches_eqs_3_and_4(model, states):
    worst_p = worst_r = 0.0
    for q in states:
        p, rotation = model.forward_kinematics(q)
        worst_p = max(worst_p, np.abs(p - eq3_position(q)).max())
        worst_r = max(worst_r, np.abs(rotation - eq4_rotation(q)).max())
    assert worst_p < 1e-14 and worst_r < 1e-14, (worst_p, worst_r)


def test_forward_kinematics_beyond_the_workspace_still_matches(model):
    """The formulas hold everywhere, not just inside the travel (e.g. the emulator's end stops)."""
    for q in ([1.2, -1.0, 0.05], [-2.0, 2.0, -0.1], [math.pi, 0.0, 0.3]):
        p, rotation = model.forward_kinematics(q)
        np.testing.assert_allclose(p, eq3_position(q), atol=1e-14)
        np.testing.assert_allclose(rotation, eq4_rotation(q), atol=1e-14)


def test_tip_orientation_is_a_rotation_with_the_tool_axis_as_z(model, states):
    for q in states[:20]:
        p, rotation = model.forward_kinematics(q)
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-14)
        assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-14)
        # the tip sits on its own z axis at signed distance d from the RCM
        np.testing.assert_allclose(p - model.rcm_position(), q[2] * rotation[:, 2], atol=1e-14)


@pytest.mark.parametrize("phi, psi", [(0.0, 0.0), (0.7, -0.5), (-0.78, 1.04), (2.0, 3.0)])
def test_at_d_zero_the_tip_is_at_the_rcm(model, phi, psi):
    rcm = L1234 * np.array([math.sin(TH), 0.0, math.cos(TH)])
    np.testing.assert_allclose(model.rcm_position(), rcm, atol=1e-15)
    np.testing.assert_allclose(model.tip_position([phi, psi, 0.0]), rcm, atol=1e-15)


# ---------------------------------------------------------------------------- Jacobian
def test_jacobian_matches_eq_5(model, states):
    worst = max(np.abs(model.jacobian(q) - eq5_jacobian(q)).max() for q in states)
    assert worst < 1e-14, worst


def test_jacobian_matches_finite_differences_of_the_forward_kinematics(model, states):
    """Linear part from dp/dq; angular part from dR/dq R^T = [w]x (central differences)."""
    step = 1e-6
    worst_v = worst_w = 0.0
    for q in states[:50]:
        jac = model.jacobian(q)
        jv = central_difference(model.tip_position, q, step)
        jw = np.column_stack(
            [
                unskew(
                    (
                        model.forward_kinematics(q + step * e)[1]
                        - model.forward_kinematics(q - step * e)[1]
                    )
                    / (2 * step)
                    @ model.forward_kinematics(q)[1].T
                )
                for e in np.eye(3)
            ]
        )
        worst_v = max(worst_v, np.abs(jac[:3] - jv).max())
        worst_w = max(worst_w, np.abs(jac[3:] - jw).max())
    assert worst_v < 1e-9 and worst_w < 1e-9, (worst_v, worst_w)


def test_forward_kinematics_and_jacobian_agree_with_the_separate_calls(model, states):
    for q in states[:20]:
        p, rotation, jac = model.forward_kinematics_and_jacobian(q)
        p2, rotation2 = model.forward_kinematics(q)
        np.testing.assert_array_equal(p, p2)
        np.testing.assert_array_equal(rotation, rotation2)
        np.testing.assert_array_equal(jac, model.jacobian(q))


def test_determinant_of_jv_is_eq_6(model, states):
    for q in states:
        expected = -(q[2] ** 2) * math.sin(q[1] + AL)
        assert np.linalg.det(model.jacobian(q)[:3]) == pytest.approx(expected, rel=1e-9, abs=1e-18)


def test_rcm_singularity_phi_and_psi_do_not_move_the_tip(model):
    jac = model.jacobian([0.3, 0.2, 0.0])
    np.testing.assert_allclose(jac[:3, :2], 0.0, atol=1e-16)
    assert np.linalg.matrix_rank(jac[:3]) == 1


# ---------------------------------------------------------------------------- singularity distance
@pytest.mark.parametrize(
    "q, rcm, parallelogram",
    [
        ([0.0, 0.0, 0.0], 0.0, AL),
        ([0.1, -AL, -0.01], 0.01, 0.0),  # psi + alpha = 0
        ([0.1, math.pi - AL, 0.005], 0.005, 0.0),  # psi + alpha = pi
        ([0.0, math.pi / 2 - AL, 0.016], 0.016, math.pi / 2),  # farthest possible
        ([0.0, -0.5236, -0.027], 0.027, AL - 0.5236),  # workspace corner
        ([0.0, 2.5, 0.0], 0.0, math.pi - 2.5 - AL),
    ],
)
def test_singularity_distance(model, q, rcm, parallelogram):
    distance = model.singularity_distance(q)
    assert distance.rcm == pytest.approx(rcm, abs=1e-15)
    assert distance.parallelogram == pytest.approx(abs(parallelogram), abs=1e-12)


def test_the_workspace_keeps_away_from_the_parallelogram_singularity(model):
    corners = itertools.product(*zip(model.workspace_lower, model.workspace_upper))
    assert min(model.singularity_distance(c).parallelogram for c in corners) > math.radians(19.9)


# ---------------------------------------------------------------------------- tip velocity
def test_tip_velocity_is_the_derivative_of_the_pose_along_a_motion(model, states):
    rng = np.random.default_rng(RNG_SEED + 1)
    step = 1e-6
    for q in states[:30]:
        qd = rng.uniform(-1.0, 1.0, 3) * np.array([2.0, 2.0, 0.05])
        twist = model.tip_velocity(q, qd)
        v = (model.tip_position(q + step * qd) - model.tip_position(q - step * qd)) / (2 * step)
        rdot = (
            model.forward_kinematics(q + step * qd)[1] - model.forward_kinematics(q - step * qd)[1]
        ) / (2 * step)
        w = unskew(rdot @ model.forward_kinematics(q)[1].T)
        np.testing.assert_allclose(twist[:3], v, atol=1e-9)
        np.testing.assert_allclose(twist[3:], w, atol=1e-9)
        # the spec's angular velocity: w = Ry(theta) ([0, 0, phi_dot] + Rz(phi) [0, psi_dot, 0])
        ry = np.array(
            [[math.cos(TH), 0, math.sin(TH)], [0, 1, 0], [-math.sin(TH), 0, math.cos(TH)]]
        )
        w_spec = ry @ (
            np.array([0, 0, qd[0]])
            + np.array([-math.sin(q[0]) * qd[1], math.cos(q[0]) * qd[1], 0])
        )
        np.testing.assert_allclose(twist[3:], w_spec, atol=1e-14)


def test_insertion_moves_the_tip_along_the_tool_axis_only(model):
    q = np.array([0.2, 0.3, 0.01])
    twist = model.tip_velocity(q, [0.0, 0.0, 0.05])
    np.testing.assert_allclose(twist[:3], 0.05 * model.forward_kinematics(q)[1][:, 2], atol=1e-15)
    np.testing.assert_allclose(twist[3:], 0.0, atol=1e-15)


# ---------------------------------------------------------------------------- inverse kinematics
def ik_grid(model, rcm_band: float):
    """A 9 x 9 x 12 grid of the workspace, |d| >= rcm_band."""
    lower, upper = model.workspace_lower, model.workspace_upper
    ds = [d for d in np.linspace(lower[2], upper[2], 14) if abs(d) >= rcm_band]
    return itertools.product(
        np.linspace(lower[0], upper[0], 9), np.linspace(lower[1], upper[1], 9), ds
    )


def test_inverse_kinematics_round_trip_over_the_workspace(model):
    """q -> p -> q over a grid (outside the RCM band |d| < 0.5 mm, where phi, psi degenerate)."""
    worst_q = worst_p = 0.0
    count = 0
    for q in ik_grid(model, rcm_band=5e-4):
        q = np.array(q)
        p = model.tip_position(q)
        q_back = model.inverse_kinematics(p)
        worst_q = max(worst_q, np.abs(q_back - q).max())
        worst_p = max(worst_p, np.abs(model.tip_position(q_back) - p).max())
        count += 1
    assert count >= 9 * 9 * 12
    assert worst_q < 1e-9 and worst_p < 1e-15, (worst_q, worst_p)


def test_inverse_kinematics_also_accepts_negative_insertion(model):
    q = np.array([-0.4, 0.9, -0.02])
    np.testing.assert_allclose(model.inverse_kinematics(model.tip_position(q)), q, atol=1e-12)


@pytest.mark.parametrize("reference", [None, (0.3, -0.2), (-0.7, 1.0)])
def test_inverse_kinematics_at_the_rcm_returns_d_zero_and_the_reference(model, reference):
    expected = (0.0, 0.0) if reference is None else reference
    for offset in (np.zeros(3), np.array([3e-7, -2e-7, 4e-7])):  # inside rcm_tolerance (1 um)
        q = model.inverse_kinematics(model.rcm_position() + offset, reference=reference)
        np.testing.assert_array_equal(q, [expected[0], expected[1], 0.0])


def test_inverse_kinematics_rejects_a_bad_reference(model):
    with pytest.raises(ModelInputError, match="reference"):
        model.inverse_kinematics(model.rcm_position(), reference=(0.1, float("nan")))


@pytest.mark.parametrize(
    "q, joint",
    [
        ([0.0, 0.3, 0.020], "d"),  # deeper than 16 mm
        ([0.0, 0.3, -0.030], "d"),  # beyond -27 mm
        ([1.0, 0.3, 0.010], "phi"),  # 57 deg
        ([0.0, 1.2, 0.010], "psi"),  # 69 deg
        ([0.0, -0.7, -0.010], "psi"),  # -40 deg
    ],
)
def test_inverse_kinematics_outside_the_workspace_raises(model, q, joint):
    p = eq3_position(q)
    with pytest.raises(WorkspaceError, match=f"joint {joint} = "):
        model.inverse_kinematics(p)
    # without the check the solution is returned, and it is the right one
    np.testing.assert_allclose(model.inverse_kinematics(p, check_workspace=False), q, atol=1e-12)


def test_workspace_checks(model):
    assert model.in_workspace([0.0, 0.0, 0.0])
    assert model.in_workspace(model.workspace_upper)
    assert not model.in_workspace(model.workspace_upper, margin=1e-3)
    with pytest.raises(WorkspaceError, match="joint psi"):
        model.check_workspace([0.0, 1.1, 0.0])


# ---------------------------------------------------------------------------- bad input
BAD_VECTORS = {
    "wrong length": [0.1, 0.2],
    "matrix": [[0.1, 0.2, 0.0]],
    "NaN": [0.1, float("nan"), 0.0],
    "inf": [float("inf"), 0.0, 0.0],
    "text": ["a", "b", "c"],
    "None": None,
}


@pytest.mark.parametrize("case", list(BAD_VECTORS))
@pytest.mark.parametrize(
    "call", ["forward_kinematics", "jacobian", "forward_kinematics_and_jacobian", "tip_position"]
)
def test_kinematics_reject_bad_q_naming_it(model, call, case):
    with pytest.raises(ModelInputError, match=r"^q "):
        getattr(model, call)(BAD_VECTORS[case])


@pytest.mark.parametrize("case", list(BAD_VECTORS))
def test_inverse_kinematics_and_tip_velocity_name_the_bad_input(model, case):
    with pytest.raises(ModelInputError, match=r"^p "):
        model.inverse_kinematics(BAD_VECTORS[case])
    with pytest.raises(ModelInputError, match=r"^qd "):
        model.tip_velocity([0.0, 0.0, 0.0], BAD_VECTORS[case])


def test_a_huge_but_finite_vector_is_not_called_non_finite(model):
    """joint_vector's fast finiteness test (a sum) must not reject finite entries that overflow it."""
    big = [1e308, 1e308, 0.0]
    p, _ = model.forward_kinematics(big)
    assert p.shape == (3,)
