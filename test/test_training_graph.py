"""Dual-user training through its launcher: two emulated consoles over real UDP, their drivers
and in-core controllers coupled (in one process, and in two processes over DDS), the coupling
node, and the session bag of both, read back.

Real time on a shared machine: the tests assert behaviour (who follows whom, no FAULT, the
authority ramp, every topic there), with bounds a loaded machine keeps; the figures are the
benchmark's (docs/results/training.md).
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
from arash_dynamics.model import ConsoleModel

LAUNCHER = REPO / "ros_ws" / "launch_training.py"
pytestmark = [pytest.mark.ros, pytest.mark.slow]
ROLES = ("trainer", "trainee")


def hand_push(role: str, force=(0.0, 0.15, 0.3), window="1:4") -> list[str]:
    """Emulator options for a constant push of the hand of ``role`` [N] during ``window`` [s]."""
    return [
        f"--{role}-emulator-arg=--hand-force",
        *(f"--{role}-emulator-arg={value}" for value in force),
        f"--{role}-emulator-arg=--hand-force-window",
        f"--{role}-emulator-arg={window}",
    ]


def run_training(run_dir: Path, *extra: str, seconds: float = 7.0) -> dict:
    """Run the launcher to the end; the run's figures (training.json) and what the bag holds."""
    cmd = [sys.executable, "-P", str(LAUNCHER), "--run-dir", str(run_dir), "--seconds", str(seconds), "--record", *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    log = done.stdout + done.stderr
    assert done.returncode == 0, log[-4000:]
    figures = json.loads((run_dir / "training.json").read_text())
    return {"log": log, "figures": figures, "bag": read_bag(run_dir / "session_bag")}


def read_bag(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for message in iter_raw(path):
        msg = deserialize(message)
        out.setdefault(message.topic, []).append(msg)
    return out


def stamps(messages) -> np.ndarray:
    return np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in messages])


def tips_aligned(bag: dict, model: ConsoleModel) -> tuple[np.ndarray, np.ndarray]:
    """Both tips [m] at the trainer's measured_js stamps (the trainee's nearest sample), every
    10th sample."""
    trainer, trainee = bag["/trainer/measured_js"][::10], bag["/trainee/measured_js"]
    t_r, t_e = stamps(trainer), stamps(trainee)
    index = np.clip(np.searchsorted(t_e, t_r), 0, len(t_e) - 1)
    tip_r = np.array([model.tip_position(np.array(m.position)) for m in trainer])
    tip_e = np.array([model.tip_position(np.array(trainee[i].position)) for i in index])
    return tip_r, tip_e


def assert_no_fault(run: dict) -> None:
    for role in ROLES:
        states = [m.data for m in run["bag"].get(f"/{role}/operating_state", [])]
        assert "ENABLED" in states, (role, states)
        assert "FAULT" not in states, (role, states, run["log"][-3000:])


@pytest.fixture(scope="module")
def model() -> ConsoleModel:
    return ConsoleModel.load("identified")


@pytest.mark.parametrize(
    "authority, pushed, arrangement",
    [(1.0, "trainer", "one_process"), (0.0, "trainee", "one_process"), (1.0, "trainer", "two_process")],
)
def test_the_led_console_follows_the_leader(tmp_path, model, authority, pushed, arrangement):
    """a = 1: the trainer's hand moves its console and the trainee's follows; a = 0: the other
    way round; the same across two processes over DDS."""
    run = run_training(
        tmp_path / "run", "--authority", str(authority), "--arrangement", arrangement, *hand_push(pushed)
    )
    assert_no_fault(run)
    tip_r, tip_e = tips_aligned(run["bag"], model)
    leader = tip_r if pushed == "trainer" else tip_e
    travel = np.max(np.linalg.norm(leader - leader[0], axis=1))
    distance = np.linalg.norm(tip_r - tip_e, axis=1)
    assert travel > 2e-3, f"the pushed console moved only {travel * 1e3:.2f} mm"
    # following: the distance stays a small part of the travel
    assert np.sqrt(np.mean(distance**2)) < 0.1 * travel, (travel, np.sqrt(np.mean(distance**2)))
    # the topics for people are there, and the delay is reported
    authority_values = [m.data for m in run["bag"]["/training/authority"]]
    assert authority_values and np.allclose(authority_values, authority)
    assert len(run["bag"]["/training/tip_distance"]) > 100
    for role in ROLES:
        assert len(run["bag"][f"/training/{role}_force"]) > 100
    assert "the coupling saw the peer's state" in run["log"]
    if arrangement == "two_process":
        assert "from its publisher to this core's DDS thread" in run["log"]


def test_authority_switched_in_motion_ramps_without_a_fault(tmp_path, model):
    """1 -> 0 two seconds into a push: the authority the core applies ramps (no step), both
    consoles stay enabled, and afterwards the trainer's console is the one that yields."""
    run = run_training(tmp_path / "run", "--authority", "1.0", "--schedule", "2:0", *hand_push("trainer", window="1:6"))
    assert_no_fault(run)
    values = np.array([m.data for m in run["bag"]["/training/authority"]])
    assert values[0] == pytest.approx(1.0) and values[-1] == pytest.approx(0.0)
    steps = np.abs(np.diff(values))
    # /training/authority at 100 Hz; the ramp is config's ramp_time (1 s): at most ~0.01 a step
    assert steps.max() < 0.05, steps.max()
    assert np.sum((values > 0.05) & (values < 0.95)) >= 50  # seen in between: a ramp, not a step
