"""Native trajectory primitives (arash_driver/native/trajectory.*) against the Python ones
(arash_control.control.trajectories, the oracle) and against their own analytic derivatives.

Tolerances: against Python, TOL = 1e-12 (rad, m and rates: the same formulas in IEEE double; numpy's
SIMD sin/cos and summation may differ from glibc's by an ulp); finite differences: central, h = 1e-5 s,
relative 1e-6 of the peak (truncation error ~h^2 of the third derivative). plan_move's duration is a
decision on a grid, so it must be equal, not close.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from arash_control.control.controller_config import TrajectoryRefused
from arash_control.reference.controller import ControllerCore
from arash_control.control.controller import (
    NativeController,
    native_config,
    native_trajectory,
)
from arash_driver.native_model import native_model
from arash_control.control.trajectories import (
    TRAJECTORY_NAMES,
    FourierSeries,
    Quintic,
    TrajectoryError,
    TrajectorySample,
    load_trajectory,
    plan_move,
    stop_and_hold,
)
from arash_driver._native import control
from arash_dynamics import ConsoleModel

TOL = 1e-12
RNG = np.random.default_rng(11)


@pytest.fixture(autouse=True)
def _seeded_rng():
    """Every test draws from RNG seeded afresh: its inputs do not depend on which tests ran
    before it (a tier of the suite, -k, a single test give the same inputs)."""
    global RNG
    RNG = np.random.default_rng(11)


@pytest.fixture(scope="module")
def model():
    return ConsoleModel.load("cad")


def spec_of(name, omega=None):
    from arash_control.control.controller_config import PreparedTrajectory

    traj = load_trajectory(name, omega=omega)
    return traj, native_trajectory(
        PreparedTrajectory(name=name, omega=omega, trajectory=traj, report=None)
    )


def assert_point(native, python, tol=TOL):
    for got, expected in zip(native, python):
        np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=0, atol=tol)


def finite_difference_check(sample, times, h=1e-5):
    values = [sample(t) for t in times]
    plus = [sample(t + h) for t in times]
    minus = [sample(t - h) for t in times]
    qd = np.array([v[1] for v in values])
    qdd = np.array([v[2] for v in values])
    qd_fd = np.array([(p[0] - m[0]) / (2 * h) for p, m in zip(plus, minus)])
    qdd_fd = np.array([(p[1] - m[1]) / (2 * h) for p, m in zip(plus, minus)])
    scale_v = max(1e-6, float(np.abs(qd).max()))
    scale_a = max(1e-6, float(np.abs(qdd).max()))
    np.testing.assert_allclose(qd, qd_fd, atol=1e-6 * scale_v + 1e-9)
    np.testing.assert_allclose(qdd, qdd_fd, atol=1e-6 * scale_a + 1e-8)


@pytest.mark.parametrize("name", TRAJECTORY_NAMES)
def test_named_trajectories_sample_as_python_and_have_consistent_derivatives(name):
    traj, spec = spec_of(name)
    horizon = traj.duration if math.isfinite(traj.duration) else traj.period
    times = np.linspace(0.0, horizon * 1.2, 301)  # past the end of a finite one too
    for t in times:
        assert_point(spec.sample(t), traj.sample(t))
    finite_difference_check(spec.sample, np.linspace(0.01, min(horizon, 20.0) - 0.01, 97))
    assert spec.name == name and spec.duration == traj.duration
    assert spec.period == traj.period


def test_a_fourier_series_of_eight_harmonics_sums_as_numpy_and_nine_are_refused():
    a, b = RNG.normal(size=(3, 8)) * 0.05, RNG.normal(size=(3, 8)) * 0.05
    python = FourierSeries(a=a, b=b, q0=[0.1, 0.2, 0.003], period=7.0, duration=20.0)
    native = control.FourierSeries(
        a=a.tolist(), b=b.tolist(), q0=[0.1, 0.2, 0.003], period=7.0, duration=20.0
    )
    for t in np.linspace(0.0, 25.0, 777):
        assert_point(native.sample(t), python.sample(t), tol=1e-15)
    finite_difference_check(native.sample, np.linspace(0.1, 19.9, 51))
    with pytest.raises(ValueError, match="1 to 8 harmonics"):
        control.FourierSeries(
            a=np.zeros((3, 9)).tolist(), b=np.zeros((3, 9)).tolist(), q0=[0, 0, 0], period=1.0
        )


@pytest.mark.slow
def test_quintic_coefficients_boundaries_and_derivatives_match_python():
    for _ in range(50):
        q0, q1 = RNG.normal(size=3), RNG.normal(size=3)
        qd0, qdd0, qd1, qdd1 = (RNG.normal(size=3) for _ in range(4))
        duration = float(RNG.uniform(0.05, 5.0))
        python = Quintic(q0, q1, duration, qd0=qd0, qdd0=qdd0, qd1=qd1, qdd1=qdd1)
        native = control.Quintic(
            q0.tolist(),
            q1.tolist(),
            duration,
            qd0.tolist(),
            qdd0.tolist(),
            qd1.tolist(),
            qdd1.tolist(),
        )
        np.testing.assert_array_equal(native.coefficients, python.coefficients)
        for t in np.linspace(-0.5, duration + 0.5, 41):
            assert_point(native.sample(t), python.sample(t))
        assert_point(native.sample(0.0), (q0, qd0, qdd0), tol=1e-12)
        assert_point(native.sample(duration), (q1, qd1, qdd1), tol=1e-9)
    finite_difference_check(native.sample, np.linspace(0.01, duration - 0.01, 37))
    with pytest.raises(ValueError, match="positive"):
        control.Quintic([0, 0, 0], [1, 1, 1], 0.0)


def random_state(scale_v=0.1, scale_a=0.2):
    q = RNG.uniform([-0.6, -0.4, -0.02], [0.6, 0.9, 0.012])
    return TrajectorySample(
        q,
        RNG.normal(size=3) * scale_v * np.array([1, 1, 0.02]),
        RNG.normal(size=3) * scale_a * np.array([1, 1, 0.02]),
    )


def test_plan_move_picks_the_same_duration_and_refuses_with_the_same_reason():
    vmax, amax = [0.8, 0.8, 0.025], [2.0, 2.0, 0.1]
    outcomes = {"planned": 0, "refused": 0}
    for k in range(200):
        start, target = random_state(scale_v=0.1 if k % 2 else 0.6), random_state()
        args = (*start, *target, vmax, amax, 1.0)
        try:
            python = plan_move(
                start, target, velocity_limit=vmax, acceleration_limit=amax, min_duration=1.0
            )
        except TrajectoryError as exc:
            with pytest.raises(ValueError) as refused:
                control.plan_move(*(np.asarray(x).tolist() for x in args[:6]), vmax, amax, 1.0)
            assert str(refused.value) == str(exc)
            outcomes["refused"] += 1
            continue
        native = control.plan_move(*(np.asarray(x).tolist() for x in args[:6]), vmax, amax, 1.0)
        assert native.duration == python.duration
        np.testing.assert_array_equal(native.coefficients, python.coefficients)
        outcomes["planned"] += 1
    assert min(outcomes.values()) >= 20, outcomes
    # at full speed and full acceleration away from the limit: no duration satisfies the limits
    edge = TrajectorySample(np.zeros(3), np.array([0.8, 0.0, 0.0]), np.array([2.0, 0.0, 0.0]))
    rest = TrajectorySample(np.array([0.5, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    with pytest.raises(TrajectoryError, match="no move from") as python_refusal:
        plan_move(edge, rest, velocity_limit=vmax, acceleration_limit=amax, min_duration=1.0)
    with pytest.raises(ValueError) as native_refusal:
        control.plan_move(*(x.tolist() for x in (*edge, *rest)), vmax, amax, 1.0)
    assert str(native_refusal.value) == str(python_refusal.value)
    # a start state beyond the limits, and limits that are not positive
    fast = TrajectorySample(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3))
    with pytest.raises(TrajectoryError) as python_refusal:
        plan_move(fast, fast, velocity_limit=vmax, acceleration_limit=amax, min_duration=1.0)
    with pytest.raises(ValueError) as native_refusal:
        control.plan_move(
            [0, 0, 0], [1.0, 0, 0], [0, 0, 0], [0, 0, 0], [1.0, 0, 0], [0, 0, 0], vmax, amax, 1.0
        )
    assert (
        str(native_refusal.value)
        == str(python_refusal.value)
        == (
            "the move's start state already exceeds the limits: qd=[1.0, 0.0, 0.0], qdd=[0.0, 0.0, 0.0]"
        )
    )
    with pytest.raises(ValueError, match="must be > 0"):
        control.plan_move(
            [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 1, 1], amax, 1.0
        )


def test_stop_and_hold_brakes_and_holds_as_python():
    for _ in range(30):
        state = random_state(scale_v=0.5)
        python = stop_and_hold(state, deceleration=[2.0, 2.0, 0.1], min_duration=0.2)
        native = control.stop_and_hold(*(x.tolist() for x in state), [2.0, 2.0, 0.1], 0.2)
        assert native.segment_names == ["stop", "hold"]
        assert native.starts == python.starts.tolist()
        stop_time = python.segments[0].duration
        for t in np.concatenate([np.linspace(0.0, stop_time * 1.5, 61), [stop_time]]):
            name, *point = native.sample(t)
            index, _ = python.segment_at(t)
            assert name == python.segments[index].name
            assert_point(point, python.sample(t))
        finite_difference_check(
            lambda t: native.sample(t)[1:], np.linspace(0.01, stop_time - 0.01, 23)
        )


@pytest.mark.slow
def test_plan_track_is_pythons_move_then_trajectory_and_refuses_alike(model):
    core = ControllerCore(model=model, mode="disabled")
    config = native_config(core.settings, core.console, model)
    checker = native_model(model)
    for name in ("tracking", "excitation", "cross_validation"):
        prepared = core.prepare_trajectory(name)
        spec = native_trajectory(prepared)
        for _ in range(5):
            state = random_state(scale_v=0.05, scale_a=0.0)
            state = TrajectorySample(state.q, state.qd, np.zeros(3))
            try:
                python = core._plan_track(state, prepared)
            except TrajectoryRefused as exc:
                plan, reason = control.plan_track(
                    checker, config, spec, state.q.tolist(), state.qd.tolist()
                )
                assert plan is None and reason == str(exc)
                continue
            plan, reason = control.plan_track(
                checker, config, spec, state.q.tolist(), state.qd.tolist()
            )
            assert reason is None and plan.segment_names == ["move", name]
            assert plan.starts == python.starts.tolist()
            for t in np.linspace(0.0, plan.starts[1] + 3.0, 157):
                segment, *point = plan.sample(t)
                index, _ = python.segment_at(t)
                assert segment == python.segments[index].name
                assert_point(point, python.sample(t))
    # from outside the workspace, and a move the effort check refuses: the texts are Python's
    prepared = core.prepare_trajectory("tracking")
    outside = TrajectorySample(np.array([0.0, math.radians(62.0), 0.0]), np.zeros(3), np.zeros(3))
    with pytest.raises(TrajectoryRefused) as refusal:
        core._plan_track(outside, prepared)
    assert control.plan_track(
        checker, config, native_trajectory(prepared), outside.q.tolist(), [0, 0, 0]
    ) == (None, str(refusal.value))
    config.check_effort_fraction = 0.1
    import dataclasses

    tight = ControllerCore(
        model=model,
        mode="disabled",
        settings=dataclasses.replace(core.settings, check_effort_fraction=0.1),
    )
    rest = TrajectorySample(np.array([0.0, 0.26, 0.0]), np.zeros(3), np.zeros(3))
    with pytest.raises(TrajectoryRefused, match="effort of d") as refusal:
        tight._plan_track(rest, prepared)
    assert control.plan_track(
        checker, config, native_trajectory(prepared), rest.q.tolist(), [0, 0, 0]
    ) == (None, str(refusal.value))


def test_a_trajectory_that_ends_gets_stop_then_hold(model):
    from arash_control.control.controller_config import PreparedTrajectory
    from arash_control.control.trajectories import Sinusoid

    core = ControllerCore(model=model, mode="disabled")
    short = Sinusoid(
        amplitude=[0.1, 0.05, 0.002],
        omega=[1.0, 2.0, 1.5],
        phase=[0.3, 0.0, 1.0],
        offset=[0.0, 0.3, 0.001],
        duration=1.3,
        name="short",
    )
    prepared = PreparedTrajectory(name="short", omega=None, trajectory=short, report=None)
    state = TrajectorySample(np.array([0.0, 0.26, 0.0]), np.zeros(3), np.zeros(3))
    python = core._plan_track(state, prepared)
    plan, reason = control.plan_track(
        native_model(model),
        native_config(core.settings, core.console, model),
        native_trajectory(prepared),
        state.q.tolist(),
        [0, 0, 0],
    )
    assert reason is None and plan.segment_names == ["move", "short", "stop then hold"]
    assert plan.segment_names == [s.name for s in python.segments]
    for t in np.linspace(0.0, plan.starts[2] + 2.0, 301):
        segment, *point = plan.sample(t)
        assert segment == python.segments[python.segment_at(t)[0]].name
        assert_point(point, python.sample(t))


@pytest.mark.parametrize(
    "value",
    [
        0.0,
        -0.0,
        1.0,
        0.1,
        -0.027,
        1e-5,
        1.5e-5,
        0.0001,
        123456.789,
        1e16,
        1.2345678901234567e15,
        9.999999999999999e15,
        2.5e-300,
        -1e300,
        5e-324,
        math.pi,
        1 / 3,
    ],
)
def test_report_numbers_are_written_as_pythons_repr(model, value):
    """The native report texts print floats as Python's repr does (the bad_sample text shows
    the measurement as it came)."""
    reports = []
    native = NativeController(model=model, mode="gravity", report=lambda *r: reports.append(r))
    native.step(
        type(
            "S",
            (),
            dict(
                stamp_ns=0,
                position=np.array([value, math.nan, -value]),
                velocity=np.array([0.0, value, 2.0]),
                operating_state="ENABLED",
            ),
        )()
    )
    assert reports[-1][2] == (
        f"measurement not usable (position [{value!r}, nan, {-value!r}], velocity "
        f"[0.0, {value!r}, 2.0]): not commanding"
    )


def test_random_floats_are_written_as_pythons_repr(model):
    reports = []
    native = NativeController(model=model, mode="gravity", report=lambda *r: reports.append(r))
    values = RNG.normal(size=600) * 10.0 ** RNG.integers(-20, 20, size=600)
    for k in range(0, 600, 2):
        native.step(
            type(
                "S",
                (),
                dict(
                    stamp_ns=k,
                    position=np.array([values[k], math.inf, values[k + 1]]),
                    velocity=np.zeros(3),
                    operating_state="ENABLED",
                ),
            )()
        )
        expected = (
            f"measurement not usable (position [{float(values[k])!r}, inf, {float(values[k + 1])!r}], "
            "velocity [0.0, 0.0, 0.0]): not commanding"
        )
        assert reports[-1][2] == expected
