"""Session report on synthetic bags with known answers (real rosbags bags, real Pinocchio model).

The known-answer bag: the tip moves radially away from the RCM (phi, psi fixed, so the tip moves
along the tool axis and |tip displacement| = |delta d| exactly) at a constant 2 mm/s with a 9 Hz
tremor of 20 um amplitude on top; the setpoint is 100 um (first half) then 200 um (second half)
further along the axis; the handle button is pressed twice (1.5 s in all), the pedal once (3 s).
Every expected figure below is computed from these definitions, not from the report's code.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess

import numpy as np
import pytest

from arash_control.session.bag_metadata import TYPESTORE, make_qos, serialize_string, to_yaml
from arash_control.session.bag_writer import BagWriter
from arash_control.session.session_report import (
    ReportSettings,
    compute_metrics,
    load_session,
    main,
    summary_text,
    write_report,
)

from arash_dynamics import ConsoleModel

from arash_control.identification.excitation_bag import joint_state_cdr
from oracles.rosbags_cdr import rosbags_joint_state_cdr
from support import REPO

TS = TYPESTORE
NS = "/arash"
FS = 1000.0
N = 10_000
T0_NS = 1_800_000_000_000_000_000
PHI0, PSI0 = 0.1, 0.3
D0, SPEED, TREMOR_AMPLITUDE, TREMOR_HZ = -0.005, 0.002, 20e-6, 9.0
HANDLE_PRESSES = [(2.0, 3.0), (5.0, 5.5)]
PEDAL_PRESSES = [(4.0, 7.0)]
EFFORT_AMPLITUDE = np.array([0.1, 0.2, 1.0])


def _time(ns: int):
    return TS.types["builtin_interfaces/msg/Time"](
        sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
    )


def _header(ns: int):
    return TS.types["std_msgs/msg/Header"](stamp=_time(ns), frame_id="")


def joy_cdr(ns: int, buttons) -> bytes:
    msg = TS.types["sensor_msgs/msg/Joy"](
        header=_header(ns),
        axes=np.array([], dtype=np.float32),
        buttons=np.asarray(buttons, dtype=np.int32),
    )
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Joy"))


def tremor_d(t):
    return D0 + SPEED * t + TREMOR_AMPLITUDE * np.sin(2 * math.pi * TREMOR_HZ * t)


def tremor_dd(t):
    return SPEED + 2 * math.pi * TREMOR_HZ * TREMOR_AMPLITUDE * np.cos(2 * math.pi * TREMOR_HZ * t)


def setpoint_offset(t):
    return np.where(t < 5.0, 100e-6, 200e-6)


def _pressed(t: float, intervals) -> int:
    return int(any(a <= t < b for a, b in intervals))


def build_known_bag(
    path, *, with_velocity: bool = True, storage: str = "mcap", topics=None, samples: int = N
) -> None:
    """Write the known-answer bag (see the module docstring); ``topics`` limits what is written,
    ``samples`` cuts it short (the known answers below hold only for the whole ``N``)."""
    keep = set(topics) if topics is not None else None
    t = np.arange(samples) / FS
    d, dd = tremor_d(t), tremor_dd(t)
    custom = {"trainee": "known-answers", "namespace": NS}
    with BagWriter(path, storage=storage, custom_data=custom) as bag:

        def add(name, msgtype, latched=False):
            if keep is None or name in keep:
                bag.add_topic(f"{NS}/{name}", msgtype, [make_qos(transient_local=latched)])

        add("measured_js", "sensor_msgs/msg/JointState")
        add("setpoint_js", "sensor_msgs/msg/JointState")
        add("servo_jf", "sensor_msgs/msg/JointState")
        add("buttons", "sensor_msgs/msg/Joy", latched=True)
        add("operating_state", "std_msgs/msg/String", latched=True)
        add("controller_config", "std_msgs/msg/String", latched=True)

        def write(name, ns, data):
            if bag.has_topic(f"{NS}/{name}"):
                bag.write(f"{NS}/{name}", ns, data)

        write("operating_state", T0_NS, serialize_string("DISABLED"))
        write(
            "controller_config",
            T0_NS,
            serialize_string(to_yaml({"mode": "gravity", "control_law": "idc"})),
        )
        last_buttons = None
        for k in range(samples):
            ns = T0_NS + k * 1_000_000
            tk = t[k]
            if k == 500:
                write("operating_state", ns, serialize_string("ENABLED"))
            if k == 1000:
                write(
                    "controller_config",
                    ns,
                    serialize_string(
                        to_yaml({"mode": "track", "control_law": "idc", "trajectory": "tracking"})
                    ),
                )
            q = (PHI0, PSI0, d[k])
            qd = (0.0, 0.0, dd[k]) if with_velocity else None
            effort = EFFORT_AMPLITUDE * math.sin(2 * math.pi * 0.5 * tk)
            write("measured_js", ns + 1000, joint_state_cdr(ns, q, qd, effort))
            write(
                "setpoint_js",
                ns + 2000,
                joint_state_cdr(ns, (PHI0, PSI0, d[k] + setpoint_offset(tk)), (0.0, 0.0, dd[k])),
            )
            write("servo_jf", ns + 3000, joint_state_cdr(ns, effort=effort))
            buttons = (_pressed(tk, HANDLE_PRESSES), _pressed(tk, PEDAL_PRESSES))
            if (
                buttons != last_buttons or k % 1000 == 0
            ):  # on change and at 1 Hz, as the driver does
                write("buttons", ns + 500, joy_cdr(ns, buttons))
                last_buttons = buttons


def test_hand_made_joint_states_are_rosbags():
    rng = np.random.default_rng(0)
    for names in [
        ("phi", "psi", "d"),
        ("d", "phi", "psi"),
        ("d",),
        (),
        ("a", "bb", "ccc", "dddd"),
    ]:
        for lengths in itertools.product((None, 0, 1, 3), repeat=3):
            arrays = [None if n is None else rng.normal(size=n) for n in lengths]
            for ns in (0, 1, T0_NS + 123_456_789):
                assert joint_state_cdr(ns, *arrays, names=names) == rosbags_joint_state_cdr(
                    ns, *arrays, names=names
                ), (names, lengths, ns)


@pytest.fixture(scope="module")
def known_report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    bag = root / "known"
    build_known_bag(bag)
    lines: list[str] = []
    report = write_report(
        bag, root / "out", settings=ReportSettings(progress_period_s=0.0), progress=lines.append
    )
    return report, lines


@pytest.mark.slow
def test_known_answers(known_report):
    report, _ = known_report
    m = report.content["metrics"]
    t = np.arange(N) / FS
    assert m["duration_s"] == pytest.approx((N - 1) / FS)
    # Radial motion: the tip moves along the tool axis, |dp| = |dd|; d increases monotonically.
    assert float(np.min(tremor_dd(t))) > 0
    assert m["tip_path_length_m"] == pytest.approx(tremor_d(t[-1]) - tremor_d(t[0]), rel=1e-6)
    # 90 whole tremor periods in 10 s: the mean speed is the constant speed.
    assert m["tip_speed_m_s"]["mean"] == pytest.approx(SPEED, rel=1e-3)
    assert m["tip_speed_m_s"]["peak"] == pytest.approx(
        SPEED + 2 * math.pi * TREMOR_HZ * TREMOR_AMPLITUDE, rel=1e-6
    )
    tremor_power = (2 * math.pi * TREMOR_HZ * TREMOR_AMPLITUDE) ** 2 / 2
    expected_index = tremor_power / (SPEED**2 + tremor_power)
    assert m["tremor_index"] == pytest.approx(expected_index, rel=0.02)
    assert m["tremor_band_power_m2_s2"] == pytest.approx(tremor_power, rel=0.02)
    # Near the upper limit of d (16 mm) by less than 2 mm: measured on a fine grid of the definition.
    fine = np.linspace(0.0, (N - 1) / FS, 2_000_001)
    expected_near = np.mean(tremor_d(fine) >= 0.016 - 0.002) * fine[-1]
    assert m["time_near_limits_s"] == pytest.approx(expected_near, abs=3e-3)
    assert 0.4 < m["time_near_limits_s"] < 0.6
    # Setpoint 100 um ahead for 5 s, then 200 um.
    assert m["tip_error_um"]["max"] == pytest.approx(200.0, rel=1e-6)
    assert m["tip_error_um"]["rms"] == pytest.approx(
        math.sqrt((100.0**2 + 200.0**2) / 2), rel=1e-4
    )
    assert m["tip_error_um"]["samples"] == N
    assert m["joint_error"]["d"]["max"] == pytest.approx(200e-6, rel=1e-6)
    assert m["joint_error"]["phi"]["max"] == pytest.approx(0.0, abs=1e-12)
    handle, pedal = m["buttons"]["handle"], m["buttons"]["pedal"]
    assert handle["presses"] == 2 and handle["held_s"] == pytest.approx(1.5, abs=2e-3)
    assert handle["press_times_s"] == pytest.approx([2.0, 5.0], abs=2e-3)
    assert pedal["presses"] == 1 and pedal["held_s"] == pytest.approx(3.0, abs=2e-3)
    for i, name in enumerate(("phi", "psi", "d")):
        # RMS of A sin(2 pi 0.5 t) over 5 whole periods is A / sqrt(2).
        assert m["effort"][name]["rms"] == pytest.approx(
            EFFORT_AMPLITUDE[i] / math.sqrt(2), rel=1e-3
        )
    assert [s["state"] for s in m["operating_states"]] == ["DISABLED", "ENABLED"]
    assert [c["mode"] for c in m["controller_modes"]] == ["gravity", "track"]
    assert m["controller_modes"][1]["t_s"] == pytest.approx(1.0, abs=1e-3)
    assert report.content["missing_topics"] == []
    assert report.content["unavailable"] == {}


@pytest.mark.slow
def test_report_files_and_progress(known_report):
    report, lines = known_report
    on_disk = json.loads((report.out / "report.json").read_text())
    assert on_disk["metrics"]["tip_error_um"]["max"] == pytest.approx(200.0, rel=1e-6)
    assert on_disk["session"]["trainee"] == "known-answers"
    for name in (
        "tip_path.png",
        "joint_tracking.png",
        "tip_error.png",
        "control_effort.png",
        "events.png",
        "tremor_spectrum.png",
    ):
        png = report.out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert name in on_disk["plots"]
    percents = [line for line in lines if "%" in line]
    assert len(percents) >= 2 and percents[-1].startswith("reading known: 100 %")
    text = summary_text(report)
    assert "tremor index" in text and "handle: 2 presses" in text


@pytest.mark.slow
def test_velocity_from_differences_when_missing(tmp_path):
    bag = tmp_path / "novel"
    build_known_bag(bag, with_velocity=False, topics=["measured_js"])
    # The metrics as write_report computes them (its plots and files are judged above).
    m, _, _ = compute_metrics(load_session(bag), model=ConsoleModel.load("cad"))
    assert "differences" in m["tip_velocity_source"]
    assert m["tip_speed_m_s"]["mean"] == pytest.approx(SPEED, rel=2e-3)
    tremor_power = (2 * math.pi * TREMOR_HZ * TREMOR_AMPLITUDE) ** 2 / 2
    assert m["tremor_index"] == pytest.approx(tremor_power / (SPEED**2 + tremor_power), rel=0.03)


@pytest.mark.slow
def test_bag_without_some_topics_says_what_is_missing(tmp_path):
    bag = tmp_path / "partial"
    # 2 s: what is judged is which topics are missing and what could not be computed (not the
    # known answers), the same for any length that gives a tremor window.
    build_known_bag(
        bag, topics=["measured_js", "operating_state"], storage="sqlite3", samples=2_000
    )
    report = write_report(bag, tmp_path / "out")
    content = report.content
    assert set(content["missing_topics"]) == {
        f"{NS}/{t}" for t in ("setpoint_js", "servo_jf", "buttons", "controller_config")
    }
    assert "setpoint_js" in content["unavailable"]["tip_error_um"]
    assert "buttons" in content["unavailable"] and "effort" in content["unavailable"]
    assert content["metrics"]["tip_path_length_m"] > 0
    assert "tip_path.png" in content["plots"] and "tip_error.png" not in content["plots"]
    assert "missing topics" in summary_text(report)


@pytest.mark.slow
def test_cli_prints_missing_and_fails_cleanly_on_a_non_bag(tmp_path, capsys):
    bag = tmp_path / "cli"
    # 3 s: the script's output and exit codes are judged, not the figures (those: above).
    build_known_bag(bag, topics=["measured_js"], samples=3_000)
    done = subprocess.run(
        [str(REPO / "ros_ws" / "report.sh"), str(bag)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "missing topics" in done.stdout and (bag / "report" / "report.json").is_file()
    assert "report: reading cli: 100 %" in done.stderr
    # The same entry point on a folder that is not a bag (in this process: the exit code is
    # what main returns, as the script's run above shows for 0).
    assert main([str(tmp_path / "nothing")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("report: error: ") and "is not a bag folder" in err
