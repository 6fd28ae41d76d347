"""The emulated operators' hands (issue 12): the target tables (arash_control.training.hands),
the scenarios (arash_control.training.scenario) and the native hand in the emulator, over real
UDP in lock-step with a gravity-compensating host written here.

The hand's force in the truth log is recomputed from the logged joint state with the Python
model's forward kinematics and Jacobian (an independent path: pinocchio's Python bindings, not
the native core's C++). The tables are checked against direct evaluations of their definition,
and turned back into joint vectors by the model's inverse kinematics. No timing assertions.
"""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace

import numpy as np
import pytest
import yaml
from fixtures.alloc_shim import build_shim
from support import python_module_cmd
from test_emulator import RawHost, answer_lockstep, emulator

from arash_control.training.hands import (
    HandConfig,
    HandSpec,
    TaskSegment,
    build_table,
    grip_point,
    initial_pose,
    minimum_jerk,
)
from arash_control.training.scenario import load_scenario, scenario_names
from arash_control.control.trajectories import load_trajectory
from arash_driver import protocol as P
from arash_driver.emulator_faults import hand_sidecar, write_hand_table
from arash_driver.reference.plant import ConsolePlant
from arash_driver.plant import PlantOptions
from arash_dynamics.config import ConfigError, ConsoleConfig
from arash_dynamics.model import ConsoleModel, WorkspaceError

CONFIG = HandConfig.load()
MODEL = ConsoleModel.load("cad")
POSE = initial_pose()
GRIP = CONFIG.grip
HAND0 = grip_point(MODEL, POSE, GRIP)[0]  # where the hand holds the instrument at rest
RCM = MODEL.rcm_position()
PERIOD = CONFIG.table_period
APPROACH = CONFIG.approach_time
CALIBRATION = ConsoleConfig.load().calibration
PER_COUNT = CALIBRATION.joint_per_count
PER_CODE = CALIBRATION.effort_per_dac_code


def plain(path: str = "tracking", **fields) -> HandSpec:
    """A hand without impairments (skill 0 so that any impairment given is felt in full)."""
    return HandSpec(stiffness=300.0, damping=3.0, path=path, skill=0.0, **fields)


@functools.cache
def shared_table(spec: HandSpec, duration: float) -> np.ndarray:
    """``build_table(spec, duration)`` of the module's config and model, built once for the
    tests that read the same table (read-only)."""
    table = build_table(spec, duration, config=CONFIG, model=MODEL)
    table.flags.writeable = False
    return table


def hand_point(q, grip: float = GRIP) -> np.ndarray:
    """The instrument's point ``grip`` m back from the tip: rcm + (d - grip) u(phi, psi)."""
    q = np.asarray(q, dtype=float)
    u = (MODEL.tip_position([q[0], q[1], 0.01]) - RCM) / 0.01
    return RCM + (q[2] - grip) * u


def joints_of(point: np.ndarray, grip: float = GRIP) -> np.ndarray:
    """The joint vector whose hand point is ``point`` (grip > max d: it lies beyond the RCM)."""
    r = point - RCM
    distance = float(np.linalg.norm(r))
    direction = -r / distance
    angles = MODEL.inverse_kinematics(RCM + 0.01 * direction, check_workspace=False)[:2]
    return np.array([*angles, grip - distance])


def tracking_hand(t: float) -> np.ndarray:
    """The tracking path's hand point at table time t past the approach, by its definition."""
    return hand_point(load_trajectory("tracking").sample(t - APPROACH).q)


def test_the_hand_point_is_on_the_instrument_beyond_the_rcm():
    for q in ([0.0, 0.26, 0.0], [0.3, 0.5, 0.012], [-0.6, -0.3, -0.02]):
        assert np.linalg.norm(grip_point(MODEL, q, GRIP)[0] - hand_point(q)) < 1e-15
        assert np.allclose(joints_of(hand_point(q)), q, atol=1e-12)
        # grip 0: the tip itself
        assert np.array_equal(grip_point(MODEL, q, 0.0)[0], MODEL.tip_position(q))


# ---------------------------------------------------------------------- tables
def test_lag_shifts_the_path_by_exactly_lag_times_one_minus_skill():
    base = build_table(plain(), 6.0, config=CONFIG, model=MODEL)
    lagged_spec = replace(plain(lag=0.2), skill=0.5)
    assert lagged_spec.effective_lag == pytest.approx(0.1)
    lagged = build_table(lagged_spec, 6.0, config=CONFIG, model=MODEL)
    shift = 100  # 0.1 s of 1 ms rows
    assert np.abs(lagged[shift:] - base[:-shift]).max() < 1e-12
    assert np.abs(lagged[:shift] - HAND0).max() < 1e-12
    # A lag that is no multiple of the period: the path itself, evaluated late.
    odd = build_table(plain(lag=0.1234), 6.0, config=CONFIG, model=MODEL)
    for k in (2500, 3333, 4999, 6000):
        expected = tracking_hand(k * PERIOD - 0.1234)
        assert np.abs(odd[k] - expected).max() < 1e-12, k


@pytest.mark.slow
def test_tremor_spectrum_peaks_in_its_band_at_the_set_amplitude():
    spec = HandSpec(
        stiffness=300.0,
        damping=3.0,
        path="passive",
        tremor_amplitude_um=50.0,
        skill=0.5,
        seed=7,
    )
    amplitude = 25e-6  # 50 um x (1 - 0.5)
    table = build_table(spec, 22.0, config=CONFIG, model=MODEL)
    tremor = table[int(APPROACH / PERIOD) :] - HAND0
    frequencies = np.fft.rfftfreq(len(tremor), PERIOD)
    for axis in range(3):
        signal = tremor[:, axis]
        # a Hann window: the leakage of a finite record is not the tremor's
        power = np.abs(np.fft.rfft(signal * np.hanning(len(signal)))) ** 2
        peak = frequencies[np.argmax(power)]
        assert 8.0 <= peak <= 12.0, (axis, peak)
        band = (frequencies >= 7.8) & (frequencies <= 12.2)
        assert power[band].sum() / power[1:].sum() > 0.99, axis
        # the power of one sinusoid of the set amplitude: RMS = A / sqrt 2
        rms = float(np.sqrt(np.mean(signal**2)))
        assert rms == pytest.approx(amplitude / math.sqrt(2.0), rel=0.05), axis
    # seeded: the same seed, the same tremor; another seed, another one
    assert np.array_equal(table, build_table(spec, 22.0, config=CONFIG, model=MODEL))
    other = build_table(replace(spec, seed=8), 22.0, config=CONFIG, model=MODEL)
    assert np.abs(other - table).max() > 1e-6


def test_skill_one_removes_every_impairment_and_offset_is_exact():
    impaired = dict(lag=0.3, offset_um=(400.0, -300.0, 200.0), tremor_amplitude_um=80.0)
    base = build_table(plain(), 5.0, config=CONFIG, model=MODEL)
    skilled = build_table(replace(plain(**impaired), skill=1.0), 5.0, config=CONFIG, model=MODEL)
    assert np.array_equal(skilled, base)
    offset = build_table(
        replace(plain(offset_um=(400.0, -300.0, 200.0)), skill=0.25),
        5.0,
        config=CONFIG,
        model=MODEL,
    )
    expected = np.array([400.0, -300.0, 200.0]) * 1e-6 * 0.75
    after = int(APPROACH / PERIOD)
    assert np.abs(offset[after:] - base[after:] - expected).max() < 1e-15
    assert np.array_equal(offset[0], HAND0)  # it fades in with the approach


def test_the_approach_starts_at_the_initial_pose_and_is_continuous():
    pose = np.array([0.2, 0.5, 0.006])
    spec = replace(plain(offset_um=(200.0, 0.0, 0.0), tremor_amplitude_um=50.0), skill=0.5)
    table = build_table(spec, 4.0, config=CONFIG, model=MODEL, pose=pose)
    assert np.linalg.norm(table[0] - hand_point(pose)) < 1e-15
    start = tracking_hand(APPROACH)
    assert np.linalg.norm(start - table[0]) > 5e-3  # a real approach: several mm
    # the path's start at the approach's end (offset included, tremor within its bound)
    k = int(round(APPROACH / PERIOD))
    assert np.linalg.norm(table[k] - start - [100e-6, 0.0, 0.0]) < 25e-6 * math.sqrt(3) * 1.8
    # minimum jerk: at rest at the start, the steps grow smoothly, no jump anywhere
    steps = np.linalg.norm(np.diff(table, axis=0), axis=1)
    assert steps[0] < 1e-8
    assert steps.max() < 100e-6  # < 0.1 m/s at the hand everywhere
    # in joint space: halfway in time, halfway from the pose to the path's start
    assert minimum_jerk(np.array([0.5]))[0] == 0.5
    q_start = load_trajectory("tracking").sample(0.0).q
    nominal = build_table(plain(), 4.0, config=CONFIG, model=MODEL, pose=pose)
    assert np.linalg.norm(nominal[k // 2] - hand_point(pose + 0.5 * (q_start - pose))) < 1e-12


@pytest.mark.parametrize("path", ["tracking", "tasks"])
@pytest.mark.slow
def test_the_paths_stay_in_the_workspace(path):
    trainer = shared_table(plain(path), 30.0)
    for point in trainer[::10]:
        q = joints_of(point)
        assert MODEL.in_workspace(q, -1e-9), (point, q)
    # the trainee's impairments move the target by at most their bound from the lagged path
    trainee = CONFIG.hands["trainee"]
    spec = replace(trainee, path=path)
    impaired = build_table(spec, 30.0, config=CONFIG, model=MODEL)
    lagged = build_table(plain(path, lag=spec.effective_lag), 30.0, config=CONFIG, model=MODEL)
    bound = np.linalg.norm(spec.effective_offset) + spec.effective_tremor * math.sqrt(3.0 * 3)
    assert np.linalg.norm(impaired - lagged, axis=1).max() <= bound


@pytest.mark.slow
def test_the_tasks_reach_hold_and_circle_as_configured():
    table = shared_table(plain("tasks"), 30.0)
    t = APPROACH
    q = POSE
    for segment in CONFIG.tasks:
        k0, k1 = int(round(t / PERIOD)), int(round((t + segment.duration) / PERIOD))
        rows = table[k0 : k1 + 1]
        assert np.linalg.norm(rows[0] - hand_point(q)) < 1e-12
        if segment.kind == "reach":
            goal = np.array(segment.to)
            assert np.linalg.norm(rows[-1] - hand_point(goal)) < 1e-12
            # minimum jerk in joint space: halfway in time, halfway in every joint
            assert np.allclose(joints_of(rows[len(rows) // 2]), q + 0.5 * (goal - q), atol=1e-9)
            q = goal
        elif segment.kind == "hold":
            assert np.abs(rows - hand_point(q)).max() < 1e-15
        else:
            axis = hand_point([*segment.axis, 0.0], grip=-1.0) - RCM  # unit: d - grip = 1 m
            directions = (rows - RCM) / np.linalg.norm(rows - RCM, axis=1)[:, None]
            # at one depth: joints_of's d (grip - |p - rcm|) of every row
            depth = GRIP - np.array([float(np.linalg.norm(row - RCM)) for row in rows])
            assert np.ptp(depth) < 1e-12
            assert np.ptp(directions @ axis) < 1e-12  # on a cone about the axis: a circle
            assert np.linalg.norm(rows[len(rows) // 2] - rows[0]) > 5e-3  # it went round
            assert np.linalg.norm(rows[-1] - rows[0]) < 1e-12  # one full turn
        t += segment.duration
    assert np.abs(table[int(round(t / PERIOD)) :] - hand_point(q)).max() < 1e-15


def test_a_task_outside_the_workspace_is_refused_naming_the_time():
    outside = replace(
        CONFIG,
        tasks=(
            TaskSegment("reach", 1.0, to=(0.0, 0.26, 0.010)),
            TaskSegment("reach", 1.0, to=(0.0, 1.2, 0.010)),
        ),
    )
    with pytest.raises(WorkspaceError, match=r"tasks path leaves the workspace at t = 3\.\d+ s"):
        build_table(plain("tasks"), 5.0, config=outside, model=MODEL)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"skill": 1.5}, "skill must be in"),
        ({"stiffness": -1.0}, "stiffness must be >= 0"),
        ({"path": "dance"}, "path must be one of"),
        ({"tremor_band": [12.0, 8.0]}, "low < high"),
        ({"offset_um": [1.0, 2.0]}, "offset_um must be a list of 3"),
        ({"lag": math.nan}, "lag must be a finite number"),
    ],
)
def test_bad_hand_values_are_refused_naming_the_field(fields, message):
    with pytest.raises(ConfigError, match=message):
        HandSpec.from_mapping(fields, "hands.trainee", base=CONFIG.hands["trainee"])


# ---------------------------------------------------------------------- scenarios
def test_the_configured_scenarios_load():
    assert set(scenario_names()) >= {
        "follow_trainer",
        "follow_trainee",
        "shared",
        "handover",
        "tasks",
    }
    follow = load_scenario("follow_trainer")
    assert follow.authority == ((0.0, 1.0),)
    assert follow.trainer.path == "tracking" and follow.trainer.skill == 1.0
    assert follow.trainee == CONFIG.hands["passive"] and follow.trainee.stiffness == 0.0
    lead = load_scenario("follow_trainee")
    assert lead.authority == ((0.0, 0.0),) and lead.trainer.stiffness == 0.0
    assert lead.trainee == CONFIG.hands["trainee"]
    assert lead.trainee.effective_lag == pytest.approx(0.1)
    assert load_scenario("shared").authority == ((0.0, 0.5),)
    handover = load_scenario("handover")
    assert handover.authority == ((0.0, 1.0), (10.0, 0.5), (20.0, 0.0))
    assert [handover.authority_at(t) for t in (0.0, 9.9, 10.0, 25.0)] == [1.0, 1.0, 0.5, 0.0]
    tasks = load_scenario("tasks")
    assert tasks.trainer.path == tasks.trainee.path == "tasks"
    assert tasks.trainee.tremor_amplitude_um == 50.0
    assert json.loads(json.dumps(tasks.as_dict()))["authority"][1] == {"t": 15.0, "a": 0.5}


def test_a_scenario_file_of_the_same_schema(tmp_path):
    path = tmp_path / "drill.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "duration": 12.0,
                "trainer": {"path": "tasks", "stiffness": 500.0},
                "trainee": {"hand": "trainer", "skill": 0.2, "lag": 0.5},
                "authority": [{"t": 0.0, "a": 1.0}, {"t": 6.0, "a": 0.25}],
            }
        )
    )
    scenario = load_scenario(path)
    assert scenario.name == "drill" and scenario.duration == 12.0
    assert scenario.trainer.stiffness == 500.0 and scenario.trainer.path == "tasks"
    assert scenario.trainee.path == "tracking"  # from hands.trainer
    assert scenario.trainee.effective_lag == pytest.approx(0.4)


@pytest.mark.parametrize(
    "entry, message",
    [
        (
            {"duration": 5.0, "authority": [{"t": 0.0, "a": 1.5}]},
            r"authority'\[0\]: 'a' must be in \[0, 1\]",
        ),
        ({"duration": 5.0, "authority": [{"t": 1.0, "a": 1.0}]}, "must start at t: 0"),
        (
            {"duration": 5.0, "authority": [{"t": 0.0, "a": 1.0}, {"t": 0.0, "a": 0.5}]},
            r"\[1\]: 't' must increase",
        ),
        (
            {"duration": 5.0, "authority": [{"t": 0.0, "a": 1.0}, {"t": 9.0, "a": 0.5}]},
            "past the duration",
        ),
        (
            {"duration": 5.0, "authority": [{"t": 0.0, "a": 1.0}], "speed": 2},
            r"unknown key\(s\) \['speed'\]",
        ),
        ({"authority": [{"t": 0.0, "a": 1.0}]}, "missing key 'duration'"),
        ({"duration": -1.0, "authority": [{"t": 0.0, "a": 1.0}]}, "'duration' must be > 0"),
        (
            {"duration": 5.0, "trainee": "ghost", "authority": [{"t": 0.0, "a": 1.0}]},
            "unknown hand 'ghost'",
        ),
        (
            {"duration": 5.0, "trainer": {"skil": 1.0}, "authority": [{"t": 0.0, "a": 1.0}]},
            r"'trainer': unknown key\(s\) \['skil'\]",
        ),
        (
            {"duration": 5.0, "trainer": {"damping": "soft"}, "authority": [{"t": 0.0, "a": 1.0}]},
            "damping must be a finite number, got 'soft'",
        ),
    ],
)
def test_scenario_errors_name_the_bad_key_and_value(tmp_path, entry, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(entry))
    with pytest.raises(ConfigError, match=message):
        load_scenario(path)


def test_an_unknown_scenario_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown scenario 'nope'.*follow_trainer"):
        load_scenario("nope")


# ---------------------------------------------------------------------- the command line
@pytest.mark.slow
def test_the_cli_writes_the_table_and_its_sidecar(tmp_path, capsys):
    out = tmp_path / "trainee.npy"
    done = subprocess.run(
        python_module_cmd(
            "arash_control.training.hands",
            "--role",
            "trainee",
            "--scenario",
            "shared",
            "--out",
            str(out),
            "--duration",
            "5",
            "--skill",
            "0.8",
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert f"wrote {out}" in done.stdout and "skill 0.8" in done.stdout
    table = np.load(out)
    sidecar = json.loads(hand_sidecar(out).read_text())
    assert table.shape == (5001, 3) and table.dtype == np.float64
    assert sidecar["period"] == PERIOD and sidecar["stiffness"] == 300.0
    assert sidecar["role"] == "trainee" and sidecar["scenario"] == "shared"
    spec = replace(load_scenario("shared").trainee, skill=0.8)
    assert np.array_equal(table, build_table(spec, 5.0, config=CONFIG, model=MODEL))
    # a bad scenario: refused by the entry point the command runs (here: no process needed)
    from arash_control.training import hands

    capsys.readouterr()
    with pytest.raises(SystemExit) as refused:
        hands.main(["--role", "trainer", "--scenario", "nope", "--out", str(out)])
    assert refused.value.code == 2 and "unknown scenario 'nope'" in capsys.readouterr().err


@pytest.mark.slow
def test_emulator_arguments_give_the_emulator_the_scenarios_hand(tmp_path):
    """The launcher's entry: the table written, the options that load it back with the hand's
    K, B and the configured grip and period (from the sidecar)."""
    from arash_driver.emulator import EmulatorSettings, build_parser
    from arash_driver.emulator_faults import load_hand

    from arash_control.training.hands import emulator_arguments

    scenario = load_scenario("follow_trainee")
    out = tmp_path / "trainee_hand.npy"
    arguments = emulator_arguments(scenario, "trainee", out, epoch_ns=123)
    assert arguments == ["--hand-table", str(out), "--hand-epoch-ns", "123"]
    parser = build_parser(EmulatorSettings.from_config(ConsoleConfig.load()))
    hand = load_hand(parser.parse_args(arguments))
    assert (hand.stiffness, hand.damping, hand.grip, hand.period, hand.epoch_ns) == (
        scenario.trainee.stiffness,
        scenario.trainee.damping,
        GRIP,
        PERIOD,
        123,
    )
    assert hand.sources["stiffness"] == "trainee_hand.json"
    assert np.array_equal(
        hand.targets, build_table(scenario.trainee, scenario.duration, config=CONFIG, model=MODEL)
    )
    assert emulator_arguments(scenario, "trainer", tmp_path / "t.npy") == [
        "--hand-table",
        str(tmp_path / "t.npy"),
    ]


# ---------------------------------------------------------------------- the native hand
@pytest.fixture
def host_factory():
    hosts: list[RawHost] = []

    def make(port: int) -> RawHost:
        hosts.append(RawHost(port))
        return hosts[-1]

    yield make
    for host in hosts:
        host.close()


def gravity_host_dac(model: ConsoleModel):
    """DAC codes of g(q) at the STATE's measured position (the truth's rigid body)."""

    def dac_of(state: P.State) -> tuple[int, int, int]:
        q = np.array(state.counts) * PER_COUNT
        return tuple(int(round(x)) for x in model.gravity(q) / PER_CODE)

    return dac_of


def hand_rows(rows: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    def cols(*names: str) -> np.ndarray:
        return np.array([[float(row[n]) for n in names] for row in rows])

    return (
        cols("q_phi", "q_psi", "q_d"),
        cols("qd_phi", "qd_psi", "qd_d"),
        cols("hand_fx", "hand_fy", "hand_fz"),
        cols("hand_target_x", "hand_target_y", "hand_target_z"),
    )


@pytest.mark.slow
def test_the_hand_draws_the_tip_to_its_target_with_the_force_it_logs(tmp_path, host_factory):
    """Lock-step, no joint losses, the host compensating gravity: the tip follows a target that
    moves 4 mm in 0.5 s and then holds; every logged force is K (x_t - x) + B (xd_t - J qd)
    recomputed here from the logged state; the exit summary is those forces' max and RMS."""
    pose = np.array([0.0, 0.3, 0.004])
    start, goal = hand_point(pose), hand_point([0.02, 0.32, 0.008])
    moving = start + minimum_jerk(np.linspace(0.0, 1.0, 501))[:, None] * (goal - start)
    table_path = tmp_path / "hand.npy"
    stiffness, damping = 400.0, 4.0
    write_hand_table(
        table_path, moving, period=PERIOD, stiffness=stiffness, damping=damping, grip=GRIP
    )
    ticks = 1500
    args = (
        "--quiet",
        "--lockstep",
        "--no-losses",
        "--initial-pose",
        *map(str, pose),
        "--hand-table",
        str(table_path),
    )
    truth_model = ConsoleModel.load("identified")
    with emulator(tmp_path, *args) as run:
        host = host_factory(run.port)
        host.send()
        answer_lockstep(
            host, ticks, flags_of=lambda s: P.FLAG_ENABLE, dac_of=gravity_host_dac(truth_model)
        )
        assert run.stop() == 0
    rows = run.truth()[:ticks]
    q, qd, force, target = hand_rows(rows)
    first_enabled = next(i for i, row in enumerate(rows) if int(row["status"]) & P.STATUS_ENABLED)
    for k in range(ticks):
        j = min(max(k - first_enabled, 0), len(moving) - 1)
        assert np.array_equal(target[k], moving[j]), k
        x, _, jacobian = MODEL.forward_kinematics_and_jacobian(q[k] - [0.0, 0.0, GRIP])
        moving_now = 0 <= k - first_enabled < len(moving) - 1
        xd_target = (moving[j + 1] - moving[j]) / PERIOD if moving_now else np.zeros(3)
        expected = stiffness * (target[k] - x) + damping * (xd_target - jacobian[:3] @ qd[k])
        assert np.abs(force[k] - expected).max() < 1e-9, (k, force[k], expected)
    held = np.array([hand_point(row) for row in q])
    error = np.linalg.norm(held - target, axis=1)
    travel = np.linalg.norm(goal - start)
    assert error[0] < 1e-9 and travel > 3.9e-3
    assert error[-1] < 0.05 * travel, error[-1]  # drawn to the target
    assert np.linalg.norm(q[-1] - [0.02, 0.32, 0.008]) < 0.05 * np.linalg.norm([0.02, 0.02, 0.004])
    # applied as J_P^T F: plant.py's ConsolePlant (the emulator's oracle) replays the run with
    # the logged efforts and forces and stays on the logged state
    oracle = ConsolePlant(
        PlantOptions(viscous=False, coulomb=False, elasticity=False), initial_pose=pose
    )
    effort = np.array([[float(row[f"effort_{j}"]) for j in ("phi", "psi", "d")] for row in rows])
    for k in range(ticks):
        assert np.abs(oracle.q - q[k]).max() <= 1e-11, k
        shifted = q[k] - [0.0, 0.0, GRIP]
        oracle.step(effort[k], external=MODEL.jacobian(shifted)[:3].T @ force[k])
    exit_event = run.events()[-1]
    every = run.truth()  # one row per tick here (lock-step, no hold): the summary's ticks
    magnitude = np.linalg.norm(hand_rows(every)[2], axis=1)
    assert exit_event["hand"]["ticks"] == len(every) == exit_event["ticks"]
    assert exit_event["hand"]["max_n"] == pytest.approx(magnitude.max(), rel=1e-9)
    assert exit_event["hand"]["rms_n"] == pytest.approx(np.sqrt(np.mean(magnitude**2)), rel=1e-9)
    assert "hand |F| max" in run.process.output()


@pytest.mark.slow
def test_a_passive_hand_only_damps_and_a_held_mechanism_feels_no_hand(tmp_path, host_factory):
    """K = 0: the force is -B J qd. With --hold-until-enabled the hand does not act (force 0)
    until the amplifiers are enabled."""
    pose = np.array([0.05, 0.4, 0.006])
    table_path = tmp_path / "passive.npy"
    write_hand_table(
        table_path, HAND0[None, :], period=PERIOD, stiffness=0.0, damping=5.0, grip=GRIP
    )
    args = (
        "--quiet",
        "--lockstep",
        "--hold-until-enabled",
        "--initial-pose",
        *map(str, pose),
        "--hand-table",
        str(table_path),
    )
    with emulator(tmp_path, *args) as run:
        host = host_factory(run.port)
        host.send()
        enable_from = 50
        answer_lockstep(host, 600, flags_of=lambda s: P.FLAG_ENABLE if s.seq >= enable_from else 0)
        assert run.stop() == 0
    rows = run.truth()[:600]
    q, qd, force, target = hand_rows(rows)
    enabled = [bool(int(row["status"]) & P.STATUS_ENABLED) for row in rows]
    first = enabled.index(True)
    assert first > 10
    assert np.abs(force[:first]).max() == 0.0 and np.abs(qd[:first]).max() == 0.0
    assert np.abs(target - HAND0).max() == 0.0
    for k in range(first, len(rows)):
        jacobian = MODEL.jacobian(q[k] - [0.0, 0.0, GRIP])[:3]
        assert np.abs(force[k] + 5.0 * jacobian @ qd[k]).max() < 1e-12, k
    assert np.abs(force[first + 100 :]).max() > 1e-4  # it fell under gravity: the damper pushed


@pytest.mark.slow
def test_an_epoch_puts_hand_time_on_the_monotonic_clock(tmp_path, host_factory):
    """Hand time = CLOCK_MONOTONIC - epoch: an epoch 60 s ago puts the hand past the end of a
    1 s table from the first tick (the enabled-tick clock would start at its first row)."""
    table = HAND0 + np.linspace(0.0, 1e-3, 1001)[:, None]
    table_path = tmp_path / "epoch.npy"
    write_hand_table(table_path, table, period=PERIOD, stiffness=100.0, damping=1.0, grip=GRIP)
    epoch = time.monotonic_ns() - 60_000_000_000
    args = (
        "--quiet",
        "--lockstep",
        "--hand-table",
        str(table_path),
        "--hand-epoch-ns",
        str(epoch),
    )
    with emulator(tmp_path, *args) as run:
        host = host_factory(run.port)
        host.send()
        answer_lockstep(host, 50, flags_of=lambda s: P.FLAG_ENABLE)
        assert run.stop() == 0
    target = hand_rows(run.truth()[:50])[3]
    assert np.abs(target - table[-1]).max() == 0.0


@pytest.mark.slow
def test_sigusr1_starts_hand_time_whenever_the_console_was_enabled(tmp_path, host_factory):
    """--hand-start-on-signal: enabled from the first tick, the hand holds the table's first row
    until SIGUSR1; from the tick its ``hand_started`` event names, row k of the table is the
    target k ticks later (lock-step: exact). The training launcher's two hands start so, together."""
    table = HAND0 + np.linspace(0.0, 2e-3, 201)[:, None]
    table_path = tmp_path / "signal.npy"
    write_hand_table(table_path, table, period=PERIOD, stiffness=100.0, damping=1.0, grip=GRIP)
    args = ("--quiet", "--lockstep", "--hand-table", str(table_path), "--hand-start-on-signal")
    with emulator(tmp_path, *args) as run:
        host = host_factory(run.port)
        host.send()
        enabled = lambda s: P.FLAG_ENABLE  # noqa: E731
        answer_lockstep(host, 80, flags_of=enabled)
        run.process.signal(signal.SIGUSR1)
        # the handler runs in the emulator's main thread: answer until its event is logged
        deadline = time.monotonic() + 30.0
        while not any(e["event"] == "hand_started" for e in run.events()):
            assert time.monotonic() < deadline, "no hand_started event 30 s after SIGUSR1"
            answer_lockstep(host, 10, flags_of=enabled)
        answer_lockstep(host, 150, flags_of=enabled)
        assert run.stop() == 0
    (started,) = [e for e in run.events() if e["event"] == "hand_started"]
    rows = run.truth()
    ticks = np.array([round(float(row["t"]) / PERIOD) for row in rows])
    target = hand_rows(rows)[3]
    start = round(started["t"] / PERIOD)
    assert start >= 80, started  # not before the signal, though enabled from the first tick
    before = ticks < start
    assert before.sum() >= 80 and np.abs(target[before] - table[0]).max() == 0.0
    after = (ticks >= start) & (ticks < start + len(table))
    assert after.sum() >= 150
    expected = table[ticks[after] - start]
    assert np.abs(target[after] - expected).max() < 1e-12


@pytest.mark.slow
def test_hand_options_are_checked_naming_them(tmp_path):
    bad_table = tmp_path / "bad.npy"
    np.save(bad_table, np.zeros((4, 2)))
    nan_table = tmp_path / "nan.npy"
    np.save(nan_table, np.full((3, 3), np.nan))
    good = tmp_path / "good.npy"
    write_hand_table(good, HAND0[None, :], period=PERIOD, stiffness=100.0, damping=1.0)
    cases = [
        (("--hand-stiffness", "10"), "--hand-stiffness needs --hand-table"),
        (("--hand-table", str(bad_table)), "N x 3"),
        (("--hand-table", str(nan_table)), "finite"),
        (("--hand-table", str(tmp_path / "none.npy")), "cannot read"),
        (("--hand-table", str(good), "--hand-damping", "-1"), "--hand-damping"),
        (("--hand-table", str(good), "--hand-period", "0"), "--hand-period"),
        (("--hand-table", str(good), "--hand-grip", "-0.1"), "--hand-grip"),
        (("--hand-start-on-signal",), "--hand-start-on-signal needs --hand-table"),
        (
            ("--hand-table", str(good), "--hand-epoch-ns", "5", "--hand-start-on-signal"),
            "one hand clock, not both",
        ),
    ]
    # Every case through the emulator's entry point in one child process (main() places the
    # process it runs in, so not in this one): its exit code and what it wrote to stderr.
    done = subprocess.run(
        [sys.executable, "-c", CHECK_OPTIONS, json.dumps([["--port", "0", *a] for a, _ in cases])],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(results) == len(cases)
    for (args, message), (code, stderr) in zip(cases, results):
        assert code == 2 and message in stderr, (args, code, stderr)


#: Runs ``arash_driver.emulator.main`` on each argument list of argv[1] (JSON) and prints, as
#: JSON, each run's exit code (its return value or SystemExit's) and its stderr.
CHECK_OPTIONS = textwrap.dedent(r"""
    import contextlib, io, json, sys
    from arash_driver.emulator import main

    results = []
    for args in json.loads(sys.argv[1]):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            try:
                code = main(args)
            except SystemExit as exc:
                code = exc.code
        results.append([code, err.getvalue()])
    print(json.dumps(results))
""")


ALLOCATIONS = textwrap.dedent(r"""
    import json, socket, sys, time
    import numpy as np
    from arash_driver import _native, protocol as P
    from arash_driver.plant import PlantOptions, native_plant

    def run(epoch_ns, hold):
        options = _native.emulator.EmulatorOptions()
        options.port = 0
        options.lockstep = True
        options.max_ticks = 1200
        options.truth_rows = True
        options.hold_until_enabled = hold
        table = np.array(sys.argv[1:4], dtype=float) + np.linspace(0, 2e-3, 700)[:, None]
        options.set_hand(300.0, 3.0, table, 0.001, epoch_ns, 0.1)
        options.set_hand_force(np.array([0.2, 0.0, -0.1]), 300, 900)
        plant = native_plant(PlantOptions(), initial_pose=[0.0, 0.3, 0.004])
        emulator = _native.emulator.Emulator(options, plant)
        port = emulator.bind()
        emulator.start()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # A short timeout: after its last tick the emulator sends nothing more, and the loop
        # looks at `finished` again (a long one made the test wait it out, 4 times).
        sock.settimeout(0.2)
        seq = 1
        sock.sendto(P.encode_command(P.Command(seq, 0, (0, 0, 0), 0)), ("127.0.0.1", port))
        deadline = time.monotonic() + 120.0
        while not emulator.finished and time.monotonic() < deadline:
            try:
                state = P.decode_state(sock.recv(2048))
            except socket.timeout:
                continue
            seq += 1
            flags = P.FLAG_ENABLE if state.seq > 100 else 0
            sock.sendto(P.encode_command(P.Command(seq, state.seq, (300, -200, 100), flags)),
                        ("127.0.0.1", port))
            emulator.pop_truth(4096)
            emulator.pop_events(4096)
        emulator.join()
        stats = emulator.stats()
        return {"allocations": stats["loop_allocations"], "ticks": stats["ticks"],
                "hand_ticks": stats["hand"]["ticks"]}

    print(json.dumps({"ticks_clock": run(0, True), "epoch_clock": run(time.monotonic_ns(), False)}))
""")


@pytest.mark.slow
def test_the_tick_loop_with_a_hand_never_allocates(tmp_path):
    shim = build_shim(tmp_path)
    script = tmp_path / "hand_allocations.py"
    script.write_text(ALLOCATIONS)
    done = subprocess.run(
        [sys.executable, str(script), *map(str, HAND0)],
        env={**os.environ, "LD_PRELOAD": str(shim)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    for name, run in outcome.items():
        assert run["ticks"] == 1200 and run["hand_ticks"] > 1000, (name, run)
        assert run["allocations"] == 0, (name, run)
    # without the shim the loop says it did not count
    plain_run = subprocess.run(
        [sys.executable, str(script), *map(str, HAND0)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert plain_run.returncode == 0, plain_run.stderr
    counted = json.loads(plain_run.stdout.strip().splitlines()[-1])
    assert all(run["allocations"] == -1 for run in counted.values())
