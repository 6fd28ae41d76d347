"""The training session report on synthetic bags with known answers (real rosbags bags, the real
Pinocchio model, the real recorder node over rclpy).

The known-answer session (10 s, both consoles at 1 kHz, the trainer's board ticking 0.4 ms after
the trainee's): the trainer's tip draws two turns of a circle of radius R = 2 mm (a minimum-jerk
angle from 1 s to 9 s, at rest before and after) in the plane normal to the tool axis u at the
centre; the trainee's tip follows the same path LAG = 150 ms behind, with a 10 Hz tremor of
amplitude A = 20 um along u (normal to the circle's plane). Tips are put into the bag as joints
by the model's closed-form inverse kinematics; the report computes them back by forward
kinematics. The authority ramps 1 -> 0.5 over 3-4 s and 0.5 -> 0 over 7-8 s; the forces are
known sinusoids. Every expected figure below comes from these definitions in closed form (or by
integration on a fine grid of the analytic path), not from the report's code.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from arash_control.session.bag_metadata import TYPESTORE, make_qos, serialize_string, to_yaml
from arash_control.session.bag_reader import bag_info
from arash_control.session.bag_writer import BagWriter
from arash_control.session.session_report import Report
from arash_control.session.bag_metadata import (
    TRAINING_KEY,
    TrainingMetadataError,
    read_training_metadata,
    training_metadata,
)
from arash_control.training import metrics as mx
from arash_control.training.report import (
    PLOTS,
    TrainingReportError,
    TrainingReportSettings,
    compute_training_metrics,
    load_training,
    summary_text,
    write_training_report,
)
from arash_dynamics import ConsoleModel
from arash_dynamics.config import ConfigError

from support import REPO
from test_session_report import joint_state_cdr

TS = TYPESTORE
FS = 1000.0
N = 10_000
T0_NS = 1_800_000_000_000_000_000
TRAINER_OFFSET_NS = 400_000  # the trainer's board ticks 0.4 ms after the trainee's
Q0 = np.array([0.0, 0.2, -0.012])
R, TURNS, MOVE_START, MOVE_TIME = 2e-3, 2, 1.0, 8.0
LAG, A, TREMOR_HZ = 0.15, 20e-6, 10.0
ENABLED_S = {"trainee": 0.5, "trainer": 0.6}  # both enabled at 0.6 s: the schedule's t = 0
SCHEDULE = [[0.0, 1.0], [2.4, 0.5], [6.4, 0.0]]  # so the ramps start at 3 s and 7 s
RAMP_TIME = 1.0
FORCE_AMPLITUDE, FORCE_OFFSET = 0.1, 0.2  # N: trainee F = [0.1 sin(pi t), 0, 0.2]
COUPLING = {"stiffness": [25.0, 20.0, 400.0], "damping": [0.5, 0.4, 4.0]}
SCENARIO = {"name": "circle", "duration": 10.0, "hands": {"trainee": {"tremor": A}}}
SETTINGS = TrainingReportSettings.load()

MODEL = ConsoleModel.load("cad")
CENTRE = MODEL.tip_position(Q0)
U = (CENTRE - MODEL.rcm_position()) / np.linalg.norm(CENTRE - MODEL.rcm_position())
E1 = np.cross(U, [0.0, 1.0, 0.0])
E1 /= np.linalg.norm(E1)
E2 = np.cross(U, E1)


def angle(t):
    """Minimum-jerk angle [rad]: 0 before MOVE_START, 2 pi TURNS after MOVE_START + MOVE_TIME."""
    s = np.clip((np.asarray(t) - MOVE_START) / MOVE_TIME, 0.0, 1.0)
    return 2 * math.pi * TURNS * (10 * s**3 - 15 * s**4 + 6 * s**5)


def trainer_tip(t):
    th = angle(t)[:, None]
    return CENTRE + R * (np.cos(th) * E1 + np.sin(th) * E2)


def tremor(t):
    return A * np.sin(2 * math.pi * TREMOR_HZ * np.asarray(t))


def trainee_tip(t):
    return trainer_tip(np.asarray(t) - LAG) + tremor(t)[:, None] * U


def authority(t):
    t = np.asarray(t)
    a = np.ones_like(t)
    origin = max(ENABLED_S.values())
    for (_, a_prev), (t_set, a_set) in zip(SCHEDULE, SCHEDULE[1:]):
        ramp = np.clip((t - origin - t_set) / RAMP_TIME, 0.0, 1.0)
        a = np.where(t >= origin + t_set, a_prev + (a_set - a_prev) * ramp, a)
    return a


def trainee_force(t):
    t = np.asarray(t)
    return np.column_stack(
        [FORCE_AMPLITUDE * np.sin(math.pi * t), np.zeros_like(t), np.full_like(t, FORCE_OFFSET)]
    )


def float64_cdr(value: float) -> bytes:
    return bytes(
        TS.serialize_cdr(
            TS.types["std_msgs/msg/Float64"](data=float(value)), "std_msgs/msg/Float64"
        )
    )


def wrench_cdr(ns: int, force) -> bytes:
    types = TS.types
    msg = types["geometry_msgs/msg/WrenchStamped"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](
                sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
            ),
            frame_id="base",
        ),
        wrench=types["geometry_msgs/msg/Wrench"](
            force=types["geometry_msgs/msg/Vector3"](x=force[0], y=force[1], z=force[2]),
            torque=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        ),
    )
    return bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))


def metadata() -> dict:
    return {
        "scenario": SCENARIO,
        "authority_schedule": SCHEDULE,
        "arrangement": "one_process",
        "coupling": COUPLING,
    }


def build_training_bag(
    path, *, skip=(), samples: int = N, disabled_s: dict[str, float] | None = None
) -> None:
    """Write the known-answer session (module docstring); topics in ``skip`` are left out; a
    console of ``disabled_s`` says DISABLED at that time [s]."""
    disabled_s = disabled_s or {}
    t = np.arange(samples) / FS
    t_trainer = t + TRAINER_OFFSET_NS / 1e9
    q = {
        "trainer": np.array([MODEL.inverse_kinematics(p) for p in trainer_tip(t_trainer)]),
        "trainee": np.array([MODEL.inverse_kinematics(p) for p in trainee_tip(t)]),
    }
    offset = {"trainer": TRAINER_OFFSET_NS, "trainee": 0}
    custom = {
        "trainee": "T-017",
        "trainer": "dr-a",
        TRAINING_KEY: to_yaml(training_metadata(metadata(), trainer="dr-a", trainee="T-017")),
    }
    with BagWriter(path, custom_data=custom) as bag:
        topics = []
        for role in ("trainer", "trainee"):
            for name in ("measured_js", "setpoint_js", "servo_jf"):
                topics.append((f"/{role}/{name}", "sensor_msgs/msg/JointState"))
            topics.append((f"/{role}/operating_state", "std_msgs/msg/String"))
        topics += [
            ("/training/authority", "std_msgs/msg/Float64"),
            ("/training/tip_distance", "std_msgs/msg/Float64"),
            ("/training/trainer_force", "geometry_msgs/msg/WrenchStamped"),
            ("/training/trainee_force", "geometry_msgs/msg/WrenchStamped"),
        ]
        for topic, msgtype in topics:
            if topic not in skip:
                bag.add_topic(topic, msgtype, [make_qos()])

        def write(topic, receive_ns, data):
            if topic not in skip:
                bag.write(topic, receive_ns, data)

        a = authority(t)
        distance = np.linalg.norm(trainee_tip(t) - trainer_tip(t), axis=1) * 1e6
        force = trainee_force(t)
        for role in ("trainer", "trainee"):
            write(f"/{role}/operating_state", T0_NS, serialize_string("DISABLED"))
        for k in range(samples):
            ns = T0_NS + k * 1_000_000
            for role, enabled in ENABLED_S.items():
                if k == round(enabled * FS):  # latched: by receive time, like the driver's
                    write(f"/{role}/operating_state", ns + 1000, serialize_string("ENABLED"))
                if k == round(disabled_s.get(role, -1.0) * FS):
                    write(f"/{role}/operating_state", ns + 1000, serialize_string("DISABLED"))
            q_v = a[k] * q["trainer"][k] + (1 - a[k]) * q["trainee"][k]
            for role in ("trainer", "trainee"):
                stamp = ns + offset[role]
                qd = (q[role][min(k + 1, samples - 1)] - q[role][max(k - 1, 0)]) * FS / 2
                write(f"/{role}/measured_js", stamp + 1000, joint_state_cdr(stamp, q[role][k], qd))
                write(f"/{role}/setpoint_js", stamp + 2000, joint_state_cdr(stamp, q_v, qd))
                write(f"/{role}/servo_jf", stamp + 3000, joint_state_cdr(stamp, effort=[0, 0, 0]))
            if k % 10 == 0:  # 100 Hz; Float64 has no header: the receive time places it
                write("/training/authority", ns + 1000, float64_cdr(a[k]))
                write("/training/tip_distance", ns + 1000, float64_cdr(distance[k]))
                write("/training/trainee_force", ns + 5000, wrench_cdr(ns, force[k]))
                write("/training/trainer_force", ns + 5000, wrench_cdr(ns, -0.5 * force[k]))


CLI_PREFIX = "training_report: "


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    """The known-answer session's report, made once, as a user makes it: through
    ``ros_ws/training_report.sh`` (which calls :func:`write_training_report`). Its report.json is
    what the known answers are read from, its progress lines (stderr) and summary (stdout) what
    the CLI is judged by. Returns ``(bag, report, progress lines, completed process)``."""
    root = tmp_path_factory.mktemp("training")
    bag = root / "session"
    build_training_bag(bag)
    out = root / "out"
    done = subprocess.run(
        [str(REPO / "ros_ws" / "training_report.sh"), str(bag), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    content = json.loads((out / "report.json").read_text())
    report = Report(out, content, content["plots"])
    lines = [
        line[len(CLI_PREFIX) :] for line in done.stderr.splitlines() if line.startswith(CLI_PREFIX)
    ]
    return bag, report, lines, done


# ------------------------------------------------------------------------------ the filters
def test_butterworth_gain_edges_and_centre():
    f = np.array([8.0, 12.0, math.sqrt(96.0), 10.0, 0.25, 50.0])
    gain = mx.butterworth_gain(f, order=4, low=8.0, high=12.0)
    assert gain[:2] == pytest.approx([1 / math.sqrt(2)] * 2, rel=1e-12)  # -3 dB at the edges
    assert gain[2] == pytest.approx(1.0, abs=1e-15)
    assert gain[3] == pytest.approx(1 / math.sqrt(1 + 0.1**8), rel=1e-12)  # x = (100-96)/40
    for k in (4, 5):  # far from the band: |x|^-order
        x = (f[k] ** 2 - 96.0) / (f[k] * 4.0)
        assert gain[k] == pytest.approx(1 / math.sqrt(1 + x**8), rel=1e-12) and gain[k] < 1e-3
    low = mx.butterworth_gain(np.array([0.0, 3.0]), order=4, high=3.0)
    assert low == pytest.approx([1.0, 1 / math.sqrt(2)], rel=1e-12)
    with pytest.raises(mx.MetricsError, match="low < high"):
        mx.butterworth_gain(f, order=4, low=12.0, high=8.0)


def test_zero_phase_band_pass_keeps_a_tremor_in_place_and_removes_a_slow_motion():
    t = np.arange(6000) / FS
    slow = 1e-3 * np.sin(2 * math.pi * 0.3 * t) + 2e-4 * t  # mm-scale motion and drift
    fast = A * np.sin(2 * math.pi * 10.0 * t + 0.7)
    out = mx.zero_phase_filter(
        slow + fast, FS, lambda f: mx.butterworth_gain(f, order=4, low=8.0, high=12.0)
    )
    # Zero phase and unit gain at 10 Hz: the band signal is the tremor itself, sample by sample,
    # 1 s away from the ends (the reflected extension is not the sine's continuation: 2 % of A
    # remains 0.5 s from an end, 0.2 % at 1 s; the tremor RMS leaves out filter_settle).
    inner = slice(1000, -1000)
    assert np.max(np.abs(out[inner] - fast[inner])) < 0.01 * A


# ------------------------------------------------------------------------- known answers
@pytest.mark.slow
def test_known_answers(known):
    _, report, _, _ = known
    m = report.content["metrics"]
    te, tr, dev = m["trainee"], m["trainer"], m["deviation"]
    assert m["duration_s"] == pytest.approx((N - 1) / FS + TRAINER_OFFSET_NS / 1e9, abs=1e-9)
    assert te["samples"] == tr["samples"] == N

    # Tremor: RMS of A sin is A / sqrt(2); the filter's gain at 10 Hz is 1 - 5e-9.
    assert te["tremor_rms_um"] == pytest.approx(A / math.sqrt(2) * 1e6, rel=0.01)
    assert tr["tremor_rms_um"] < 0.01  # a smooth circle has (almost) nothing at 8-12 Hz
    assert m["tremor_ratio"] == pytest.approx(te["tremor_rms_um"] / tr["tremor_rms_um"])

    # Path length: two turns of the circle, 2 pi R TURNS = 25.13 mm.
    assert tr["path_length_mm"] == pytest.approx(2 * math.pi * R * TURNS * 1e3, rel=1e-4)
    fine = np.linspace(0.0, (N - 1) / FS, 2_000_001)
    expected = np.sum(np.linalg.norm(np.diff(trainee_tip(fine), axis=0), axis=1)) * 1e3
    assert te["path_length_mm"] == pytest.approx(expected, rel=2e-3)  # the tremor adds ~2.5 mm

    # Time on task: the minimum-jerk speed 30 s^2 (1 - s)^2 R Theta / T crosses the threshold at
    # s1 and 1 - s1, with s1 (1 - s1) = sqrt(v* T / (30 R Theta)).
    theta = 2 * math.pi * TURNS
    product = math.sqrt(SETTINGS.speed_threshold_m_s * MOVE_TIME / (30 * R * theta))
    s1 = (1 - math.sqrt(1 - 4 * product)) / 2
    start, end = MOVE_START + s1 * MOVE_TIME, MOVE_START + (1 - s1) * MOVE_TIME
    assert tr["task_start_s"] == pytest.approx(start, abs=0.01)
    assert tr["task_end_s"] == pytest.approx(end, abs=0.01)
    assert te["task_start_s"] == pytest.approx(start + LAG, abs=0.01)
    assert te["time_on_task_s"] == pytest.approx(end - start, abs=0.01)
    assert m["scenario_duration_s"] == SCENARIO["duration"]

    # Time-aligned distance: the lag's chord (in the circle's plane) and the tremor (normal to
    # it) add in quadrature; counted while both consoles are ENABLED (from 0.6 s).
    t = np.arange(N) / FS
    chord = np.linalg.norm(trainer_tip(t - LAG) - trainer_tip(t), axis=1)
    distance = np.sqrt(chord**2 + tremor(t) ** 2) * 1e6
    coupled = t >= max(ENABLED_S.values())
    assert dev["coupled_s"] == pytest.approx(t[-1] - max(ENABLED_S.values()), abs=2e-3)
    assert dev["tip_distance_um"]["samples"] == pytest.approx(np.sum(coupled), abs=2)
    assert dev["tip_distance_um"]["rms"] == pytest.approx(
        np.sqrt(np.mean(distance[coupled] ** 2)), rel=1e-3
    )
    assert dev["tip_distance_um"]["max"] == pytest.approx(np.max(distance[coupled]), rel=1e-3)
    assert dev["lag_s"] == pytest.approx(LAG, abs=1e-3)
    assert dev["rms_at_lag_um"] == pytest.approx(A / math.sqrt(2) * 1e6, rel=0.02)
    # Shape: every trainee point is |A sin| off the trainer's circle along its normal; the mean
    # of |sin| over whole periods is 2 / pi.
    assert dev["shape_deviation_um"] == pytest.approx(2 * A / math.pi * 1e6, rel=0.01)
    assert dev["shape_deviation_max_um"] == pytest.approx(A * 1e6, rel=0.01)

    # The coupling node's tip distance (written from the analytic distance) against FK.
    # Compared while both consoles are ENABLED: from 0.6 s (the one at 0.6 s itself on the
    # edge, the ENABLED received a microsecond after it).
    recorded = m["recorded_tip_distance_um"]
    assert recorded["difference_max"] < 0.01
    assert abs(recorded["samples"] - (N // 10 - round(max(ENABLED_S.values()) * 100))) <= 1

    # Authority: piecewise linear, so the trapezoids are exact; each sample holds for 10 ms.
    a = m["authority"]
    t_a = np.arange(0, N, 10) / FS
    # (rel 1e-6: receive times reach the samples' clock through float64 ns, ~0.1 us apart)
    assert a["mean"] == pytest.approx((3.0 + 0.75 + 1.5 + 0.25) / t_a[-1], rel=1e-6)
    assert a["initial"] == 1.0 and a["final"] == 0.0
    assert a["trainer_led_s"] == pytest.approx(4.0, abs=0.011)  # a > 0.5 before 4 s
    assert a["trainee_led_s"] == pytest.approx(t_a[-1] - 7.0, abs=0.011)  # a < 0.5 after 7 s
    # The schedule's clock (not in the bag) is found from the ramps it caused.
    assert a["schedule_origin_s"] == pytest.approx(0.6, abs=1e-6)
    assert a["schedule_origin"] == "the start of 2 ramp(s) of the authority"
    assert len(a["ramps"]) == 2
    for ramp, (step, a0, a1) in zip(a["ramps"], [(2.4, 1.0, 0.5), (6.4, 0.5, 0.0)]):
        start = a["schedule_origin_s"] + step  # each ramp starts at its scheduled time
        assert ramp["start_s"] == pytest.approx(start, abs=1e-6)
        assert ramp["end_s"] == pytest.approx(start + RAMP_TIME, abs=1e-6)
        assert (ramp["from"], ramp["to"]) == pytest.approx((a0, a1))

    # Forces: |F|^2 = 0.01 sin^2(pi t) + 0.04 (the trainer's is half).
    f = m["force_N"]
    mean_square = FORCE_AMPLITUDE**2 * np.mean(np.sin(math.pi * t_a) ** 2) + FORCE_OFFSET**2
    assert f["trainee"]["max"] == pytest.approx(
        math.hypot(FORCE_AMPLITUDE, FORCE_OFFSET), rel=1e-4
    )
    assert f["trainee"]["rms"] == pytest.approx(math.sqrt(mean_square), rel=2e-3)
    assert f["trainee"]["rms_z"] == pytest.approx(FORCE_OFFSET, rel=1e-12)
    assert f["trainer"]["rms"] == pytest.approx(f["trainee"]["rms"] / 2, rel=1e-9)
    assert report.content["missing_topics"] == [] and report.content["unavailable"] == {}


@pytest.mark.slow
def test_the_deviation_counts_only_while_both_consoles_are_enabled(tmp_path):
    """After a console is disabled the coupling no longer holds the two together (its hand goes
    on, gravity takes its instrument): the deviation is that of the span both were ENABLED."""
    build_training_bag(tmp_path / "session", samples=6000, disabled_s={"trainee": 4.0})
    # The metrics as write_training_report computes them (its plots and files: above).
    data = load_training(tmp_path / "session", settings=SETTINGS)
    metrics, _, _ = compute_training_metrics(data, model=MODEL, settings=SETTINGS)
    dev = metrics["deviation"]
    t = np.arange(6000) / FS
    chord = np.linalg.norm(trainer_tip(t - LAG) - trainer_tip(t), axis=1)
    distance = np.sqrt(chord**2 + tremor(t) ** 2) * 1e6
    coupled = (t >= max(ENABLED_S.values())) & (t <= 4.0)
    assert dev["coupled_s"] == pytest.approx(4.0 - max(ENABLED_S.values()), abs=2e-3)
    assert dev["tip_distance_um"]["rms"] == pytest.approx(
        np.sqrt(np.mean(distance[coupled] ** 2)), rel=2e-3
    )
    assert dev["tip_distance_um"]["max"] == pytest.approx(np.max(distance[coupled]), rel=2e-3)
    # the whole recording would say otherwise: the chord grows as the circle speeds up
    assert np.sqrt(np.mean(distance**2)) > 1.2 * dev["tip_distance_um"]["rms"]


@pytest.mark.slow
def test_metadata_reaches_the_report(known):
    bag, report, lines, _ = known
    training = report.content["training"]
    assert training["scenario"] == SCENARIO and training["authority_schedule"] == SCHEDULE
    assert training["arrangement"] == "one_process" and training["coupling"] == COUPLING
    assert training["trainer"] == "dr-a" and training["trainee"] == "T-017"
    assert report.content["session"]["trainee"] == "T-017"
    assert set(report.content["definitions"]) >= {"tremor_rms_um", "shape_deviation_um"}
    assert lines[-1] == "plotting" and any("reading session: 100 %" in x for x in lines)


@pytest.mark.slow
def test_cli_end_to_end(known):
    """What the script wrote beside report.json (the known answers are read from it) and what
    it printed."""
    _, report, _, done = known
    out = report.out
    for name in PLOTS:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert sorted(report.content["plots"]) == sorted(PLOTS)
    markdown = (out / "report.md").read_text()
    assert "tremor RMS [um]" in markdown and "![tip_paths](tip_paths.png)" in markdown
    assert "training_report: reading session: 100 %" in done.stderr
    assert "trainee: tremor RMS 14.1" in done.stdout
    # The summary printed is the one report.json gives.
    assert summary_text(report).splitlines()[1:] == done.stdout.splitlines()[1:]
    assert done.stdout.splitlines()[0].startswith(f"report in {out}: report.md, report.json")


# ----------------------------------------------------------------------------- bad bags
REQUIRED = ["/trainee/measured_js", "/training/authority"]


@pytest.fixture(scope="module")
def partial_bags(tmp_path_factory) -> dict[str, Path]:
    """A short session without each required topic (the report refuses it before reading a
    message), by the topic left out."""
    root = tmp_path_factory.mktemp("partial")
    bags = {}
    for k, missing in enumerate(REQUIRED):
        bags[missing] = root / f"partial{k}"
        build_training_bag(bags[missing], skip={missing}, samples=300)
    return bags


@pytest.mark.parametrize("missing", REQUIRED)
@pytest.mark.slow
def test_a_missing_required_topic_is_named(tmp_path, partial_bags, missing):
    with pytest.raises(TrainingReportError, match=f"has no topic {missing}"):
        write_training_report(partial_bags[missing], tmp_path / "out")
    assert not (tmp_path / "out").exists()  # a bad bag creates nothing


#: The CLI's entry point on each argument in turn, in one process (one start-up for them all):
#: prints per argument its exit code and stderr, then whether rclpy was ever imported.
_CLI_ON_EACH = """
import contextlib, io, json, sys
from arash_control.training.report import main
runs = []
for argument in sys.argv[1:]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main([argument])
    runs.append([code, err.getvalue()])
print(json.dumps({"runs": runs, "rclpy": "rclpy" in sys.modules}))
"""


@pytest.mark.slow
def test_the_cli_names_what_is_wrong_and_the_report_imports_no_rclpy(tmp_path, partial_bags):
    """Exit code 1 and the reason on stderr for a bag without a required topic and for a
    folder that is not a bag; nothing of the report (imported, run on them) imports rclpy."""
    arguments = [str(partial_bags[m]) for m in REQUIRED] + [str(tmp_path / "none")]
    done = subprocess.run(
        [sys.executable, "-P", "-c", _CLI_ON_EACH, *arguments],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.splitlines()[-1])
    assert len(result["runs"]) == len(arguments)
    for (code, err), expected in zip(result["runs"], [*REQUIRED, "is not a bag folder"]):
        assert code == 1 and "training_report: error: " in err and expected in err, err
    assert result["rclpy"] is False


@pytest.mark.slow
def test_missing_optional_topics_are_said_and_the_rest_reported(tmp_path):
    bag = tmp_path / "noforces"
    skip = {"/training/trainer_force", "/training/trainee_force", "/training/tip_distance"}
    build_training_bag(bag, skip=skip, samples=3000)
    report = write_training_report(bag, tmp_path / "out")
    assert set(report.content["missing_topics"]) == skip
    unavailable = report.content["unavailable"]
    assert "/training/trainee_force" in unavailable["force_N.trainee"]
    assert "recorded_tip_distance_um" in unavailable
    assert "forces.png" not in report.plots and "tip_paths.png" in report.plots
    assert report.content["metrics"]["trainer"]["path_length_mm"] > 0
    assert (
        "missing topic `/training/trainer_force`" in (tmp_path / "out" / "report.md").read_text()
    )


# ------------------------------------------------------------------------------- metadata
def test_training_metadata_is_checked():
    good = metadata()
    checked = training_metadata(json.dumps(good), trainer="dr-a", trainee="T-017")
    assert checked["namespaces"] == {"trainer": "/trainer", "trainee": "/trainee"}
    # What the launcher writes without a scenario (ros_ws/launch_training.py).
    bare = {**good, "scenario": None, "trainer": "dr-a", "trainee": "T-017"}
    assert training_metadata(json.dumps(bare), trainer="dr-a", trainee="T-017")["scenario"] is None
    bad = [
        ("{not json", "not JSON"),
        (json.dumps([1, 2]), "must be a JSON object"),
        (json.dumps({**good, "autority": 1}), "unknown key"),
        (json.dumps({k: v for k, v in good.items() if k != "coupling"}), "missing key 'coupling'"),
        (json.dumps({**good, "trainee": "T-018"}), "trainee 'T-018' differs"),
        (json.dumps({**good, "scenario": {"name": 3}}), "'name' a string"),
        (json.dumps({**good, "scenario": [1]}), "scenario must be None or a mapping"),
        (json.dumps({**good, "scenario": {"name": "x", "duration": -1}}), "duration"),
        (json.dumps({**good, "authority_schedule": [[0, 1], [2, 1.5]]}), r"\[1\]: authority"),
        (json.dumps({**good, "authority_schedule": [[3, 1], [2, 0]]}), "not before the previous"),
        (json.dumps({**good, "authority_schedule": [[0, 1, 2]]}), r"must be \[t, a\]"),
        (json.dumps({**good, "arrangement": "three"}), "arrangement must be one of"),
        (json.dumps({**good, "namespaces": {"observer": "/x"}}), "namespaces"),
    ]
    for text, message in bad:
        with pytest.raises(TrainingMetadataError, match=message):
            training_metadata(text, trainer="dr-a", trainee="T-017")


@pytest.mark.ros
def test_recorder_writes_training_metadata_that_round_trips(tmp_path, ros_node):
    from rclpy.parameter import Parameter

    from arash_control.session.bag_recorder import BagRecorder

    given = {**metadata(), "namespaces": {"trainer": "/left", "trainee": "/right"}}

    def recorder(output, text):
        return BagRecorder(
            parameter_overrides=[
                Parameter("output", value=str(output)),
                Parameter("trainee", value="T-017"),
                Parameter("trainer", value="dr-a"),
                Parameter("console_namespace", value="/right"),
                Parameter("training_metadata", value=text),
            ]
        )

    node = recorder(tmp_path / "bag", json.dumps(given))
    try:
        node.start()
        assert node.stop("test") is None
    finally:
        node.destroy_node()
    info = bag_info(tmp_path / "bag")
    assert info.custom_data["trainee"] == "T-017" and info.custom_data["trainer"] == "dr-a"
    back = read_training_metadata(info.custom_data)
    assert back == {**given, "trainer": "dr-a", "trainee": "T-017"}
    assert yaml.safe_load(info.custom_data[TRAINING_KEY])["scenario"]["hands"] == SCENARIO["hands"]
    # A malformed schedule is refused before any bag exists.
    bad = json.dumps({**given, "authority_schedule": [[0, 2.0]]})
    with pytest.raises(TrainingMetadataError, match=r"authority_schedule\[0\]"):
        recorder(tmp_path / "bad", bad)
    assert not (tmp_path / "bad").exists()
    # A single-console bag has no training metadata.
    plain = BagRecorder(parameter_overrides=[Parameter("output", value=str(tmp_path / "plain"))])
    try:
        plain.start()
        assert plain.stop("test") is None
    finally:
        plain.destroy_node()
    assert read_training_metadata(bag_info(tmp_path / "plain").custom_data) is None


def test_report_settings_come_from_config_and_bad_values_are_named(tmp_path):
    config = yaml.safe_load((REPO / "config" / "training.yaml").read_text())
    assert SETTINGS.tremor_band_hz == tuple(config["report"]["tremor_band"])
    assert SETTINGS.speed_threshold_m_s == config["report"]["speed_threshold"]
    for field, value, message in [
        ("tremor_band", [12.0, 8.0], "tremor_band must have low < high"),
        ("filter_order", 2.5, "filter_order must be an integer >= 1"),
        ("speed_threshold", -1.0, "speed_threshold must be > 0"),
    ]:
        broken = {**config, "report": {**config["report"], field: value}}
        path = tmp_path / f"{field}.yaml"
        path.write_text(yaml.safe_dump(broken))
        with pytest.raises(ConfigError, match=message):
            TrainingReportSettings.load(path)


#: The recorded training session (``ros_ws/training.sh --record``; see docs/testing.md).
FIXTURE = REPO / "test" / "data" / "bags" / "training_session"


@pytest.mark.skipif(not FIXTURE.is_dir(), reason=f"no fixture bag {FIXTURE} recorded yet")
@pytest.mark.slow
def test_the_fixture_training_session_replays(tmp_path):
    report = write_training_report(FIXTURE, tmp_path / "out")
    m = report.content["metrics"]
    assert sorted(report.plots) == sorted(PLOTS), report.content["unavailable"]
    assert report.content["missing_topics"] == [] and report.content["training"] is not None
    for role in ("trainer", "trainee"):
        assert m[role]["samples"] > 100 and m[role]["path_length_mm"] >= 0
        assert math.isfinite(m[role]["tremor_rms_um"])
    assert 0.0 <= m["authority"]["min"] <= m["authority"]["max"] <= 1.0
    # The coupling node's tip distance and the one computed here from the same joints agree
    # to within what the peer state's delay moves the tips.
    recorded = m["recorded_tip_distance_um"]
    assert recorded["difference_rms"] <= recorded["rms"] + 1.0
