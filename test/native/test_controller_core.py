"""Controller core on its own: modes, requests, refusals, limits, follow, samples (no plant).

Every test that builds a controller runs on both engines (fixture ``engine``): the Python
ControllerCore (the oracle) and the native controller behind the same interface.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from arash_control.control.controller_config import (
    MODES,
    ControllerError,
    ControllerSettings,
    Sample,
    TrajectoryRefused,
    check_trajectory,
)
from arash_control.control.laws import ControlConfigError, JointLossFeedForward
from arash_control.reference.engines import ENGINES, make_controller
from arash_control.control.trajectories import Sinusoid
from arash_dynamics import ConsoleModel

MS = 1_000_000
REST = np.array([0.0, math.radians(15.0), 0.0])


@pytest.fixture(scope="module")
def model():
    return ConsoleModel.load("cad")


@pytest.fixture(params=ENGINES)
def engine(request):
    return request.param


def core_with(model, engine, **kwargs):
    reports = []
    core = make_controller(
        engine,
        model=model,
        report=lambda level, key, text: reports.append((level, key, text)),
        **kwargs,
    )
    return core, reports


def at_rest(k, q=REST, state="ENABLED"):
    return Sample(k * MS, np.array(q, dtype=float), np.zeros(3), state)


def run(core, start, count, q=REST, state="ENABLED"):
    return [core.step(at_rest(k, q, state)) for k in range(start, start + count)]


def test_defaults_come_from_the_config(model, engine):
    settings = ControllerSettings.load()
    core, _ = core_with(model, engine)
    assert core.mode == settings.default_mode == "disabled"
    assert core.law.name == "idc" and core.law.gain_set == "paper"
    assert core.trajectory.name == "tracking"
    assert core.feedforward_enabled is settings.feedforward_enabled
    assert run(core, 0, 5) == [None] * 5, "disabled publishes nothing"


def test_tracking_check_report_matches_the_analytic_peaks(model, engine):
    core, _ = core_with(model, engine)
    report = core.trajectory.report
    np.testing.assert_allclose(
        report.peak_speed, [math.radians(40) * 0.5, math.radians(40) * 0.5, 0.013 * 0.5], rtol=1e-4
    )
    np.testing.assert_allclose(
        report.q_max, [math.radians(40), math.radians(55), 0.013], rtol=1e-4
    )
    assert report.horizon == pytest.approx(4 * math.pi)
    assert np.all(report.peak_effort < 0.8 * core.effort_limit)


@pytest.mark.slow
def test_every_named_trajectory_but_validation_is_accepted(model, engine):
    core, _ = core_with(model, engine)
    for name in ("tracking", "cross_validation", "excitation"):
        core.prepare_trajectory(name)
    for w in (0.3, 0.9):
        core.prepare_trajectory("cross_validation", w)
    with pytest.raises(
        TrajectoryRefused, match="trajectory 'validation' refused: .*speed of phi = 9.8696"
    ):
        core.prepare_trajectory("validation")
    with pytest.raises(
        TrajectoryRefused, match=r"speed of phi .* \(omega 12.0 rad/s\)|omega 12.0"
    ):
        core.prepare_trajectory("cross_validation", 12.0)
    with pytest.raises(ControllerError, match="unknown trajectory 'circle'"):
        core.prepare_trajectory("circle")


def test_check_trajectory_names_each_broken_limit(model, engine):
    core, _ = core_with(model, engine)
    common = dict(
        model=model,
        losses=core._losses_full,
        lower=core.lower,
        upper=core.upper,
        velocity_limit=core.velocity_limit,
        effort_limit=core.effort_limit,
        sample_period=0.005,
        max_horizon=20.0,
    )
    wide = Sinusoid(
        amplitude=[0.0, 0.0, 0.02],
        omega=[0, 0, 0.5],
        phase=[0, 0, 0],
        offset=[0, 0.3, 0.0],
        name="wide",
    )
    with pytest.raises(TrajectoryRefused, match="position of d = 0.0160"):
        check_trajectory(wide, **common)
    fast = Sinusoid(
        amplitude=[0.5, 0.0, 0.0],
        omega=[8.0, 0, 0],
        phase=[0, 0, 0],
        offset=[0, 0.3, 0.0],
        name="fast",
    )
    with pytest.raises(TrajectoryRefused, match="speed of phi = 4"):
        check_trajectory(fast, **common)
    # 3.2 rad/s (inside the speed limit) but 128 rad/s^2: about 0.64 N m on phi
    heavy = Sinusoid(
        amplitude=[0.08, 0.0, 0.0],
        omega=[40.0, 0, 0],
        phase=[0, 0, 0],
        offset=[0, 0.3, 0.0],
        name="heavy",
    )
    with pytest.raises(TrajectoryRefused, match="refused: effort of phi") as refused:
        check_trajectory(heavy, **{**common, "sample_period": 0.001})
    assert "speed" not in str(refused.value) and "position" not in str(refused.value)


def test_refused_at_construction_falls_back_and_track_requests_fail(model, engine):
    core, reports = core_with(model, engine, mode="track", trajectory="validation")
    assert core.mode == "hold" and core.trajectory is None
    assert [key for level, key, _ in reports if level == "error"] == [
        "refused",
        "refused_fallback",
    ]
    with pytest.raises(TrajectoryRefused, match="validation"):
        core.set_mode("track")
    core.set_trajectory(core.prepare_trajectory("tracking"))
    core.set_mode("track")
    assert core.mode == "track"


def test_bad_requests_are_named(model, engine):
    core, _ = core_with(model, engine)
    with pytest.raises(
        ControllerError,
        match="unknown mode 'fly': use one of disabled, gravity, hold, track, follow",
    ):
        core.set_mode("fly")
    with pytest.raises(ControllerError, match="unknown gain set 'zippy' for idc"):
        core.set_law("idc", "zippy")
    with pytest.raises(ControllerError, match="unknown control_law"):
        core.set_law("lqr")
    with pytest.raises(ControllerError, match="unknown mode"):
        make_controller(engine, model=model, mode="fly")
    with pytest.raises(ControllerError, match="follow setpoint"):
        core.set_follow_target([0.0, math.nan, 0.0], None, 0)
    assert set(MODES) == {"disabled", "gravity", "hold", "track", "follow"}


def test_gravity_mode_is_the_models_gravity_after_the_fade_in(model, engine):
    core, _ = core_with(model, engine, mode="gravity")
    efforts = run(core, 0, 400)
    rest = REST + core.position_offset  # the centre of the count (position_estimate)
    assert np.all(np.abs(efforts[0]) < 1e-12), "fade-in starts at zero"
    np.testing.assert_allclose(efforts[-1], model.gravity(rest), atol=1e-12)
    # the fade-in is monotonic (smoothstep) and over enable_fade_time (ticks of 1 ms)
    ticks = round(core.settings.enable_fade_time / 1e-3)
    d = np.array([e[2] for e in efforts[: ticks + 50]])
    assert np.all(np.diff(d[:ticks]) >= 0) and d[ticks] == pytest.approx(model.gravity(rest)[2])
    assert abs(d[ticks // 2]) < abs(d[ticks]), "it is a fade, not a step"
    assert core.segment == "gravity" and core.setpoint is None


def test_hold_holds_the_entry_pose_and_pushes_back(model, engine):
    core, _ = core_with(model, engine, mode="hold")
    run(core, 0, 300)
    np.testing.assert_allclose(core.setpoint.q, REST + core.position_offset, rtol=0, atol=1e-15)
    displaced = REST + [0.0, 0.0, 0.001]
    effort = core.step(at_rest(300, displaced))
    assert effort[2] < model.gravity(displaced + core.position_offset)[2], (
        "a displacement along +d is pushed back"
    )


def test_not_enabled_means_no_commands_and_no_progress(model, engine):
    core, _ = core_with(model, engine, mode="track")
    assert run(core, 0, 50, state="DISABLED") == [None] * 50
    assert run(core, 50, 50, state="FAULT") == [None] * 50
    first = core.step(at_rest(100))
    assert first is not None and core.segment == "move"
    np.testing.assert_allclose(core.setpoint.q, REST + core.position_offset, rtol=0, atol=1e-15)
    assert np.all(np.abs(first) < 1e-12)


def test_bad_samples_are_not_used(model, engine):
    core, reports = core_with(model, engine, mode="gravity")
    run(core, 0, 300)
    assert (
        core.step(Sample(300 * MS, np.array([0.0, np.nan, 0.0]), np.zeros(3), "ENABLED")) is None
    )
    assert not core.commanding
    assert core.step(Sample(301 * MS, REST, np.array([np.inf, 0, 0]), "ENABLED")) is None
    restarted = core.step(at_rest(302))
    assert np.all(np.abs(restarted) < 1e-12), "after a bad sample it fades in again from zero"
    assert core.step(at_rest(302)) is None, "a stamp that is not newer is skipped"
    assert core.step(at_rest(100)) is None
    keys = {key for _, key, _ in reports}
    assert {"bad_sample", "stale_sample"} <= keys


def test_a_long_gap_restarts_the_mode(model, engine):
    core, reports = core_with(model, engine, mode="gravity")
    run(core, 0, 300)
    effort = core.step(at_rest(300 + 500))  # 0.5 s later
    assert np.all(np.abs(effort) < 1e-12)
    assert any(key == "gap" for _, key, _ in reports)


def test_efforts_are_clipped_to_the_rated_limits(model, engine):
    core, reports = core_with(model, engine, mode="hold", law="idc", gain_set="tuned")
    run(core, 0, 300)
    far = REST + [0.2, 0.2, 0.01]
    effort = core.step(at_rest(300, far))
    np.testing.assert_allclose(np.abs(effort), core.effort_limit)
    assert core.saturations == 1 and any(key == "saturated" for _, key, _ in reports)


def test_track_refuses_a_start_outside_the_workspace(model, engine):
    core, _ = core_with(model, engine, mode="hold")
    outside = [0.0, math.radians(62), 0.0]
    run(core, 0, 10, q=outside)
    with pytest.raises(TrajectoryRefused, match="outside the workspace"):
        core.set_mode("track")
    assert core.mode == "hold"


def test_follow_tracks_the_stream_and_holds_when_it_goes_stale(model, engine):
    core, reports = core_with(model, engine, mode="follow", law="idc", gain_set="tuned")
    target = REST + [0.05, -0.02, 0.002]
    for k in range(1500):
        core.set_follow_target(target, None, k * MS)
        core.step(at_rest(k))
    np.testing.assert_allclose(core.setpoint.q, target, atol=1e-6)
    # rate limited: never faster than the configured fraction of the rated speed
    assert np.all(
        np.abs(core.setpoint.qd) <= core.settings.follow_velocity_fraction * core.velocity_limit
    )
    held = core.setpoint.q.copy()
    for k in range(1500, 1700):  # no new setpoint for 0.2 s (timeout 0.05 s)
        core.step(at_rest(k))
    assert any(key == "follow_stale" for _, key, _ in reports)
    np.testing.assert_allclose(core.setpoint.q, held, atol=1e-6)
    np.testing.assert_allclose(core.setpoint.qd, 0.0, atol=1e-9)
    for k in range(1700, 1710):
        core.set_follow_target(target + [0.01, 0, 0], None, k * MS)
        core.step(at_rest(k))
    assert any(key == "follow_resumed" for _, key, _ in reports)


@pytest.mark.slow
def test_follow_clamps_targets_into_the_workspace(model, engine):
    core, _ = core_with(model, engine, mode="follow")
    for k in range(6000):
        core.set_follow_target([0.0, math.radians(80), 0.05], None, k * MS)
        core.step(at_rest(k))
    assert core.setpoint.q[1] <= core.upper[1] - core.settings.follow_margin[1] + 1e-9
    assert core.setpoint.q[2] <= core.upper[2] - core.settings.follow_margin[2] + 1e-9


def test_disabled_fades_out_then_stops_commanding(model, engine):
    core, _ = core_with(model, engine, mode="gravity")
    run(core, 0, 300)
    core.set_mode("disabled")
    efforts = run(core, 300, 300)
    assert efforts[0] is not None and efforts[-1] is None
    last = max(i for i, e in enumerate(efforts) if e is not None)
    assert 190 <= last <= 200
    assert np.all(np.abs(efforts[last]) < 0.01 * np.abs(model.gravity(REST)) + 1e-9)


def test_control_config_errors_name_the_entry(tmp_path):
    from arash_dynamics.config import config_dir

    text = (config_dir() / "control.yaml").read_text()
    broken = tmp_path / "control.yaml"
    broken.write_text(text.replace("default_mode: disabled", "default_mode: sleepy"))
    with pytest.raises(ControlConfigError, match="default_mode"):
        ControllerSettings.load(broken)
    broken.write_text(text.replace("crossfade_time: 0.2", "crossfade_time: -1"))
    with pytest.raises(ControlConfigError, match="crossfade_time"):
        ControllerSettings.load(broken)
    settings = dataclasses.replace(ControllerSettings.load(), crossfade_time=0.05)
    assert settings.crossfade_time == 0.05


@pytest.mark.parametrize(
    "old, new, named",
    [
        # issue 26 item 7: more than the whole rating, or more than the identified loss
        ("velocity_fraction: 0.25", "velocity_fraction: 2.5", "move.velocity_fraction"),
        ("velocity_fraction: 0.5 ", "velocity_fraction: 5.0 ", "follow.velocity_fraction"),
        ("velocity_fraction: 1.0", "velocity_fraction: 1.5", "trajectory_check.velocity_fraction"),
        ("effort_fraction: 0.8", "effort_fraction: 8.0", "trajectory_check.effort_fraction"),
    ],
)
def test_control_config_beyond_the_rating_is_refused(tmp_path, old, new, named):
    from arash_dynamics.config import config_dir

    text = (config_dir() / "control.yaml").read_text()
    assert text.count(old) == 1, old
    broken = tmp_path / "control.yaml"
    broken.write_text(text.replace(old, new))
    with pytest.raises(ControlConfigError, match=named):
        ControllerSettings.load(broken)


def test_a_feed_forward_of_more_than_the_identified_loss_is_refused(model, tmp_path):
    """The same rule (arash_dynamics.config.check_loss_factor) as the coupling's feed-forward."""
    from arash_dynamics.config import config_dir

    text = (config_dir() / "control.yaml").read_text()
    assert text.count("  viscous: 1.0\n") == 1
    broken = tmp_path / "control.yaml"
    broken.write_text(text.replace("  viscous: 1.0\n", "  viscous: 500.0\n"))
    settings = ControllerSettings.load(broken)
    with pytest.raises(ControlConfigError, match="viscous.*at most 1"):
        settings.joint_loss_feedforward(model.joint_losses)
    with pytest.raises(ControlConfigError, match="coulomb.*at most 1"):
        JointLossFeedForward.from_losses(
            model.joint_losses, velocity_epsilon=[1, 1, 1], coulomb=1.01
        )


@pytest.mark.slow
def test_trajectory_time_counts_board_ticks_where_the_sample_has_them(model, engine):
    """A driver sample's tick_time_ns drives the trajectory: across an emulator stall (stamp
    jumps, world and tick count paused) the setpoint moves one tick, as if nothing happened; a
    sample with only a stamp (measured_js over DDS) moves the setpoint with the stamp."""
    from types import SimpleNamespace

    def sample(stamp_ms, tick_ms):
        return SimpleNamespace(
            stamp_ns=stamp_ms * MS,
            tick_time_ns=tick_ms * MS,
            position=REST.copy(),
            velocity=np.zeros(3),
            operating_state="ENABLED",
        )

    stalled, steady, stamped = (core_with(model, engine, mode="track")[0] for _ in range(3))
    for k in range(400):
        for core in (stalled, steady):
            core.step(sample(k, k))
        stamped.step(at_rest(k))
    stall_ms = 85
    stalled.step(sample(400 + stall_ms, 400))
    steady.step(sample(400, 400))
    stamped.step(at_rest(400 + stall_ms))
    np.testing.assert_allclose(stalled.setpoint.q, steady.setpoint.q, rtol=0, atol=1e-15)
    assert np.max(np.abs(stamped.setpoint.q - steady.setpoint.q)) > 1e-4, (
        "the stamp route moves on by 85 ms"
    )
