"""The dual-user coupling law's oracle (arash_control.training.coupling) on its own.

The native controller's mode ``couple`` is checked against this oracle; here the oracle is
checked against the law's definition (docs/training.md, section coupling), written out again in
the tests: the virtual instrument, the weights, the clip before the weight, the ramp, and the
passivity of the undelayed spring-damper between the two consoles at a = 0.5.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml

from arash_control.training.coupling import CouplingConfig, CouplingError

from arash_control.reference.coupling import (
    AuthorityRamp,
    coupling_effort,
    coupling_term,
    peer_problem,
    virtual_instrument,
    weight,
)
from arash_dynamics.config import ConsoleConfig
from arash_dynamics.config import ConfigError, config_dir
from arash_dynamics.model import ConsoleModel

PERIOD = 0.001  # s, the board's tick


@pytest.fixture(scope="module")
def config() -> CouplingConfig:
    return CouplingConfig.load()


@pytest.fixture(scope="module")
def model() -> ConsoleModel:
    return ConsoleModel.load("cad")


def _random_state(rng: np.random.Generator):
    q = rng.uniform([-0.7, -0.5, -0.025], [0.7, 1.0, 0.015])
    qd = rng.uniform(-1.0, 1.0, 3) * np.array([2.0, 2.0, 0.05])
    return q, qd


# ---------------------------------------------------------------------- configuration
def test_config_is_the_file(config):
    raw = yaml.safe_load((config_dir() / "training.yaml").read_text())
    coupling, authority = raw["coupling"], raw["authority"]
    assert config.stiffness.tolist() == coupling["stiffness"]
    assert config.damping.tolist() == coupling["damping"]
    assert config.force_limit.tolist() == coupling["force_limit"]
    assert config.peer_timeout == coupling["peer_timeout"]
    assert config.peer_future_tolerance == coupling["peer_future_tolerance"]
    ff = coupling["feedforward"]
    assert config.feedforward.velocity_epsilon.tolist() == ff["velocity_epsilon"]
    assert (config.feedforward.viscous, config.feedforward.coulomb) == (
        ff["viscous"],
        ff["coulomb"],
    )
    assert config.feedforward.elasticity == ff["elasticity"]
    assert config.authority_initial == authority["initial"]
    assert config.ramp_time == authority["ramp_time"]


@pytest.mark.parametrize(
    "path, value, named",
    [
        (("coupling", "stiffness"), [1.0, 2.0], "stiffness"),
        (("coupling", "damping"), [1.0, -2.0, 3.0], "damping"),
        (("coupling", "force_limit"), [0.3, 0.0, 3.0], "force_limit"),
        (("coupling", "peer_timeout"), 0.0, "peer_timeout"),
        (("coupling", "peer_future_tolerance"), -0.001, "peer_future_tolerance"),
        (("coupling", "feedforward", "viscous"), -1.0, "viscous"),
        (("coupling", "feedforward", "velocity_epsilon"), [0.05, 0.0, 0.002], "velocity_epsilon"),
        (("authority", "initial"), 1.5, "initial"),
        (("authority", "ramp_time"), "slow", "ramp_time"),
        (("authority", "automatic", "deviation_full"), 0.0001, "deviation_full"),
        # issue 26 item 7: past the console's rating, negative damping, a peer never stale
        (("coupling", "force_limit"), [30.0, 20.0, 250.0], "force_limit.*rated"),
        (("coupling", "force_limit"), [0.3, 0.2, 5.01], "force_limit.*rated"),
        (("coupling", "feedforward", "viscous"), 500.0, "viscous.*at most 1"),
        (("coupling", "feedforward", "coulomb"), 1.5, "coulomb.*at most 1"),
        (("coupling", "peer_timeout"), 1e9, "peer_timeout.*watchdog"),
    ],
)
def test_config_errors_name_the_key(tmp_path, path, value, named):
    raw = yaml.safe_load((config_dir() / "training.yaml").read_text())
    entry = raw
    for key in path[:-1]:
        entry = entry[key]
    entry[path[-1]] = value
    bad = tmp_path / "training.yaml"
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=named):
        CouplingConfig.load(bad)


def test_a_missing_block_is_named(tmp_path):
    raw = yaml.safe_load((config_dir() / "training.yaml").read_text())
    del raw["authority"]
    bad = tmp_path / "training.yaml"
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match="authority"):
        CouplingConfig.load(bad)


# ---------------------------------------------------------------------- the law
@pytest.mark.parametrize("a", [0.0, 0.2, 0.5, 0.9, 1.0])
def test_virtual_instrument_identity(a):
    rng = np.random.default_rng(int(a * 10) + 1)
    for _ in range(20):
        (q_t, qd_t), (q_s, qd_s) = _random_state(rng), _random_state(rng)
        q_v, qd_v = virtual_instrument(a, q_t, qd_t, q_s, qd_s)
        np.testing.assert_allclose(q_v - q_t, (1.0 - a) * (q_s - q_t), atol=1e-15)
        np.testing.assert_allclose(qd_v - qd_t, (1.0 - a) * (qd_s - qd_t), atol=1e-15)
        # ... and seen from the trainee: x_v - x_trainee = a (x_trainer - x_trainee).
        np.testing.assert_allclose(q_v - q_s, a * (q_t - q_s), atol=1e-15)


def test_weights():
    assert weight("trainer", 1.0) == 0.0 and weight("trainee", 1.0) == 1.0
    assert weight("trainer", 0.0) == 1.0 and weight("trainee", 0.0) == 0.0
    assert weight("trainer", 0.25) == 0.75 and weight("trainee", 0.25) == 0.25
    with pytest.raises(CouplingError, match="role"):
        weight("observer", 0.5)
    with pytest.raises(CouplingError, match="1.2"):
        weight("trainer", 1.2)


def _expected_effort(config, model, role, a, q, qd, q_p, qd_p):
    """The law written out again from its definition (docs/training.md): everything the peer's
    state drives (spring-damper, viscous and Coulomb feed-forward on its velocity) in one clip,
    weighted; the console's own share of the viscous term and the elasticity outside it."""
    w = 1.0 - a if role == "trainer" else a
    losses, ff = model.joint_losses, config.feedforward
    driven = (
        config.stiffness * (q_p - q)
        + config.damping * (qd_p - qd)
        + ff.viscous * losses.viscous * qd_p
        + ff.coulomb * losses.coulomb * np.tanh(qd_p / ff.velocity_epsilon)
    )
    coupling = w * np.minimum(np.maximum(driven, -config.force_limit), config.force_limit)
    own = ff.viscous * losses.viscous * (1.0 - w) * qd + ff.elasticity * losses.elasticity * q
    return model.gravity(q) + own + coupling


def _old_effort(config, model, role, a, q, qd, q_p, qd_p):
    """The law before issue 26 (only the spring-damper clipped), to show the new tests fail on it."""
    spring = config.stiffness * (q_p - q) + config.damping * (qd_p - qd)
    term = np.minimum(np.maximum(spring, -config.force_limit), config.force_limit)
    w = 1.0 - a if role == "trainer" else a
    qd_v = (1.0 - w) * qd + w * qd_p
    losses, ff = model.joint_losses, config.feedforward
    feedforward = (
        ff.viscous * losses.viscous * qd_v
        + w * ff.coulomb * losses.coulomb * np.tanh(qd_p / ff.velocity_epsilon)
        + ff.elasticity * losses.elasticity * q
    )
    return model.gravity(q) + feedforward + w * term


def _rogue_peers(rng: np.random.Generator, q, count: int):
    """Peer states a console could report at the edge of its ratings, and worse: positions far
    off, velocities up to the rated speed (all accepted by peer_problem) and beyond it."""
    limit = ConsoleConfig.load().velocity_limit
    for k in range(count):
        q_p = q + rng.uniform(-1.0, 1.0, 3) * np.array([0.5, 0.5, 0.02])
        scale = 1.0 if k % 3 else 100.0  # a third beyond any console's speed
        qd_p = rng.choice([-1.0, 1.0], 3) * rng.uniform(0.5, 1.0, 3) * limit * scale
        yield q_p, qd_p


def test_equal_to_the_old_law_inside_the_clip(config, model):
    """Inside the clip the bound changes nothing: the same effort as the law before issue 26
    (so every stability figure of the linear region stands)."""
    rng = np.random.default_rng(11)
    for role in ("trainer", "trainee"):
        for a in (0.0, 0.3, 0.5, 1.0):
            for _ in range(20):
                q, qd = _random_state(rng)
                q_p = q + rng.normal(0.0, 1.0, 3) * np.array([1e-3, 1e-3, 1e-5])
                qd_p = qd + rng.normal(0.0, 1.0, 3) * np.array([1e-2, 1e-2, 1e-4])
                np.testing.assert_allclose(
                    coupling_effort(config, role, a, model, q, qd, q_p, qd_p),
                    _old_effort(config, model, role, a, q, qd, q_p, qd_p),
                    atol=1e-12,
                )


@pytest.mark.parametrize("role", ["trainer", "trainee"])
@pytest.mark.parametrize("a", [0.0, 0.5, 1.0])
def test_whatever_the_peer_says_it_moves_the_effort_by_at_most_w_force_limit(
    config, model, role, a
):
    """Issue 26 item 4: every term the peer's state drives is inside the clip. With the
    feed-forward on and rogue peers (far off, at and beyond the rated speed), the effort minus
    what the console's own state gives (gravity, its own share of the viscous term, the
    elasticity: the effort against a stale peer with the same own state and weight) stays
    within w * force_limit per joint. The law before issue 26 fails this (its feed-forward on
    the peer's velocity was unbounded)."""
    rng = np.random.default_rng(5)
    w = weight(role, a)
    losses, ff = model.joint_losses, config.feedforward
    old_worst = 0.0
    for _ in range(30):
        q, qd = _random_state(rng)
        own = (
            model.gravity(q)
            + ff.viscous * losses.viscous * (1.0 - w) * qd
            + ff.elasticity * losses.elasticity * q
        )
        for q_p, qd_p in _rogue_peers(rng, q, 6):
            got = coupling_effort(config, role, a, model, q, qd, q_p, qd_p)
            assert np.all(np.abs(got - own) <= w * config.force_limit + 1e-12), (q_p, qd_p)
            np.testing.assert_allclose(
                got, _expected_effort(config, model, role, a, q, qd, q_p, qd_p), atol=1e-12
            )
            old = _old_effort(config, model, role, a, q, qd, q_p, qd_p)
            old_worst = max(old_worst, float(np.max(np.abs(old - own) / config.force_limit)))
    if w > 0:
        assert old_worst > 1.5 * w  # the old law: far beyond the bound


def test_peer_problem_names_states_no_console_can_be_in(config):
    """The oracle of the native control::peer_problem: non-finite, beyond the rated speed on
    any joint, stamped more than peer_future_tolerance after the sample (peer_age < -tol)."""
    limit = ConsoleConfig.load().velocity_limit
    q = np.array([0.0, 0.3, 0.0])
    ok = np.array([0.5, -0.5, 0.05])
    assert peer_problem(config, q, ok, 0.003, limit) is None
    assert peer_problem(config, q, limit, 0.0, limit) is None  # at the limit: a console's
    assert peer_problem(config, q, ok, -0.5 * config.peer_future_tolerance, limit) is None
    assert peer_problem(config, [0.0, math.nan, 0.0], ok, 0.0, limit) == "non_finite"
    assert peer_problem(config, q, [0.0, 0.0, math.inf], 0.0, limit) == "non_finite"
    for joint in range(3):
        fast = ok.copy()
        fast[joint] = -1.0001 * limit[joint]
        assert peer_problem(config, q, fast, 0.0, limit) == "speed"
    assert peer_problem(config, q, ok, -2.0 * config.peer_future_tolerance, limit) == "future"
    assert peer_problem(config, q, ok, -60.0, limit) == "future"
    with pytest.raises(CouplingError, match="future"):
        coupling_effort(
            config, "trainee", 1.0, ConsoleModel.load("cad"), q, ok, q, ok, peer_age=-60.0
        )


@pytest.mark.parametrize("role", ["trainer", "trainee"])
@pytest.mark.parametrize("a", [0.0, 0.3, 0.5, 1.0])
def test_effort_is_the_law(config, model, role, a):
    rng = np.random.default_rng(7)
    for _ in range(10):
        (q, qd), (q_p, qd_p) = _random_state(rng), _random_state(rng)
        q_p = q + rng.normal(0.0, 1.0, 3) * np.array([0.005, 0.005, 0.0005])  # some clip, some not
        got = coupling_effort(config, role, a, model, q, qd, q_p, qd_p)
        np.testing.assert_allclose(
            got, _expected_effort(config, model, role, a, q, qd, q_p, qd_p), atol=1e-12
        )
        without = coupling_effort(config, role, a, model, q, qd, q_p, qd_p, feedforward=False)
        np.testing.assert_allclose(
            without - model.gravity(q), weight(role, a) * coupling_term(config, q, qd, q_p, qd_p)
        )


def test_no_coupling_force_on_the_leader(config, model):
    """a = 1: the trainer feels nothing of the trainee; a = 0: the trainee nothing of the trainer."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        (q, qd), (q_p, qd_p) = _random_state(rng), _random_state(rng)
        alone = model.gravity(q)
        for role, a in (("trainer", 1.0), ("trainee", 0.0)):
            got = coupling_effort(config, role, a, model, q, qd, q_p, qd_p, feedforward=False)
            np.testing.assert_array_equal(got, alone)
        # ... while the follower does feel the peer.
        follower = coupling_effort(config, "trainee", 1.0, model, q, qd, q_p, qd_p, False)
        assert np.any(np.abs(follower - alone) > 1e-6)


def test_the_clip_is_per_joint_and_before_the_weight(config, model):
    q, qd = np.array([0.0, 0.3, 0.0]), np.zeros(3)
    small = np.array([1e-4, 1e-4, 1e-6])  # far inside the limits
    for joint in range(3):
        q_p = q + small
        big = np.zeros(3)
        big[joint] = 100.0 * config.force_limit[joint] / config.stiffness[joint]
        q_p = q_p + big
        term = coupling_term(config, q, qd, q_p, qd)
        for k in range(3):
            if k == joint:
                assert term[k] == config.force_limit[k]
            else:
                assert term[k] == pytest.approx(config.stiffness[k] * small[k], rel=1e-12)
        # The negative side too.
        assert coupling_term(config, q_p, qd, q, qd)[joint] == -config.force_limit[joint]
        # Weight after the clip: the trainee at a = 0.5 gets half the limit, not min(raw/2, limit).
        effort = coupling_effort(config, "trainee", 0.5, model, q, qd, q_p, qd, feedforward=False)
        assert effort[joint] - model.gravity(q)[joint] == pytest.approx(
            0.5 * config.force_limit[joint], rel=1e-12
        )


def test_a_stale_peer_drops_the_coupling(config, model):
    q, qd = np.array([0.1, 0.3, 0.0]), np.array([0.2, 0.0, 0.01])
    q_p, qd_p = q + 0.01, qd + 0.1
    stale = coupling_effort(
        config, "trainee", 1.0, model, q, qd, q_p, qd_p, peer_age=2 * config.peer_timeout
    )
    alone = coupling_effort(config, "trainee", 0.0, model, q, qd, q, qd)
    np.testing.assert_allclose(stale, alone, atol=1e-15)
    fresh = coupling_effort(config, "trainee", 1.0, model, q, qd, q_p, qd_p, peer_age=0.0)
    assert np.any(np.abs(fresh - stale) > 1e-3)


@pytest.mark.parametrize(
    "bad, named",
    [
        ({"q": [0.0, 0.0]}, "q"),
        ({"qd_peer": [0.0, math.nan, 0.0]}, "qd_peer"),
        ({"authority": -0.1}, "-0.1"),
        ({"role": "Trainer"}, "Trainer"),
    ],
)
def test_bad_arguments_are_named(config, model, bad, named):
    args = {
        "role": "trainer",
        "authority": 0.5,
        "q": np.zeros(3),
        "qd": np.zeros(3),
        "q_peer": np.zeros(3),
        "qd_peer": np.zeros(3),
    }
    args.update(bad)
    with pytest.raises(CouplingError, match=named):
        coupling_effort(config, model=model, **args)


# ---------------------------------------------------------------------- the ramp
def _run(ramp: AuthorityRamp, ticks: int) -> np.ndarray:
    return np.array([ramp.advance(PERIOD) for _ in range(ticks)])


def test_ramp_is_linear_and_takes_ramp_time(config):
    ramp_time = config.ramp_time
    assert ramp_time > 0
    ticks = int(round(ramp_time / PERIOD))
    ramp = AuthorityRamp(1.0, ramp_time)
    ramp.set_target(0.0)
    values = _run(ramp, ticks + 5)
    expected = np.maximum(0.0, 1.0 - np.arange(1, ticks + 6) * PERIOD / ramp_time)
    np.testing.assert_allclose(values, expected, atol=1e-9)
    assert values[ticks - 2] > 0.0  # not there before ramp_time ...
    assert values[ticks - 1] == pytest.approx(0.0, abs=1e-9)  # ... there at ramp_time
    assert np.all(values[ticks:] == 0.0)  # and it stops exactly on the target
    assert not ramp.ramping


def test_ramp_has_no_step():
    """|da| per tick <= period / ramp_time, whatever the targets."""
    rng = np.random.default_rng(11)
    ramp_time = 0.5
    ramp = AuthorityRamp(0.5, ramp_time)
    values = [ramp.value]
    for _ in range(40):
        ramp.set_target(float(rng.uniform(0.0, 1.0)))
        values.extend(_run(ramp, int(rng.integers(1, 800))))
    steps = np.abs(np.diff(values))
    assert steps.max() <= PERIOD / ramp_time + 1e-12
    assert steps.max() > 0.5 * PERIOD / ramp_time  # it did ramp at close to full rate


def test_a_new_target_mid_ramp_starts_a_new_ramp():
    ramp = AuthorityRamp(0.0, 1.0)
    ramp.set_target(1.0)
    _run(ramp, 400)
    assert ramp.value == pytest.approx(0.4)
    ramp.set_target(0.2)  # from 0.4, a new ramp of 1 s: 0.2 per second
    values = _run(ramp, 1000)
    np.testing.assert_allclose(values[:999], 0.4 - 0.2 * np.arange(1, 1000) * PERIOD, atol=1e-9)
    assert values[-1] == pytest.approx(0.2, abs=1e-12)
    assert values[-2] > 0.2


@pytest.mark.parametrize("target", [-0.01, 1.01, math.nan, "1"])
def test_out_of_range_targets_are_refused(target):
    ramp = AuthorityRamp(0.5, 1.0)
    ramp.set_target(1.0)
    _run(ramp, 100)
    before = (ramp.value, ramp.target)
    with pytest.raises(CouplingError, match="authority target"):
        ramp.set_target(target)
    assert (ramp.value, ramp.target) == before  # the ramp goes on as it was
    with pytest.raises(CouplingError, match="1.5"):
        AuthorityRamp(1.5, 1.0)
    with pytest.raises(CouplingError, match="ramp_time"):
        AuthorityRamp(0.5, -1.0)


def test_zero_ramp_time_is_a_step():
    ramp = AuthorityRamp(1.0, 0.0)
    ramp.set_target(0.25)
    assert ramp.value == 0.25


# ---------------------------------------------------------------------- passivity
@pytest.mark.parametrize("spread", [0.2, 5.0], ids=["inside_clip", "clipped"])
def test_undelayed_coupling_is_passive_at_half_authority(config, model, spread):
    """At a = 0.5 the two coupling forces are equal and opposite: a (saturating) spring-damper
    between two ports. With the storage V(e) = 1/2 sum_k int_0^e_k clip(K_k x) dx (half weight),
    the power the consoles put into it minus dV/dt is
    1/2 sum_k (clip(K e + B e_dot) - clip(K e)) e_dot >= 0 (clip is monotone, B >= 0), and
    inside the clip exactly e_dot^T (B/2) e_dot."""
    rng = np.random.default_rng(5)
    scale = spread * config.force_limit / config.stiffness
    velocity_scale = spread * config.force_limit / config.damping
    for _ in range(300):
        (q_t, qd_t), _unused = _random_state(rng), None
        q_s = q_t + rng.uniform(-1.0, 1.0, 3) * scale
        qd_s = qd_t + rng.uniform(-1.0, 1.0, 3) * velocity_scale * 0.5
        f_t = coupling_effort(config, "trainer", 0.5, model, q_t, qd_t, q_s, qd_s, False)
        f_s = coupling_effort(config, "trainee", 0.5, model, q_s, qd_s, q_t, qd_t, False)
        f_t, f_s = f_t - model.gravity(q_t), f_s - model.gravity(q_s)
        np.testing.assert_allclose(f_t, -f_s, atol=1e-15)  # equal and opposite
        e, e_dot = q_s - q_t, qd_s - qd_t
        power_in = -(f_t @ qd_t + f_s @ qd_s)  # what the consoles lose to the coupling
        spring = np.clip(config.stiffness * e, -config.force_limit, config.force_limit)
        stored_rate = 0.5 * spring @ e_dot
        dissipated = power_in - stored_rate
        assert dissipated >= -1e-12
        raw = config.stiffness * e + config.damping * e_dot
        if np.all(np.abs(raw) < config.force_limit) and np.all(
            np.abs(spring) < config.force_limit
        ):
            assert dissipated == pytest.approx(0.5 * (config.damping * e_dot) @ e_dot, abs=1e-12)


def test_passivity_check_can_fail(config, model):
    """The same balance on a coupling with negative damping (an active one) goes negative: the
    check above can fail."""
    active = dataclasses.replace(config, damping=-config.damping)
    rng = np.random.default_rng(6)
    worst = 0.0
    for _ in range(50):
        q_t, qd_t = _random_state(rng)
        q_s = q_t + rng.uniform(-1.0, 1.0, 3) * 0.1 * config.force_limit / config.stiffness
        qd_s = qd_t + rng.uniform(-1.0, 1.0, 3) * 0.1 * config.force_limit / config.damping
        f_t = coupling_effort(active, "trainer", 0.5, model, q_t, qd_t, q_s, qd_s, False)
        f_s = coupling_effort(active, "trainee", 0.5, model, q_s, qd_s, q_t, qd_t, False)
        f_t, f_s = f_t - model.gravity(q_t), f_s - model.gravity(q_s)
        e, e_dot = q_s - q_t, qd_s - qd_t
        balance = -(f_t @ qd_t + f_s @ qd_s) - 0.5 * (config.stiffness * e) @ e_dot
        worst = min(worst, balance)
    assert worst < 0.0
