"""Control laws against independent derivations (RNEA, Christoffel symbols of M) and physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arash_control.control.controller_config import ControllerSettings
from arash_control.control.laws import (
    ControlConfigError,
    InverseDynamicsControl,
    JointLossFeedForward,
    SlotineLi,
    gain_set_names,
    make_law,
)
from arash_control.control.trajectories import TrajectorySample
from arash_dynamics import ConsoleModel, MechanismConfig

RNG = np.random.default_rng(7)


@pytest.fixture(autouse=True)
def _seeded_rng():
    """Every test draws from RNG seeded afresh: its inputs do not depend on which tests ran
    before it (a tier of the suite, -k, a single test give the same inputs)."""
    global RNG
    RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def model():
    return ConsoleModel.load("identified")


@pytest.fixture(scope="module")
def laws_config():
    return ControllerSettings.load().laws


def random_state():
    lower = np.array([-0.7, -0.4, -0.02])
    upper = np.array([0.7, 0.9, 0.012])
    q = RNG.uniform(lower, upper)
    return q, RNG.normal(size=3) * [0.5, 0.5, 0.02]


def random_reference(q, qd):
    return TrajectorySample(
        q + RNG.normal(size=3) * [0.01, 0.01, 0.001],
        qd + RNG.normal(size=3) * 0.05,
        RNG.normal(size=3),
    )


def christoffel_coriolis(model, q, qd, h=1e-6):
    """C(q, qd) from central differences of M (eq. 12b), independent of Pinocchio's routine."""
    dM = []
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        dM.append((model.mass_matrix(q + step) - model.mass_matrix(q - step)) / (2 * h))
    C = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = sum(
                0.5 * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * qd[k] for k in range(3)
            )
    return C


def test_paper_gains_are_the_papers(laws_config):
    idc = make_law("idc", "paper", laws_config=laws_config)
    assert (
        idc.kp.tolist() == [500, 750, 325]
        and idc.kv.tolist() == [3, 2, 0.125]
        and not idc.ki.any()
    )
    sl = make_law("slotine_li", "paper", laws_config=laws_config)
    assert (
        sl.kd.tolist() == [0.4, 0.4, 10] and sl.lam.tolist() == [10, 10, 220] and not sl.ki.any()
    )
    assert make_law("idc", None, laws_config=laws_config).gain_set == "paper"
    assert {"paper", "tuned"} <= set(gain_set_names(laws_config, "idc"))
    assert {"paper", "tuned"} <= set(gain_set_names(laws_config, "slotine_li"))


def test_idc_is_inverse_dynamics_of_the_commanded_acceleration(model, laws_config):
    """eq. 13 = RNEA(q, qd, qdd_d + Kv e_dot + Kp e + Ki z): two independent Pinocchio paths."""
    for gain_set in gain_set_names(laws_config, "idc"):
        law = make_law("idc", gain_set, laws_config=laws_config)
        for _ in range(10):
            q, qd = random_state()
            ref = random_reference(q, qd)
            z = RNG.normal(size=3) * 1e-4
            M, C, g = model.dynamics_terms(q, qd)
            tau = law.effort(M, C, g, q, qd, ref, z)
            commanded = ref.qdd + law.kv * (ref.qd - qd) + law.kp * (ref.q - q) + law.ki * z
            np.testing.assert_allclose(tau, model.inverse_dynamics(q, qd, commanded), atol=1e-10)


def test_slotine_li_matches_an_independent_christoffel_coriolis(model, laws_config):
    law = make_law("slotine_li", "paper", laws_config=laws_config)
    for _ in range(6):
        q, qd = random_state()
        ref = random_reference(q, qd)
        e, e_dot = q - ref.q, qd - ref.qd
        qd_r = ref.qd - law.lam * e
        qdd_r = ref.qdd - law.lam * e_dot
        s = e_dot + law.lam * e
        expected = (
            model.mass_matrix(q) @ qdd_r
            + christoffel_coriolis(model, q, qd) @ qd_r
            + model.gravity(q)
            - law.kd * s
        )
        M, C, g = model.dynamics_terms(q, qd)
        np.testing.assert_allclose(
            law.effort(M, C, g, q, qd, ref, np.zeros(3)), expected, atol=1e-7
        )
        # on the reference both laws are the inverse dynamics of the desired acceleration
        on_ref = TrajectorySample(q, qd, ref.qdd)
        idc = make_law("idc", "paper", laws_config=laws_config)
        np.testing.assert_allclose(
            law.effort(M, C, g, q, qd, on_ref, np.zeros(3)),
            model.inverse_dynamics(q, qd, ref.qdd),
            atol=1e-10,
        )
        np.testing.assert_allclose(
            idc.effort(M, C, g, q, qd, on_ref, np.zeros(3)),
            model.inverse_dynamics(q, qd, ref.qdd),
            atol=1e-10,
        )


def rk4(f, x, h):
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_idc_with_an_exact_model_gives_the_linear_error_dynamics(model):
    """Without delay, e'' + Kv e' + Kp e = 0 per joint: compare with the analytic solution."""
    law = InverseDynamicsControl(
        kp=np.array([400.0, 900.0, 2500.0]),
        kv=np.array([30.0, 40.0, 60.0]),
        ki=np.zeros(3),
        integral_limit=np.zeros(3),
    )
    q_d = np.array([0.1, 0.3, 0.005])
    ref = TrajectorySample(q_d, np.zeros(3), np.zeros(3))
    e0 = np.array([0.02, -0.03, 0.002])

    def f(x):
        q, qd = x[:3], x[3:]
        M, C, g = model.dynamics_terms(q, qd)
        return np.concatenate(
            [qd, model.forward_dynamics(q, qd, law.effort(M, C, g, q, qd, ref, np.zeros(3)))]
        )

    x = np.concatenate([q_d - e0, np.zeros(3)])
    h, t_end = 5e-4, 0.3
    for _ in range(int(t_end / h)):
        x = rk4(f, x, h)
    for j in range(3):
        # e = q_d - q with e(0) = e0, e'(0) = 0; roots of s^2 + Kv s + Kp
        roots = np.roots([1.0, law.kv[j], law.kp[j]])
        a = np.array([[1, 1], roots]).astype(complex)
        c = np.linalg.solve(a, np.array([e0[j], 0.0], dtype=complex))
        expected = float(np.real(c @ np.exp(roots * t_end)))
        assert q_d[j] - x[j] == pytest.approx(expected, abs=1e-7 * max(1.0, abs(e0[j]) * 1e3))


def test_slotine_li_lyapunov_function_decreases_with_an_exact_model(model):
    """V = s^T M s / 2 has dV/dt = -s^T Kd s (skew symmetry of dM/dt - 2C): check along a run."""
    law = SlotineLi(
        kd=np.array([0.4, 0.4, 10.0]),
        lam=np.array([10.0, 10.0, 220.0]),
        ki=np.zeros(3),
        integral_limit=np.zeros(3),
    )
    omega = 1.5

    def ref_at(t):
        return TrajectorySample(
            np.array(
                [
                    0.3 * math.sin(omega * t),
                    0.2 + 0.3 * math.sin(omega * t),
                    0.01 * math.sin(omega * t),
                ]
            ),
            np.array([0.3, 0.3, 0.01]) * omega * math.cos(omega * t),
            -np.array([0.3, 0.3, 0.01]) * omega**2 * math.sin(omega * t),
        )

    def f(x):
        t, q, qd = x[0], x[1:4], x[4:]
        M, C, g = model.dynamics_terms(q, qd)
        tau = law.effort(M, C, g, q, qd, ref_at(t), np.zeros(3))
        return np.concatenate([[1.0], qd, model.forward_dynamics(q, qd, tau)])

    def lyapunov(x):
        ref = ref_at(x[0])
        q, qd = x[1:4], x[4:]
        s = (qd - ref.qd) + law.lam * (q - ref.q)
        return 0.5 * s @ model.mass_matrix(q) @ s, s

    x = np.concatenate([[0.0], [0.05, 0.1, 0.004], [0.2, -0.1, 0.01]])
    h = 2e-4
    v_prev, s_prev = lyapunov(x)
    for _ in range(500):
        x_new = rk4(f, x, h)
        v_new, s_new = lyapunov(x_new)
        # dV = -s^T Kd s dt (trapezoid between the two states)
        expected = -0.5 * h * (s_prev @ (law.kd * s_prev) + s_new @ (law.kd * s_new))
        assert v_new - v_prev == pytest.approx(expected, rel=2e-3, abs=1e-12)
        x, v_prev, s_prev = x_new, v_new, s_new
    assert (
        v_prev < 1e-3 * lyapunov(np.concatenate([[0.0], [0.05, 0.1, 0.004], [0.2, -0.1, 0.01]]))[0]
    )


def test_joint_loss_feedforward_is_the_identified_losses_with_a_smooth_sign():
    losses = MechanismConfig.load().losses
    ff = JointLossFeedForward.from_losses(losses, velocity_epsilon=[0.01, 0.01, 0.001])
    q = np.array([0.2, -0.3, 0.01])
    fast = np.array([1.0, -1.0, 0.1])  # far above epsilon: tanh = sign
    np.testing.assert_allclose(
        ff.effort(q, fast),
        losses.viscous * fast + losses.coulomb * np.sign(fast) + losses.elasticity * q,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        ff.effort(q, np.zeros(3)), losses.elasticity * q
    )  # smooth through zero
    at_eps = ff.effort(np.zeros(3), np.array([0.01, 0.01, 0.001])) - losses.viscous * [
        0.01,
        0.01,
        0.001,
    ]
    np.testing.assert_allclose(at_eps, losses.coulomb * math.tanh(1.0))
    np.testing.assert_allclose(ff.effort(-q, -fast), -ff.effort(q, fast))  # odd
    off = JointLossFeedForward.from_losses(
        losses, velocity_epsilon=[1, 1, 1], viscous=0.0, coulomb=0.0, elasticity=0.0
    )
    assert not off.effort(q, fast).any()
    with pytest.raises(ControlConfigError, match="velocity_epsilon"):
        JointLossFeedForward.from_losses(losses, velocity_epsilon=[0.0, 1, 1])
    with pytest.raises(ControlConfigError, match="coulomb"):
        JointLossFeedForward.from_losses(losses, velocity_epsilon=[1, 1, 1], coulomb=-1.0)


def test_bad_law_choices_are_named(laws_config):
    with pytest.raises(ControlConfigError, match="unknown control_law 'pid'"):
        make_law("pid", None, laws_config=laws_config)
    with pytest.raises(ControlConfigError, match="unknown gain set 'fast' for idc"):
        make_law("idc", "fast", laws_config=laws_config)
    bad = {
        "idc": {"default_gain_set": "x", "gain_sets": {"x": {"kp": [1, 2, -3], "kv": [1, 1, 1]}}}
    }
    with pytest.raises(ControlConfigError, match="kp"):
        make_law("idc", None, laws_config=bad)
    bad = {
        "idc": {
            "default_gain_set": "x",
            "gain_sets": {"x": {"kp": [1, 2, 3], "kv": [1, 1, 1], "ki": [1, 0, 0]}},
        }
    }
    with pytest.raises(ControlConfigError, match="integral_limit"):
        make_law("idc", None, laws_config=bad)
    with pytest.raises(ControlConfigError, match="gain_sets is missing"):
        make_law("slotine_li", None, laws_config={})


def test_coulomb_adaptation_config_is_checked_naming_the_key():
    """control.yaml's friction_feedforward.coulomb_adaptation: what ships, and each bad value
    refused with its key (gain outside (0, 2): the per-reversal learning would not converge)."""
    import yaml

    from arash_control.control.laws import CoulombAdaptation
    from arash_dynamics.config import config_dir

    raw = yaml.safe_load((config_dir() / "control.yaml").read_text())
    entry = raw["friction_feedforward"]["coulomb_adaptation"]
    shipped = CoulombAdaptation.from_config(entry, "here")
    assert shipped == CoulombAdaptation(
        enabled=True, window=0.5, gain=1.0, limit=0.5, slope_span=0.1, sign_speed=3.0
    )
    for key, value, pattern in (
        ("enabled", "yes", "'enabled' must be true or false"),
        ("window", 0.0, "'window' must be a number > 0"),
        ("gain", 2.0, "'gain' must be a number > 0 and < 2"),
        ("gain", -0.1, "'gain'"),
        ("limit", -0.5, "'limit' must be a number >= 0"),
        ("slope_span", 0.5, "'slope_span' must be a number > 0 and < 0.5"),
        ("sign_speed", float("nan"), "'sign_speed'"),
        ("window", None, "'window'"),
    ):
        bad = dict(entry, **{key: value})
        with pytest.raises(ControlConfigError, match=pattern):
            CoulombAdaptation.from_config(bad, "here")
    with pytest.raises(ControlConfigError, match="must be a mapping"):
        CoulombAdaptation.from_config(None, "here")


def test_integral_change_is_the_inverse_of_integral_effort(model, laws_config):
    """What the Coulomb adaptation moves out of the integral: the change of z whose effort is a
    given vector, for both laws (IDC through M, Slotine-Li direct); a joint with Ki = 0 has none."""
    q = np.array([0.3, 0.6, 0.004])
    M, _C, _g = model.dynamics_terms(q, np.zeros(3))
    effort = np.array([0.01, -0.02, 0.05])
    for law in ("idc", "slotine_li"):
        tuned = make_law(law, "tuned", laws_config=laws_config)
        change = tuned.integral_change(M, effort)
        np.testing.assert_allclose(tuned.integral_effort(M, change), effort, rtol=1e-12)
        paper = make_law(law, "paper", laws_config=laws_config)
        assert not paper.integral_change(M, effort).any()
