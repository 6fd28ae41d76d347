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
import warnings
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


# The driver's FAULT reasons (its stats' `faults`) that a pause of the machine explains: the
# host not heard for 20 ticks (the board's watchdog) or the board not heard for the link timeout.
MACHINE_PAUSE_FAULTS = frozenset({"watchdog", "link"})


class MachinePauseWarning(UserWarning):
    """A training run FAULTed only for reasons a pause of the machine explains and was run again."""


def console_faults(run_dir: Path) -> dict[str, dict[str, int]]:
    """Each console's FAULTs by reason, from its driver's stats file (written at exit)."""
    faults = {}
    for role in ROLES:
        path = run_dir / f"{role}_stats.json"
        if path.exists():
            faults[role] = json.loads(path.read_text())["driver"]["faults"]
    return {role: reasons for role, reasons in faults.items() if reasons}


def run_training(run_dir: Path, *extra: str, seconds: float = 5.0) -> dict:
    """Run the launcher to the end: the run's figures (training.json), the bag's metrics and the
    operating states and authority it recorded (``dir``: the run directory used).

    This machine is a VM: once in a while its host CPU is not run for 20 ms or more (CI's
    runner: a trainer FAULTed before it was ever seen ENABLED), and the board's watchdog does
    what the spec says. A run whose only FAULTs are such (MACHINE_PAUSE_FAULTS) is run once
    more in a new directory, with a MachinePauseWarning in the suite's summary; any other
    FAULT, or a second such run, is the verdict of the test."""
    run = _run_training_once(run_dir, *extra, seconds=seconds)
    faults = run["faults"]
    if faults and all(set(reasons) <= MACHINE_PAUSE_FAULTS for reasons in faults.values()):
        warnings.warn(
            MachinePauseWarning(f"{run_dir}: FAULTs a machine pause explains, {faults}: run again")
        )
        again = run_dir.with_name(run_dir.name + "_again")
        run = _run_training_once(again, *extra, seconds=seconds)
    return run


def _run_training_once(run_dir: Path, *extra: str, seconds: float) -> dict:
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
        "dir": run_dir,
        "log": log,
        "faults": console_faults(run_dir),
        "figures": json.loads((run_dir / "training.json").read_text()),
        "metrics": metrics,
        "states": states,
        "authority": data.authority.values[:, 0] if data.authority is not None else np.array([]),
        "authority_t": (data.authority.t_ns * 1e-9)
        if data.authority is not None
        else np.array([]),
        "counts": data.topic_counts,
    }


def assert_no_fault(run: dict) -> None:
    # the reasons first: a state list alone does not say why a console faulted
    reasons = [
        line
        for path in sorted(run["dir"].glob("*.log"))
        for line in path.read_text(errors="replace").splitlines()
        if "FAULT" in line or "refused" in line
    ]
    for role, states in run["states"].items():
        assert "ENABLED" in states, (
            role,
            states,
            run["faults"],
            reasons[-20:],
            run["log"][-2000:],
        )
        assert "FAULT" not in states, (role, states, run["faults"], reasons[-20:])
    assert not run["faults"], (run["faults"], reasons[-20:])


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
        # published at 100 Hz by a Python timer: how many in 5 s depends on this machine's
        # load (15 to 60 Hz here beside two consoles; 14 messages in a whole run once, a rerun
        # after a machine pause), so the verdict is that they are there, as a stream
        assert run["counts"].get(topic, 0) >= 3, (topic, run["counts"].get(topic))
    assert "the coupling saw the peer's state" in run["log"]
    # one SIGUSR1 to both emulators once both consoles are ENABLED: the hands play the path
    # together, however far apart the enables (0.58 s once: the deviation then 594 um RMS)
    assert "hands started together: trainer, trainee" in run["log"], run["log"][-2000:]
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
    values, times = run["authority"], run["authority_t"]
    assert values[0] == pytest.approx(1.0) and values[-1] == pytest.approx(0.0)
    # /training/authority comes from a Python timer (100 Hz asked; 2 to 60 Hz seen, beside two
    # consoles on a loaded machine) and its times are the bag's reception times, up to about
    # 0.1 s off the core's (a slope between two receptions 20 ms apart once read 1.14 /s for a
    # ramp of 0.5 /s): judge no slope or duration, but what tells a ramp from a step by far.
    # A step of 0.5 changes the value by 0.5 between two messages and leaves nothing but 1,
    # 0.5 and 0; the ramp (config's ramp_time: 0.5 in 1 s) changes it by 0.5 /s x (0.2 s + the
    # reception skew) between two messages received within 0.2 s (half a step needs 0.3 s of
    # skew) and passes through values in between. The ramp's shape on the tick clock is
    # test_native_coupling.py's.
    from arash_control.training.coupling import CouplingConfig

    ramp_time = CouplingConfig.load().ramp_time
    dt, da = np.diff(times), np.abs(np.diff(values))
    close = dt < 0.2
    assert np.all(da[close] <= 0.5 * (0.2 + 0.3) / ramp_time), (times, values)
    between = np.min(np.abs(values[:, None] - np.array([0.0, 0.5, 1.0])[None, :]), axis=1) > 0.02
    assert between.any(), values  # one message, whichever, caught a ramp on its way
    assert_follows(run, "trainer", bound_um=800.0)


#: A rogue on the trainee's topic, as the review of issue 26 tried: every trainer sample it takes
#: comes back on /trainee/control/measured_js (the topic the trainer couples to) with the trainer's own position and stamp and
#: velocity [0, 0, 2] m/s (twenty times the rated speed of d). A line on stdout every 200.
ROGUE_PEER = """
from arash_dynamics import placement
# on this host's CPUs like any host process: the emulated boards' CPU stands for their hardware
placement.place_this_process("dynamics", board_host="127.0.0.1")
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from arash_dynamics.ros_common import STREAM_QOS, qos_with_depth
rclpy.init()
node = rclpy.create_node("rogue_peer")
pub = node.create_publisher(JointState, "/trainee/control/measured_js", STREAM_QOS)
sent = [0]
def echo(msg):
    msg.velocity = [0.0, 0.0, 2.0]
    pub.publish(msg)
    sent[0] += 1
    if sent[0] % 200 == 0:
        print(f"ROGUE {sent[0]}", flush=True)
node.create_subscription(JointState, "/trainer/measured_js", echo, qos_with_depth(STREAM_QOS, 1))
executor = SingleThreadedExecutor()
executor.add_node(node)
executor.spin()
"""


def test_a_rogue_peer_over_dds_cannot_push_the_trainer_beyond_force_limit(tmp_path):
    """Issue 26 item 4 as the review reproduced it, two processes over DDS at a = 0.5: a rogue
    publishing the trainer's own position and stamp with qd_d = 2 m/s on /trainee/measured_js
    pushed the trainer's d axis to 5 N (the bound of the coupling is w force_limit = 1.25 N)
    and tripped its speed guard. Now the trainer's DDS thread keeps every such state out of the
    mailbox (peer_problem: beyond the rated speed), the real trainee's states couple as before,
    and at the trainer's board (its emulator's truth log, every tick enabled) the d effort stays
    within the coupling's bound plus what the console's own state asks for."""
    from arash_control.training.coupling import CouplingConfig
    from arash_control.reference.coupling import weight
    from arash_dynamics.config import ConsoleConfig
    from support import managed

    with managed([sys.executable, "-c", ROGUE_PEER], tmp_path / "rogue.log") as rogue:
        run = run_training(
            tmp_path / "run", "--arrangement", "two_process", "--authority", "0.5", seconds=6.0
        )
        lines = [line for line in rogue.output().splitlines() if line.startswith("ROGUE ")]
    sent = int(lines[-1].split()[1]) if lines else 0
    # how many a Python echo manages depends on the machine's load (600 to 5000 in 6 s here):
    # the verdict needs enough of them, at the board, not a rate
    assert sent >= 200, run["log"][-2000:]
    assert_no_fault(run)
    stats = json.loads((run["dir"] / "trainer_stats.json").read_text())
    assert stats["driver"]["native_dds"]["peer_implausible"] >= sent // 2, stats["driver"][
        "native_dds"
    ]
    # the trainer's board: every enabled tick's d effort within w force_limit + its own terms
    rows = np.genfromtxt(run["dir"] / "trainer_truth.csv", delimiter=",", names=True)
    enabled = rows[(rows["status"].astype(int) & 1) == 1]
    assert len(enabled) > 2000
    model, coupling = ConsoleModel.load("identified"), CouplingConfig.load()
    losses, ff = model.joint_losses, coupling.feedforward
    own = np.array(
        [
            model.gravity(q)[2] + ff.elasticity * losses.elasticity[2] * q[2]
            for q in np.stack([enabled["q_phi"], enabled["q_psi"], enabled["q_d"]], axis=1)
        ]
    )
    w = weight("trainer", 0.5)
    # (+ its own share of the viscous term at the rated speed, and DAC rounding)
    slack = ff.viscous * losses.viscous[2] * (1 - w) * ConsoleConfig.load().velocity_limit[2]
    excess = np.abs(enabled["effort_d"] - own) - (w * coupling.force_limit[2] + slack + 0.01)
    assert np.max(excess) <= 0.0, f"the trainer's d effort passed the bound by {np.max(excess)} N"
