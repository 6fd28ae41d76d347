"""Task sessions on the virtual eye through the launchers (issue 24, phase 2, the task side).

Real processes, real UDP on loopback, real DDS (the run's ROS_DOMAIN_ID), real session bags.
The one-console runs are lock-step (``--lockstep``, stopped by ``--commanded N``: N ticks with
the controller's effort from the enable, whatever the machine's speed): the emulated hand plays
its table tick by tick, so the tip path and the scores are the same on a loaded machine, and the
verdict "the emulated trainer scores better than the emulated impaired trainee on every task,
and the trainee's score rises with its skill" is by the numbers. The training run is real time:
it checks only what holds whatever the load (both consoles scored from the bag and indexed).

Each task's three consoles (the trainer's hand, the trainee's at skill 0.9 and 0.5) run at once,
in their own namespaces: about 45-85 s per task on a loaded 2-core machine.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml

from support import REPO

from arash_control.eye import progress
from arash_dynamics.eye_config import EyeConfig, TasksConfig
from arash_control.eye.index import connect, rows
from arash_control.eye.task_hands import load_grip, task_path
from arash_control.session.bag_metadata import EYE_TASK_KEY
from arash_control.session.bag_reader import bag_info
from arash_control.session.session_report import write_report
from arash_control.training.report import write_training_report

CONSOLE = REPO / "ros_ws" / "launch_console.py"
TRAINING = REPO / "ros_ws" / "launch_training.py"
pytestmark = [pytest.mark.ros, pytest.mark.slow]
EYE = EyeConfig.load()
TASKS = TasksConfig.load(EYE)
#: The hands of each task's runs: (name, role, skill): the trainer's (no impairment), the
#: trainee's at its default skill 0.5 and at 0.9.
HANDS = (("trainer", "trainer", None), ("skill9", "trainee", 0.9), ("skill5", "trainee", 0.5))


def _run(cmd: list[str], log: Path, timeout: float) -> int:
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
            raise


def _commanded(task: str) -> int:
    """Ticks from the enable: the task's path, the trainee's lag at skill 0.5 (0.1 s), 0.5 s
    to spare."""
    return int(round((task_path(EYE, TASKS.task(task)).duration + 0.1 + 0.5) * 1000))


def _console(tmp: Path, task: str, name: str, role: str, skill: float | None) -> dict:
    run_dir = tmp / f"{task}_{name}"
    cmd = [
        sys.executable, "-P", str(CONSOLE),
        "--ns", f"/eye_{task}_{name}", "--run-dir", str(run_dir), "--emulator-port", "0",
        "--lockstep", "--enable", "--commanded", str(_commanded(task)), "--no-dynamics",
        "--record", "--emulator-arg=--quiet",
        "--task", task, "--hand", role, "--trainee", f"T-{name}", "--trainer", "dr-a",
        "--index", str(tmp / "index.sqlite"),
        *(["--skill", str(skill)] if skill is not None else []),
        # No CRTK measured_cp/cv/cf: nothing here reads them, and at crtk_rate (250 Hz of wall
        # time, whatever the lock-step board's pace) they were the console's largest Python
        # cost: their thread, and the recorder's executor woken for each (about a fifth of a
        # run's CPU). The scores are of measured_js, from the core's ring.
        "--driver-param", "crtk_rate:=0.0",
    ]  # fmt: skip
    code = _run(cmd, tmp / f"{task}_{name}.log", timeout=400)
    log = (tmp / f"{task}_{name}.log").read_text(errors="replace")
    assert code == 0, log
    return {"run_dir": run_dir, "bag": run_dir / "session_bag", "log": log, "person": f"T-{name}"}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Per task, the three consoles' runs (at once); each result's index row by its person."""
    tmp = tmp_path_factory.mktemp("eye_tasks")
    out: dict[str, dict[str, dict]] = {}
    for task in ("navigation", "anti_tremor", "peel"):
        # peel (the smallest margin) once more with the trainer's hand: the repeatability
        hands = HANDS + ((("again", "trainer", None),) if task == "peel" else ())
        with ThreadPoolExecutor(len(hands)) as pool:
            futures = {
                name: pool.submit(_console, tmp, task, name, role, skill)
                for name, role, skill in hands
            }
            out[task] = {name: f.result() for name, f in futures.items()}
    db = connect(tmp / "index.sqlite")
    try:
        for task, runs in out.items():
            for run in runs.values():
                (run["row"],) = [r for r in rows(db, person=run["person"]) if r.task == task]
    finally:
        db.close()
    return tmp, out


@pytest.mark.parametrize("task", ["navigation", "anti_tremor", "peel"])
def test_the_trainer_outscores_the_impaired_trainee_whose_score_rises_with_skill(sessions, task):
    """The issue's target, by the numbers: score(trainer) > score(trainee, 0.9) >
    score(trainee, 0.5), each from the session's bag (lock-step: the same on any machine); the
    trainer's hand completes the task (it is the reference), and the tremor index rises as the
    skill falls (tremor is one of what the skill scales)."""
    _, out = sessions
    runs = {name: out[task][name] for name, _, _ in HANDS}
    scores = {name: runs[name]["row"].metrics["score"] for name in runs}
    tremor = {name: runs[name]["row"].metrics["tremor_m"] for name in runs}
    print(task, {k: round(v, 2) for k, v in scores.items()}, tremor)
    assert runs["trainer"]["row"].metrics["completion"] == 1.0
    assert scores["trainer"] > scores["skill9"] > scores["skill5"]
    assert tremor["trainer"] < tremor["skill9"] < tremor["skill5"]


def test_a_lock_step_task_session_is_repeatable(sessions):
    """The same hand twice, at different times from the start-up (each console waits for its
    enable as long as the machine makes it): the same tip path to rounding, so the verdicts above
    are the hands' doing, not the machine's. (The task window starts when the tip goes in, not
    while it rests at the port: before, two such runs scored 44.8 and 43.2.)"""
    _, out = sessions
    first, again = (out["peel"][name]["row"].metrics for name in ("trainer", "again"))
    for metric in ("path_length_m", "peak_force_n", "time_s", "out_of_band_s"):
        assert again[metric] == pytest.approx(first[metric], rel=1e-9, abs=1e-9), metric
    assert again["score"] == pytest.approx(first["score"], abs=0.01)


@pytest.mark.parametrize("task", ["navigation", "peel"])
def test_a_console_task_session_names_its_task_reports_and_indexes_it(sessions, task):
    """One console with the trainee's emulated hand: the driver got eye_task and rendered the
    eye (both wrenches in the bag, one per sample), the bag's custom data names the task with tasks.yaml's targets and the hand that did it, the session report's
    report.json has the task key (score_bag's scores), the index row holds the same scores, and
    progress.sh prints the session for the trainee."""
    tmp, out = sessions
    run = out[task]["skill5"]
    params = yaml.safe_load((run["run_dir"] / "params.yaml").read_text())
    (driver,) = [v["ros__parameters"] for k, v in params.items() if k.endswith("/driver")]
    assert driver["eye_task"] == task
    info = bag_info(run["bag"])
    custom = info.custom_data
    # the core rendered the eye: both wrenches of every sample, from the core's ring
    ns = f"/eye_{task}_skill5"
    for wrench in ("eye/tissue_wrench", "eye/rendered_wrench"):
        assert info.topics[f"{ns}/{wrench}"].count == info.topics[f"{ns}/measured_js"].count
    recorded = yaml.safe_load(custom[EYE_TASK_KEY])
    assert recorded["name"] == task
    assert np.allclose(recorded["targets"], TASKS.task(task).targets, rtol=0, atol=1e-15)
    hand = recorded["hands"]["trainee"]
    assert hand["skill"] == 0.5 and (hand["stiffness"], hand["damping"]) == load_grip()
    assert custom["trainee"] == run["person"]
    report = write_report(run["bag"], tmp / f"report_{task}")
    block = json.loads((tmp / f"report_{task}" / "report.json").read_text())["task"]
    assert block == json.loads(json.dumps(report.content["task"]))
    assert block["name"] == task and list(block["consoles"]) == ["trainee"]
    scores = block["consoles"]["trainee"]
    row = run["row"]
    assert row.bag == str(run["bag"]) and row.role == "trainee" and row.person == run["person"]
    for metric in ("score", "completion", "time_s", "path_length_m", "retina_contacts"):
        assert scores[metric] == pytest.approx(row.metrics[metric], rel=1e-12), metric
    assert f"task {task}: trainee ({run['person']}) score {row.metrics['score']:.1f}" in run["log"]
    if task == "peel":
        # the hands press into the retina; the trainer's reaches the band, the trainee's offset
        # (about 0.1 mm out along the instrument at skill 0.5) keeps it shallower, longer out
        lo, hi = TASKS.task("peel").force_band
        trainer = out[task]["trainer"]["row"].metrics
        assert scores["retina_contacts"] >= 1 and 0.0 < scores["peak_force_n"] < 2 * hi
        assert lo < trainer["peak_force_n"] < 2 * hi
        assert trainer["out_of_band_s"] < scores["out_of_band_s"]
    else:
        assert scores["retina_contacts"] == 0 and scores["peak_force_n"] == 0.0


def test_progress_shows_the_launcher_indexed_sessions(sessions, capsys):
    tmp, out = sessions
    person = out["navigation"]["skill5"]["person"]
    assert progress.main(["--trainee", person, "--index", str(tmp / "index.sqlite")]) == 0
    text = capsys.readouterr().out
    for task in ("navigation", "anti_tremor", "peel"):
        score = out[task]["skill5"]["row"].metrics["score"]
        assert task in text and f"{score:.1f}" in text


def test_a_training_task_session_scores_and_indexes_both_consoles(tmp_path):
    """ros_ws/training.sh --task anti_tremor --seconds S --record: both emulated hands do the
    task (the trainer's, the trainee's with its impairments), both drivers got eye_task, the bag
    is a training bag that names the task, the training report's report.json has the task key
    for both roles, and the index has both consoles' rows. Real time: only what holds whatever
    the load is asserted (both scored, finite, the trainer's tip on the target)."""
    run_dir = tmp_path / "training"
    index = tmp_path / "index.sqlite"
    seconds = task_path(EYE, TASKS.task("anti_tremor")).duration + 1.0
    cmd = [
        sys.executable, "-P", str(TRAINING),
        "--task", "anti_tremor", "--seconds", f"{seconds:g}", "--record",
        "--run-dir", str(run_dir), "--trainer", "dr-a", "--trainee", "T-017",
        "--skill", "0.25", "--index", str(index), "--emulator-port", "0",
    ]  # fmt: skip
    code = _run(cmd, tmp_path / "training.log", timeout=180)
    log = (tmp_path / "training.log").read_text(errors="replace")
    assert code == 0, log
    params = yaml.safe_load((run_dir / "params.yaml").read_text())
    assert params["/trainer/driver"]["ros__parameters"]["eye_task"] == "anti_tremor"
    assert params["/trainee/driver"]["ros__parameters"]["eye_task"] == "anti_tremor"
    info = bag_info(run_dir / "session_bag")
    custom = info.custom_data
    for role in ("trainer", "trainee"):  # each console renders the eye (recorded over DDS)
        assert info.topics[f"/{role}/eye/tissue_wrench"].count > 1000
    recorded = yaml.safe_load(custom[EYE_TASK_KEY])
    assert recorded["name"] == "anti_tremor" and "training" in custom
    assert recorded["hands"]["trainee"]["skill"] == 0.25
    assert recorded["hands"]["trainer"]["skill"] == 1.0
    db = connect(index)
    try:
        found = {r.role: r for r in rows(db)}
    finally:
        db.close()
    assert set(found) == {"trainer", "trainee"}
    assert found["trainer"].person == "dr-a" and found["trainee"].person == "T-017"
    report = write_training_report(run_dir / "session_bag", tmp_path / "report")
    block = report.content["task"]
    assert block["name"] == "anti_tremor" and set(block["consoles"]) == {"trainer", "trainee"}
    for role, row in found.items():
        assert block["consoles"][role]["score"] == pytest.approx(row.metrics["score"], rel=1e-12)
        assert math.isfinite(row.metrics["score"]) and row.metrics["time_s"] > 0
    # the trainer's hand reaches the target and holds it: not necessarily for all of `hold` in
    # the bag, whose DDS recorder loses samples on a loaded machine (seen: 1415 of the trainer's
    # measured_js at a load of 18, completion 0.87)
    assert found["trainer"].metrics["completion"] > 0.0
