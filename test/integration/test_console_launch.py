"""The whole console through its launcher: emulator, driver + controller, dynamics node.

Real processes, real UDP on loopback, real DDS (the run's own ROS_DOMAIN_ID). The lock-step run
is deterministic (the emulator waits for each answer), so its tip-error figure can be asserted on a
loaded machine; the real-time runs check what must hold whatever the load: the graph starts,
commands, stops on request or when a process dies, and leaves no process behind.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from fixtures.mcap_doctor import doctor
from support import REPO

from arash_control.session.bag_reader import bag_info, iter_raw
from arash_control.tools.run_summary import summarise

LAUNCHER = REPO / "ros_ws" / "launch_console.py"
pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _launch(run_dir: Path, *extra: str, ns: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-P",
        str(LAUNCHER),
        "--ns",
        ns,
        "--run-dir",
        str(run_dir),
        "--emulator-port",
        "0",
        *extra,
    ]
    log = open(run_dir.parent / f"{run_dir.name}_launch.log", "wb")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _launch_log(run_dir: Path) -> str:
    return (run_dir.parent / f"{run_dir.name}_launch.log").read_text(errors="replace")


def _child_pids(run_dir: Path) -> dict[str, int]:
    return {
        name: int(pid)
        for name, pid in re.findall(r"started (\w+) \(pid (\d+)", _launch_log(run_dir))
    }


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not running
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _exit_code(run_dir: Path, *extra: str, ns: str, timeout: float) -> int:
    """Launch, wait for the launcher to end (killed if it outlives ``timeout``): its exit code."""
    proc = _launch(run_dir, *extra, ns=ns)
    try:
        return _wait(proc, timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def _run(run_dir: Path, *extra: str, ns: str, timeout: float) -> None:
    """Launch, wait for the launcher to end (killed if it outlives ``timeout``), require exit 0."""
    assert _exit_code(run_dir, *extra, ns=ns, timeout=timeout) == 0, _launch_log(run_dir)


def _wait(proc: subprocess.Popen, timeout: float) -> int:
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
        raise


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


def test_lockstep_exact_model_tracks_to_the_quantisation_floor(tmp_path):
    """IDC with the exact model (controller = truth = identified), no losses: < 12 um over UDP.

    Every command in force must come from the previous tick's sample (lock-step guarantees it).
    """
    run_dir = tmp_path / "lockstep"
    run_dir.mkdir()
    _run(
        run_dir,
        "--lockstep",
        "--enable",
        # 12 s of commanded board time, however long the machine takes for them and however
        # late the enable comes (a count of all STATEs raced it: before the enable the lock-step
        # board runs as fast as the driver answers); the start-up move and two reversals of
        # every joint (at 3.1 s and 9.4 s)
        "--commanded",
        "12000",
        "--no-dynamics",
        "--emulator-arg=--no-losses",
        "--emulator-arg=--hold-until-enabled",
        "--emulator-arg=--quiet",
        "--mode",
        "track",
        "--trajectory",
        "tracking",
        "--model-params",
        "identified",
        "--controller-param",
        "gain_set:=stiff_pd",
        "--controller-param",
        "friction_feedforward:=false",
        timeout=240,
        ns="/arash_ls",
    )
    summary = summarise(run_dir, plots=False)
    assert summary["tracked_duration_s"] > 5.0, summary
    assert summary["tip_error_um"]["max"] < 12.0, summary
    assert summary["fresh_fraction"] == 1.0, summary["freshness_histogram"]
    assert summary["samples_lost_by_driver"] == 0
    for pid in _child_pids(run_dir).values():
        assert not _alive(pid)


def test_lockstep_perturbed_console_keeps_the_micrometres_through_reversals(tmp_path):
    """Issue 22 over the whole chain (emulator process, UDP, the driver's core with the in-core
    controller; lock-step, so deterministic on a loaded machine): console seed 8 of
    emulator.perturbation (Coulomb friction 12 % under the model's on psi and d: today's law
    loses 57 um at the reversals), IDC tuned with the feed-forward and the nominal model. The
    start-up move's reversal is learned; through d's first reversal on the trajectory (3.1 s
    into it, emulated) the tip stays within the issue's 25 um; the drawn console is in the run
    folder."""
    run_dir = tmp_path / "perturbed"
    run_dir.mkdir()
    _run(
        run_dir,
        "--lockstep",
        "--enable",
        "--commanded",  # 9 s of commanded board time (was 25 s of wall time: a machine's speed)
        "9000",
        "--no-dynamics",
        "--perturb",
        "8",
        "--emulator-arg=--hold-until-enabled",
        "--emulator-arg=--quiet",
        "--mode",
        "track",
        "--trajectory",
        "tracking",
        "--controller-param",
        "gain_set:=tuned",
        "--controller-param",
        "friction_feedforward:=true",
        timeout=300,
        ns="/arash_pt",
    )
    summary = summarise(run_dir, plots=False)
    assert summary["tracked_duration_s"] > 3.7, summary  # past d's reversal and its transient
    assert summary["tip_error_um"]["max"] <= 25.0, summary["tip_error_um"]
    truth = (run_dir / "perturbed_truth.yaml").read_text()
    assert "identified_perturbed_seed8" in truth
    events = (run_dir / "emulator_events.jsonl").read_text()
    assert '"event":"perturbation","seed":8' in events


def _exit_event(run_dir: Path) -> dict:
    events = [
        json.loads(line)
        for line in (run_dir / "emulator_events.jsonl").read_text().splitlines()
        if line
    ]
    return [e for e in events if e["event"] == "exit"][-1]


def test_lockstep_session_bag_holds_every_state_of_the_core(tmp_path):
    """Combined arrangement with --record: the bag's measured_js are the core's own stream, one
    per STATE the driver took, in order (written from the core's ring, not through DDS), and
    the in-core controller's servo_jf and setpoint_js are there too."""
    run_dir = tmp_path / "recorded"
    run_dir.mkdir()
    _run(
        run_dir,
        "--lockstep",
        "--enable",
        # COMMANDs with the controller's effort, not board ticks or seconds: the enable comes at
        # a wall time, and lock-step runs as fast as the machine allows (a CI run ended 6000
        # ticks with 471 of them enabled)
        "--commanded",
        "3000",
        "--no-dynamics",
        "--record",
        "--emulator-arg=--hold-until-enabled",  # (the free console falls before the enable)
        "--emulator-arg=--quiet",
        "--mode",
        "track",
        "--trajectory",
        "tracking",
        "--controller-param",
        "gain_set:=stiff_pd",
        timeout=240,
        ns="/arash_rec",
    )
    stats = json.loads((run_dir / "stats.json").read_text())
    states = stats["driver"]["states"]
    info = bag_info(run_dir / "session_bag")
    assert states > 2000
    assert (
        info.topics["/arash_rec/measured_js"].count == states == stats["recorder"]["core_samples"]
    )
    assert stats["driver"]["lost"] == 0 and _exit_event(run_dir)["states_sent"] >= states
    commanded = info.topics["/arash_rec/servo_jf"].count
    # The in-core controller commands every sample while the amplifiers are on. Count those at
    # the board: on a loaded machine the enable may come late in the run's wall time.
    with (run_dir / "truth.csv").open() as handle:
        enabled = sum(1 for r in csv.DictReader(handle) if int(r["status"]) & 1)
    assert enabled > 1000
    assert 0.95 * enabled < commanded <= states
    assert 0 < info.topics["/arash_rec/setpoint_js"].count <= commanded
    assert "/arash_rec/operating_state" in info.topics  # the other topics: through DDS
    assert "core_stream" in info.custom_data
    stamps = [
        m.timestamp for m in iter_raw(run_dir / "session_bag", topics=["/arash_rec/measured_js"])
    ]
    # Logged at the sample's stamp, unless it reached the writer later than its reorder window
    # (then at the newest time written, counted in log_time_raised).
    raised = yaml.safe_load(info.custom_data.get("log_time_raised", "{}")) or {}
    assert stamps == sorted(stamps)
    assert len(set(stamps)) >= len(stamps) - raised.get("/arash_rec/measured_js", 0)
    # The core's batches and the DDS topics interleaved in log-time order, each definition
    # once: mcap doctor finds nothing (before: 16 635 backward log times, 14 duplicates).
    diagnosis = doctor(next((run_dir / "session_bag").glob("*.mcap")), strict=True)
    assert diagnosis.errors == [] and diagnosis.warnings == []


def test_lockstep_separate_arrangement_controls_every_state(tmp_path):
    """Driver and controller as two processes over DDS, lock-step: once the controller commands,
    every STATE waits for its answer, computed from that very STATE (the controller takes the
    newest sample; the driver sends the newest effort): it tracks, and the board sees every
    command in force computed from the previous STATE."""
    run_dir = tmp_path / "separate"
    run_dir.mkdir()
    _run(
        run_dir,
        "--lockstep",
        "--arrangement",
        "separate",
        "--enable",
        # counted from the controller's first effort: before it, the lock-step board runs as
        # fast as the driver answers zero, so a count of all STATEs raced the controller's start
        # (fewer than 3000 commanded of 12000 when it started late)
        "--commanded",
        "6000",
        "--no-dynamics",
        # held at rest until the enable: before it the lock-step board runs as fast as the
        # driver answers, and the free console fell under gravity for 3.4 s of board time once
        # (its d axis at 0.104 m/s when the amplifiers came on: a speed-guard FAULT)
        "--emulator-arg=--hold-until-enabled",
        "--emulator-arg=--quiet",
        "--mode",
        "track",
        "--trajectory",
        "tracking",
        "--model-params",
        "identified",
        "--controller-param",
        "gain_set:=tuned",
        "--controller-param",
        "friction_feedforward:=true",
        timeout=300,
        ns="/arash_sep",
    )
    driver_log = (run_dir / "driver.log").read_text()
    assert "FAULT:" not in driver_log, driver_log[-3000:]
    with (run_dir / "truth.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    commanded = [r for r in rows if int(r["status"]) & 1 and float(r["effort_psi"]) != 0.0]
    assert len(commanded) > 3000, len(commanded)
    fresh = sum(1 for r in commanded if int(r["seq"]) - int(r["cmd_state_seq"]) == 1)
    assert fresh == len(commanded), (
        f"{len(commanded) - fresh} of {len(commanded)} not from the previous STATE"
    )
    psi = [float(r["q_psi"]) for r in commanded]
    assert max(psi) - min(psi) > 0.3, (
        "the console did not follow the trajectory"
    )  # 40 deg amplitude


def _rows(path: Path) -> int:
    """Data rows of a CSV log that is being written (0 before it exists)."""
    try:
        with path.open("rb") as log:
            return max(0, sum(1 for _line in log) - 1)
    except FileNotFoundError:
        return 0


def test_realtime_run_starts_tracks_and_stops_cleanly(tmp_path):
    """A few seconds in real time: the graph comes up, commands, stops on SIGINT, nothing left."""
    run_dir = tmp_path / "realtime"
    run_dir.mkdir()
    proc = _launch(
        run_dir, "--enable", "--mode", "track", "--emulator-arg=--quiet", ns="/arash_rt"
    )
    try:
        assert _wait_for(lambda: "enable: ok" in _launch_log(run_dir), 90), _launch_log(run_dir)
        # Let it command for a while: the sample log must show commands on the start-up move.
        # (one row per sample: 1500 rows is more than the 1000 STATEs asserted below; a size
        # threshold of 200 kB was sometimes fewer than 1000 rows)
        assert _wait_for(lambda: _rows(run_dir / "sample_log.csv") > 1500, 60), _launch_log(
            run_dir
        )
        pids = _child_pids(run_dir)
        assert set(pids) == {"emulator", "console", "dynamics"}
        assert all(_alive(pid) for pid in pids.values())
        proc.send_signal(signal.SIGINT)
        code = _wait(proc, 60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    log = _launch_log(run_dir)
    assert code == 0, log
    assert "disable: ok" in log
    for name, pid in pids.items():
        assert not _alive(pid), f"{name} (pid {pid}) survived the launcher"
    rows = (run_dir / "sample_log.csv").read_text().splitlines()
    commanded = [row for row in rows[1:] if ",ENABLED," in row and not row.split(",")[15] == "nan"]
    assert len(commanded) > 100, "the controller never commanded"
    stats = json.loads((run_dir / "stats.json").read_text())
    assert stats["driver"]["states"] > 1000


def test_a_counted_lockstep_run_that_faults_ends_with_code_1(tmp_path):
    """--commanded N with a console that FAULTs first (an encoder fault 0.2 s of board time
    after the enable): the count can never be reached, so the launcher stops at once with exit
    code 1 and says why, rather than waiting for its caller's timeout (300 s in this suite once,
    for a speed-guard FAULT)."""
    run_dir = tmp_path / "faults"
    run_dir.mkdir()
    code = _exit_code(
        run_dir,
        "--lockstep",
        "--enable",
        "--commanded",
        "100000",
        "--no-dynamics",
        "--emulator-arg=--hold-until-enabled",
        "--emulator-arg=--encoder-fault=psi:+0.2:+100",
        "--emulator-arg=--quiet",
        "--mode",
        "hold",
        ns="/arash_cf",
        timeout=120,
    )
    log = _launch_log(run_dir)
    assert code == 1, log
    assert "the console FAULTed before the count was reached" in log, log
    assert "FAULT: encoder fault" in (run_dir / "console.log").read_text(errors="replace")
    for name, pid in _child_pids(run_dir).items():
        assert not _alive(pid), f"{name} (pid {pid}) survived"


def test_a_dying_process_brings_the_console_down(tmp_path):
    """SIGKILL of the driver+controller process: reported at once, everything else stopped."""
    run_dir = tmp_path / "dies"
    run_dir.mkdir()
    proc = _launch(run_dir, "--mode", "hold", "--emulator-arg=--quiet", ns="/arash_die")
    try:
        assert _wait_for(lambda: "operating_state: DISABLED" in _launch_log(run_dir), 90), (
            _launch_log(run_dir)
        )
        pids = _child_pids(run_dir)
        os.kill(pids["console"], signal.SIGKILL)
        code = _wait(proc, 60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    log = _launch_log(run_dir)
    assert code == 1, log
    assert "PROCESS DIED: console" in log
    for name, pid in pids.items():
        assert not _alive(pid), f"{name} (pid {pid}) survived"


def test_sigkill_of_the_launcher_leaves_no_process(tmp_path):
    """Even a SIGKILLed launcher takes its children with it (PR_SET_PDEATHSIG)."""
    run_dir = tmp_path / "killed"
    run_dir.mkdir()
    proc = _launch(run_dir, "--mode", "disabled", "--emulator-arg=--quiet", ns="/arash_kill")
    try:
        assert _wait_for(lambda: len(_child_pids(run_dir)) == 3, 90), _launch_log(run_dir)
        pids = _child_pids(run_dir)
        proc.kill()
        proc.wait(10)
        assert _wait_for(lambda: not any(_alive(pid) for pid in pids.values()), 30), pids
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
