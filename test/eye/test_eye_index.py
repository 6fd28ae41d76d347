"""The session index from real session bags (the project's BagWriter, mcap), rebuilt from them,
and the progress report.

The bags: anti-tremor sessions in which each console's tip holds over the target with a 10 Hz
tremor of a known amplitude (a steadier hand scores higher, by construction): two training
sessions (trainer and trainee consoles in one bag, as ros_ws/training.sh records them), one
one-console session of the trainee, and one bag that names no task. The config is a copy of
config/ with the hold shortened to 2 s so that the bags stay short.
"""

from __future__ import annotations

import math
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from arash_control.session.bag_metadata import TYPESTORE, to_yaml
from arash_control.session.bag_writer import BagWriter
from arash_control.eye import progress
from arash_dynamics.eye_config import EyeConfig, TasksConfig
from arash_control.eye.index import (
    METRIC_COLUMNS,
    SessionIndexError,
    connect,
    index_bag,
    rebuild,
    rows,
)
from arash_control.eye.scoring import EYE_TASK_KEY, score_task, tip_samples
from arash_control.session.bag_metadata import training_metadata
from arash_dynamics.config import config_dir
from arash_dynamics.model import ConsoleModel

TS = TYPESTORE
FS = 1000.0
SECONDS = 2.6
HOLD = 2.0
DAY_NS = 86_400 * 1_000_000_000
T0_NS = 1_800_000_000_000_000_000
MODEL = ConsoleModel.load("cad")


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    folder = tmp_path_factory.mktemp("config")
    for path in config_dir().iterdir():
        if path.is_file():
            shutil.copy(path, folder / path.name)
    text = (folder / "tasks.yaml").read_text()
    assert "hold: 5.0" in text
    (folder / "tasks.yaml").write_text(text.replace("hold: 5.0", f"hold: {HOLD}"))
    eye = EyeConfig.load(folder / "eye.yaml")
    return folder, eye, TasksConfig.load(eye, folder / "tasks.yaml")


def _joint_state(ns: int, q, qd) -> bytes:
    stamp = TS.types["builtin_interfaces/msg/Time"](
        sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
    )
    msg = TS.types["sensor_msgs/msg/JointState"](
        header=TS.types["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
        name=["phi", "psi", "d"],
        position=np.asarray(q, dtype=np.float64),
        velocity=np.asarray(qd, dtype=np.float64),
        effort=np.zeros(3),
    )
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _hold_joints(tasks: TasksConfig, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
    target = tasks.task("anti_tremor").targets[0]
    t = np.arange(int(SECONDS * FS)) / FS
    tip = target + amplitude * np.sin(2 * math.pi * 10.0 * t)[:, None] * np.array([0, 1.0, 0])
    q = np.array([MODEL.inverse_kinematics(p) for p in tip])
    return q, np.gradient(q, 1.0 / FS, axis=0)


def _write_bag(path: Path, start_ns: int, consoles: dict, custom: dict) -> None:
    with BagWriter(path, custom_data=custom) as bag:
        for ns in consoles:
            bag.add_topic(f"{ns}/measured_js", "sensor_msgs/msg/JointState")
        for k in range(int(SECONDS * FS)):
            stamp = start_ns + k * 1_000_000
            for ns, (q, qd) in consoles.items():
                bag.write(f"{ns}/measured_js", stamp + 500, _joint_state(stamp, q[k], qd[k]))


def _training_custom(task: str | None) -> dict:
    meta = training_metadata(
        {
            "scenario": {"name": "anti_tremor", "duration": SECONDS},
            "authority_schedule": [[0.0, 1.0]],
            "arrangement": "one_process",
            "coupling": {},
        },
        trainer="dr-a",
        trainee="T-017",
    )
    custom = {"trainer": "dr-a", "trainee": "T-017", "training": to_yaml(meta)}
    if task:
        custom[EYE_TASK_KEY] = task
    return custom


@pytest.fixture(scope="module")
def bags(config, tmp_path_factory):
    _, _, tasks = config
    folder = tmp_path_factory.mktemp("sessions")
    joints = {a: _hold_joints(tasks, a) for a in (2e-6, 40e-6, 20e-6, 10e-6)}
    _write_bag(
        folder / "day1",
        T0_NS,
        {"/trainer": joints[2e-6], "/trainee": joints[40e-6]},
        _training_custom("anti_tremor"),
    )
    _write_bag(
        folder / "day2",
        T0_NS + DAY_NS,
        {"/trainer": joints[2e-6], "/trainee": joints[20e-6]},
        _training_custom("anti_tremor"),
    )
    _write_bag(
        folder / "nested" / "day3_alone",
        T0_NS + 2 * DAY_NS,
        {"/arash": joints[10e-6]},
        {
            "trainee": "T-017",
            "trainer": "dr-a",
            "namespace": "/arash",
            EYE_TASK_KEY: "anti_tremor",
        },
    )
    _write_bag(
        folder / "free_motion", T0_NS + 3 * DAY_NS, {"/arash": joints[10e-6]}, {"trainee": "T-017"}
    )
    return folder, joints


def test_the_index_is_written_from_real_bags(config, bags, tmp_path):
    _, eye, tasks = config
    folder, joints = bags
    db = connect(tmp_path / "index.sqlite")
    session = index_bag(db, folder / "day1", model=MODEL, eye=eye, tasks=tasks)
    assert session is not None and session.task == "anti_tremor"
    assert session.start_ns == T0_NS + 500  # the bag's first message's log time
    got = {r.role: r for r in rows(db)}
    assert set(got) == {"trainer", "trainee"}
    assert got["trainer"].person == "dr-a" and got["trainee"].person == "T-017"
    assert got["trainee"].namespace == "/trainee"
    # the row is what scoring the same joint samples gives (the bag round trip loses nothing)
    t = np.arange(int(SECONDS * FS)) / FS
    task = tasks.task("anti_tremor")
    direct = score_task(eye, task, tasks.scoring, tip_samples(MODEL, eye, task, t, *joints[40e-6]))
    for column in METRIC_COLUMNS:
        assert got["trainee"].metrics[column] == pytest.approx(getattr(direct, column), rel=1e-9)
    # by construction: 40 um of 10 Hz tremor is 28 um RMS; the trainer's 2 um, 1.4 um
    assert got["trainee"].metrics["tremor_m"] == pytest.approx(40e-6 / math.sqrt(2), rel=0.03)
    assert got["trainer"].metrics["tremor_m"] == pytest.approx(2e-6 / math.sqrt(2), rel=0.03)
    assert got["trainer"].metrics["score"] > got["trainee"].metrics["score"]
    assert got["trainee"].metrics["completion"] == 1.0
    # a bag without a task is not indexed
    assert index_bag(db, folder / "free_motion", model=MODEL, eye=eye, tasks=tasks) is None
    assert len(rows(db)) == 2
    # indexing again replaces, not duplicates
    index_bag(db, folder / "day1", model=MODEL, eye=eye, tasks=tasks)
    assert len(rows(db)) == 2
    db.close()


@pytest.mark.slow
def test_the_index_rebuilds_from_the_bags(config, bags, tmp_path):
    _, eye, tasks = config
    folder, _ = bags
    db = connect(tmp_path / "index.sqlite")
    for name in ("day1", "day2", "nested/day3_alone"):
        index_bag(db, folder / name, model=MODEL, eye=eye, tasks=tasks)
    before = [(r.start_ns, r.role, r.person, r.metrics) for r in rows(db)]
    # a stale row that no bag backs goes away on rebuild
    db.execute(
        "INSERT INTO scores (start_ns, role, person, trainee, trainer, task, namespace, bag) "
        "VALUES (1, 'trainee', 'T-017', 'T-017', '', 'peel', '/arash', 'gone')"
    )
    db.commit()
    (folder / "broken").mkdir(exist_ok=True)
    (folder / "broken" / "metadata.yaml").write_text("not: a bag\n")
    warnings: list[str] = []
    counts = rebuild(db, folder, model=MODEL, eye=eye, tasks=tasks, warn=warnings.append)
    assert counts == {"bags": 5, "sessions": 3, "skipped": 1, "no_task": 1}
    assert len(warnings) == 1 and "broken" in warnings[0]
    after = [(r.start_ns, r.role, r.person, r.metrics) for r in rows(db)]
    assert after == before
    assert len(after) == 5  # 2 + 2 + 1 consoles
    db.close()


def test_an_index_of_another_schema_is_refused(tmp_path):
    path = tmp_path / "index.sqlite"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    db.execute("INSERT INTO meta VALUES ('schema_version', '0')")
    db.commit()
    db.close()
    with pytest.raises(SessionIndexError, match="rebuild"):
        connect(path)


@pytest.mark.slow
def test_the_progress_report_of_a_trainee(config, bags, tmp_path, monkeypatch, capsys):
    folder_config, _, _ = config
    folder, _ = bags
    monkeypatch.setenv("ARASH_CONFIG_DIR", str(folder_config))
    index = tmp_path / "lab" / "index.sqlite"
    plot = tmp_path / "progress.png"
    code = progress.main(
        [
            "--trainee",
            "T-017",
            "--index",
            str(index),
            "--rebuild",
            str(folder),
            "--plot",
            str(plot),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    lines = out.splitlines()
    table = [line for line in lines if line[:3].strip().isdigit()]
    assert len(table) == 3  # the trainee's three anti-tremor sessions, in order
    scores = [float(line.split()[3]) for line in table]
    tremors = [float(line.split()[-2]) for line in table]
    # 40, 20, 10 um of tremor: 28.3, 14.1, 7.1 um RMS, the score rising
    np.testing.assert_allclose(tremors, [28.28, 14.14, 7.07], rtol=0.03)
    assert scores[0] < scores[1] < scores[2]
    trainer_scores = [line.split()[-1] for line in table]
    assert trainer_scores[2] == "-"  # the one-console session has no trainer console
    assert float(trainer_scores[0]) > scores[0]
    assert any("reference: trainer dr-a" in line for line in lines)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "matplotlib is not installed" in out
    else:
        assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert progress.main(["--trainee", "T-999", "--index", str(index)]) == 3
