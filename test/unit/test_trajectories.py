"""Trajectories library: the spec's formulas, analytic derivatives vs finite differences, moves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arash_control.control.trajectories import (
    TRAJECTORY_NAMES,
    FourierSeries,
    Hold,
    Quintic,
    Sequence,
    Shifted,
    Sinusoid,
    TrajectoryError,
    TrajectorySample,
    load_trajectory,
    load_trajectory_config,
    plan_move,
    stop_and_hold,
)

DEG = math.pi / 180.0


def central_differences(traj, times, h=1e-5):
    plus = traj.sample_many(times + h)
    minus = traj.sample_many(times - h)
    return (plus.q - minus.q) / (2 * h), (plus.qd - minus.qd) / (2 * h)


def assert_derivatives(traj, times, rtol=1e-6):
    sampled = traj.sample_many(times)
    qd_fd, qdd_fd = central_differences(traj, times)
    scale_v = max(1e-6, float(np.abs(sampled.qd).max()))
    scale_a = max(1e-6, float(np.abs(sampled.qdd).max()))
    np.testing.assert_allclose(sampled.qd, qd_fd, atol=rtol * scale_v * 10 + 1e-9)
    np.testing.assert_allclose(sampled.qdd, qdd_fd, atol=rtol * scale_a * 10 + 1e-8)


@pytest.mark.parametrize("name", TRAJECTORY_NAMES)
def test_named_trajectories_derivatives_match_finite_differences(name):
    traj = load_trajectory(name)
    horizon = traj.duration if math.isfinite(traj.duration) else traj.period
    times = np.linspace(0.01, horizon - 0.01, 157)
    assert_derivatives(traj, times)


def test_tracking_is_the_papers_sinusoid():
    traj = load_trajectory("tracking")
    for t in (0.0, 0.7, 3.3, 11.0):
        q, qd, qdd = traj.sample(t)
        w = 0.5
        expected = [
            40 * DEG * math.sin(w * t),
            40 * DEG * math.sin(w * t) + 15 * DEG,
            0.013 * math.sin(w * t),
        ]
        np.testing.assert_allclose(q, expected, atol=1e-12)
        np.testing.assert_allclose(
            qd,
            [
                40 * DEG * w * math.cos(w * t),
                40 * DEG * w * math.cos(w * t),
                0.013 * w * math.cos(w * t),
            ],
            atol=1e-12,
        )
        np.testing.assert_allclose(
            qdd, -w * w * (np.array(expected) - [0, 15 * DEG, 0]), atol=1e-12
        )
    assert traj.period == pytest.approx(4 * math.pi)
    assert traj.duration == math.inf


def test_validation_and_cross_validation_match_the_spec():
    val = load_trajectory("validation")
    assert val.duration == 1.0
    assert val.period == pytest.approx(2.0)  # lcm of 0.5 s (4 pi) and 2/3 s (3 pi)
    t = 0.37
    np.testing.assert_allclose(
        val.sample(t).q,
        [
            45 * DEG * math.sin(4 * math.pi * t),
            45 * DEG * math.sin(3 * math.pi * t) + 15 * DEG,
            0.015 * math.sin(4 * math.pi * t),
        ],
        atol=1e-12,
    )
    # past its end a finite trajectory reports its final state
    np.testing.assert_allclose(val.sample(5.0).q, val.sample(1.0).q)
    for w in (0.3, 0.9, 1.7):
        cross = load_trajectory("cross_validation", omega=w)
        assert cross.period == pytest.approx(2 * math.pi / w)
        np.testing.assert_allclose(
            cross.sample(t).q,
            [
                35 * DEG * math.sin(w * t),
                40 * DEG * math.cos(w * t) + 15 * DEG,
                -0.018 * math.sin(w * t) - 0.004,
            ],
            atol=1e-12,
        )
    default = load_trajectory("cross_validation")
    assert default.omega.tolist() == [0.5, 0.5, 0.5]
    assert 0.5 in load_trajectory_config()["cross_validation"]["omega_choices"]


def test_excitation_starts_at_rest_stays_inside_limits_and_excites_every_joint():
    cfg = load_trajectory_config()["excitation"]
    traj = load_trajectory("excitation")
    assert isinstance(traj, FourierSeries)
    assert traj.a.shape == (3, cfg["harmonics"]) == (3, 5)
    assert traj.period == 15.0
    start = traj.start
    np.testing.assert_allclose(start.q, cfg["q0"], atol=1e-8)
    np.testing.assert_allclose(start.qd, 0.0, atol=1e-8)
    np.testing.assert_allclose(start.qdd, 0.0, atol=1e-8)
    s = traj.sample_many(np.linspace(0.0, 15.0, 15001))
    lower, upper = np.array(cfg["lower"]), np.array(cfg["upper"])
    span = upper - lower
    assert np.all(s.q.min(0) >= lower + 0.04 * span), "excitation too close to its lower limits"
    assert np.all(s.q.max(0) <= upper - 0.04 * span), "excitation too close to its upper limits"
    assert np.all(s.q.max(0) - s.q.min(0) >= 0.8 * span), "a joint is not excited over its range"
    # every joint uses more than one harmonic
    assert np.all(np.count_nonzero(np.abs(traj.a) + np.abs(traj.b) > 1e-6, axis=1) >= 3)
    # periodic
    later = traj.sample_many(np.linspace(0.0, 15.0, 101) + 15.0)
    np.testing.assert_allclose(
        later.q, traj.sample_many(np.linspace(0.0, 15.0, 101)).q, atol=1e-12
    )


def test_fourier_series_matches_its_formula():
    a = np.arange(6.0).reshape(3, 2) * 0.1
    b = np.arange(6.0).reshape(3, 2)[::-1] * 0.05
    f = FourierSeries(a=a, b=b, q0=[0.1, 0.2, 0.3], period=4.0)
    wf = 2 * math.pi / 4.0
    t = 1.3
    expected = [0.1, 0.2, 0.3] + sum(
        (a[:, l - 1] / (l * wf)) * math.sin(l * wf * t)
        - (b[:, l - 1] / (l * wf)) * math.cos(l * wf * t)
        for l in (1, 2)  # noqa: E741 - l: the harmonic index, as in the paper
    )
    np.testing.assert_allclose(f.sample(t).q, expected, atol=1e-14)
    assert_derivatives(f, np.linspace(0, 4, 41))


@given(
    st.lists(st.floats(-1, 1), min_size=18, max_size=18),
    st.floats(0.05, 5.0),
)
@settings(max_examples=60, deadline=None)
def test_quintic_meets_its_boundary_states(values, duration):
    v = np.array(values).reshape(6, 3)
    move = Quintic(v[0], v[1], duration, qd0=v[2], qdd0=v[3], qd1=v[4], qdd1=v[5])
    start, end = move.start, move.end
    for got, want in zip((*start, *end), (v[0], v[2], v[3], v[1], v[4], v[5])):
        np.testing.assert_allclose(got, want, atol=1e-9 * max(1.0, 1 / duration**2))
    assert_derivatives(
        move,
        np.linspace(0.01, duration - 0.01, 23) if duration > 0.05 else np.array([duration / 2]),
    )


def test_quintic_rest_to_rest_peak_speed_and_hold():
    move = Quintic([0, 0, 0], [1.0, -2.0, 0.01], 2.0)
    s = move.sample_many(np.linspace(0, 2, 2001))
    np.testing.assert_allclose(
        np.abs(s.qd).max(0), 1.875 * np.array([1.0, 2.0, 0.01]) / 2.0, rtol=1e-5
    )
    # monotonic: never leaves the segment between its ends
    assert np.all(np.diff(s.q[:, 0]) >= -1e-15) and np.all(np.diff(s.q[:, 1]) <= 1e-15)
    hold = Hold([0.1, 0.2, 0.003])
    q, qd, qdd = hold.sample(123.0)
    assert q.tolist() == [0.1, 0.2, 0.003] and not qd.any() and not qdd.any()
    q[0] = 7.0  # the caller owns the arrays it gets
    assert hold.sample(0.0).q[0] == 0.1


def test_plan_move_respects_limits_and_reaches_the_start_state_of_tracking():
    track = load_trajectory("tracking")
    here = TrajectorySample(np.array([0.3, -0.2, -0.01]), np.zeros(3), np.zeros(3))
    vmax = np.array([0.5, 0.5, 0.02])
    amax = np.array([1.0, 1.0, 0.05])
    move = plan_move(
        here, track.start, velocity_limit=vmax, acceleration_limit=amax, min_duration=0.5
    )
    s = move.sample_many(np.linspace(0, move.duration, 4001))
    assert np.all(np.abs(s.qd) <= vmax + 1e-12) and np.all(np.abs(s.qdd) <= amax + 1e-12)
    seq = Sequence([move, track])  # raises if there were a step
    np.testing.assert_allclose(seq.sample(move.duration + 1.0).q, track.sample(1.0).q)
    assert seq.segment_at(move.duration + 0.5)[0] == 1
    # the quickest grid duration: 10 % shorter would break a limit
    shorter = Quintic(here.q, track.start.q, move.duration / 1.1, qd1=track.start.qd)
    s2 = shorter.sample_many(np.linspace(0, shorter.duration, 4001))
    assert (
        np.any(np.abs(s2.qd) > vmax)
        or np.any(np.abs(s2.qdd) > amax)
        or move.duration == pytest.approx(0.5)
    )
    with pytest.raises(TrajectoryError, match="already exceeds"):
        plan_move(
            here,
            load_trajectory("validation").start,
            velocity_limit=vmax,
            acceleration_limit=amax,
            min_duration=0.5,
        )


def test_stop_and_hold_brakes_without_steps():
    state = TrajectorySample(np.array([0.1, 0.2, 0.0]), np.array([0.3, -0.1, 0.01]), np.zeros(3))
    plan = stop_and_hold(state, deceleration=np.array([2.0, 2.0, 0.1]), min_duration=0.2)
    start = plan.start
    np.testing.assert_allclose(start.q, state.q)
    np.testing.assert_allclose(start.qd, state.qd)
    rest = plan.sample(100.0)
    assert not rest.qd.any() and not rest.qdd.any()
    np.testing.assert_allclose(rest.q, state.q + 0.5 * state.qd * plan.segments[0].duration)
    s = plan.sample_many(np.linspace(0, plan.segments[0].duration, 1001))
    assert np.all(np.abs(s.qdd) <= np.array([2.0, 2.0, 0.1]) + 1e-9)


def test_sequence_refuses_steps_and_endless_segments():
    with pytest.raises(TrajectoryError, match="step of .* in q"):
        Sequence([Quintic([0, 0, 0], [1, 0, 0], 1.0), Hold([0, 0, 0])])
    with pytest.raises(TrajectoryError, match="step of .* in qd"):
        Sequence(
            [
                Quintic([0, 0, 0], [0, 0, 0], 1.0),
                load_trajectory("tracking").__class__(
                    amplitude=[1, 0, 0], omega=[1, 0, 0], phase=[0, 0, 0], offset=[0, 0, 0]
                ),
            ]
        )
    with pytest.raises(TrajectoryError, match="never ends"):
        Sequence([Hold([0, 0, 0]), Hold([0, 0, 0])])
    with pytest.raises(TrajectoryError):
        Sequence([])


def test_shifted_starts_later():
    move = Quintic([0, 0, 0], [1, 1, 0.01], 1.0)
    late = Shifted(move, 0.5)
    np.testing.assert_allclose(late.sample(0.2).q, 0.0)
    np.testing.assert_allclose(late.sample(1.0).q, move.sample(0.5).q)
    assert late.duration == 1.5


def test_sample_many_equals_sample():
    for traj in (
        load_trajectory("tracking"),
        load_trajectory("excitation"),
        Quintic([0, 0, 0], [1, 2, 3], 2.0),
    ):
        times = np.array([0.0, 0.3, 1.7, 2.5])
        many = traj.sample_many(times)
        for i, t in enumerate(times):
            one = traj.sample(t)
            for k in range(3):
                np.testing.assert_allclose(one[k], many[k][i], atol=1e-14)


def test_bad_inputs_are_named():
    with pytest.raises(TrajectoryError, match="unknown trajectory 'circle'"):
        load_trajectory("circle")
    for bad in (0.0, -1.0, math.nan, math.inf, "fast", True):
        with pytest.raises(TrajectoryError, match="omega"):
            load_trajectory("cross_validation", omega=bad)
    with pytest.raises(TrajectoryError, match="cannot be overridden"):
        load_trajectory("validation", omega=1.0)
    with pytest.raises(TrajectoryError, match="does not apply"):
        load_trajectory("excitation", omega=1.0)
    with pytest.raises(TrajectoryError, match="time must be finite"):
        load_trajectory("tracking").sample(math.nan)
    with pytest.raises(TrajectoryError, match="amplitude"):
        Sinusoid(amplitude=[1, 2], omega=[1, 1, 1], phase=[0, 0, 0], offset=[0, 0, 0])
    with pytest.raises(TrajectoryError, match="duration"):
        Quintic([0, 0, 0], [1, 1, 1], 0.0)
    with pytest.raises(TrajectoryError, match="shape"):
        FourierSeries(a=np.zeros((3, 2)), b=np.zeros((3, 3)), q0=[0, 0, 0], period=1.0)
    broken = {
        "excitation": {
            "kind": "fourier",
            "period": 15.0,
            "harmonics": 5,
            "q0": [0, 0, 0],
            "a": {"phi": [0] * 5},
            "b": {},
        }
    }
    with pytest.raises(TrajectoryError, match="'a' must map"):
        load_trajectory("excitation", config=broken)
    with pytest.raises(TrajectoryError, match="unknown kind"):
        load_trajectory("x", config={"x": {"kind": "spline"}})
