"""The native controller (C++) against the Python ControllerCore, its oracle.

Both are fed the same samples (closed loops on the emulator's plant, arash_driver.plant's native
one, driven by one of the two) and the same requests between samples. After every sample and request
they must agree: effort (or no effort), setpoint (q, qd, qdd), segment, mode, status, commanding,
saturation count, and the reports (level, key, text).

Tolerance: TOL = 1e-9 (N m, N; rad, m and their rates) on every number. The two evaluate the same
formulas in IEEE double in the same order, but not bit for bit: M, C, g come from two builds of
Pinocchio (the pin wheel's Python binding and our C++ build), numpy's matmul (BLAS) and its SIMD
sin/cos/tanh differ from the C++ loops and glibc by an ulp or so; the integral and follow filter
carry such differences from step to step. Measured, the largest difference is ~1e-13 (printed by
each test); a wrong term, weight, tick or branch shows up as 1e-6 or more (the self-test below
changes one gain by 1 % and fails by orders of magnitude). Discrete outcomes (None or effort,
segments, reports) must be equal.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest

from arash_control.reference.controller import ControllerCore
from arash_control.control.controller_config import (
    ControllerError,
    ControllerSettings,
    PreparedTrajectory,
    Sample,
)
from arash_control.control.controller import NativeController
from arash_control.tools.simulate import ClosedLoop, PlantWithModel
from arash_control.control.trajectories import Sinusoid
from arash_driver.plant import Perturbation, PlantOptions, native_plant
from arash_dynamics import ConsoleModel

TOL = 1e-9
MS = 1_000_000
REPORT_TEXT_LIMIT = 240  # the native Report keeps 240 characters, a longer text ends in "..."


@pytest.fixture(scope="module")
def model():
    return ConsoleModel.load("cad")


def normalised(text: str) -> str:
    """A Python report text as the native controller writes it: numpy 2 prints the scalars of a
    ``list(array)`` as ``np.float64(x)`` (the bad_sample text), the native one as ``x``; long texts
    are cut at 240 characters."""
    text = re.sub(r"np\.float64\(([^()]*)\)", r"\1", text)
    return text if len(text) <= REPORT_TEXT_LIMIT else text[: REPORT_TEXT_LIMIT - 3] + "..."


def largest_difference(pairs) -> float:
    """max |a - b| over the entries of the pairs of arrays (of one shape each), in plain floats
    (numpy's per-call cost on arrays of three was most of a comparison); NaN if any is NaN."""
    worst = 0.0
    for a, b in pairs:
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        assert a.shape == b.shape, (a, b)
        for x, y in zip(a.ravel().tolist(), b.ravel().tolist()):
            d = abs(x - y)
            if d != d:
                return d
            if d > worst:
                worst = d
    return worst


class Where:
    """Where a comparison runs, for its assertion messages: formatted only when one fails (the
    follow stream's requests come every sample, their arguments arrays)."""

    def __init__(self, text: str, *args):
        self.text, self.args = text, args

    def __str__(self) -> str:
        return self.text.format(*self.args)


class Twin:
    """The oracle (ControllerCore) and the native controller side by side; ``drive`` says whose
    effort goes to the plant. Duck-types the controller ClosedLoop expects."""

    def __init__(self, model, *, drive: str = "oracle", native_settings=None, **kwargs):
        self.oracle_reports: list[tuple[str, str, str]] = []
        self.native_reports: list[tuple[str, str, str]] = []
        self.oracle = ControllerCore(
            model=model, report=lambda *r: self.oracle_reports.append(r), **kwargs
        )
        native_kwargs = dict(kwargs)
        if native_settings is not None:
            native_kwargs["settings"] = native_settings
        self.native = NativeController(
            model=model, report=lambda *r: self.native_reports.append(r), **native_kwargs
        )
        self.drive = drive
        self.steps = 0
        self.commanded = 0
        self.worst_effort = 0.0
        self.worst_setpoint = 0.0
        self.segments: Counter[str] = Counter()
        self.report_keys: Counter[str] = Counter()
        self.compare("construction")

    # ClosedLoop's view: the driving controller
    @property
    def _driver(self):
        return self.oracle if self.drive == "oracle" else self.native

    @property
    def setpoint(self):
        return self._driver.setpoint

    @property
    def segment(self):
        return self._driver.segment

    def compare(self, where: str | Where) -> None:
        o, n = self.oracle, self.native
        for name in (
            "mode",
            "commanding",
            "status",
            "segment",
            "saturations",
            "feedforward_enabled",
            "trajectory_error",
        ):
            assert getattr(n, name) == getattr(o, name), (
                f"{where}: {name} native {getattr(n, name)!r} != oracle {getattr(o, name)!r}"
            )
        assert (n.law.name, n.law.gain_set) == (o.law.name, o.law.gain_set), where
        assert (n.trajectory is None) == (o.trajectory is None), where
        n_setpoint, o_setpoint = n.setpoint, o.setpoint
        if o_setpoint is None or n_setpoint is None:
            assert o_setpoint is None and n_setpoint is None, (
                f"{where}: setpoint {n_setpoint} vs oracle {o_setpoint}"
            )
        else:
            assert len(n_setpoint) == len(o_setpoint), where
            diff = largest_difference(zip(n_setpoint, o_setpoint))
            self.worst_setpoint = max(self.worst_setpoint, diff)
            assert diff <= TOL, (
                f"{where}: setpoint differs by {diff:.3g}: native {n_setpoint} oracle {o_setpoint}"
            )
        n_learned, o_learned = n.coulomb_correction, o.coulomb_correction
        learned = largest_difference([(n_learned, o_learned)])
        assert learned <= TOL, f"{where}: Coulomb correction native {n_learned} oracle {o_learned}"
        expected = [(level, key, normalised(text)) for level, key, text in self.oracle_reports]
        assert self.native_reports == expected, f"{where}: reports differ"
        self.report_keys.update(key for _, key, _ in expected)
        self.oracle_reports.clear()
        self.native_reports.clear()

    def request(self, method: str, *args, refused: bool = False):
        """Call ``method`` on both; both must raise the same (type, message) or neither, and
        they must raise exactly when ``refused``."""
        outcomes = []
        for core in (self.oracle, self.native):
            try:
                getattr(core, method)(*args)
                outcomes.append(None)
            except ControllerError as exc:
                outcomes.append((type(exc).__name__, str(exc)))
        assert outcomes[0] == outcomes[1], (
            f"{method}{args}: oracle {outcomes[0]} native {outcomes[1]}"
        )
        assert (outcomes[0] is not None) == refused, f"{method}{args}: {outcomes[0]}"
        self.compare(Where("after {}{}", method, args))
        return outcomes[0]

    def set_trajectory(self, name: str, omega: float | None = None) -> None:
        prepared = self.oracle.prepare_trajectory(name, omega)
        self.request("set_trajectory", prepared)

    def step(self, sample):
        expected = self.oracle.step(sample)
        got = self.native.step(sample)
        where = Where("sample {} (stamp {})", self.steps, sample.stamp_ns)
        assert (got is None) == (expected is None), f"{where}: native {got} oracle {expected}"
        if expected is not None:
            diff = largest_difference([(got, expected)])
            self.worst_effort = max(self.worst_effort, diff)
            assert diff <= TOL, (
                f"{where}: effort differs by {diff:.3g}: native {got} oracle {expected}"
            )
            self.commanded += 1
        self.compare(where)
        self.segments[self.oracle.segment] += 1
        self.steps += 1
        return expected if self.drive == "oracle" else got

    def summary(self) -> str:
        return (
            f"{self.steps} samples ({self.commanded} commanded), max |effort diff| {self.worst_effort:.2e}, "
            f"max |setpoint diff| {self.worst_setpoint:.2e}; segments {dict(self.segments)}; "
            f"reports {dict(self.report_keys)}"
        )


class Stream:
    """A follow stream that the sample hook feeds while it is on."""

    def __init__(self, twin: Twin, target, velocity=None):
        self.twin, self.target, self.velocity, self.on = (
            twin,
            np.asarray(target, dtype=float),
            velocity,
            False,
        )

    def __call__(self, k: int, sample):
        if self.on:
            self.twin.request("set_follow_target", self.target, self.velocity, sample.stamp_ns)
        return sample


def emulated(options: PlantOptions = PlantOptions(), **kwargs) -> PlantWithModel:
    """The emulated console: the emulator's native plant (test_plant.py holds it to its Python
    oracle ConsolePlant; which of the two plays the console does not matter here)."""
    truth = ConsoleModel.load(options.truth_params)
    return PlantWithModel(native_plant(options, model=truth, **kwargs), truth)


def loop_for(twin: Twin, **kwargs) -> ClosedLoop:
    return ClosedLoop(
        controller=twin,
        plant=emulated(kwargs.pop("options", PlantOptions()), **kwargs.pop("plant", {})),
        **kwargs,
    )


@pytest.mark.parametrize("drive", ["oracle", "native"])
@pytest.mark.slow
def test_mode_tour_with_switches_mid_run_agrees(model, drive):
    """Every mode, law and trajectory switch mid-run (cross-fades, nested ones), the Fourier
    series, feed-forward on/off, follow with a stream that goes stale and resumes, disabled's
    fade to zero and a restart; either controller closing the loop."""
    twin = Twin(
        model, drive=drive, mode="gravity", law="idc", gain_set="tuned", friction_feedforward=True
    )
    stream = Stream(twin, emulated().q + [0.05, -0.03, 0.002])
    # CAD truth: gravity mode then holds the console roughly still (with the identified masses
    # it falls, and the move to the trajectory is rightly refused by both).
    loop = loop_for(twin, sample_hook=stream, options=PlantOptions(truth_params="cad"))
    loop.run(0.3)
    twin.request("set_mode", "hold")
    loop.run(0.3)
    twin.request("set_mode", "track")
    loop.run(1.6)
    twin.request("set_law", "slotine_li", "tuned")
    loop.run(0.5)
    twin.set_trajectory("excitation")
    loop.run(1.4)
    twin.request("set_friction_feedforward", False)  # three fades nested within 0.2 s
    loop.run(0.05)
    twin.request("set_law", "idc", "paper")
    loop.run(0.05)
    twin.set_trajectory("cross_validation", 0.9)
    loop.run(2.6)
    twin.request("set_law", "idc", "stiff_pd")
    twin.request("set_mode", "follow")
    stream.on = True
    loop.run(0.6)
    stream.on = False  # stale after 50 ms: hold
    loop.run(0.3)
    stream.target = stream.target + [-0.02, 0.01, -0.001]
    stream.on = True  # resumed
    loop.run(0.4)
    twin.request("set_mode", "gravity")
    loop.run(0.3)
    twin.request("set_mode", "disabled")
    loop.run(0.3)
    twin.request("set_friction_feedforward", True)
    twin.request("set_mode", "gravity")
    loop.run(0.2)
    print(twin.summary())
    for segment in (
        "gravity",
        "stop",
        "hold",
        "move",
        "tracking",
        "excitation",
        "cross_validation",
        "follow",
        "fade to zero",
    ):
        assert twin.segments[segment] > 0, f"the tour never played {segment!r}"
    assert {"follow_stale", "follow_resumed"} <= set(twin.report_keys)


@pytest.mark.slow
def test_every_gain_set_with_and_without_feedforward_in_every_law_mode(model):
    twin = Twin(model, mode="track", law="idc", gain_set="paper")
    stream = Stream(twin, emulated().q + [0.03, 0.02, -0.001])
    loop = loop_for(twin, sample_hook=stream)
    loop.run(1.2)
    combos = [
        (law, gains, ff)
        for law, sets in (
            ("idc", ("paper", "stiff_pd", "tuned")),
            ("slotine_li", ("paper", "tuned")),
        )
        for gains in sets
        for ff in (False, True)
    ]
    for mode in ("track", "follow", "hold"):
        twin.request("set_mode", mode)
        stream.on = mode == "follow"
        for law, gains, ff in combos:
            twin.request("set_law", law, gains)
            twin.request("set_friction_feedforward", ff)
            loop.run(0.25)
    print(twin.summary())
    assert twin.commanded > 0.95 * twin.steps


@pytest.mark.slow
def test_bad_stale_gapped_and_disabled_samples_agree(model):
    """NaN samples, stamps that are not newer, a gap over max_sample_gap, DISABLED and FAULT
    periods, an emulator stall (stamp jumps, tick time does not), in hold and track."""
    twin = Twin(model, mode="hold", law="idc", gain_set="tuned", friction_feedforward=True)
    offset = {"ns": 0}

    def corrupt(k, sample):
        stamp = sample.stamp_ns + offset["ns"]
        tick = k * MS  # the driver's tick-counted time
        if k == 800:
            offset["ns"] += 150 * MS  # a 0.15 s gap (> max_sample_gap)
            stamp += 150 * MS
            tick += 150 * MS
        if k >= 800:
            tick += 150 * MS
        if k == 2300:
            offset["ns"] += 85 * MS  # a stall: the stamp jumps, the tick count does not
            stamp += 85 * MS
        position = sample.position
        if 300 <= k < 305:
            position = np.array([0.0, np.nan, 0.0])
        if k == 310:
            position = np.array([np.inf, 0.0, 0.0])
        velocity = sample.velocity if k != 320 else np.array([0.0, 0.0, -np.inf])
        if 500 <= k < 505:
            stamp = 499 * MS  # not newer than the previous
        return SimpleNamespace(
            stamp_ns=stamp,
            tick_time_ns=tick,
            position=position,
            velocity=velocity,
            operating_state=sample.operating_state,
        )

    def state(t):
        if 1.0 <= t < 1.1:
            return "DISABLED"
        if 1.3 <= t < 1.32:
            return "FAULT"
        return "ENABLED"

    loop = loop_for(twin, sample_hook=corrupt, operating_state=state)
    loop.run(2.0)
    twin.request("set_mode", "track")
    loop.run(1.0)
    twin.request("stop", "a malformed measured_js")
    loop.run(0.3)
    print(twin.summary())
    assert {"bad_sample", "stale_sample", "gap", "not_enabled"} <= set(twin.report_keys)


@pytest.mark.slow
def test_follow_without_any_stream_holds_and_reports_it_missing(model):
    twin = Twin(model, mode="follow", law="slotine_li", gain_set="tuned")
    loop_for(twin).run(0.4)
    print(twin.summary())
    assert twin.report_keys["follow_stale"] == 1


@pytest.mark.slow
def test_refused_start_up_moves_fall_back_alike(model):
    # 1. from outside the workspace: refused at the first enabled sample, fallback hold (tuned
    #    gains hold it there; with the paper's it sags back inside and track is then allowed)
    twin = Twin(model, mode="track", gain_set="tuned")
    loop_for(twin, plant={"initial_pose": [0.0, math.radians(62.0), 0.0]}).run(0.4)
    assert twin.oracle.mode == "hold" and twin.report_keys["refused"] == 1
    outcome = twin.request("set_mode", "track", refused=True)
    assert outcome[0] == "TrajectoryRefused" and "outside the workspace" in outcome[1]

    # 2. moving fast when the console becomes enabled (pushed while the amplifiers are off)
    twin = Twin(model, mode="track", law="idc", gain_set="tuned")
    loop = loop_for(
        twin,
        operating_state=lambda t: "ENABLED" if t >= 0.3 else "DISABLED",
        external=lambda t: np.array([0.06, 0.0, 0.0]) if t < 0.3 else np.zeros(3),
    )
    loop.run(0.8)
    assert twin.oracle.mode == "hold"
    refusals = twin.report_keys["refused"]
    assert refusals == 1

    # 3. a move whose effort breaks the check (a tight effort fraction; the trajectory itself is
    #    given already checked), refused at entry after enabling, and refused on request
    settings = dataclasses.replace(ControllerSettings.load(), check_effort_fraction=0.1)
    twin = Twin(
        model, settings=settings, mode="disabled"
    )  # the default trajectory is refused at construction
    assert twin.oracle.trajectory is None and twin.report_keys["refused"] == 1
    tracking = ControllerCore(model=model, mode="disabled").trajectory
    twin.request("set_trajectory", tracking)
    loop = loop_for(twin, operating_state=lambda t: "ENABLED" if t >= 0.2 else "DISABLED")
    twin.request("set_mode", "track")  # not enabled yet: no move to check
    loop.run(0.5)
    assert twin.oracle.mode == "hold" and twin.report_keys["refused"] == 2
    outcome = twin.request("set_mode", "track", refused=True)
    assert outcome[0] == "TrajectoryRefused" and "effort of d" in outcome[1]
    print(twin.summary())


@pytest.mark.slow
def test_a_trajectory_that_ends_stops_and_holds_alike(model):
    short = Sinusoid(
        amplitude=[0.1, 0.05, 0.002],
        omega=[1.0, 2.0, 1.5],
        phase=[0.3, 0.0, 1.0],
        offset=[0.0, 0.3, 0.001],
        duration=1.3,
        name="short",
    )
    prepared = PreparedTrajectory(name="short", omega=None, trajectory=short, report=None)
    twin = Twin(model, mode="hold", law="slotine_li", gain_set="tuned", friction_feedforward=True)
    loop = loop_for(twin)
    loop.run(0.3)
    twin.request("set_trajectory", prepared)
    twin.request("set_mode", "track")
    loop.run(3.5)
    print(twin.summary())
    assert twin.segments["short"] > 1000 and twin.segments["stop then hold"] > 500


@pytest.mark.slow
def test_nested_cross_fades_agree_up_to_the_native_depth(model):
    """Python nests fades without bound; the native controller keeps 16 at once: a new request
    every sample within one cross-fade agrees up to there; past it the oldest fade ends early
    (reported as blend_depth), with bounded, finite efforts."""
    twin = Twin(model, mode="hold", law="idc", gain_set="tuned")
    loop = loop_for(twin)
    loop.run(0.3)
    sets = ("paper", "stiff_pd", "tuned")
    for i in range(15):
        twin.request("set_law", "idc", sets[i % 3])
        loop.run(0.001)
    loop.run(0.3)
    assert "blend_depth" not in twin.report_keys
    native = NativeController(
        model=model,
        mode="hold",
        law="idc",
        gain_set="tuned",
        report=lambda *r: reports.append(r[1]),
    )
    reports: list[str] = []
    native_loop = ClosedLoop(controller=native, plant=emulated())
    native_loop.run(0.3)
    for i in range(40):
        native.set_law("idc", sets[i % 3])
        result = native_loop.run(0.001)
        assert native.native.blend_depth <= 16
        assert np.isfinite(result.effort_command).all()
    assert "blend_depth" in reports


def test_the_comparison_detects_a_different_controller(model):
    """The harness can fail: a native controller with one gain 1 % off is caught at once."""
    settings = ControllerSettings.load()
    laws = {
        **settings.laws,
        "idc": {
            **settings.laws["idc"],
            "gain_sets": {
                **settings.laws["idc"]["gain_sets"],
                "tuned": {
                    **settings.laws["idc"]["gain_sets"]["tuned"],
                    "kp": [5050.0, 5000.0, 10000.0],
                },
            },
        },
    }
    twin = Twin(
        model,
        mode="hold",
        law="idc",
        gain_set="tuned",
        native_settings=dataclasses.replace(settings, laws=laws),
    )
    with pytest.raises(AssertionError, match="effort differs by"):
        loop_for(twin, plant={"initial_pose": [0.01, 0.3, 0.0]}).run(0.5)


def test_sample_types_and_tick_time_are_read_as_the_oracle_reads_them(model):
    """A sample with tick_time_ns drives the trajectory by it, one without by its stamp; an
    unknown operating state is not enabled; a malformed sample (wrong length) stops."""
    twin = Twin(model, mode="track")
    rest = np.array([0.0, math.radians(15.0), 0.0])
    for k in range(300):
        twin.step(
            SimpleNamespace(
                stamp_ns=k * MS,
                tick_time_ns=3 * k * MS // 2,
                position=rest,
                velocity=np.zeros(3),
                operating_state="ENABLED",
            )
        )
    for k in range(300, 350):
        twin.step(Sample(k * MS, rest, np.zeros(3), "ENABLED"))
    odd = Sample(350 * MS, rest, np.zeros(3), "ENABLED_ISH")
    assert twin.oracle.step(odd) is None and twin.native.step(odd) is None
    # The native sample carries a state code: a name it does not know reads UNKNOWN.
    assert twin.oracle.status == "not commanding: console ENABLED_ISH"
    assert twin.native.status == "not commanding: console UNKNOWN"
    assert (
        [r[1] for r in twin.native_reports]
        == [r[1] for r in twin.oracle_reports]
        == ["not_enabled"]
    )
    twin.oracle_reports.clear()
    twin.native_reports.clear()
    for k in range(351, 400):
        twin.step(Sample(k * MS, rest, np.zeros(3), "ENABLED"))
    assert twin.oracle.segment == "move"
    reports = []
    native = NativeController(model=model, mode="gravity", report=lambda *r: reports.append(r[1]))
    assert native.step(Sample(0, rest[:2], np.zeros(3), "ENABLED")) is None
    assert (
        reports == ["bad_sample"]
        and native.status == "not commanding: non-finite or malformed measurement"
    )


def test_a_long_refusal_is_reported_cut_at_240_characters(model):
    """Entering track near the top of psi, moving up: the move leaves the workspace and (with a
    tight effort fraction) breaks the effort check: a reason of two problems, longer than a
    report holds. The native report is the oracle's text cut at 240 characters with "..."."""
    settings = dataclasses.replace(ControllerSettings.load(), check_effort_fraction=0.1)
    tracking = ControllerCore(model=model, mode="disabled").trajectory
    twin = Twin(model, settings=settings, mode="hold")
    twin.request("set_trajectory", tracking)
    start = np.array([0.0, 1.0, 0.0])
    for k in range(5):
        twin.step(
            Sample(k * MS, start + [0.0, 0.0008 * k, 0.0], np.array([0.0, 0.8, 0.0]), "DISABLED")
        )
    twin.request("set_mode", "track")
    twin.oracle_reports.clear()
    twin.native_reports.clear()
    moving = Sample(5 * MS, start + [0.0, 0.004, 0.0], np.array([0.0, 0.8, 0.0]), "ENABLED")
    twin.oracle.step(moving)
    twin.native.step(moving)
    ((level, key, text),) = [r for r in twin.oracle_reports if r[1] == "refused"]
    assert len(text) > REPORT_TEXT_LIMIT and "position of psi" in text and "effort of" in text
    native = [r for r in twin.native_reports if r[1] == "refused"]
    assert native == [(level, key, text[: REPORT_TEXT_LIMIT - 3] + "...")]
    assert twin.native.mode == twin.oracle.mode == "hold"


@pytest.mark.slow
def test_coulomb_adaptation_on_a_perturbed_console_agrees(model):
    """Console seed 8 of emulator.perturbation (its Coulomb friction 12 % under the model's on
    psi and d): reversals of the start-up move and of tracking open windows and the integral's
    change is learned, the same reports and corrections on both, sample by sample; a law switch
    0.36 s after a reversal ends the old activity's window inside the cross-fade (no transfer:
    it is not alone), and the new law (Slotine-Li, a new track activity: its own start-up move
    back to the trajectory's start) learns at its reversals."""
    truth, _drawn = Perturbation.from_config().truth(8, ConsoleModel.load("identified"))
    twin = Twin(model, mode="track", law="idc", gain_set="tuned", friction_feedforward=True)
    plant = PlantWithModel(native_plant(PlantOptions(), model=truth), truth)
    loop = ClosedLoop(controller=twin, plant=plant)
    loop.run(4.5)  # the move's reversal (0.67 s) is learned; tracking's (4.14 s) is in its window
    assert twin.report_keys["coulomb_learned"] == 2, twin.summary()
    learned = twin.oracle.coulomb_correction.copy()
    assert learned[2] < -0.02 and learned[1] < 0.0, learned  # d and psi lose 12 %
    twin.request("set_law", "slotine_li", "tuned")  # the old window ends at 4.64 s, mid-fade
    loop.run(0.5)
    assert twin.report_keys["coulomb_learned"] == 2, "a fading activity must not transfer"
    np.testing.assert_array_equal(twin.oracle.coulomb_correction, learned)
    loop.run(6.5)  # Slotine-Li's move back to the start and its reversals: its own windows
    print(twin.summary())
    assert twin.report_keys["coulomb_learned"] >= 4, twin.summary()
    assert twin.worst_effort <= TOL
