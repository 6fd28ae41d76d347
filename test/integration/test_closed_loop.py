"""Closed loop, deterministic and in-process: emulated plant + board timing + controller.

Real parts: the emulator's physics (arash_driver.plant's native plant, identified truth with
friction and elasticity unless switched off; test_plant.py holds it to its Python oracle
ConsolePlant), the driver's velocity filter, the controller on the Pinocchio model: the native
one (what the console runs; run_case's default) and, where a test builds the controller itself,
also the Python ControllerCore (the oracle; fixture ``engine``). Figures of the CAD-vs-identified
runs are a regression fixture (test/data/closed_loop_figures.json); regenerate it with
ARASH_UPDATE_FIXTURES=1.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np
import pytest
from support import DATA

from arash_control.control.controller_config import ControllerSettings, Sample, TrajectoryRefused
from arash_control.reference.engines import ENGINES, make_controller
from arash_control.tools.simulate import ClosedLoop, PlantWithModel, run_case
from arash_driver.plant import PlantOptions, native_plant
from arash_dynamics import ConsoleModel

FIXTURE = DATA / "closed_loop_figures.json"
UPDATE = os.environ.get("ARASH_UPDATE_FIXTURES") == "1"
PERIOD_S = 4 * math.pi  # tracking at 0.5 rad/s

#: Largest tick-to-tick effort change in the 0.3 s after a mode switch [N m, N m, N]: the stated
#: bound for "bumpless" (with crossfade_time = 0.2 s; an instant switch breaks it by > 10x).
BUMP_BOUND = np.array([0.01, 0.01, 0.01])


@pytest.fixture(scope="module")
def models():
    return {name: ConsoleModel.load(name) for name in ("cad", "identified")}


def emulated(models, options: PlantOptions = PlantOptions(), **kwargs) -> PlantWithModel:
    """The emulated console (the emulator's native plant) on the identified truth."""
    truth = models["identified"]
    return PlantWithModel(native_plant(options, model=truth, **kwargs), truth)


@pytest.fixture(params=ENGINES)
def engine(request):
    """The controller implementation: native (the console's) and python (the oracle)."""
    return request.param


def tracking_window(result):
    mask = result.window("tracking")
    assert mask.sum() * 1e-3 >= PERIOD_S, "the run must cover one full period of tracking"
    return mask


@pytest.mark.slow
def test_effort_of_sample_k_is_in_force_from_tick_k_plus_1(models, engine):
    core = make_controller(engine, model=models["cad"], mode="gravity")
    plant = emulated(models)
    result = ClosedLoop(controller=core, plant=plant).run(0.05)
    commanded = result.effort_command
    assert np.isfinite(commanded).all()
    assert not result.effort_applied[0].any(), "nothing is in force before the first command"
    for k in range(len(commanded) - 1):
        np.testing.assert_allclose(
            result.effort_applied[k + 1], plant.realised_effort(commanded[k])
        )
    # the fade-in starts from zero: no step when the controller starts commanding
    assert np.all(np.abs(commanded[0]) < 1e-9)


@pytest.mark.slow
def test_exact_model_without_friction_tracks_to_the_quantisation_floor():
    """IDC, controller model = plant truth, no losses: with counts and DAC quantised the error
    is the counts' (up to one count with the count's edge, half with its centre), < 1 um with
    both off."""
    result, core = run_case(law="idc", gains="tuned", controller_params="identified", losses=False)
    peak, rms = result.tip_error(tracking_window(result))
    edge, _ = run_case(
        law="idc",
        gains="tuned",
        controller_params="identified",
        losses=False,
        position_estimate="count_edge",
    )
    peak_edge, rms_edge = edge.tip_error(tracking_window(edge))
    assert peak_edge < 12.0, f"max tip error {peak_edge:.2f} um at the count's edge"
    # the truncating encoder: the centre of the count halves the worst error, and the mean
    # error goes (RMS well under half)
    assert peak < 0.7 * peak_edge, (peak, peak_edge)
    assert rms < 0.4 * rms_edge, (rms, rms_edge)
    exact, _ = run_case(
        law="idc",
        gains="tuned",
        controller_params="identified",
        losses=False,
        count_quantisation=False,
        dac_quantisation=False,
    )
    peak_exact, rms_exact = exact.tip_error(tracking_window(exact))
    assert peak_exact < 1.0, f"max tip error {peak_exact:.3f} um without quantisation"
    print(
        f"exact model: {peak:.2f} um max, {rms:.2f} um rms quantised (count's edge: {peak_edge:.2f},"
        f" {rms_edge:.2f}); {peak_exact:.3f} / {rms_exact:.3f} um unquantised"
    )


@pytest.mark.slow
def test_paper_gains_leave_the_d_axis_unstable_without_friction():
    """Kv_d = 0.125 against Kp_d = 325 with ~1.5 ms of delay (plus the velocity filter's lag):
    the d loop has negative damping (Kv - Kp * delay < 0); only the end stops bound it."""

    def d_error(result):
        mask = result.window(
            "tracking"
        )  # after the start-up move (the fade-in lets a frictionless d axis drop)
        assert mask.sum() > 1000
        return np.abs(result.q_true[mask, 2] - result.q_desired[mask, 2])

    paper, _ = run_case(
        law="idc", gains="paper", controller_params="identified", losses=False, duration=3.0
    )
    assert np.max(d_error(paper)) > 5e-3, "the d axis should oscillate over millimetres"
    stiff, _ = run_case(
        law="idc", gains="stiff_pd", controller_params="identified", losses=False, duration=3.0
    )
    assert np.max(d_error(stiff)) < 2e-5


CASES = [
    ("idc", "paper", False),
    ("idc", "tuned", True),
    ("slotine_li", "paper", True),
    ("slotine_li", "tuned", True),
]


@pytest.mark.parametrize("law, gains, feedforward", CASES)
@pytest.mark.slow
def test_cad_model_on_identified_console_with_friction_regression(law, gains, feedforward):
    result, core = run_case(law=law, gains=gains, feedforward=feedforward)
    peak, rms = result.tip_error(tracking_window(result))
    key = f"{law}/{gains}/ff={'on' if feedforward else 'off'}"
    print(f"{key}: max {peak:.2f} um, rms {rms:.2f} um, saturated {core.saturations}")
    figures = json.loads(FIXTURE.read_text()) if FIXTURE.exists() else {}
    if UPDATE:
        figures[key] = {"max_um": round(peak, 3), "rms_um": round(rms, 3)}
        FIXTURE.write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n")
    assert key in figures, f"no recorded figure for {key}: run with ARASH_UPDATE_FIXTURES=1"
    expected = figures[key]
    assert peak == pytest.approx(expected["max_um"], rel=0.1, abs=0.5)
    assert rms == pytest.approx(expected["rms_um"], rel=0.1, abs=0.5)
    if gains == "tuned":
        assert peak <= 25.0, "the tuned gain sets must reach the 25 um target"


def mode_sequence_steps(models, crossfade_time, engine):
    settings = dataclasses.replace(ControllerSettings.load(), crossfade_time=crossfade_time)
    core = make_controller(
        engine, model=models["cad"], settings=settings, mode="gravity", friction_feedforward=True
    )
    loop = ClosedLoop(controller=core, plant=emulated(models))
    steps = {}
    for mode, duration in (
        ("gravity", 1.0),
        ("hold", 1.0),
        ("track", 1.0),
        ("hold", 1.0),
        ("gravity", 1.0),
        ("disabled", 0.5),
    ):
        core.set_mode(mode)
        result = loop.run(duration)
        effort = np.nan_to_num(result.effort_command[:300], nan=0.0)
        steps[f"{len(steps)}:{mode}"] = np.abs(np.diff(effort, axis=0)).max(axis=0)
    return steps, core


@pytest.mark.slow
def test_mode_switches_are_bumpless(models, engine):
    steps, core = mode_sequence_steps(models, crossfade_time=0.2, engine=engine)
    # The first entry starts commanding from zero (the console just enabled): a short fade-in over
    # enable_fade_time, so its per-tick step is at most the smoothstep's peak slope (1.5 / ticks)
    # times the effort it reaches; every later switch is a cross-fade bounded by BUMP_BOUND.
    first = steps.pop("0:gravity")
    ticks = round(core.settings.enable_fade_time / 1e-3)
    reached = np.abs(core.model.gravity(emulated(models).q)) + 0.3  # gravity + feed-forward
    assert np.all(first <= 1.5 * reached / ticks), f"fade-in step {first}"
    for name, step in steps.items():
        assert np.all(step <= BUMP_BOUND), (
            f"switch to {name}: effort step {step} exceeds {BUMP_BOUND}"
        )
    assert not core.commanding, "disabled ends commanding after its fade-out"
    # the same sequence switched instantly does step: the test can tell
    instant, _ = mode_sequence_steps(models, crossfade_time=0.001, engine=engine)
    assert max(float((step / BUMP_BOUND).max()) for step in instant.values()) > 10.0


@pytest.mark.slow
def test_a_trajectory_beyond_the_limits_is_refused_and_the_console_holds(models, engine):
    reports = []
    core = make_controller(
        engine,
        model=models["cad"],
        mode="track",
        trajectory="validation",
        report=lambda level, key, text: reports.append((level, text)),
    )
    assert core.mode == "hold" and core.trajectory is None
    assert "speed of phi" in core.trajectory_error and "effort" in core.trajectory_error
    assert any(level == "error" and "refused" in text for level, text in reports)
    plant = emulated(models)
    start_tip = plant.model.tip_position(plant.q)
    ClosedLoop(controller=core, plant=plant).run(1.0)
    assert np.linalg.norm(plant.model.tip_position(plant.q) - start_tip) < 100e-6
    with pytest.raises(TrajectoryRefused, match="validation"):
        core.set_mode("track")


def test_a_start_outside_the_workspace_falls_back_to_hold(models, engine):
    reports = []
    core = make_controller(
        engine,
        model=models["cad"],
        mode="track",
        report=lambda level, key, text: reports.append(text),
    )
    plant = emulated(models, initial_pose=[0.0, math.radians(62.0), 0.0])  # psi past 60 deg
    result = ClosedLoop(controller=core, plant=plant).run(0.5)
    assert core.mode == "hold"
    assert any("outside the workspace" in text for text in reports)
    assert "move" not in result.segment


@pytest.mark.slow
def test_nan_and_stale_measurements_stop_commanding_and_resume_smoothly(models, engine):
    # Tuned gains: the paper's (Kp_d M_d ~ 22 N/m) cannot overcome the d axis' Coulomb friction
    # (0.28 N) within a millimetre, so with them the error after the restart is wherever the
    # friction happens to stick the instrument, not a property of the restart.
    core = make_controller(
        engine, model=models["cad"], mode="hold", friction_feedforward=True, gain_set="tuned"
    )
    plant = emulated(models)

    def corrupt(k, sample):
        if 1500 <= k < 1510:
            return Sample(
                sample.stamp_ns, np.full(3, np.nan), sample.velocity, sample.operating_state
            )
        if 2500 <= k < 2510:  # the stamp of tick 2499 again: not newer
            return Sample(
                2499 * 1_000_000, sample.position, sample.velocity, sample.operating_state
            )
        return sample

    result = ClosedLoop(controller=core, plant=plant, sample_hook=corrupt).run(3.0)
    commanded = np.isfinite(result.effort_command[:, 0])
    assert commanded[1000:1500].all()
    assert not commanded[1500:1510].any(), "a NaN measurement must not be commanded on"
    assert not commanded[2500:2510].any(), "a stale measurement must not be commanded on"
    assert commanded[2510:].all()
    # zero torque while not commanding (the tick after), then a fade-in from zero
    assert not result.effort_applied[1501:1511].any()
    assert np.abs(result.effort_command[1510]).max() < 1e-9
    tip_error = result.tip_error_um[1510:]
    assert np.nanmax(tip_error) < 300.0


@pytest.mark.slow
def test_nothing_runs_ahead_before_the_console_is_enabled(models, engine):
    core = make_controller(engine, model=models["cad"], mode="track")
    plant = emulated(models)
    loop = ClosedLoop(
        controller=core,
        plant=plant,
        operating_state=lambda t: "ENABLED" if t >= 1.0 else "DISABLED",
    )
    result = loop.run(1.5)
    enabled = int(np.argmax(result.time >= 1.0))
    assert np.isnan(result.effort_command[:enabled]).all()
    assert result.segment[enabled] == "move"
    # the move starts where the console is (its measured position at enable)
    np.testing.assert_allclose(
        result.q_desired[enabled], result.q_measured[enabled] + core.position_offset, atol=1e-12
    )


@pytest.mark.slow
def test_the_native_and_the_python_controller_close_the_same_loop():
    """Each engine closing its own loop (no quantisation, so a last-bit difference cannot flip a
    DAC code or an encoder count and grow): the same efforts and states to 1e-9 over the move and
    a period of tracking (the step-by-step comparison is test_native_controller.py)."""
    runs = {
        engine: run_case(
            law="idc",
            gains="tuned",
            feedforward=True,
            engine=engine,
            duration=3.0,
            count_quantisation=False,
            dac_quantisation=False,
        )[0]
        for engine in ENGINES
    }
    native, python = runs["native"], runs["python"]
    assert native.segment == python.segment
    np.testing.assert_allclose(native.effort_command, python.effort_command, rtol=0, atol=1e-9)
    np.testing.assert_allclose(native.q_true, python.q_true, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", [6, 8])
def test_a_console_that_is_not_its_model_keeps_the_micrometres_at_reversals(seed):
    """Issue 22: consoles drawn by emulator.perturbation (masses within 8 %, joint losses within
    20 %); seed 8's Coulomb friction is 12 % under the model's on psi and d, seed 6's 20 % under
    on psi and 19 % over on d. IDC tuned with the feed-forward, nominal model, one period of
    tracking after the start-up move (both reversals of d). Without the Coulomb adaptation (today's
    controller) every reversal of d costs 45-57 um; with it the tip stays within the issue's
    25 um max and 5 um RMS, and what it learned is the console's Coulomb error (within 5 % of the
    model's Fc on psi, 2 % on d)."""
    from arash_control.tools.robustness import console, tracking_figures

    truth, drawn = console(seed)
    limit = 25.0
    fixed = tracking_figures(truth, ("idc", "tuned", False), seconds=PERIOD_S + 0.5)
    adaptive = tracking_figures(truth, ("idc", "tuned", True), seconds=PERIOD_S + 0.5)
    print(f"seed {seed}: fixed {fixed}; adaptive {adaptive}")
    assert fixed.reversal_max_um > 1.6 * limit, "this console must be a hard one for today's law"
    assert adaptive.seconds >= PERIOD_S
    assert adaptive.max_um <= limit and adaptive.reversal_max_um <= limit, adaptive
    assert adaptive.rms_um <= 5.0, adaptive
    nominal = ConsoleModel.load("cad").joint_losses.coulomb
    error = np.array(drawn["joint_losses"]["coulomb"]) - nominal
    off = np.abs(np.array(adaptive.learned) - error)[1:] / nominal[1:]
    # psi's estimate is biased by about -2 % (its coarse encoder, 0.63 mrad per count), d's < 1 %
    assert np.all(off <= [0.05, 0.02]), f"learned {adaptive.learned}, the console's error {error}"


class _Watch:
    """A controller wrapper that keeps its Coulomb correction after every step."""

    def __init__(self, core):
        self.core = core
        self.corrections: list[np.ndarray] = []

    @property
    def setpoint(self):
        return self.core.setpoint

    @property
    def segment(self):
        return self.core.segment

    def step(self, sample):
        effort = self.core.step(sample)
        self.corrections.append(np.array(self.core.coulomb_correction, dtype=float))
        return effort


def test_a_learned_coulomb_correction_moves_out_of_the_integral_without_a_bump(engine):
    """At the sample where the adaptation takes the integral's share into the feed-forward (0.03 N
    on d for console seed 8) the effort does not step: the tick-to-tick change there is that of
    the samples around it, not the 0.03-0.07 N that moving it without the integral would give."""
    from arash_control.tools.robustness import console

    truth, _ = console(8)
    core = make_controller(
        engine,
        model=ConsoleModel.load("cad"),
        mode="track",
        law="idc",
        gain_set="tuned",
        friction_feedforward=True,
    )
    watch = _Watch(core)
    plant = PlantWithModel(native_plant(PlantOptions(), model=truth), truth)
    result = ClosedLoop(controller=watch, plant=plant).run(1.6)  # the move's reversal: 0.67 s
    corrections = np.array(watch.corrections)
    (changed,) = np.nonzero(np.diff(corrections[:, 2]) != 0)
    assert len(changed) >= 1, "the move's reversal of d must be learned"
    k = int(changed[0]) + 1  # the sample whose step learned
    moved = np.abs(corrections[k] - corrections[k - 1])
    assert moved[2] > 0.02, moved
    steps = np.abs(np.diff(result.effort_command, axis=0))
    around = np.max(steps[k - 20 : k + 20], axis=0)
    print(f"learned at t = {k * 1e-3:.3f} s: moved {moved}, step {steps[k - 1]}, around {around}")
    assert np.all(steps[k - 1] <= np.maximum(around, 1e-12)) and steps[k - 1][2] < 2e-3
