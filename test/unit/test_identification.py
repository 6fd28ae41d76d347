"""Dynamic identification (arash_control.identification): regressor, base parameters, least
squares, consistency, the parameter file. No DDS."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import yaml

from arash_dynamics import ConsoleModel
from arash_dynamics.config import BODY_NAMES, JointLosses, MechanismConfig, ParameterSet
from arash_control.identification.consistency import consistent_parameters
from arash_control.identification.least_squares import identify
from arash_control.identification.parameter_file import write_parameter_file
from arash_control.identification.regressor import (
    ClosedChainRegressor,
    base_parameters,
    body_consistency,
    body_from_standard_parameters,
    body_standard_parameters,
    pivoted_qr,
    random_states,
    transform_body_parameters,
)
from arash_control.identification.samples import exact_samples, prepare_session
from arash_control.identification.settings import IdentificationError, IdentificationSettings
from arash_control.identification.validation import excitation_condition, model_torques, validate
from arash_dynamics.urdf import generate_urdf
from arash_control.control.trajectories import load_trajectory
from oracles.spec_dynamics import SpecDynamics

PERIOD = 0.001
#: Encoder resolution of console.yaml: 2 pi / 5 / 2000 rad (phi, psi), 3.14159 mm / 2048 (d).
RESOLUTION = np.array([2 * np.pi / 5 / 2000, 2 * np.pi / 5 / 2000, 0.00314159 / 2048])


@pytest.fixture(scope="module")
def settings() -> IdentificationSettings:
    return IdentificationSettings.load()


@pytest.fixture(scope="module")
def cad() -> ConsoleModel:
    return ConsoleModel.load("cad")


@pytest.fixture(scope="module")
def regressor(cad) -> ClosedChainRegressor:
    return ClosedChainRegressor(cad)


@pytest.fixture(scope="module")
def base(regressor, settings):
    return base_parameters(regressor, settings)


def model_of(params: ParameterSet) -> ConsoleModel:
    mechanism = MechanismConfig.load()
    return ConsoleModel(mechanism, params, generate_urdf(mechanism, params))


def perturbed_truth(seed: int, cad: ConsoleModel) -> tuple[ConsoleModel, JointLosses]:
    """cad with every mass within +-10 % and losses within +-25 % (seeded); psi0 of cad."""
    rng = np.random.default_rng(seed)
    bodies = tuple(
        dataclasses.replace(b, mass=b.mass * rng.uniform(0.9, 1.1)) for b in cad.params.bodies
    )
    nominal = cad.joint_losses
    losses = JointLosses(
        viscous=nominal.viscous * rng.uniform(0.75, 1.25, 3),
        coulomb=nominal.coulomb * rng.uniform(0.75, 1.25, 3),
        elasticity=nominal.elasticity * rng.uniform(0.75, 1.25, 3),
    )
    params = dataclasses.replace(cad.params, name="perturbed", bodies=bodies, losses=losses)
    return model_of(params), losses


def loss_vector(losses: JointLosses) -> np.ndarray:
    return np.concatenate([losses.viscous, losses.coulomb, losses.elasticity])


# ------------------------------------------------------------------------------ regressor
@pytest.mark.parametrize("name", ["cad", "identified"])
def test_regressor_times_parameters_is_inverse_dynamics(name, settings):
    """Y(q, qd, qdd) theta == tau for seeded random states: the model's RNEA and the independent
    implementation of the paper's equations (test/oracles/spec_dynamics.py)."""
    model = ConsoleModel.load(name)
    reg = ClosedChainRegressor(model)
    theta = reg.standard_parameters(model.params)
    spec = SpecDynamics.load(name)
    q, qd, qdd = random_states(model, 100, 11, settings.base_acceleration * 2)
    worst_model = worst_spec = 0.0
    for a, b, c in zip(q, qd, qdd):
        tau = reg.rigid_body(a, b, c) @ theta
        worst_model = max(worst_model, float(np.abs(tau - model.inverse_dynamics(a, b, c)).max()))
        worst_spec = max(worst_spec, float(np.abs(tau - spec.inverse_dynamics(a, b, c)).max()))
    assert worst_model < 1e-9
    assert worst_spec < 1e-9


def test_regressor_fails_for_a_wrong_parameter_vector(regressor, cad, settings):
    """The check above can fail: one mass off by 1 % changes tau by far more than 1e-9."""
    theta = regressor.standard_parameters(cad.params)
    theta[10 * BODY_NAMES.index("tool_holder")] *= 1.01
    q, qd, qdd = random_states(cad, 5, 3, settings.base_acceleration)
    errors = [
        np.abs(regressor.rigid_body(a, b, c) @ theta - cad.inverse_dynamics(a, b, c)).max()
        for a, b, c in zip(q, qd, qdd)
    ]
    assert max(errors) > 1e-5


def test_body_lumping_matches_pinocchio(regressor, cad):
    """A theta (bodies in their frames) gives the tree's lumped inertias of Pinocchio's URDF
    parser, which merges the fixed links by its own code."""
    theta = regressor.standard_parameters(cad.params)
    pm = cad.pinocchio_model
    lumped = np.concatenate([pm.inertias[j].toDynamicParameters() for j in range(1, pm.njoints)])
    assert np.abs(regressor.tree_parameters(theta) - lumped).max() < 1e-14


def test_transform_matches_pinocchio_se3_action():
    """Our parallel-axis move of a body's 10 parameters equals Pinocchio's SE3 action on it."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        a = rng.normal(size=(3, 3))
        inertia = pin.Inertia(
            rng.uniform(0.1, 2.0), rng.normal(size=3) * 0.1, a @ a.T + 0.1 * np.eye(3)
        )
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.2)
        ours = transform_body_parameters(
            inertia.toDynamicParameters(), placement.rotation, placement.translation
        )
        theirs = placement.act(inertia).toDynamicParameters()
        assert np.abs(ours - theirs).max() < 1e-12 * max(1.0, np.abs(theirs).max())


def test_body_parameter_round_trip(cad):
    for body in cad.params.bodies:
        back = body_from_standard_parameters(body.name, body_standard_parameters(body))
        assert back.mass == pytest.approx(body.mass, rel=1e-14)
        assert np.allclose(back.com, body.com, atol=1e-15)
        assert np.allclose(back.inertia_tensor(), body.inertia_tensor(), atol=1e-15)


# ------------------------------------------------------------------------------ base parameters
def test_pivoted_qr():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(40, 6))
    a[:, 4] = a[:, 0] - 2 * a[:, 1]  # rank 5
    r, perm = pivoted_qr(a)
    assert np.allclose(r.T @ r, a[:, perm].T @ a[:, perm], atol=1e-10)
    diag = np.abs(np.diag(r))
    assert np.all(np.diff(diag) <= 1e-12)
    assert diag[-1] < 1e-12 * diag[0] and diag[-2] > 1e-3 * diag[0]


def test_base_parameters(base, regressor, cad, settings):
    """16 base parameters; Y theta = Y_base beta on states not used to find them; the pivots
    have a clear gap at the tolerance."""
    assert base.rank == 16
    independent_pivots = base.pivots[: base.rank]
    assert independent_pivots.min() > 1e3 * settings.qr_tolerance
    assert np.all(base.pivots[base.rank :] < settings.qr_tolerance)
    theta = regressor.standard_parameters(cad.params)
    beta = base.from_standard(theta)
    assert np.allclose(base.matrix() @ theta, beta, rtol=0, atol=1e-15)
    q, qd, qdd = random_states(cad, 60, 99, settings.base_acceleration)
    y = regressor.rigid_body_many(q, qd, qdd)
    assert np.abs(y @ theta - y[:, base.independent] @ beta).max() < 1e-12


# ------------------------------------------------------------------------------ identification
def excitation_states(duration: float, step: float):
    traj = load_trajectory("excitation")
    times = np.arange(0.0, duration, step)
    return times, traj.sample_many(times)


def test_noise_free_identification_is_exact(cad, base, settings):
    """Exact states and torques of a perturbed console: base parameters, losses and torques on
    other states come back to rounding."""
    truth, losses = perturbed_truth(7, cad)
    times, s = excitation_states(15.0, 0.02)
    result = identify(
        [exact_samples(truth, losses, times, s.q, s.qd, s.qdd)],
        model=cad,
        settings=settings,
        base=base,
    )
    reg = ClosedChainRegressor(cad)
    beta_truth = base.from_standard(reg.standard_parameters(truth.params))
    assert np.abs(result.beta - beta_truth).max() < 1e-9 * np.abs(beta_truth).max()
    assert np.abs(result.losses - loss_vector(losses)).max() < 1e-9
    assert result.fit.relative_residual < 1e-12
    assert result.consistency.physical and result.consistency.method == "closest to prior"
    identified = model_of(result.parameter_set)
    q, qd, qdd = random_states(cad, 50, 5, settings.base_acceleration)
    assert (
        np.abs(
            model_torques(identified, identified.joint_losses, q, qd, qdd)
            - model_torques(truth, losses, q, qd, qdd)
        ).max()
        < 1e-9
    )


def recorded_session(truth, losses, duration, *, quantise, noise=0.0, seed=0):
    """1 kHz positions (optionally encoder-quantised) and the effort in force over each tick (the
    torque at mid-tick), as the driver's measured_js carries them."""
    times = np.arange(0.0, duration, PERIOD)
    traj = load_trajectory("excitation")
    s, mid = traj.sample_many(times), traj.sample_many(times + PERIOD / 2)
    q = np.floor(s.q / RESOLUTION) * RESOLUTION if quantise else s.q
    effort = model_torques(truth, losses, mid.q, mid.qd, mid.qdd)
    if noise:
        effort = effort + np.random.default_rng(seed).normal(size=effort.shape) * noise * np.array(
            [0.5, 0.5, 5.0]
        )
    return times, q, effort


def torque_rel_rms(model_a, losses_a, model_b, losses_b, trajectory: str) -> np.ndarray:
    traj = load_trajectory(trajectory)
    s = traj.sample_many(np.arange(0.0, traj.period, 0.01))
    a = model_torques(model_a, losses_a, s.q, s.qd, s.qdd)
    b = model_torques(model_b, losses_b, s.q, s.qd, s.qdd)
    return np.sqrt(np.mean((a - b) ** 2, axis=0) / np.mean(a**2, axis=0))


@pytest.mark.slow
def test_filtered_noise_free_session(cad, base, settings):
    """Through the filter (exact positions at 1 kHz): losses within 1e-3, the torques of the
    cross-validation trajectory within 1e-4 relative RMS."""
    truth, losses = perturbed_truth(8, cad)
    data = prepare_session(
        *recorded_session(truth, losses, 30.0, quantise=False), settings, source="exact"
    )
    result = identify([data], model=cad, settings=settings, base=base)
    truth_losses = loss_vector(losses)
    assert np.all(np.abs(result.losses - truth_losses) <= 1e-3 * np.maximum(truth_losses, 1e-3))
    identified = model_of(result.parameter_set)
    assert np.all(
        torque_rel_rms(truth, losses, identified, identified.joint_losses, "cross_validation")
        < 1e-4
    )


@pytest.mark.slow
def test_noisy_session_within_bounds(cad, base, settings):
    """Encoder-quantised positions and 1 % (of the rated effort) white noise on the efforts:
    every nonzero loss within 3 %, torques of the cross-validation trajectory within 1 %, the
    standard deviations of the losses cover the error (|error| < 4 std)."""
    truth, losses = perturbed_truth(9, cad)
    t, q, e = recorded_session(truth, losses, 30.0, quantise=True, noise=0.01, seed=3)
    result = identify(
        [prepare_session(t, q, e, settings, source="noisy")],
        model=cad,
        settings=settings,
        base=base,
    )
    truth_losses = loss_vector(losses)
    nonzero = truth_losses > 0
    error = result.losses - truth_losses
    assert np.all(np.abs(error[nonzero]) < 0.03 * truth_losses[nonzero]), error / np.maximum(
        truth_losses, 1e-9
    )
    assert np.all(np.abs(error[nonzero]) < 4 * result.losses_std[nonzero] + 1e-12)
    identified = model_of(result.parameter_set)
    assert result.consistency.physical
    assert np.all(
        torque_rel_rms(truth, losses, identified, identified.joint_losses, "cross_validation")
        < 0.01
    )
    # cross-validation on a second noisy session of the same console
    t2, q2, e2 = recorded_session(truth, losses, 20.0, quantise=True, noise=0.01, seed=4)
    fit = validate(result, prepare_session(t2, q2, e2, settings, source="second"))
    assert min(fit.fit_percent) > 95.0


@pytest.mark.slow
def test_outliers_are_rejected(cad, base, settings):
    """Spikes on 1 % of the rows: rejected, the losses stay within 1e-3 of a clean fit."""
    truth, losses = perturbed_truth(10, cad)
    times, s = excitation_states(15.0, 0.02)
    clean = exact_samples(truth, losses, times, s.q, s.qd, s.qdd)
    rng = np.random.default_rng(5)
    tau = clean.tau.copy()
    spikes = rng.choice(tau.size, size=tau.size // 100, replace=False)
    tau.reshape(-1)[spikes] += rng.choice([-1.0, 1.0], size=spikes.size) * 0.2
    noisy = dataclasses.replace(clean, tau=tau + rng.normal(size=tau.shape) * 1e-4)
    with_rejection = identify([noisy], model=cad, settings=settings, base=base)
    without = identify([noisy], model=cad, settings=settings, base=base, reject_outliers=False)
    truth_losses = loss_vector(losses)
    assert with_rejection.rejected >= spikes.size * 0.8
    err_with = np.abs(with_rejection.losses - truth_losses).max()
    err_without = np.abs(without.losses - truth_losses).max()
    assert err_with < 1e-3 and err_with < 0.2 * err_without


def test_constrained_consistency(regressor, base, cad, settings):
    """Base parameters whose closest set is not physical are constrained into physical ones."""
    theta = regressor.standard_parameters(cad.params)
    beta = base.from_standard(theta)
    labels = base.labels()
    k = next(i for i, label in enumerate(labels) if label.startswith("coupler_a.mx"))
    beta = beta.copy()
    beta[k] += 0.05  # 5 cm kg of first moment on a 37 g coupler: its centre of mass 1.4 m away
    cov = np.diag((0.01 * np.abs(beta) + 1e-6) ** 2)
    cov[k, k] = 0.1**2
    out, consistency = consistent_parameters(regressor, base, beta, cov, cad.params, settings)
    assert "coupler_a" in consistency.unconstrained_violations
    assert consistency.method == "constrained" and consistency.physical
    assert all(body_consistency(out[10 * i : 10 * i + 10])[0] for i in range(len(BODY_NAMES)))


# ------------------------------------------------------------------------------ bad input
def test_bad_sessions_raise(settings, cad):
    truth, losses = perturbed_truth(1, cad)
    t, q, e = recorded_session(truth, losses, 12.0, quantise=True)
    with pytest.raises(IdentificationError, match="too short"):
        prepare_session(t[:3000], q[:3000], e[:3000], settings, source="short")
    gap_t = np.concatenate([t[:5000], t[5010:]])
    with pytest.raises(IdentificationError, match=r"gap in the data: 11 ms \(10 samples lost\)"):
        prepare_session(
            gap_t,
            np.vstack([q[:5000], q[5010:]]),
            np.vstack([e[:5000], e[5010:]]),
            settings,
            source="gappy",
        )
    still = np.tile(q[0], (len(t), 1))
    with pytest.raises(IdentificationError, match="no excitation: joint phi"):
        prepare_session(t, still, e, settings, source="still")
    with pytest.raises(IdentificationError, match="no effort recorded"):
        prepare_session(t, q, np.zeros_like(e), settings, source="off")
    with pytest.raises(IdentificationError, match="time does not increase"):
        prepare_session(t[::-1].copy(), q, e, settings, source="reversed")
    with pytest.raises(IdentificationError, match=r"position \(N, 3\)"):
        prepare_session(t, q[:, :2], e, settings, source="shape")
    bad = q.copy()
    bad[100, 1] = np.nan
    with pytest.raises(IdentificationError, match="non-finite"):
        prepare_session(t, bad, e, settings, source="nan")


def test_one_joint_moving_is_not_enough_excitation(cad, base, settings):
    """Only psi moves (a sine): the other joints' parameters are not determined."""
    times = np.arange(0.0, 20.0, 0.02)
    q = np.zeros((len(times), 3))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    w = 2 * np.pi * 0.2
    q[:, 1] = 0.3 + 0.5 * np.sin(w * times)
    qd[:, 1] = 0.5 * w * np.cos(w * times)
    qdd[:, 1] = -0.5 * w * w * np.sin(w * times)
    data = exact_samples(cad, cad.joint_losses, times, q, qd, qdd, source="psi only")
    with pytest.raises(
        IdentificationError, match="too few rows|not enough excitation|no excitation"
    ):
        identify([data], model=cad, settings=settings, base=base)


# ------------------------------------------------------------------------------ file
def test_parameter_file_loads(tmp_path, cad, base, settings):
    truth, losses = perturbed_truth(12, cad)
    times, s = excitation_states(15.0, 0.02)
    result = identify(
        [exact_samples(truth, losses, times, s.q, s.qd, s.qdd, source="bagX")],
        model=cad,
        settings=settings,
        base=base,
    )
    path = write_parameter_file(result, tmp_path / "ident.yaml", validation={"bagY": result.fit})
    text = path.read_text()
    assert text.startswith("# ARASH:ASiST parameter set identified")
    assert "bagX" in text.splitlines()[1] and "Validation on bagY" in text
    raw = yaml.safe_load(text)
    assert raw["identification"]["sources"] == ["bagX"]
    assert len(raw["identification"]["base_parameters"]) == base.rank
    loaded = ConsoleModel.load(params=str(path))
    assert np.allclose(loss_vector(loaded.joint_losses), result.losses, rtol=0, atol=0)
    q, qd, qdd = random_states(cad, 20, 6, settings.base_acceleration)
    assert (
        np.abs(
            model_torques(loaded, loaded.joint_losses, q, qd, qdd)
            - model_torques(truth, losses, q, qd, qdd)
        ).max()
        < 1e-9
    )
    with pytest.raises(IdentificationError, match="cannot write"):
        write_parameter_file(result, tmp_path / "missing" / "x.yaml")


def test_model_without_file_losses_uses_mechanism_losses(cad):
    assert cad.params.losses is None
    assert np.array_equal(cad.joint_losses.viscous, cad.mechanism.losses.viscous)


def test_excitation_condition_number(cad, settings):
    cond = excitation_condition(load_trajectory("excitation"), cad, settings)
    tracking = excitation_condition(load_trajectory("tracking"), cad, settings)
    assert cond < 2e4
    assert tracking > 10 * cond  # the tracking sinusoid excites far less


def test_published_set_expressed_in_the_cad_frames(regressor, base, cad, settings):
    """The published set turns the counterweight arm (psi0 differs): expressed in the cad
    model's frames it gives its own torques, and noise-free identification recovers its base
    parameters exactly."""
    published = ConsoleModel.load("identified")
    theta = regressor.standard_parameters(published.params)
    q, qd, qdd = random_states(cad, 40, 8, settings.base_acceleration)
    worst = max(
        np.abs(regressor.rigid_body(a, b, c) @ theta - published.inverse_dynamics(a, b, c)).max()
        for a, b, c in zip(q, qd, qdd)
    )
    assert worst < 1e-12
    naive = np.concatenate([body_standard_parameters(b) for b in published.params.bodies])
    assert (
        max(
            np.abs(
                regressor.rigid_body(a, b, c) @ naive - published.inverse_dynamics(a, b, c)
            ).max()
            for a, b, c in zip(q, qd, qdd)
        )
        > 1e-4
    )  # without the turn it would be wrong
    times, s = excitation_states(15.0, 0.02)
    result = identify(
        [exact_samples(published, published.joint_losses, times, s.q, s.qd, s.qdd)],
        model=cad,
        settings=settings,
        base=base,
    )
    beta = base.from_standard(theta)
    assert np.abs(result.beta - beta).max() < 1e-9 * np.abs(beta).max()


def test_fill_short_gaps():
    from arash_control.identification.samples import fill_short_gaps

    t = np.arange(0.0, 1.0, PERIOD)
    q = np.column_stack([t, 2 * t, -t])
    e = np.column_stack([3 * t, t * t, np.ones_like(t)])
    keep = np.ones(len(t), bool)
    keep[100:103] = False  # 3 lost
    keep[500:510] = False  # 10 lost: too long for max_lost 5
    t2, q2, e2, filled = fill_short_gaps(t[keep], q[keep], e[keep], 5, 1.5)
    assert filled == 3 and len(t2) == keep.sum() + 3
    assert np.allclose(t2[100:103], t[100:103], atol=1e-12)
    assert np.allclose(q2[100:103], q[100:103], atol=1e-12)  # linear data: exact
    assert np.allclose(e2[:400, 0], e[:400, 0], atol=1e-12)
    assert np.max(np.diff(t2)) > 0.01  # the long gap is left


def test_parameter_file_with_losses_round_trip(tmp_path, cad):
    from arash_dynamics.config import save_parameter_set

    truth, losses = perturbed_truth(3, cad)
    path = save_parameter_set(truth.params, tmp_path / "truth.yaml")
    loaded = ConsoleModel.load(str(path))
    assert np.array_equal(loss_vector(loaded.joint_losses), loss_vector(losses))
    text = path.read_text().replace(
        "joint_losses:\n  viscous: [", "joint_losses:\n  viscous: [-1.0, "
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    from arash_dynamics.config import ParameterSetError

    with pytest.raises(ParameterSetError, match="joint_losses: field 'viscous'"):
        ConsoleModel.load(str(bad))
