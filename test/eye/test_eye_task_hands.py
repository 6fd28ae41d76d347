"""The emulated hands' task paths (arash_control.eye.task_hands) and the task session's bag
metadata (eye_task): checked against the task's own definition and an independent geometry.

No processes here; the launcher runs are test/integration/test_eye_task_sessions.py.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from arash_dynamics.eye_config import EyeConfig, EyeConfigError, TasksConfig
from arash_control.eye.scoring import (
    ScoringError,
    recorded_task,
    session_task_metadata,
    task_metadata,
)
from arash_control.eye.task_hands import load_grip, load_hand_fields, task_hand, task_path
from arash_control.session.bag_metadata import (
    CUSTOM_DATA_KEYS,
    EYE_TASK_KEY,
    BagError,
    eye_task_metadata,
    to_yaml,
)
from arash_control.training.hands import HandConfig, build_table, grip_point, initial_pose
from arash_dynamics.model import ConsoleModel

MODEL = ConsoleModel.load("cad")
EYE = EyeConfig.load()
TASKS = TasksConfig.load(EYE)


def _dense(path, step: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, path.duration + step, step)
    return t, path(t)


@pytest.mark.parametrize("name", ["navigation", "anti_tremor", "peel"])
def test_a_task_path_starts_at_rest_at_the_port_and_stays_in_the_eye(name):
    """The joint path starts at the emulator's initial pose (the tip at the port) with zero
    velocity, is continuous (no step larger than the speed allows), stays in the workspace,
    never enters the lens, and only the peel's touches the retina."""
    task = TASKS.task(name)
    path = task_path(EYE, task)
    t, q = _dense(path)
    assert np.allclose(q[0], initial_pose(), atol=1e-12)
    assert np.allclose(q[1], q[0], atol=1e-8)  # minimum jerk: at rest at t = 0
    assert np.all(q >= MODEL.workspace_lower) and np.all(q <= MODEL.workspace_upper)
    tips = np.array([MODEL.tip_position(row) for row in q[::10]])
    steps = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert steps.max() < 0.25e-3  # < 25 mm/s (the insertion: 20 mm in 2 s): no jump anywhere
    # independent geometry: after the insertion (from the port, on the globe) inside the
    # sphere (peel: at most its aimed depth, 0.325 mm, into the wall), always outside the lens
    inside = tips[t[::10] > HandConfig.load().approach_time]
    centre_distance = np.linalg.norm(inside - EYE.centre, axis=1)
    assert np.all(centre_distance < EYE.radius + 0.35e-3)
    lens = EYE.centre + (EYE.radius - EYE.lens_depth) * EYE.anterior_axis
    assert np.all(np.linalg.norm(tips - lens, axis=1) > EYE.lens_radius)
    if name == "peel":
        assert centre_distance.max() > EYE.radius  # it presses in
    else:
        assert centre_distance.max() < EYE.radius - 0.5e-3  # never near the retina


@pytest.mark.parametrize("name", ["navigation", "anti_tremor"])
def test_the_nominal_path_dwells_on_every_target_in_order(name):
    """Each target is held (to the inverse kinematics' rounding) for the configured dwell or
    hold, in the order of tasks.yaml."""
    task = TASKS.task(name)
    fields = load_hand_fields(name)
    path = task_path(EYE, task)
    t, q = _dense(path)
    tips = np.array([MODEL.tip_position(row) for row in q])
    held = fields["dwell"] if name == "navigation" else task.hold + fields["hold_margin"]
    first_times = []
    for target in task.targets:
        at = np.linalg.norm(tips - target, axis=1) < 1e-9
        assert at.sum() * 0.001 == pytest.approx(held, abs=0.01)  # + the legs' last ms
        first_times.append(t[np.argmax(at)])
    assert first_times == sorted(first_times)


def test_the_peel_path_keeps_its_depth_along_the_waypoints():
    """Between the press and the lift the hand aims a constant depth into the retina, where the
    rendered retina (g k) and the hand's grip (K) balance with the tip ``depth`` in: the aim is
    ``depth (1 + g k / K)`` (force balance K (aim - depth) = g k depth, solved here), the tissue
    force k depth inside the band; the aim passes within 1 um of every waypoint's radial
    projection."""
    task = TASKS.task("peel")
    fields = load_hand_fields("peel")
    path = task_path(EYE, task)
    grip, _ = load_grip()
    rendered = EYE.force_gain * EYE.retina_stiffness
    aim = fields["depth"] + rendered * fields["depth"] / grip
    assert grip * (aim - fields["depth"]) == pytest.approx(rendered * fields["depth"], rel=1e-12)
    legs = path.legs
    begin = path.approach_time + legs[0].duration
    end = path.duration - legs[-1].duration
    t = np.linspace(begin, end, 2000)
    tips = np.array([MODEL.tip_position(row) for row in path(t)])
    depth = np.linalg.norm(tips - EYE.centre, axis=1) - EYE.radius
    assert np.allclose(depth, aim, atol=1e-9)
    lo, hi = task.force_band
    assert lo < EYE.retina_stiffness * fields["depth"] < hi
    for waypoint in task.targets:
        pressed = EYE.centre + (EYE.radius + aim) * (waypoint - EYE.centre) / EYE.radius
        assert np.min(np.linalg.norm(tips - pressed, axis=1)) < 1e-6


def test_the_skill_scales_the_impairments_of_the_task_table():
    """The trainee's table at skill 1 is the nominal grip path; at skill s its deviation from it
    is (1 - s) times the deviation at skill 0 once the approach's fade-in is over (offset and
    tremor scale with 1 - s; the lag is checked by the table's shift)."""
    task = TASKS.task("anti_tremor")
    path = task_path(EYE, task)
    config = HandConfig.load()
    nominal = grip_point(MODEL, path(np.arange(0, 9.0, 0.001)), config.grip)

    def table(skill: float) -> np.ndarray:
        spec = task_hand("trainee", skill=skill)
        return build_table(spec, 9.0 - 0.001, joint_path=path, config=config)

    assert np.allclose(table(1.0), nominal, atol=1e-12)
    hold = slice(5000, 8000)  # the hold: the lag does not move a held point
    d0 = table(0.0)[hold] - nominal[hold]
    d_half = table(0.5)[hold] - nominal[hold]
    assert np.abs(d0).max() > 100e-6
    assert np.allclose(d_half, 0.5 * d0, atol=1e-12)
    with pytest.raises(Exception, match="skill"):
        task_hand("trainee", skill=1.5)


def test_a_malformed_hands_entry_is_named(tmp_path):
    path = tmp_path / "tasks.yaml"
    path.write_text(to_yaml({"hands": {"peel": {"depth": 0.0002, "bounce": 1}}}))
    with pytest.raises(EyeConfigError, match=r"hands\.peel.*bounce.*missing"):
        load_hand_fields("peel", path)
    path.write_text(to_yaml({"hands": {"anti_tremor": {"hold_margin": -1.0}}}))
    with pytest.raises(EyeConfigError, match="hold_margin"):
        load_hand_fields("anti_tremor", path)


# ------------------------------------------------------------------------------ bag metadata
def test_eye_task_is_a_custom_data_key_and_round_trips():
    """The recorder's eye_task (a JSON object) comes back from the bag's YAML custom data as
    the task, its targets and the hands; the recorded targets win over tasks.yaml's."""
    assert EYE_TASK_KEY in CUSTOM_DATA_KEYS
    task = TASKS.task("navigation")
    meta = task_metadata(task, {"trainee": {"role": "trainee", "skill": 0.25}})
    stored = to_yaml(eye_task_metadata(json.dumps(meta))).strip()
    back = session_task_metadata({EYE_TASK_KEY: stored})
    assert back["name"] == "navigation" and back["hands"]["trainee"]["skill"] == 0.25
    assert np.allclose(back["targets"], task.targets, atol=0)
    moved = dict(back, targets=(np.asarray(back["targets"]) + [0, 0, 1e-3]).tolist())
    assert np.allclose(recorded_task(task, moved).targets, task.targets + [0, 0, 1e-3])
    assert recorded_task(task, {"name": "navigation"}) is task  # a bare name: the config's
    assert session_task_metadata({EYE_TASK_KEY: "peel"}) == {"name": "peel"}
    assert session_task_metadata({}) is None


@pytest.mark.parametrize(
    "value, message",
    [
        ("[1, 2]", "JSON object"),
        ('{"name": ""}', "name"),
        ('{"name": "peel", "colour": 1}', "unknown key"),
        ('{"name": "peel", "targets": [[0, 0]]}', "targets"),
        ('{"name": "peel", "targets": [[0, 0, NaN]]}', "targets"),
        ("not json", "not JSON"),
    ],
)
def test_malformed_eye_task_metadata_is_refused(value, message):
    with pytest.raises(BagError, match=message):
        eye_task_metadata(value)
    if value.startswith("{"):
        with pytest.raises(ScoringError):
            session_task_metadata({EYE_TASK_KEY: value})


def test_the_task_hands_reach_the_targets_well_inside_the_radius():
    """What the hand aims at: the tip of the nominal joint path reaches every target to the
    inverse kinematics' rounding, so a trainer's miss is the console's and the hand's doing."""
    for name in ("navigation", "anti_tremor"):
        task = TASKS.task(name)
        path = task_path(EYE, task)
        t, q = _dense(path, 0.01)
        tips = np.array([MODEL.tip_position(row) for row in q])
        for target in task.targets:
            assert np.min(np.linalg.norm(tips - target, axis=1)) < 1e-9
    assert math.isfinite(path.duration)
