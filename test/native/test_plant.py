"""The emulated console's physics (arash_driver.plant), checked against independent computations.

The independent side is test/oracles/spec_dynamics.py (eqs. 12a-12c written from the spec's body table,
no Pinocchio) and closed-form physics: static friction bands, the damped pendulum, energy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from oracles.spec_dynamics import SpecDynamics

from arash_driver.reference.plant import ConsolePlant

from arash_driver.plant import EndStops, PlantError, PlantOptions, native_plant
from arash_dynamics.config import ConsoleConfig, MechanismConfig
from arash_dynamics.model import ConsoleModel

MECHANISM = MechanismConfig.load()
CONSOLE = ConsoleConfig.load()
LOSSES = MECHANISM.losses
STOPS = EndStops.from_config(MECHANISM, CONSOLE)
NO_LOSSES = dict(viscous=False, coulomb=False, elasticity=False)


@pytest.fixture(scope="module")
def truth() -> ConsoleModel:
    return ConsoleModel.load("identified")


@pytest.fixture(scope="module")
def spec() -> SpecDynamics:
    return SpecDynamics.load("identified")


PLANTS = {"python": ConsolePlant, "native": native_plant}


@pytest.fixture(params=sorted(PLANTS))
def kind(request) -> str:
    """Which plant a physics test runs on: plant.py's ConsolePlant or its native port."""
    return request.param


def make_plant(
    truth: ConsoleModel, kind: str = "python", pose=(0.0, 0.2617993877991494, 0.0), **options
):
    return PLANTS[kind](
        PlantOptions(**options),
        initial_pose=pose,
        model=truth,
        mechanism=MECHANISM,
        console=CONSOLE,
    )


def run(plant: ConsolePlant, ticks: int, effort=(0.0, 0.0, 0.0), record: bool = False):
    trace = []
    for _ in range(ticks):
        plant.step(effort)
        if record:
            trace.append(np.concatenate([plant.q, plant.qd, [plant.energy()]]))
    return np.array(trace)


def static_residual(spec: SpecDynamics, q) -> np.ndarray:
    """``g(q) + Ke q``: what friction must hold at rest with the amplifiers off."""
    return spec.gravity(np.asarray(q, dtype=float)) + LOSSES.elasticity * np.asarray(
        q, dtype=float
    )


# ---------------------------------------------------------------------- the integrator itself
@pytest.mark.parametrize(
    "q, qd, tau",
    [
        ((0.1, 0.3, 0.005), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ((-0.4, 0.9, -0.02), (1.2, -0.8, 0.05), (0.1, -0.2, 1.0)),
        ((0.7, -0.4, 0.012), (-2.0, 1.5, -0.08), (-0.3, 0.4, -2.0)),
    ],
)
def test_one_tiny_step_is_the_spec_forward_dynamics(truth, spec, q, qd, tau, kind):
    """Losses and stops off, one sub-step: ``(v+ - v)/h = M^-1 (tau - C v - g)`` of eqs. 12a-12c
    (independent code), and ``q+ = q + h v+`` (semi-implicit Euler)."""
    plant = make_plant(truth, kind, pose=q, end_stops=False, substeps=1, **NO_LOSSES)
    plant.reset(q, qd)
    h = 1e-7
    plant.step(tau, h)
    expected = spec.forward_dynamics(q, qd, tau)
    np.testing.assert_allclose((plant.qd - np.array(qd)) / h, expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(plant.q, np.array(q) + h * plant.qd, rtol=0, atol=1e-15)
    assert plant.time == pytest.approx(h)


def test_viscous_friction_is_implicit_and_coulomb_opposes_sliding(truth, spec, kind):
    """One sub-step with all losses, joints sliding fast: ``(M + h Fv) v+ = M v + h (tau - C v - g
    - Ke q - Fc sign(v))`` (no joint can stick: the impulse bound is far below its momentum)."""
    q, qd = np.array([0.2, 0.5, -0.01]), np.array([0.8, -1.1, 0.06])
    plant = make_plant(truth, kind, pose=q, end_stops=False, substeps=1)
    plant.reset(q, qd)
    h = 1e-5
    plant.step(np.zeros(3), h)
    mass, coriolis, gravity = spec.dynamics_terms(q, qd)
    rhs = mass @ qd + h * (
        -coriolis @ qd - gravity - LOSSES.elasticity * q - LOSSES.coulomb * np.sign(qd)
    )
    expected = np.linalg.solve(mass + h * np.diag(LOSSES.viscous), rhs)
    np.testing.assert_allclose(plant.qd, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        plant.loss_torque(q, qd),
        LOSSES.viscous * qd + LOSSES.coulomb * np.sign(qd) + LOSSES.elasticity * q,
    )


def test_loss_terms_switch_off_separately(truth, kind):
    q, qd = np.array([0.1, 0.2, 0.003]), np.array([0.3, -0.2, 0.01])
    for flag, term in (
        ("viscous", LOSSES.viscous * qd),
        ("coulomb", LOSSES.coulomb * np.sign(qd)),
        ("elasticity", LOSSES.elasticity * q),
    ):
        full = make_plant(truth, kind).loss_torque(q, qd)
        without = make_plant(truth, kind, **{flag: False}).loss_torque(q, qd)
        np.testing.assert_allclose(full - without, term, atol=1e-15)
    np.testing.assert_array_equal(
        make_plant(truth, kind, **NO_LOSSES).loss_torque(q, qd), np.zeros(3)
    )


# ---------------------------------------------------------------------- statics, stick-slip
@pytest.mark.slow
def test_amplifiers_off_it_settles_in_the_coulomb_band_predicted_statically(truth, spec, kind):
    """From the default pose (0, 15 deg, 0) with zero effort: psi and d slide until gravity plus
    elasticity lie inside the Coulomb band, computed here from the spec's gravity; phi (no
    Coulomb, no spring) has its equilibrium where g_phi = 0, which by the y-symmetry of the
    bodies is phi = 0, and it is stable (the mechanism hangs like a pendulum about the tilted phi
    axis): starting there it stays there. Nothing ends at an end stop."""
    start = np.array([0.0, math.radians(15.0), 0.0])
    # Independent prediction: both joints start outside the band (they must move) ...
    residual0 = static_residual(spec, start)
    assert abs(residual0[1]) > LOSSES.coulomb[1] and abs(residual0[2]) > LOSSES.coulomb[2]
    plant = make_plant(truth, kind, pose=start)
    run(plant, 8000)
    q, qd = plant.q, plant.qd
    residual = static_residual(spec, q)
    # psi sticks exactly (velocity exactly zero) inside the band.
    assert qd[1] == 0.0
    assert abs(residual[1]) <= LOSSES.coulomb[1] * (1 + 1e-9)
    # d is overdamped (Fv = 8.6 N s/m on 0.04 kg): it creeps onto the edge of its band from the
    # side it came from, g_d + Ke d -> +Fc_d, with a vanishing velocity.
    assert abs(qd[2]) < 1e-9
    assert residual[2] == pytest.approx(LOSSES.coulomb[2], abs=1e-6)
    # The edge predicted on its own: solve g_d(psi_end, d) + Ke d = Fc for d by bisection.
    lo, hi = -0.02, 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if static_residual(spec, [q[0], q[1], mid])[2] > LOSSES.coulomb[2]:
            hi = mid
        else:
            lo = mid
    assert q[2] == pytest.approx(0.5 * (lo + hi), abs=1e-7)
    # phi: stays at its (stable) equilibrium 0.
    assert abs(q[0]) < 1e-6
    assert abs(spec.gravity(q)[0]) < 1e-6
    assert (spec.gravity(q + [1e-4, 0, 0])[0] - spec.gravity(q - [1e-4, 0, 0])[0]) > 0  # restoring
    assert truth.in_workspace(q)
    assert np.all(STOPS.penetration(q) == 0.0)


@pytest.mark.slow
def test_phi_swings_as_a_damped_pendulum_to_zero(truth, spec, kind):
    """phi = 0.3 rad, amplifiers off: phi oscillates about 0 with the damped period and decay of
    ``M_phiphi phi'' + Fv phi' + k phi = 0`` (k = dg_phi/dphi from the spec's gravity)."""
    plant = make_plant(truth, kind, pose=(0.3, math.radians(15.0), 0.0))
    trace = run(plant, 10000, record=True)
    phi = trace[:, 0]
    crossings = np.flatnonzero(np.diff(np.sign(phi)) != 0)
    assert len(crossings) >= 6
    q_end = plant.q
    step = np.array([1e-6, 0.0, 0.0])
    stiffness = (spec.gravity(q_end + step)[0] - spec.gravity(q_end - step)[0]) / 2e-6
    inertia = spec.mass_matrix(q_end)[0, 0]
    damped = math.sqrt(stiffness / inertia - (LOSSES.viscous[0] / (2 * inertia)) ** 2)
    half_period = np.diff(crossings[2:]).mean() * 1e-3
    assert half_period == pytest.approx(math.pi / damped, rel=0.01)
    # Amplitude decay exp(-Fv t / (2 M)) between the peaks of the later swings.
    peaks = [np.abs(phi[a:b]).max() for a, b in zip(crossings[2:-1], crossings[3:])]
    rate = -np.polyfit(np.arange(len(peaks)) * half_period, np.log(peaks), 1)[0]
    assert rate == pytest.approx(LOSSES.viscous[0] / (2 * inertia), rel=0.05)
    assert abs(phi[-1]) < 1e-3


@pytest.mark.slow
def test_coulomb_sticks_exactly_below_breakaway_and_slips_above(truth, spec, kind):
    """At a pose inside the band, an effort that keeps ``|g + Ke q - tau| <= Fc`` leaves psi and
    d exactly where they are (bit for bit); 5 % past the breakaway they move."""
    # The pose where gravity and elasticity cancel on psi and d (the band's middle), by bisection
    # on the spec's gravity: g_psi + Ke psi rises with psi, g_d + Ke d with d.
    q0 = np.array([0.0, 0.3, -0.01])
    for joint, (lo, hi) in ((1, (0.0, 1.0)), (2, (-0.027, 0.0)), (1, (0.0, 1.0))):
        for _ in range(50):
            q0[joint] = 0.5 * (lo + hi)
            if static_residual(spec, q0)[joint] > 0.0:
                hi = q0[joint]
            else:
                lo = q0[joint]
    assert np.all(np.abs(static_residual(spec, q0)[1:]) < 0.01 * LOSSES.coulomb[1:])
    residual = static_residual(spec, q0)
    for factor, moves in ((0.95, False), (1.05, True)):
        plant = make_plant(truth, kind, pose=q0)
        effort = np.array(
            [
                0.0,
                residual[1] + factor * LOSSES.coulomb[1],
                residual[2] - factor * LOSSES.coulomb[2],
            ]
        )
        run(plant, 500, effort)
        if moves:
            assert plant.q[1] > q0[1] + 1e-4 and plant.q[2] < q0[2] - 1e-5
        else:
            assert plant.q[1] == q0[1] and plant.q[2] == q0[2]
            assert plant.qd[1] == 0.0 and plant.qd[2] == 0.0


@pytest.mark.slow
def test_gravity_applied_as_effort_holds_within_one_count(truth, kind):
    """Quantisation, friction and elasticity off, the identified gravity of the measured pose
    applied every tick: the counts stay within one of where they started for 1 s. The nominal
    (cad) gravity does not hold: the test can fail."""
    nominal = ConsoleModel.load("cad")
    options = dict(count_quantisation=False, dac_quantisation=False, **NO_LOSSES)
    for pose in ((0.0, 0.2617993877991494, 0.0), (0.5, -0.3, 0.01), (-0.6, 0.9, -0.02)):
        for model, holds in ((truth, True), (nominal, False)):
            plant = make_plant(truth, kind, pose=pose, **options)
            start = np.array(plant.counts())
            worst = 0
            for _ in range(1000):
                plant.step(plant.realised_effort(model.gravity(plant.measured_position())))
                worst = max(worst, int(np.abs(np.array(plant.counts()) - start).max()))
            assert (worst <= 1) == holds, (pose, model.params.name, worst)


# ---------------------------------------------------------------------- energy
@pytest.mark.slow
def test_energy_decreases_monotonically_with_friction(truth, kind):
    """Amplifiers off, no external force, all losses: the energy never rises from one tick to
    the next, also while phi bounces off its end stop (the stop spring's energy counts)."""
    plant = make_plant(truth, kind, pose=(0.6, 0.9, 0.012))
    plant.reset(plant.q, (4.0, -1.0, 0.3))
    trace = run(plant, 6000, record=True)
    energy = trace[:, -1]
    assert max(STOPS.penetration(q)[0] for q in trace[:, :3]) > 0.005  # 5 mrad into the phi stop
    assert np.max(np.diff(energy)) <= 1e-12
    assert energy[-1] < energy[0] - 0.05


@pytest.mark.slow
def test_energy_is_conserved_without_losses(truth, kind):
    """Friction off, cables on (a conservative spring), end stops off: the energy stays within
    1e-5 J of its start over 5 s while ~0.4 J is exchanged; the error is the integrator's
    (first order: it halves with twice the sub-steps)."""
    errors = []
    for substeps in (10, 20):
        plant = make_plant(
            truth,
            kind,
            pose=(0.3, 0.26, 0.0),
            viscous=False,
            coulomb=False,
            end_stops=False,
            substeps=substeps,
        )
        plant.reset((0.3, 0.26, 0.0), (0.5, -0.5, 0.02))
        start = plant.energy()
        trace = run(plant, 5000, record=True)
        kinetic = [
            0.5 * qd @ truth.mass_matrix(q) @ qd
            for q, qd in zip(trace[::10, :3], trace[::10, 3:6])
        ]
        assert max(kinetic) > 0.003  # it really moves: energy goes back and forth
        errors.append(np.abs(trace[:, -1] - start).max())
    assert errors[0] < 1e-5
    assert errors[1] == pytest.approx(errors[0] / 2, rel=0.1)


# ---------------------------------------------------------------------- end stops
@pytest.mark.slow
def test_end_stops_push_back(truth, spec, kind):
    """psi pushed up with 0.3 N m and d down with 3 N: each rests past its stop by what the
    stop spring must hold, within the Coulomb band; without end stops they go on; with the
    effort removed, they come back inside the stops."""
    stiffness = STOPS.stiffness
    plant = make_plant(truth, kind, pose=(0.0, 1.0, -0.02))
    effort = np.array([0.0, 0.3, -3.0])
    run(plant, 3000, effort)
    q = plant.q
    past = STOPS.penetration(q)
    assert past[1] > 0 and past[2] < 0
    net = effort - static_residual(spec, q)  # what the stop spring and friction hold
    for joint in (1, 2):
        lo = (abs(net[joint]) - LOSSES.coulomb[joint]) / stiffness[joint]
        hi = (abs(net[joint]) + LOSSES.coulomb[joint]) / stiffness[joint]
        assert lo - 1e-9 <= abs(past[joint]) <= hi + 1e-9
    assert np.all(np.abs(plant.qd) < 1e-3)
    free = make_plant(truth, kind, pose=(0.0, 1.0, -0.02), end_stops=False)
    run(free, 3000, effort)
    assert free.q[1] > STOPS.upper[1] + 0.05 and free.q[2] < STOPS.lower[2] - 0.01
    run(plant, 3000)
    assert np.all(STOPS.penetration(plant.q) == 0.0)


# ---------------------------------------------------------------------- sensing, actuation
def test_counts_are_the_floor_of_the_motor_side_position(truth, kind):
    per_count = CONSOLE.calibration.joint_per_count
    plant = make_plant(truth, kind, pose=(0.0, 0.0, 0.0))
    assert plant.counts() == (0, 0, 0)  # homed pose (protocol.md rule 6)
    q = np.array([-1e-9, 0.123456, -0.0101])
    for scale in (1, 4):
        plant = make_plant(truth, kind, pose=q, encoder_scale=scale)
        expected = tuple(int(math.floor(scale * q[i] / per_count[i])) for i in range(3))
        assert plant.counts() == expected
        np.testing.assert_allclose(
            plant.measured_position(), np.array(expected) * per_count / scale
        )
        assert np.all(np.abs(plant.measured_position() - q) < per_count / scale)
    exact = make_plant(truth, kind, pose=q, count_quantisation=False)
    np.testing.assert_array_equal(exact.measured_position(), q)
    assert exact.counts()[0] == -1


def test_dac_quantisation_and_saturation(truth, kind):
    per_code = CONSOLE.calibration.effort_per_dac_code
    plant = make_plant(truth, kind)
    np.testing.assert_allclose(
        plant.applied_effort((32767, 0, -32768)), [32767 * per_code[0], 0.0, -32767 * per_code[2]]
    )
    np.testing.assert_allclose(
        plant.applied_effort((100.4, -7.6, 0)), [100 * per_code[0], -8 * per_code[1], 0.0]
    )
    smooth = make_plant(truth, kind, dac_quantisation=False)
    np.testing.assert_allclose(
        smooth.applied_effort((100.4, -7.6, 1e6)),
        [100.4 * per_code[0], -7.6 * per_code[1], 32767 * per_code[2]],
    )
    wanted = np.array([0.123456, -0.0654321, 2.5])
    realised = plant.realised_effort(wanted)
    assert np.all(np.abs(realised - wanted) <= per_code / 2 + 1e-15) and np.any(realised != wanted)
    np.testing.assert_array_equal(smooth.realised_effort(wanted), wanted)
    np.testing.assert_allclose(
        smooth.realised_effort([10.0, -10.0, 1000.0]), 32767 * per_code * [1, -1, 1]
    )


def test_hand_force_torque_is_the_virtual_work_of_the_force(truth, kind):
    q = np.array([0.3, 0.4, 0.01])
    plant = make_plant(truth, kind, pose=q)
    force = np.array([1.0, -2.0, 0.5])
    torque = plant.tip_force_torque(force)
    for joint in range(3):
        step = np.zeros(3)
        step[joint] = 1e-7
        work = force @ (truth.tip_position(q + step) - truth.tip_position(q - step)) / 2e-7
        assert torque[joint] == pytest.approx(work, rel=1e-6, abs=1e-9)
    # A downward force (-X is down) makes the free instrument go down faster than without it.
    pushed, free = make_plant(truth, kind, pose=q), make_plant(truth, kind, pose=q)
    for _ in range(200):
        pushed.step(np.zeros(3), external=pushed.tip_force_torque([-2.0, 0.0, 0.0]))
        free.step(np.zeros(3))
    assert truth.tip_position(pushed.q)[0] < truth.tip_position(free.q)[0] - 1e-4


# ---------------------------------------------------------------------- bad input
def test_bad_input_is_refused_and_loses_nothing(truth):
    plant = make_plant(truth)
    q, qd = plant.q, plant.qd
    with pytest.raises(ValueError, match="effort"):
        plant.step([math.nan, 0.0, 0.0])
    with pytest.raises(PlantError, match="external"):
        plant.step([0.0, 0.0, 0.0], external=[0.0, math.inf, 0.0])
    with pytest.raises(PlantError, match="dt"):
        plant.step([0.0, 0.0, 0.0], 0.0)
    with pytest.raises(PlantError, match="shape"):
        plant.step([0.0, 0.0])
    np.testing.assert_array_equal(plant.q, q)
    np.testing.assert_array_equal(plant.qd, qd)
    assert plant.time == 0.0
    with pytest.raises(PlantError, match="substeps"):
        PlantOptions(substeps=0)
    with pytest.raises(PlantError, match="encoder_scale"):
        PlantOptions(encoder_scale=1.5)
    with pytest.raises(PlantError, match="end stops"):
        make_plant(truth, pose=(0.0, 2.0, 0.0))
    assert make_plant(truth, pose=(0.0, 2.0, 0.0), end_stops=False).q[1] == 2.0


def test_state_properties_are_copies(truth):
    plant = make_plant(truth)
    plant.q[1] = 99.0
    plant.qd[0] = 99.0
    assert plant.q[1] != 99.0 and plant.qd[0] == 0.0


# ---------------------------------------------------------------------- the native port
#: Native plant vs plant.py on the same inputs, every tick for 3 s. The two differ only in how
#: Pinocchio's terms are reached (C++ API vs Python bindings: rounding in the last bits), which
#: measured here stays below 1e-13 rad or m; the bound leaves two orders of margin.
Q_TOLERANCE = 1e-11  # rad, rad, m
QD_TOLERANCE = 1e-9  # rad/s, rad/s, m/s
_WAVE = np.array([0.02, 0.06, 0.5])


def _gravity_loop(truth):
    """A controller in the loop: gravity of the measured pose plus a slow wave, through the DAC."""
    return lambda tick, plant: plant.realised_effort(
        truth.gravity(plant.measured_position()) + _WAVE * math.sin(tick * 1.3e-3)
    )


DIFFERENTIAL_CASES = {
    # name: (options, pose, effort(tick, plant), hand force [N] or None)
    "stick_slip_settling": ({}, (0.0, 0.2617993877991494, 0.0), lambda t, p: np.zeros(3), None),
    "breakaway_back_and_forth": (
        {},
        (0.1, 0.4, -0.005),
        lambda t, p: _WAVE * np.sin(np.array([2e-3, 3e-3, 2.5e-3]) * t),
        None,
    ),
    "end_stops_pushed_then_released": (
        {},
        (0.0, 1.0, -0.02),
        lambda t, p: np.array([0.0, 0.3, -3.0]) if t < 1500 else np.zeros(3),
        None,
    ),
    "phi_into_its_stop": ({}, (0.6, 0.9, 0.012), lambda t, p: np.array([0.4, 0.0, 0.0]), None),
    "hand_force": ({}, (0.3, 0.4, 0.01), lambda t, p: np.zeros(3), (-2.0, 1.0, 0.5)),
    "no_viscous": ({"viscous": False}, (0.2, 0.5, 0.004), lambda t, p: np.zeros(3), None),
    "no_coulomb": ({"coulomb": False}, (0.2, 0.5, 0.004), lambda t, p: np.zeros(3), None),
    "no_elasticity": ({"elasticity": False}, (0.2, 0.5, 0.004), lambda t, p: np.zeros(3), None),
    "no_end_stops": (
        {"end_stops": False},
        (0.0, 1.0, -0.02),
        lambda t, p: np.array([0.0, 0.3, -3.0]),
        None,
    ),
    "no_losses": (
        {"viscous": False, "coulomb": False, "elasticity": False},
        (0.3, 0.26, 0.0),
        lambda t, p: np.zeros(3),
        None,
    ),
    "substeps_20": (
        {"substeps": 20},
        (0.1, 0.4, -0.005),
        lambda t, p: _WAVE * math.sin(t * 2e-3),
        None,
    ),
    "encoder_scale_4": ({"encoder_scale": 4}, (0.2, 0.5, 0.004), "gravity_loop", None),
    "no_count_quantisation": (
        {"count_quantisation": False},
        (0.2, 0.5, 0.004),
        "gravity_loop",
        None,
    ),
    "no_dac_quantisation": ({"dac_quantisation": False}, (0.2, 0.5, 0.004), "gravity_loop", None),
}


@pytest.mark.parametrize("case", sorted(DIFFERENTIAL_CASES))
@pytest.mark.slow
def test_native_plant_follows_the_python_plant(truth, case):
    """Same effort sequence (or the same controller in the loop), same hand force: the native
    plant's state stays within Q_TOLERANCE / QD_TOLERANCE of plant.py's every tick, its counts
    are the same integers, joints stick at exactly zero velocity in both at the same ticks."""
    options, pose, effort_of, force = DIFFERENTIAL_CASES[case]
    if effort_of == "gravity_loop":
        effort_of = _gravity_loop(truth)
    python, native = (
        make_plant(truth, "python", pose, **options),
        make_plant(truth, "native", pose, **options),
    )
    stuck_ticks = 0
    for tick in range(3000):
        for plant in (python, native):
            external = None if force is None else plant.tip_force_torque(force)
            plant.step(effort_of(tick, plant), external=external)
        nq, pq, nqd, pqd = native.q, python.q, native.qd, python.qd
        assert np.abs(nq - pq).max() <= Q_TOLERANCE, (case, tick, nq, pq)
        assert np.abs(nqd - pqd).max() <= QD_TOLERANCE, (case, tick, nqd, pqd)
        assert native.counts() == python.counts(), (case, tick)
        stuck = (pqd == 0.0).tolist()
        assert (nqd == 0.0).tolist() == stuck, (case, tick, nqd, pqd)
        stuck_ticks += any(stuck)
    assert native.time == pytest.approx(python.time)
    np.testing.assert_allclose(
        native.measured_position(), python.measured_position(), rtol=0, atol=Q_TOLERANCE
    )
    assert native.energy() == pytest.approx(python.energy(), rel=1e-9, abs=1e-12)
    if options.get("coulomb", True):
        assert stuck_ticks > 0, "the case must exercise sticking"


def test_native_plant_refuses_bad_input_and_loses_nothing(truth):
    plant = make_plant(truth, "native")
    q, qd = plant.q, plant.qd
    for bad in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0]):
        with pytest.raises(ValueError, match="effort"):
            plant.step(bad)
    with pytest.raises(ValueError, match="external"):
        plant.step([0.0, 0.0, 0.0], external=[0.0, math.inf, 0.0])
    with pytest.raises(ValueError, match="dt"):
        plant.step([0.0, 0.0, 0.0], 0.0)
    with pytest.raises(TypeError):
        plant.step([0.0, 0.0])
    np.testing.assert_array_equal(plant.q, q)
    np.testing.assert_array_equal(plant.qd, qd)
    assert plant.time == 0.0
    with pytest.raises(PlantError, match="end stops"):
        make_plant(truth, "native", pose=(0.0, 2.0, 0.0))
    assert make_plant(truth, "native", pose=(0.0, 2.0, 0.0), end_stops=False).q[1] == 2.0
    with pytest.raises(ValueError, match="end stops"):
        plant.reset((0.0, 2.0, 0.0))
    plant.q[1] = 99.0
    assert plant.q[1] != 99.0
