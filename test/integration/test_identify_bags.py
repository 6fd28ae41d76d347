"""Identification from session bags (arash_control.identification.identify, ros_ws/identify.sh), the fixture
excitation bag, and the emulator's perturbed truths (loss scales, truth files with losses)."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from arash_control.session.bag_metadata import make_qos, serialize_string
from arash_control.session.bag_reader import bag_info, deserialize, iter_raw
from arash_control.session.bag_recovery import check_bag
from arash_control.session.bag_writer import BagWriter
from arash_control.identification.excitation_bag import (
    joint_state_cdr,
    run_session,
    truth_set,
    write_session_bag,
)
from oracles.rosbags_cdr import rosbags_joint_state_cdr
from arash_control.identification.identify import (
    enabled_window,
    main as identify_main,
    read_session,
    session_samples,
)
from arash_control.control.trajectories import load_trajectory
from arash_driver import emulator
from arash_driver.reference.plant import ConsolePlant
from arash_driver.plant import PlantOptions, native_plant
from arash_dynamics import ConsoleModel
from arash_dynamics.config import ConsoleConfig
from arash_control.identification.settings import IdentificationError, IdentificationSettings
from arash_control.identification.validation import model_torques

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "test" / "data"
FIXTURE = DATA / "bags" / "excitation_seed1"
TRUTH = DATA / "excitation_truth_seed1.yaml"
NS = "/arash"


def loss_vector(losses) -> np.ndarray:
    return np.concatenate([losses.viscous, losses.coulomb, losses.elasticity])


@pytest.fixture(scope="module")
def settings():
    return IdentificationSettings.load()


@pytest.fixture(scope="module")
def identified(tmp_path_factory) -> dict:
    """The fixture bag through the launcher script, as a user runs it, once for the tests below:
    validated on a second bag (the same console on the cross-validation trajectory) and with its
    report. Returns the paths (``file``, ``cv``, ``report``) and the script's ``stdout``."""
    root = tmp_path_factory.mktemp("ident")
    out, cv, report = root / "identified.yaml", root / "cv", root / "report"
    write_session_bag(
        run_session(truth_set(1), trajectory="cross_validation", omega=0.5), cv, note="cv"
    )
    proc = subprocess.run(
        [
            str(REPO / "ros_ws" / "identify.sh"),
            str(FIXTURE),
            "--output",
            str(out),
            "--validate",
            str(cv),
            "--report",
            str(report),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO / "ros_ws",
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "identified 16 base parameters + 9 joint losses" in proc.stdout
    return {"file": out, "cv": cv, "report": report, "stdout": proc.stdout}


@pytest.fixture(scope="module")
def identified_file(identified) -> Path:
    return identified["file"]


# ------------------------------------------------------------------------------ the fixture
def test_joint_states_are_laid_out_as_rosbags_serializes_them():
    rng = np.random.default_rng(0)
    for lengths in itertools.product((None, 0, 1, 3), repeat=3):
        arrays = [None if n is None else rng.normal(size=n) for n in lengths]
        for ns in (0, 1, 1_800_000_000_123_456_789):
            assert joint_state_cdr(ns, *arrays) == rosbags_joint_state_cdr(ns, *arrays), lengths


@pytest.mark.slow
def test_fixture_bag_is_small_and_reproducible(tmp_path):
    """The fixture is what the generator writes today (regenerate with
    ros_ws/make_excitation_bag.sh when the controller or the plant changes on purpose)."""
    size = sum(f.stat().st_size for f in FIXTURE.rglob("*") if f.is_file())
    assert size < 3_200_000
    info = bag_info(FIXTURE)
    assert info.topics[f"{NS}/measured_js"].count == 16750
    check = check_bag(FIXTURE)  # written with chunk CRCs, as every bag now is
    assert check.crc_checked and not check.damage
    truth = truth_set(1)
    fresh = tmp_path / "fresh"
    write_session_bag(run_session(truth), fresh, note="test")
    old = [m.data for m in iter_raw(FIXTURE, [f"{NS}/measured_js"])]
    new = [m.data for m in iter_raw(fresh, [f"{NS}/measured_js"])]
    assert len(old) == len(new) and old == new
    on_disk = ConsoleModel.load(str(TRUTH))
    assert np.array_equal(on_disk.params.masses(), truth.masses())
    assert np.array_equal(loss_vector(on_disk.joint_losses), loss_vector(truth.losses))


@pytest.mark.slow
def test_identify_script_turns_the_fixture_into_a_loadable_file(identified_file):
    """The issue's figures on the fixture's perturbed console (masses +-10 %, losses +-25 %): the
    identified file reproduces the truth's torques on the validation trajectories within 5 %
    relative RMS (measured: <= 0.1 %), every nonzero loss within 10 % (measured: <= 0.1 %)."""
    text = identified_file.read_text()
    assert "from: " + str(FIXTURE) in text.splitlines()[1]
    raw = yaml.safe_load(text)
    assert raw["identification"]["sources"] == [str(FIXTURE)]
    identified = ConsoleModel.load(params=str(identified_file))
    truth = ConsoleModel.load(str(TRUTH))
    for name in ("cross_validation", "tracking"):
        traj = load_trajectory(name)
        s = traj.sample_many(np.arange(0.0, traj.period, 0.01))
        a = model_torques(truth, truth.joint_losses, s.q, s.qd, s.qdd)
        b = model_torques(identified, identified.joint_losses, s.q, s.qd, s.qdd)
        rel = np.sqrt(np.mean((a - b) ** 2, axis=0) / np.mean(a**2, axis=0))
        assert np.all(rel < 0.05), (name, rel)
        assert np.all(rel < 0.005), (name, rel)  # what it does today: a tighter guard
    got, want = loss_vector(identified.joint_losses), loss_vector(truth.joint_losses)
    nonzero = want > 0
    assert np.all(np.abs(got[nonzero] - want[nonzero]) < 0.10 * want[nonzero])
    assert np.all(np.abs(got[nonzero] - want[nonzero]) < 0.01 * want[nonzero])
    assert np.all(got[~nonzero] < 1e-3)
    # the nominal sets are far off on the same console: the test can fail
    cad = ConsoleModel.load("cad")
    traj = load_trajectory("cross_validation")
    s = traj.sample_many(np.arange(0.0, traj.period, 0.01))
    a = model_torques(truth, truth.joint_losses, s.q, s.qd, s.qdd)
    c = model_torques(cad, cad.joint_losses, s.q, s.qd, s.qdd)
    assert np.all(np.sqrt(np.mean((a - c) ** 2, axis=0) / np.mean(a**2, axis=0)) > 0.05)


@pytest.mark.slow
def test_validate_on_a_second_bag(identified):
    cv = identified["cv"]
    assert f"validation on {cv}" in identified["stdout"]
    figures = yaml.safe_load(identified["file"].read_text())["identification"]["validation"]
    assert list(figures) == [str(cv)]
    assert min(figures[str(cv)]["fit_percent"].values()) > 98.0
    assert figures[str(cv)]["relative_residual"] < 0.02


@pytest.mark.slow
def test_window_and_enabled_run(settings):
    session = read_session(FIXTURE)
    # sample 0: nothing in force yet; sample 1: the first effort, faded in from zero (DAC code 0)
    assert enabled_window(session) == slice(2, 16750)
    (data,) = session_samples(FIXTURE, settings, window=(0.0, 14.0))
    assert data.time[-1] < 14.0 - 1.0
    with pytest.raises(IdentificationError, match="no sample in the window"):
        session_samples(FIXTURE, settings, window=(100.0, 200.0))


# ------------------------------------------------------------------------------ bad bags
def _copy_measured(
    tmp_path: Path,
    name: str,
    *,
    keep=None,
    transform=None,
    msgtype="sensor_msgs/msg/JointState",
    topic=f"{NS}/measured_js",
) -> Path:
    """A bag holding the fixture's measured_js, filtered (``keep(k)``) or rewritten."""
    path = tmp_path / name
    with BagWriter(path) as bag:
        bag.add_topic(topic, msgtype, [make_qos()])
        for k, raw in enumerate(iter_raw(FIXTURE, [f"{NS}/measured_js"])):
            if keep is not None and not keep(k):
                continue
            data = raw.data
            if transform is not None:
                data = transform(k, deserialize(raw), raw.timestamp)
            bag.write(topic, raw.timestamp, data)
    return path


@pytest.mark.slow
def test_bad_bags_raise_clear_errors(tmp_path, settings):
    # wrong topics
    wrong = tmp_path / "wrong"
    with BagWriter(wrong) as bag:
        bag.add_topic(f"{NS}/operating_state", "std_msgs/msg/String", [make_qos()])
        bag.write(f"{NS}/operating_state", 1, serialize_string("ENABLED"))
    with pytest.raises(
        IdentificationError, match=r"no measured_js topic .*the bag has: /arash/operating_state"
    ):
        read_session(wrong)
    typed = tmp_path / "typed"
    with BagWriter(typed) as bag:
        bag.add_topic(f"{NS}/measured_js", "std_msgs/msg/String", [make_qos()])
        bag.write(f"{NS}/measured_js", 1, serialize_string("x"))
    with pytest.raises(
        IdentificationError, match="is a std_msgs/msg/String, not a sensor_msgs/msg/JointState"
    ):
        read_session(typed)
    with pytest.raises(IdentificationError, match="is not a bag folder"):
        read_session(tmp_path / "nothing")
    # too short: the console fixture (1.5 s of tracking)
    with pytest.raises(IdentificationError, match="too short"):
        session_samples(DATA / "bags" / "console_track", settings)
    # gaps: 5 samples lost in the middle
    gappy = _copy_measured(tmp_path, "gappy", keep=lambda k: not 12000 <= k < 12005)
    with pytest.raises(
        IdentificationError, match=r"gap in the data: 6 ms \(5 samples lost\).*--split-at-gaps"
    ):
        session_samples(gappy, settings)
    # ... which can be cut at the gap: runs of 12 s (used) and 4.7 s (too short for the filter)
    runs = session_samples(gappy, settings, split_at_gaps=True)
    assert len(runs) == 1 and runs[0].source.endswith("[0.002, 11.999] s")
    # ... or filled by interpolation (5 samples of 1 ms): the losses come out as without the gap
    (filled,) = session_samples(gappy, settings, fill_gaps=5)
    (whole,) = session_samples(FIXTURE, settings)
    assert len(filled.time) == len(whole.time)
    assert np.abs(filled.tau - whole.tau).max() < 1e-3 * np.abs(whole.tau).max()
    with pytest.raises(IdentificationError, match="gap in the data"):
        session_samples(gappy, settings, fill_gaps=4)
    short_gappy = _copy_measured(
        tmp_path, "short_gappy", keep=lambda k: not (5000 <= k < 5005 or 11000 <= k < 11005)
    )
    with pytest.raises(
        IdentificationError, match="2 gaps cut the recording into runs that are all too short"
    ):
        session_samples(short_gappy, settings, split_at_gaps=True)
    # no excitation: the console holding its first pose, efforts as recorded
    first = next(iter_raw(FIXTURE, [f"{NS}/measured_js"]))
    q0 = np.array(deserialize(first).position)

    def still(k, msg, stamp):
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        return joint_state_cdr(ns, q0, np.zeros(3), msg.effort)

    held = _copy_measured(tmp_path, "held", transform=still)
    with pytest.raises(IdentificationError, match="no excitation: joint phi moves over 0"):
        session_samples(held, settings)

    # no effort column
    def no_effort(k, msg, stamp):
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        return joint_state_cdr(ns, msg.position, msg.velocity)

    bare = _copy_measured(tmp_path, "bare", keep=lambda k: k < 50, transform=no_effort)
    with pytest.raises(IdentificationError, match="0 efforts for 3 joints"):
        read_session(bare)


def test_cli_exit_code_and_message(tmp_path, capsys):
    assert (
        identify_main([str(DATA / "bags" / "console_track"), "--output", str(tmp_path / "x.yaml")])
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("identify: error: ") and "too short" in err
    assert not (tmp_path / "x.yaml").exists()


# ------------------------------------------------------------------------------ truths
def test_plant_loss_scales_native_and_python_agree():
    options = PlantOptions(
        viscous_scale=(1.2, 0.8, 1.1),
        coulomb_scale=(1.0, 0.75, 1.25),
        elasticity_scale=(1, 1.2, 0.9),
    )
    python_plant = ConsolePlant(options)
    nominal = ConsoleModel.load("identified").joint_losses
    q, qd = np.array([0.1, 0.3, 0.004]), np.array([0.2, -0.1, 0.01])
    expected = (
        nominal.viscous * options.viscous_scale * qd
        + nominal.coulomb * options.coulomb_scale * np.sign(qd)
        + nominal.elasticity * options.elasticity_scale * q
    )
    assert np.allclose(python_plant.loss_torque(q, qd), expected, rtol=1e-15, atol=0)
    fast = native_plant(options)
    assert np.allclose(fast.loss_torque(q, qd), expected, rtol=1e-15, atol=0)
    effort = np.array([0.05, 0.12, -0.4])
    for _ in range(300):
        python_plant.step(effort)
        fast.step(effort)
    assert np.abs(python_plant.q - fast.q).max() < 1e-11
    nominal_plant = native_plant(PlantOptions())
    for _ in range(300):
        nominal_plant.step(effort)
    assert np.abs(nominal_plant.q - fast.q).max() > 1e-6  # the scales do change the physics
    with pytest.raises(ValueError, match="coulomb_scale"):
        PlantOptions(coulomb_scale=(1.0, -1.0, 1.0))


def test_truth_file_losses_reach_the_plant():
    truth = ConsoleModel.load(str(TRUTH))
    plant = native_plant(PlantOptions(truth_params=str(TRUTH)))
    q, qd = np.array([0.1, 0.3, 0.004]), np.array([0.2, -0.1, 0.01])
    losses = truth.joint_losses
    expected = losses.viscous * qd + losses.coulomb * np.sign(qd) + losses.elasticity * q
    assert np.allclose(plant.loss_torque(q, qd), expected, rtol=1e-15, atol=0)


@pytest.mark.slow
def test_emulator_scale_options():
    settings = emulator.EmulatorSettings.from_config(ConsoleConfig.load())
    parser = emulator.build_parser(settings)
    args = parser.parse_args(
        [
            "--friction-scale",
            "1.1",
            "--coulomb-scale",
            "0.8",
            "0.9",
            "1.0",
            "--elasticity-scale",
            "1.25",
            "--params",
            str(TRUTH),
        ]
    )
    options = emulator.plant_options(args, settings)
    assert options.viscous_scale == (1.1, 1.1, 1.1)
    assert options.coulomb_scale == (0.8, 0.9, 1.0)
    assert options.elasticity_scale == (1.25, 1.25, 1.25)
    assert options.truth_params == str(TRUTH)
    bad = parser.parse_args(["--viscous-scale", "1", "2"])
    with pytest.raises(emulator.EmulatorError, match="--viscous-scale: one or three"):
        emulator.plant_options(bad, settings)
    proc = subprocess.run(
        [
            sys.executable,
            "-P",
            "-m",
            "arash_driver.emulator",
            "--elasticity-scale",
            "-1",
            "--duration",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--elasticity-scale" in proc.stderr


@pytest.mark.slow
def test_controller_takes_the_files_losses(identified_file):
    """The controller's feed-forward uses the identified file's joint losses."""
    from arash_control.control.controller import NativeController, native_config
    from arash_control.control.controller_config import ControllerSettings

    model = ConsoleModel.load(params=str(identified_file))
    config = native_config(ControllerSettings.load(), ConsoleConfig.load(), model)
    assert np.allclose(np.array(config.full_losses.viscous), model.joint_losses.viscous)
    assert np.allclose(
        np.array(config.track_feedforward.elasticity), model.joint_losses.elasticity
    )
    assert not np.allclose(model.joint_losses.viscous, model.mechanism.losses.viscous)
    assert NativeController is not None


@pytest.mark.slow
def test_report_plots(identified):
    report = identified["report"]
    assert f"report: {report}" in identified["stdout"]
    for name in (
        "torques.png",
        "validation_0.png",
        "residual_spectrum.png",
        "parameters.png",
        "report.json",
    ):
        assert (report / name).stat().st_size > 1000, name
    figures = yaml.safe_load((report / "report.json").read_text())
    assert list(figures["validation"]) == [str(identified["cv"])]
    assert len(figures["base_parameters"]) == 16
    entry = next(iter(figures["base_parameters"].values()))
    assert set(entry) == {"identified", "std", "cad set", "identified set"}
    assert figures["joint_losses"]["viscous_d"]["published"] == pytest.approx(8.6235)


def test_excitation_condition_cli(capsys):
    from arash_control.identification.excitation_condition import main as condition_main

    assert condition_main(["excitation", "tracking", "validation"]) == 1  # validation is refused
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("excitation: condition number ") and "accepted" in out[0]
    cond = float(out[0].split("condition number ")[1].split(";")[0])
    assert 1e3 < cond < 2e4
    assert out[2].startswith("validation: trajectory 'validation' refused")


@pytest.mark.slow
def test_demo_model_params_needs_a_file(tmp_path):
    proc = subprocess.run(
        [
            str(REPO / "ros_ws" / "demo.sh"),
            "--model-params",
            str(tmp_path / "none.yaml"),
            "--run-dir",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2 and "--model-params: no file" in proc.stderr


@pytest.mark.slow
def test_identification_benchmark_smoke(tmp_path, capsys):
    """The whole chain in process, short closed loops (the README's figures use 600 s)."""
    from arash_control.identification.benchmark import main as benchmark_main

    assert benchmark_main(["--seed", "2", "--seconds", "3", "--out", str(tmp_path)]) == 0
    figures = yaml.safe_load((tmp_path / "benchmark.json").read_text())
    assert max(max(v) for v in figures["torque_relative_rms"].values()) < 0.05
    errors = [
        abs(e)
        for values in figures["loss_relative_error"].values()
        for e in values
        if e is not None
    ]
    assert max(errors) < 0.10
    assert (
        0 < figures["tracking_identified"]["max_um"] < 100
        and 0 < figures["tracking_nominal"]["max_um"] < 200
    )
    assert set(figures["wall_time_s"]) == {
        "record",
        "identify",
        "control_nominal",
        "control_identified",
    }
    assert ConsoleModel.load(str(tmp_path / "identified.yaml")).params.losses is not None


@pytest.mark.slow
def test_excitation_design():
    from arash_control.identification.excitation_design import DesignSettings, ExcitationDesigner
    from arash_control.identification.validation import excitation_condition

    designer = ExcitationDesigner()
    configured = load_trajectory("excitation")
    assert designer.cost(configured, 0.05) == pytest.approx(
        excitation_condition(configured), rel=1e-9
    )
    rng = np.random.default_rng(0)
    traj = designer.build(rng.normal(size=(3, 10)))
    start = traj.sample(0.0)
    assert np.allclose(start.q, traj.q0, atol=1e-12)
    assert np.allclose(start.qd, 0.0, atol=1e-12) and np.allclose(start.qdd, 0.0, atol=1e-12)
    q = traj.sample_many(np.arange(0.0, traj.period, 0.01)).q
    span = designer.upper - designer.lower
    assert np.allclose(q.min(axis=0), designer.lower + 0.05 * span, atol=1e-9)
    assert np.allclose(q.max(axis=0), designer.upper - 0.05 * span, atol=1e-9)
    x, cost = designer.search(seed=3, candidates=20, iterations=40)
    assert np.isfinite(cost) and cost == pytest.approx(designer.cost(designer.build(x)))
    slow = ExcitationDesigner(settings=DesignSettings(speed_fraction=0.01))
    assert slow.cost(configured) == float("inf")
