"""Stability of the dual-user coupling (arash_control.training.stability) at the configured gains.

Three layers (docs/training.md, section stability):

* the linear discrete model: spectral radius < 1 for a in {0, 0.5, 1} and peer delays up to the
  margin the docs claim, free and with hands; a 10x stiffer coupling with 20 ticks of delay is
  unstable (so the check can fail);
* the model against a time-domain simulation of the same linear system written independently
  (RK4 for the bodies, the driver oracle's velocity filter, the coupling oracle for the law, a
  queue for the delay): the same growth and decay rates;
* a nonlinear run of two emulator plants (the native plant: friction, counts, DAC) coupled through
  the oracle with the filtered velocity and 1-3 ticks of delay, the trainer's hand on a moving
  target (joint space) and the trainee's passive: no limit cycle after the target stops, no
  effort past the rated limits, no speed past the driver's guard, and at a = 1 the trainee's tip
  follows the trainer's (RMS printed).
"""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np
import pytest

from oracles import driver_oracle  # the independent Python velocity filter
from arash_control.training.coupling import CouplingConfig
from arash_control.reference.coupling import (
    coupling_term,
    loss_feedforward,
    virtual_instrument,
    weight,
)
from arash_control.training.stability import (
    FilterGains,
    Hand,
    Options,
    PairScenario,
    coupled_system,
    eigenvalues,
    equilibrium_subspace,
    max_stable_delay,
    simulate_pair,
    spectral_radius,
)
from arash_driver.velocity import VelocityFilter
from arash_dynamics.config import ConsoleConfig
from arash_dynamics.model import ConsoleModel

PERIOD = 0.001
#: The delay margin docs/training.md and config/training.yaml claim [extra ticks of peer delay].
CLAIMED_MARGIN = 6  # extra ticks; two processes over DDS: p99 about 2.3 ms here
#: Hands for the linear model: tip space, a firm trainer and a compliant trainee.
TIP_HANDS = (Hand(300.0, 5.0), Hand(50.0, 1.0))
#: A pose with the tip off the RCM (d = -10 mm), so that the tip-space hands reach phi and psi.
HAND_POSE = (0.1, 0.4, -0.01)


@pytest.fixture(scope="module")
def config() -> CouplingConfig:
    return CouplingConfig.load()


@pytest.fixture(scope="module")
def models() -> dict[str, ConsoleModel]:
    return {"truth": ConsoleModel.load("identified"), "model": ConsoleModel.load("cad")}


@pytest.fixture(scope="module")
def linear(models) -> dict:
    """coupled_system's defaults, read from config/ once (it reads the driver's filter gains and
    the emulator's pose for every system it builds when not given them): the two models,
    FilterGains.from_driver_config, emulator.initial_pose."""
    pose = np.array(ConsoleConfig.load().emulator["initial_pose"], dtype=float)
    return {**models, "filter_gains": FilterGains.from_driver_config(PERIOD), "pose": pose}


def _openblas_threads():
    """numpy's OpenBLAS ``(get_num_threads, set_num_threads)`` (ctypes), None where not found."""
    import ctypes
    from pathlib import Path

    libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for path in sorted(libs.glob("lib*openblas*.so*")):
        lib = ctypes.CDLL(str(path))
        for prefix, suffix in (("scipy_openblas", "64_"), ("openblas", "64_"), ("openblas", "")):
            get, set_ = f"{prefix}_get_num_threads{suffix}", f"{prefix}_set_num_threads{suffix}"
            if hasattr(lib, get) and hasattr(lib, set_):
                return getattr(lib, get), getattr(lib, set_)
    return None


@pytest.fixture(scope="module", autouse=True)
def _one_blas_thread():
    """The linear model's SVDs and eigenvalues (N = 30..270) on one OpenBLAS thread: on this
    2-CPU machine a second thread spinning beside the suite's other work made them 20-70 times
    dearer in CPU (0.9 s of CPU for one SVD of 270 x 270 against 13 ms on one thread)."""
    threads = _openblas_threads()
    if threads is None:
        yield
        return
    get, set_ = threads
    before = get()
    set_(1)
    try:
        yield
    finally:
        set_(before)


# ---------------------------------------------------------------------- the filter
def test_filter_gains_are_the_drivers(config):
    """The model's observer gains equal the driver oracle's, and the recursion the model runs
    gives the native filter's velocities."""
    gains = FilterGains.from_driver_config(PERIOD)
    from arash_driver.settings import default_parameters

    params = default_parameters()
    oracle = driver_oracle.VelocityFilter(
        frequency=params["velocity_filter_frequency"],
        damping=float(params["velocity_filter_damping"]),
        nominal_period=PERIOD,
    )
    alpha, beta = oracle.gains(PERIOD)
    np.testing.assert_allclose(gains.alpha, alpha, rtol=1e-12)
    np.testing.assert_allclose(gains.beta, beta, rtol=1e-12)
    native = VelocityFilter(
        frequency=params["velocity_filter_frequency"],
        damping=float(params["velocity_filter_damping"]),
        nominal_period=PERIOD,
    )
    rng = np.random.default_rng(2)
    positions = np.cumsum(rng.normal(0.0, 1e-3, (300, 3)), axis=0)
    xf, vf = positions[0].copy(), np.zeros(3)
    native.update(positions[0], PERIOD)
    for y in positions[1:]:
        predicted = xf + PERIOD * vf
        error = y - predicted
        xf, vf = predicted + gains.alpha * error, vf + gains.beta / PERIOD * error
        np.testing.assert_allclose(native.update(y, PERIOD), vf, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------- the linear model
@pytest.mark.parametrize("a", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("with_hands", [False, True], ids=["free", "hands"])
@pytest.mark.slow
def test_configured_gains_are_stable(config, linear, a, with_hands):
    kwargs = dict(linear)
    if with_hands:
        kwargs.update(hands=TIP_HANDS, pose=HAND_POSE)
    radii = [spectral_radius(config, a, n, **kwargs) for n in range(CLAIMED_MARGIN + 1)]
    print(
        f"a = {a}, {'hands' if with_hands else 'free'}: rho(n = 0..{CLAIMED_MARGIN}) = "
        + ", ".join(f"{r:.5f}" for r in radii)
    )
    assert max(radii) < 1.0


def test_free_consoles_have_only_the_common_shift_as_equilibrium(config, linear):
    """Free: nothing holds the pair anywhere (3 directions of equilibria, removed from the
    spectral radius); with the hands at a pose off the RCM, nothing is left to remove."""
    assert equilibrium_subspace(coupled_system(config, 0.5, 2, **linear)).shape[1] == 3
    held = coupled_system(config, 0.5, 2, **{**linear, "hands": TIP_HANDS, "pose": HAND_POSE})
    assert equilibrium_subspace(held).shape[1] == 0
    assert np.abs(eigenvalues(held)[0]) < 1.0


@pytest.mark.slow
def test_delay_margin(config, linear):
    margin = max_stable_delay(config, 0.5, max_delay=CLAIMED_MARGIN + 1, **linear)
    print(f"delay margin at a = 0.5: {margin} extra ticks")
    assert margin >= CLAIMED_MARGIN


@pytest.mark.slow
def test_a_stiff_coupling_with_a_long_delay_is_unstable(config, linear):
    rho = spectral_radius(config, 0.5, 20, options=Options(stiffness_scale=10.0), **linear)
    print(f"10 x K, 20 ticks: rho = {rho:.5f}")
    assert rho > 1.0


def test_the_leaders_own_damping_matters(config, linear):
    """With the viscous feed-forward at 1 the leader's own damping is cancelled: the free leader
    has a neutral velocity mode (rho = 1 to rounding), the reason the configured factor is < 1."""
    full = dataclasses.replace(
        config, feedforward=dataclasses.replace(config.feedforward, viscous=1.0)
    )
    assert spectral_radius(full, 1.0, 1, **linear) > 1.0 - 1e-7
    assert spectral_radius(config, 1.0, 1, **linear) < 1.0 - 1e-4


# ---------------------------------------------------------------------- time-domain cross-check
def _linear_config(config: CouplingConfig) -> CouplingConfig:
    """The law without its two nonlinearities: no clip, no Coulomb feed-forward."""
    return dataclasses.replace(
        config,
        force_limit=np.full(3, np.inf),
        feedforward=dataclasses.replace(config.feedforward, coulomb=0.0),
    )


def _time_domain(config, models, authority, delay, ticks, *, seed=0):
    """The linear system simulated on its own: each body ``M xdd = -Fv xd - Ke x + u`` by RK4
    (20 sub-steps a tick, the effort held; RK4 is linear in ``(x, xd, u)`` here, so the tick's 20
    sub-steps are applied as the one map they make, built by pushing the unit vectors through
    them), the driver oracle's filter, the coupling oracle's term and feed-forward (no gravity:
    taken as compensated, as in the model), the effort of sample k in force during tick k + 1,
    the peer's sample ``delay`` ticks late.
    Returns the per-tick norm of (velocities, disagreement)."""
    truth, model = models["truth"], models["model"]
    pose = np.array(ConsoleConfig.load().emulator["initial_pose"], dtype=float)
    mass = truth.mass_matrix(pose)
    minv = np.linalg.inv(mass)
    losses = truth.joint_losses
    from arash_driver.settings import default_parameters

    params = default_parameters()
    filters = [
        driver_oracle.VelocityFilter(
            frequency=params["velocity_filter_frequency"],
            damping=float(params["velocity_filter_damping"]),
            nominal_period=PERIOD,
        )
        for _ in range(2)
    ]
    rng = np.random.default_rng(seed)
    x = [np.zeros(3), rng.normal(0.0, 1.0, 3) * np.array([1e-3, 1e-3, 1e-4])]
    v = [rng.normal(0.0, 1.0, 3) * np.array([1e-2, 1e-2, 1e-3]) for _ in range(2)]
    u = [np.zeros(3), np.zeros(3)]
    sent = [deque(maxlen=delay + 1), deque(maxlen=delay + 1)]
    roles = ("trainer", "trainee")

    def accel(xc, vc, uc):  # columns (3, m)
        return minv @ (uc - losses.viscous[:, None] * vc - losses.elasticity[:, None] * xc)

    h = PERIOD / 20
    xc, vc, uc = np.eye(9)[0:3], np.eye(9)[3:6], np.eye(9)[6:9]
    for _ in range(20):
        k1x, k1v = vc, accel(xc, vc, uc)
        k2x, k2v = vc + h / 2 * k1v, accel(xc + h / 2 * k1x, vc + h / 2 * k1v, uc)
        k3x, k3v = vc + h / 2 * k2v, accel(xc + h / 2 * k2x, vc + h / 2 * k2v, uc)
        k4x, k4v = vc + h * k3v, accel(xc + h * k3x, vc + h * k3v, uc)
        xc = xc + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        vc = vc + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    tick_map = np.vstack([xc, vc])  # (x, xd) after the tick of (x, xd, u) before it: (6, 9)
    out = np.empty(ticks)
    for k in range(ticks):
        samples = []
        for c in (0, 1):
            samples.append((x[c].copy(), filters[c].update(x[c].copy(), PERIOD)))
            sent[c].append(samples[c])
        new_u = []
        for c in (0, 1):
            peer = sent[1 - c][0] if len(sent[1 - c]) == delay + 1 else sent[1 - c][-1]
            y, vh = samples[c]
            term = coupling_term(config, y, vh, *peer)
            if c == 0:
                _q, qd_v = virtual_instrument(authority, y, vh, *peer)
            else:
                _q, qd_v = virtual_instrument(authority, *peer, y, vh)
            ff = loss_feedforward(model, config.feedforward, y, qd_v)
            new_u.append(weight(roles[c], authority) * term + ff)
        for c in (0, 1):
            z = tick_map @ np.concatenate([x[c], v[c], u[c]])
            x[c], v[c] = z[0:3], z[3:6]
        u = new_u
        out[k] = np.linalg.norm(np.concatenate([v[0], v[1], (x[1] - x[0]) * 100.0]))
    return out


def _rate(signal: np.ndarray, start: int, window: int = 50) -> float:
    """Per-tick growth rate of the envelope (max over windows) by a least-squares line."""
    env = np.array(
        [signal[i : i + window].max() for i in range(start, len(signal) - window + 1, window)]
    )
    ticks = np.arange(len(env)) * window
    return float(np.polyfit(ticks, np.log(env), 1)[0])


@pytest.mark.slow
def test_time_domain_grows_as_the_model_says(config, models, linear):
    stiff = dataclasses.replace(_linear_config(config), stiffness=config.stiffness * 10.0)
    rho = spectral_radius(stiff, 0.5, 20, **linear)
    norm = _time_domain(stiff, models, 0.5, 20, 700)
    rate = _rate(norm, 300)
    print(f"unstable: ln(rho) = {np.log(rho):.5f}/tick, simulated {rate:.5f}/tick")
    assert rate == pytest.approx(np.log(rho), rel=0.05)


@pytest.mark.slow
def test_time_domain_decays_as_the_model_says(config, models, linear):
    linear_law = _linear_config(config)
    rho = spectral_radius(linear_law, 0.5, 5, **linear)
    norm = _time_domain(linear_law, models, 0.5, 5, 2000, seed=1)
    rate = _rate(norm, 1000)
    print(f"stable: ln(rho) = {np.log(rho):.5f}/tick, simulated {rate:.5f}/tick")
    assert rate < 0.0
    assert rate == pytest.approx(np.log(rho), rel=0.05)


# ---------------------------------------------------------------------- nonlinear
CASES = {
    "a=1": PairScenario(authority=1.0, delay=1, controller_model="identified"),
    "a=0.5": PairScenario(authority=0.5, delay=3, controller_model="identified"),
    "a=0": PairScenario(authority=0.0, delay=1, controller_model="identified"),
    "switch 1->0": PairScenario(
        authority=1.0, switch_to=0.0, switch_at=1.5, delay=2, controller_model="identified"
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_two_emulated_consoles_coupled(config, case):
    scenario = CASES[case]
    result = simulate_pair(scenario, config)
    console = ConsoleConfig.load()
    quantum = console.calibration.joint_per_count  # [rad, rad, m] per count
    moving = result.time < result.target_stop
    late = result.time > result.time[-1] - 0.5
    disagreement = result.q[1] - result.q[0]
    tip_rms = float(np.sqrt(np.mean(result.tip_distance[moving] ** 2)))
    late_spread = np.ptp(disagreement[late], axis=0)
    print(
        f"{case}: tip distance RMS {tip_rms * 1e6:.0f} um (max {result.tip_distance.max() * 1e6:.0f}"
        f" um) while moving; disagreement spread over the last 0.5 s {late_spread / quantum} "
        f"counts; largest effort / rated {np.abs(result.effort).max(axis=(0, 1)) / console.effort_limit}"
    )
    # The ramp of a switch reached its target, without a step.
    if scenario.switch_to is not None:
        assert result.authority[-1] == scenario.switch_to
        assert np.abs(np.diff(result.authority)).max() <= PERIOD / config.ramp_time + 1e-12
    # No limit cycle: after the target stops, the relative motion dies to the count level (a
    # passive hand may still let the pair creep together: that is not the coupling's motion).
    assert np.all(late_spread <= 3 * quantum + 1e-12)
    # ... which is a check: the pair did move (at a = 0 the trainer's console is held near the
    # passive trainee's, its hand notwithstanding: the trainer's console follows the trainee's).
    amplitude = np.asarray(scenario.amplitude)
    if scenario.authority == 0.0:
        # (it gives way by about K_hand / (K_hand + K) of the target's travel: 0.13 on d)
        assert np.all(np.ptp(result.q[0][moving], axis=0) < 0.25 * amplitude)
    else:
        assert np.all(np.ptp(result.q[1][moving], axis=0) > 0.5 * amplitude)
    # No fault: efforts inside the rated limits (the core would clip), speeds inside the guard.
    assert np.all(np.abs(result.effort) <= console.effort_limit)
    assert np.all(np.abs(result.qd) < console.velocity_limit)
    if scenario.authority == 1.0 and scenario.switch_to is None:
        assert tip_rms < 100e-6  # the figure: the trainee's tip follows within 100 um RMS
