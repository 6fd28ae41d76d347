"""Dynamics of ConsoleModel: against the independent eqs. 12a-12c (test/oracles/spec_dynamics.py), against
physical identities, against the paper's validation trajectory (regression fixtures), and what a
true mimic-joint Pinocchio model gets right and wrong.
"""

from __future__ import annotations

import functools
import json
import math
import re

import numpy as np
import pinocchio as pin
import pytest

from arash_dynamics import ConsoleModel, ModelInputError
from arash_dynamics import benchmark, validation
from oracles.spec_dynamics import SpecDynamics
from support import DATA, REPO

SETS = ("cad", "identified")
N_STATES = 200
SEED = 12
# Velocity and acceleration scales of the random states: about twice the console's rated speeds.
QD_SCALE = np.array([7.0, 7.0, 0.2])
QDD_SCALE = np.array([100.0, 100.0, 3.0])

# Tolerances of the model against the independent implementation (both are exact formulas; the
# measured worst cases are ~2e-16 relative for M, ~5e-17 N m s for C, ~2e-16 N m for g).
TOL_M_REL = 1e-12  # of max |M|
TOL_C_ABS = 1e-13  # N m s (|C| up to ~3e-2 at these speeds)
TOL_G_ABS = 1e-13  # N m, N (|g| up to ~0.4)


@functools.cache
def loaded(params: str) -> ConsoleModel:
    """One model per parameter set for the tests that only read it (their calls keep no state
    that another test sees: the bad-input ones raise before Pinocchio runs)."""
    return ConsoleModel.load(params)


@pytest.fixture(scope="module", params=SETS)
def pair(request):
    """(ConsoleModel, SpecDynamics) of one parameter set."""
    return ConsoleModel.load(request.param), SpecDynamics.load(request.param)


@pytest.fixture(scope="module")
def states():
    """200 random states (q in the workspace, qd, qdd), seeded."""
    model = loaded("cad")
    rng = np.random.default_rng(SEED)
    q = rng.uniform(model.workspace_lower, model.workspace_upper, size=(N_STATES, 3))
    qd = rng.uniform(-1.0, 1.0, size=(N_STATES, 3)) * QD_SCALE
    qdd = rng.uniform(-1.0, 1.0, size=(N_STATES, 3)) * QDD_SCALE
    return q, qd, qdd


# ---------------------------------------------------------------------------- vs the independent implementation
def test_mass_coriolis_gravity_match_the_independent_implementation(pair, states):
    model, spec = pair
    worst = {"M": 0.0, "C": 0.0, "g": 0.0}
    for q, qd in zip(states[0], states[1]):
        mass, coriolis, gravity = model.dynamics_terms(q, qd)
        worst["M"] = max(worst["M"], np.abs(mass - spec.mass_matrix(q)).max() / np.abs(mass).max())
        worst["C"] = max(worst["C"], np.abs(coriolis - spec.coriolis_matrix(q, qd)).max())
        worst["g"] = max(worst["g"], np.abs(gravity - spec.gravity(q)).max())
    print(
        f"\n{model.params.name}: worst over {N_STATES} states: M {worst['M']:.2e} (relative), "
        f"C {worst['C']:.2e} N m s, g {worst['g']:.2e} N m"
    )
    assert worst["M"] < TOL_M_REL and worst["C"] < TOL_C_ABS and worst["g"] < TOL_G_ABS, worst


def test_separate_calls_equal_dynamics_terms(pair, states):
    model, _ = pair
    for q, qd in zip(states[0][:20], states[1][:20]):
        mass, coriolis, gravity = model.dynamics_terms(q, qd)
        np.testing.assert_array_equal(model.mass_matrix(q), mass)
        np.testing.assert_array_equal(model.coriolis_matrix(q, qd), coriolis)
        np.testing.assert_array_equal(model.gravity(q), gravity)


def test_the_parameter_sets_really_differ(states):
    """Guards the comparison above: cad and identified must give different torques."""
    q, qd, qdd = (s[0] for s in states)
    cad, identified = loaded("cad"), loaded("identified")
    assert np.abs(cad.gravity(q) - identified.gravity(q)).max() > 1e-2
    assert (
        np.abs(cad.inverse_dynamics(q, qd, qdd) - identified.inverse_dynamics(q, qd, qdd)).max()
        > 1e-2
    )


def test_gravity_is_the_gradient_of_the_potential_energy(pair, states):
    """g = dV/dq for Pinocchio's potential (central differences) and the spec's (complex step)."""
    model, spec = pair
    step = 1e-6
    for q in states[0][:30]:
        fd = np.array(
            [
                (model.potential_energy(q + step * e) - model.potential_energy(q - step * e))
                / (2 * step)
                for e in np.eye(3)
            ]
        )
        np.testing.assert_allclose(model.gravity(q), fd, atol=1e-9)
        cs = np.array([spec.potential_energy(q + 1e-30j * e).imag / 1e-30 for e in np.eye(3)])
        np.testing.assert_allclose(spec.gravity(q), cs, atol=1e-14)


# ---------------------------------------------------------------------------- identities
def test_equation_of_motion_equals_rnea(pair, states):
    """M qdd + C qd + g (CRBA, Coriolis matrix, gravity) = RNEA, and nle = C qd + g."""
    model, _ = pair
    worst = 0.0
    for q, qd, qdd in zip(*states):
        mass, coriolis, gravity = model.dynamics_terms(q, qd)
        tau = model.inverse_dynamics(q, qd, qdd)
        worst = max(worst, np.abs(mass @ qdd + coriolis @ qd + gravity - tau).max())
        np.testing.assert_allclose(
            model.nonlinear_effects(q, qd), coriolis @ qd + gravity, atol=1e-14
        )
    assert worst < 1e-12, worst


def test_dm_dt_minus_2c_is_skew_symmetric(pair, states):
    """dM/dt by central differences of M along qd (h = 1e-6 s); spec's exact dM/dq as a check."""
    model, spec = pair
    step = 1e-6
    worst_fd = worst_exact = 0.0
    for q, qd in zip(states[0], states[1]):
        dm_dt = (model.mass_matrix(q + step * qd) - model.mass_matrix(q - step * qd)) / (2 * step)
        n = dm_dt - 2.0 * model.coriolis_matrix(q, qd)
        worst_fd = max(worst_fd, np.abs(n + n.T).max())
        exact = np.tensordot(
            qd, spec.mass_matrix_derivatives(q), axes=1
        ) - 2.0 * model.coriolis_matrix(q, qd)
        worst_exact = max(worst_exact, np.abs(exact + exact.T).max())
    print(
        f"\n{model.params.name}: max |N + N^T|: {worst_fd:.1e} (finite differences), {worst_exact:.1e} (exact dM/dq)"
    )
    assert worst_fd < 1e-9 and worst_exact < 1e-14, (worst_fd, worst_exact)


def test_coriolis_matrix_is_christoffel_consistent_not_just_c_qd(pair, states):
    """Skew-symmetry is what eq. 12b gives: an arbitrary C with the same C qd would fail it."""
    model, _ = pair
    q, qd = states[0][0], states[1][0]
    coriolis = model.coriolis_matrix(q, qd)
    other = (
        coriolis + np.outer(np.array([1.0, -2.0, 0.5]), np.array([qd[1], -qd[0], 0.0])) * 1e-3
    )  # same C qd
    np.testing.assert_allclose(other @ qd, coriolis @ qd, atol=1e-15)
    step = 1e-6
    dm_dt = (model.mass_matrix(q + step * qd) - model.mass_matrix(q - step * qd)) / (2 * step)
    n = dm_dt - 2.0 * other
    assert np.abs(n + n.T).max() > 1e-4


def test_mass_matrix_is_symmetric_positive_definite_over_the_workspace(pair, states):
    model, _ = pair
    lower, upper = model.workspace_lower, model.workspace_upper
    grid = np.stack(
        np.meshgrid(*[np.linspace(lo, hi, 7) for lo, hi in zip(lower, upper)]), -1
    ).reshape(-1, 3)
    smallest = math.inf
    for q in np.vstack([states[0], grid]):
        mass = model.mass_matrix(q)
        np.testing.assert_array_equal(mass, mass.T)
        smallest = min(smallest, np.linalg.eigvalsh(mass)[0])
    print(f"\n{model.params.name}: smallest eigenvalue of M over the workspace: {smallest:.3e}")
    assert smallest > 1e-4


def test_kinetic_energy_equals_pinocchios_own(pair, states):
    """0.5 qd^T M qd against Pinocchio's computeKineticEnergy on the expanded tree."""
    model, _ = pair
    tree, data, G = model.pinocchio_model, model.pinocchio_model.createData(), model.tree_map
    for q, qd in zip(states[0][:50], states[1][:50]):
        expected = pin.computeKineticEnergy(tree, data, G @ q, G @ qd)
        assert model.kinetic_energy(q, qd) == pytest.approx(expected, rel=1e-12)


def test_forward_dynamics_inverts_inverse_dynamics(pair, states):
    model, spec = pair
    worst = 0.0
    for q, qd, qdd in zip(*states):
        tau = model.inverse_dynamics(q, qd, qdd)
        worst = max(
            worst, np.abs(model.forward_dynamics(q, qd, tau) - qdd).max() / np.abs(qdd).max()
        )
    assert worst < 1e-12, worst
    q, qd, tau = states[0][3], states[1][3], np.array([0.1, -0.2, 0.5])
    np.testing.assert_allclose(
        model.forward_dynamics(q, qd, tau), spec.forward_dynamics(q, qd, tau), rtol=1e-11
    )


def _rk4_free_fall(model: ConsoleModel, q0, qd0, dt: float, duration: float):
    """Frictionless, unactuated (tau = 0) motion by RK4; yields (q, qd) after every step."""
    zero = np.zeros(3)

    def rate(state):
        return np.concatenate([state[3:], model.forward_dynamics(state[:3], state[3:], zero)])

    state = np.concatenate([q0, qd0])
    for _ in range(int(round(duration / dt))):
        k1 = rate(state)
        k2 = rate(state + 0.5 * dt * k1)
        k3 = rate(state + 0.5 * dt * k2)
        k4 = rate(state + dt * k3)
        state = state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        yield state[:3], state[3:]


def test_energy_is_conserved_in_frictionless_free_fall(pair):
    """RK4, dt = 1 ms, 0.5 s from a moving start: the mechanism swings and the carriage falls.

    Energy by the model (kinetic + Pinocchio's potential) and, along the same motion, by the
    independent implementation (its M and its potential): both must stay constant.
    """
    model, spec = pair
    q0, qd0 = np.array([0.3, 0.5, 0.005]), np.array([2.0, -3.0, 0.05])
    e0 = model.kinetic_energy(q0, qd0) + model.potential_energy(q0)
    s0 = 0.5 * qd0 @ spec.mass_matrix(q0) @ qd0 + spec.potential_energy(q0)
    drift = drift_spec = swing = 0.0
    for q, qd in _rk4_free_fall(model, q0, qd0, dt=1e-3, duration=0.5):
        drift = max(drift, abs(model.kinetic_energy(q, qd) + model.potential_energy(q) - e0))
        drift_spec = max(
            drift_spec, abs(0.5 * qd @ spec.mass_matrix(q) @ qd + spec.potential_energy(q) - s0)
        )
        swing = max(swing, model.kinetic_energy(q, qd))
    print(
        f"\n{model.params.name}: free fall 0.5 s, RK4 1 ms: energy drift {drift:.1e} J (model), "
        f"{drift_spec:.1e} J (independent), peak kinetic energy {swing:.3f} J"
    )
    assert swing > 0.05  # it really moved
    assert drift < 1e-9 and drift_spec < 1e-9, (drift, drift_spec)


# ---------------------------------------------------------------------------- bad input
BAD = {
    "short": [0.0, 0.1],
    "NaN": [0.0, float("nan"), 0.0],
    "inf": [0.0, 0.0, -float("inf")],
    "text": "abc",
}
GOOD = np.array([0.1, 0.2, 0.003])


@pytest.mark.parametrize("case", list(BAD))
@pytest.mark.parametrize(
    "call, argument",
    [
        ("mass_matrix", "q"),
        ("gravity", "q"),
        ("potential_energy", "q"),
        ("coriolis_matrix", "q"),
        ("coriolis_matrix", "qd"),
        ("dynamics_terms", "qd"),
        ("nonlinear_effects", "qd"),
        ("kinetic_energy", "qd"),
        ("inverse_dynamics", "q"),
        ("inverse_dynamics", "qd"),
        ("inverse_dynamics", "qdd"),
        ("forward_dynamics", "q"),
        ("forward_dynamics", "qd"),
        ("forward_dynamics", "tau"),
    ],
)
def test_dynamics_reject_bad_input_naming_it(call, argument, case):
    model = loaded("cad")
    names = {
        "mass_matrix": ["q"],
        "gravity": ["q"],
        "potential_energy": ["q"],
        "coriolis_matrix": ["q", "qd"],
        "dynamics_terms": ["q", "qd"],
        "nonlinear_effects": ["q", "qd"],
        "kinetic_energy": ["q", "qd"],
        "inverse_dynamics": ["q", "qd", "qdd"],
        "forward_dynamics": ["q", "qd", "tau"],
    }[call]
    args = [BAD[case] if name == argument else GOOD for name in names]
    with pytest.raises(ModelInputError, match=rf"^{argument} "):
        getattr(model, call)(*args)


def test_copy_is_independent_and_equal():
    model = ConsoleModel.load("identified")
    twin = model.copy()
    assert twin.pinocchio_model is not model.pinocchio_model
    q, qd = np.array([0.1, 0.2, 0.003]), np.array([0.5, 0.5, 0.01])
    for a, b in zip(model.dynamics_terms(q, qd), twin.dynamics_terms(q, qd)):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------- a true mimic-joint model
@pytest.fixture(scope="module")
def mimic():
    """Pinocchio's own mimic joints: buildModelFromXML(xml, mimic=True) (nq = nv = 3)."""
    model = ConsoleModel.load("cad")
    mimic_model = pin.buildModelFromXML(model.urdf_xml, mimic=True)
    mimic_model.gravity.linear = model.pinocchio_model.gravity.linear.copy()
    return model, mimic_model, mimic_model.createData()


def test_mimic_model_has_three_dofs_and_two_mimic_joints(mimic):
    _, mimic_model, _ = mimic
    assert (mimic_model.nq, mimic_model.nv) == (3, 3)
    assert sum(j.shortname() == "JointModelMimic" for j in mimic_model.joints) == 2


def test_mimic_model_agrees_on_crba_rnea_nle_gravity_jacobians_and_com(mimic, states):
    """Findings with Pinocchio 4.1: these routines handle mimic joints correctly."""
    model, mimic_model, data = mimic
    frames = [
        "instrument_tip",
        "coupler_a",
        "coupler_b",
        "counterweight_arm",
        "insertion_carriage",
    ]
    worst = {"crba": 0.0, "rnea": 0.0, "nle": 0.0, "gravity": 0.0, "jacobian": 0.0}
    for q, qd, qdd in zip(*(s[:50] for s in states)):
        mass = pin.crba(mimic_model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        worst["crba"] = max(worst["crba"], np.abs(mass - model.mass_matrix(q)).max())
        worst["rnea"] = max(
            worst["rnea"],
            np.abs(
                pin.rnea(mimic_model, data, q, qd, qdd) - model.inverse_dynamics(q, qd, qdd)
            ).max(),
        )
        worst["nle"] = max(
            worst["nle"],
            np.abs(
                pin.nonLinearEffects(mimic_model, data, q, qd) - model.nonlinear_effects(q, qd)
            ).max(),
        )
        worst["gravity"] = max(
            worst["gravity"],
            np.abs(pin.computeGeneralizedGravity(mimic_model, data, q) - model.gravity(q)).max(),
        )
        tree, tree_data, G = (
            model.pinocchio_model,
            model.pinocchio_model.createData(),
            model.tree_map,
        )
        for frame in frames:
            jac = pin.computeFrameJacobian(
                mimic_model, data, q, mimic_model.getFrameId(frame), pin.LOCAL_WORLD_ALIGNED
            )
            expanded = (
                pin.computeFrameJacobian(
                    tree, tree_data, G @ q, tree.getFrameId(frame), pin.LOCAL_WORLD_ALIGNED
                )
                @ G
            )
            worst["jacobian"] = max(worst["jacobian"], np.abs(jac - expanded).max())
        com = pin.centerOfMass(mimic_model, data, q)
        worst["com"] = max(
            worst.get("com", 0.0), np.abs(com - pin.centerOfMass(tree, tree_data, G @ q)).max()
        )
        jac_com = pin.jacobianCenterOfMass(mimic_model, data, q)
        expanded_com = pin.jacobianCenterOfMass(tree, tree_data, G @ q) @ G
        worst["jacobian_com"] = max(
            worst.get("jacobian_com", 0.0), np.abs(jac_com - expanded_com).max()
        )
    print(
        "\nmimic model vs expanded tree, worst over 50 states:",
        {k: f"{v:.1e}" for k, v in worst.items()},
    )
    assert max(worst.values()) < 1e-12, worst


def test_mimic_model_coriolis_matrix_is_wrong(mimic, states):
    """Finding with Pinocchio 4.1: computeCoriolisMatrix on the mimic model is wrong. Over these 50
    states (|qd| up to 7 rad/s) it differs from the Christoffel C by up to 2.4e-3 N m s (max |C|
    2.9e-2), its C qd differs from nle - g by up to 2e-2 N m, and dM/dt - 2 C is not
    skew-symmetric (|N + N^T| up to 8.6e-3). If this test fails, Pinocchio has fixed it: update
    the README's mimic-joint findings."""
    model, mimic_model, data = mimic
    worst_c = worst_cqd = worst_skew = largest = 0.0
    step = 1e-6
    for q, qd in zip(states[0][:50], states[1][:50]):
        coriolis = model.coriolis_matrix(q, qd)
        mimic_c = pin.computeCoriolisMatrix(mimic_model, data, q, qd)
        worst_c = max(worst_c, np.abs(mimic_c - coriolis).max())
        largest = max(largest, np.abs(coriolis).max())
        worst_cqd = max(
            worst_cqd,
            np.abs(mimic_c @ qd - (model.nonlinear_effects(q, qd) - model.gravity(q))).max(),
        )
        dm_dt = (model.mass_matrix(q + step * qd) - model.mass_matrix(q - step * qd)) / (2 * step)
        n = dm_dt - 2.0 * mimic_c
        worst_skew = max(worst_skew, np.abs(n + n.T).max())
    print(
        f"\nmimic computeCoriolisMatrix: max |C_mimic - C| = {worst_c:.2e} (max |C| = {largest:.2e}), "
        f"max |C_mimic qd - (nle - g)| = {worst_cqd:.2e}, max |N + N^T| = {worst_skew:.2e}"
    )
    assert worst_c > 0.05 * largest
    assert worst_cqd > 1e-4
    assert worst_skew > 1e-4


def test_mimic_model_coriolis_error_sits_in_the_phi_psi_block(mimic):
    """Where it goes wrong: qd along phi or psi gives a wrong phi-psi block; qd along d is right."""
    model, mimic_model, data = mimic
    q = np.array([0.2, 0.4, 0.01])
    for axis, wrong in ((0, True), (1, True), (2, False)):
        qd = np.eye(3)[axis]
        error = pin.computeCoriolisMatrix(mimic_model, data, q, qd) - model.coriolis_matrix(q, qd)
        np.testing.assert_allclose(error[2, :], 0.0, atol=1e-15)
        np.testing.assert_allclose(error[:, 2], 0.0, atol=1e-15)
        assert (np.abs(error[:2, :2]).max() > 1e-5) == wrong, (axis, error)


@pytest.mark.parametrize(
    "routine",
    [
        "aba",
        "computeMinverse",
        "computeKineticEnergy",
        "computePotentialEnergy",
        "computeAllTerms",
        "computeRNEADerivatives",
        "forwardDynamics",
    ],
)
def test_mimic_model_refuses_other_routines(mimic, routine):
    """Finding with Pinocchio 4.1: these raise 'does not support Joint Mimic' (no silent garbage)."""
    _, mimic_model, data = mimic
    q, qd = np.array([0.1, 0.2, 0.003]), np.array([0.3, 0.1, 0.01])
    args = {
        "aba": (q, qd, np.zeros(3)),
        "computeMinverse": (q,),
        "computeKineticEnergy": (q, qd),
        "computePotentialEnergy": (q,),
        "computeAllTerms": (q, qd),
        "computeRNEADerivatives": (q, qd, np.zeros(3)),
        # constrained forward dynamics with an empty constraint set
        "forwardDynamics": (q, qd, np.zeros(3), np.zeros((0, 3)), np.zeros(0)),
    }[routine]
    with pytest.raises(RuntimeError, match="does not support Joint Mimic"):
        getattr(pin, routine)(mimic_model, data, *args)


# ---------------------------------------------------------------------------- the validation trajectory
@pytest.mark.parametrize("params", SETS)
def test_validation_torques_match_the_regression_fixture(params):
    """The torques of the paper's validation trajectory (Sec. IV-D) against test/data/.

    The fixture holds t, q, qd, qdd and both routes' torques (regenerate with
    ``python -m arash_dynamics.validation --samples 201 --no-plot --out DIR`` and copy the CSVs).
    """
    fixture = validation.read_csv(DATA / f"validation_torques_{params}.csv")
    trajectory = validation.load_validation_trajectory()
    t = fixture["t"]
    assert t.size == 201 and t[0] == 0.0 and t[-1] == pytest.approx(trajectory.duration)
    q, qd, qdd = trajectory.sample(t)
    names = validation.CSV_COLUMNS
    np.testing.assert_allclose(np.column_stack([fixture[n] for n in names[1:4]]), q, atol=1e-12)
    np.testing.assert_allclose(np.column_stack([fixture[n] for n in names[4:7]]), qd, atol=1e-11)
    np.testing.assert_allclose(np.column_stack([fixture[n] for n in names[7:10]]), qdd, atol=1e-10)
    model = ConsoleModel.load(params)
    tau = np.array([model.inverse_dynamics(*state) for state in zip(q, qd, qdd)])
    stored = np.column_stack([fixture[n] for n in validation.TORQUE_NAMES])
    reference = np.column_stack([fixture[f"ref_{n}"] for n in validation.TORQUE_NAMES])
    np.testing.assert_allclose(tau, stored, atol=1e-9)  # N m, N: regression
    np.testing.assert_allclose(
        stored, reference, atol=1e-12
    )  # the two routes agreed when it was written


def test_validation_torques_peak_where_the_paper_figure_does():
    """Sanity of the trajectory's magnitudes (cad): it exceeds the console's phi torque and all speeds."""
    fixture = validation.read_csv(DATA / "validation_torques_cad.csv")
    peak = [np.abs(fixture[n]).max() for n in validation.TORQUE_NAMES]
    np.testing.assert_allclose(peak, [0.6194, 0.2027, 0.6343], atol=5e-4)


@pytest.mark.slow
def test_validation_report_writes_csv_png_and_summary(tmp_path):
    out = tmp_path / "report"
    assert validation.main(["--out", str(out), "--samples", "41"]) == 0
    summary = json.loads((out / "validation_summary.json").read_text())
    for params in SETS:
        figures = summary["sets"][params]
        assert figures["samples"] == 41
        assert figures["max_abs_difference_model_vs_reference_overall"] < 1e-12
        assert figures["max_abs_difference_rnea_vs_mcg"] < 1e-12
        assert figures["exceeds_velocity_limit"] == [True, True, True]
        csv = validation.read_csv(out / f"validation_torques_{params}.csv")
        np.testing.assert_allclose(
            figures["max_abs_tau"], [np.abs(csv[n]).max() for n in validation.TORQUE_NAMES]
        )
        png = (out / f"validation_torques_{params}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_validation_report_rejects_a_bad_trajectory_file(tmp_path, capsys):
    bad = tmp_path / "trajectories.yaml"
    bad.write_text(
        "trajectories:\n  validation:\n    kind: sinusoid\n    offset: [0, 0, 0]\n    amplitude: [1, 2]\n",
        encoding="utf-8",
    )
    assert validation.main(["--out", str(tmp_path), "--trajectories", str(bad)]) == 2
    assert "field 'amplitude' must be a list of 3 numbers" in capsys.readouterr().err


def test_read_csv_rejects_a_foreign_file(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("a,b\n1,2\n", encoding="utf-8")
    with pytest.raises(validation.ConfigError, match="header must be"):
        validation.read_csv(path)


def test_benchmark_runs_and_prints_every_operation(capsys):
    """A smoke test of the benchmark script (tiny counts): it prints, it asserts no timing."""
    assert (
        benchmark.main(
            ["--calls", "20", "--reference-calls", "2", "--states", "5", "--rounds", "2"]
        )
        == 0
    )
    table = capsys.readouterr().out
    for name in benchmark.TARGETS_US:
        assert name in table
    assert (REPO / "test" / "oracles" / "spec_dynamics.py").is_file()
    line = next(row for row in table.splitlines() if row.startswith("dynamics_terms"))
    assert re.search(r"\d+x$", line), line  # the reference was timed: the ratio column is filled
