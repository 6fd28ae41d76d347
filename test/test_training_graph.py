"""Dual-user training through its launcher: two emulated consoles over real UDP with their
operators' hands (scenarios of config/training.yaml), their drivers and in-core controllers
coupled (in one process, and in two processes over DDS), the coupling node, and the session bag
of both, read back with the session report's reader.

Real time on a shared machine: the tests assert behaviour (who follows whom, no FAULT, the
authority ramp, every topic there) with bounds a loaded machine keeps; the figures are the
benchmark's (ros_ws/benchmark_training.sh, docs/results/training.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from support import REPO

from arash_control.session.bag_reader import deserialize, iter_raw
from arash_control.training.report import (
    TrainingReportSettings,
    compute_training_metrics,
    load_training,
)
from arash_dynamics.model import ConsoleModel

LAUNCHER = REPO / "ros_ws" / "launch_training.py"
pytestmark = [pytest.mark.ros, pytest.mark.slow]
ROLES = ("trainer", "trainee")


def run_training(run_dir: Path, *extra: str, seconds: float = 5.0) -> dict:
    """Run the launcher to the end: the run's figures (training.json), the bag's metrics and the
    operating states and authority it recorded."""
    cmd = [
        sys.executable,
        "-P",
        str(LAUNCHER),
        "--run-dir",
        str(run_dir),
        "--seconds",
        str(seconds),
        "--record",
        *extra,
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    log = done.stdout + done.stderr
    assert done.returncode == 0, log[-4000:]
    bag = run_dir / "session_bag"
    settings = TrainingReportSettings.load()
    data = load_training(bag, settings=settings)
    metrics, _, _ = compute_training_metrics(
        data, model=ConsoleModel.load("identified"), settings=settings
    )
    states = {
        role: [deserialize(m).state for m in iter_raw(bag, [f"/{role}/operating_state"])]
        for role in ROLES
    }
    return {
        "log": log,
        "figures": json.loads((run_dir / "training.json").read_text()),
        "metrics": metrics,
        "states": states,
        "authority": data.authority.values[:, 0] if data.authority is not None else np.array([]),
        "counts": data.topic_counts,
    }


def assert_no_fault(run: dict) -> None:
    for role, states in run["states"].items():
        assert "ENABLED" in states, (role, states)
        assert "FAULT" not in states, (role, states, run["log"][-3000:])


def assert_follows(run: dict, leader: str, bound_um: float = 300.0) -> None:
    """The other console's tip stays on the leader's: a small distance against the leader's path."""
    deviation = run["metrics"]["deviation"]["tip_distance_um"]
    path_mm = (
        run["metrics"][leader]["path_length_m"] * 1e3
        if "path_length_m" in run["metrics"][leader]
        else None
    )
    assert deviation["rms"] < bound_um, (deviation, path_mm)
    assert path_mm is None or path_mm > 5.0, (
        f"the leading hand moved its console only {path_mm} mm"
    )


def assert_topics(run: dict, arrangement: str) -> None:
    for topic in (
        "/training/authority",
        "/training/tip_distance",
        "/training/trainer_force",
        "/training/trainee_force",
    ):
        assert run["counts"].get(topic, 0) > 100, (topic, run["counts"].get(topic))
    assert "the coupling saw the peer's state" in run["log"]
    if arrangement == "two_process":
        assert "from its publisher to this core's DDS thread" in run["log"]


@pytest.mark.parametrize(
    "scenario, leader, authority, arrangement",
    [
        ("follow_trainer", "trainer", 1.0, "one_process"),
        ("follow_trainee", "trainee", 0.0, "one_process"),
        ("shared", None, 0.5, "one_process"),
        ("follow_trainer", "trainer", 1.0, "two_process"),
    ],
)
def test_the_coupled_consoles_follow_the_leader(
    tmp_path, scenario, leader, authority, arrangement
):
    """a = 1: the trainer's hand moves its console and the trainee's follows; a = 0 the other way
    round; a = 0.5: both hands on the path, the consoles together; the same across two
    processes over DDS."""
    run = run_training(tmp_path / "run", "--scenario", scenario, "--arrangement", arrangement)
    assert_no_fault(run)
    assert_follows(run, leader or "trainer", bound_um=300.0 if leader else 500.0)
    assert np.allclose(run["authority"], authority)
    assert_topics(run, arrangement)


def test_authority_switched_in_motion_ramps_without_a_fault(tmp_path):
    """The hand-over scenario with its steps early (1 -> 0.5 at 2.5 s, -> 0 at 4 s): the authority
    the core applies ramps (no step), both consoles stay enabled."""
    run = run_training(
        tmp_path / "run", "--scenario", "handover", "--schedule", "2.5:0.5,4:0", seconds=6.0
    )
    assert_no_fault(run)
    values = run["authority"]
    assert values[0] == pytest.approx(1.0) and values[-1] == pytest.approx(0.0)
    # /training/authority at 100 Hz; the ramp is config's ramp_time (1 s): about 0.005 a step
    assert np.max(np.abs(np.diff(values))) < 0.05
    assert np.sum((values > 0.05) & (values < 0.45)) >= 20  # seen on the way: a ramp, not a step
    assert_follows(run, "trainer", bound_um=800.0)
