"""Task scores on synthetic tip paths whose scores are known by construction.

Each path is built in Cartesian space, turned into joint samples by the model's closed-form
inverse kinematics (qd by central differences) and scored through the oracle; the expected
figures come from the construction (segment lengths, speeds, the tremor's amplitude, the
indentation), not from the scoring code.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest
from arash_dynamics.eye_config import EyeConfig, TasksConfig, eye_point
from arash_control.eye.scoring import score_task, tip_samples
from arash_dynamics.model import ConsoleModel

EYE = EyeConfig.load()
TASKS = TasksConfig.load(EYE)
MODEL = ConsoleModel.load("cad")
FS = 1000.0
PEEL_SPEED = 0.0005  # m/s: the spec's fastest peeling speed (0.1-0.5 mm/s)


#: The inverse kinematics of each tip point already seen (by its bytes): the paths hold still for
#: seconds and share their segments (the peel arc is scored four times), and the closed form is a
#: pure function of the point, so each distinct point is solved once.
_JOINTS: dict[bytes, np.ndarray] = {}


def _joints_at(p: np.ndarray) -> np.ndarray:
    key = p.tobytes()
    if key not in _JOINTS:
        _JOINTS[key] = MODEL.inverse_kinematics(p)
    return _JOINTS[key]


def joints_of(tip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.array([_joints_at(p) for p in np.asarray(tip, dtype=float)])
    return q, np.gradient(q, 1.0 / FS, axis=0)


def score(task_name: str, tip: np.ndarray, task=None):
    task = task if task is not None else TASKS.task(task_name)
    t = np.arange(len(tip)) / FS
    q, qd = joints_of(tip)
    return score_task(EYE, task, TASKS.scoring, tip_samples(MODEL, EYE, task, t, q, qd))


def polyline(points: np.ndarray, speed: float) -> np.ndarray:
    """Samples at FS of a constant-speed walk through ``points``."""
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = int(round(np.linalg.norm(b - a) / speed * FS))
        s = np.arange(1, n + 1) / n
        out.extend(a + s[:, None] * (b - a))
    return np.array(out)


def navigation_start() -> np.ndarray:
    return eye_point(EYE, 0.0, 0.0, 0.003)  # 3 mm above the posterior pole


# ------------------------------------------------------------------------------- navigation
def test_navigation_in_order_scores_its_time_and_path_length():
    task = TASKS.task("navigation")
    speed = 0.002  # m/s
    points = np.vstack([navigation_start(), task.targets])
    tip = polyline(points, speed)
    got = score("navigation", tip)
    assert got.completion == 1.0
    # the last target is touched `radius` before reaching it
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    expected_length = legs.sum() - task.radius
    assert got.path_length_m == pytest.approx(expected_length, abs=speed / FS * 2)
    assert got.time_s == pytest.approx(expected_length / speed, abs=2.0 / FS)
    assert got.retina_contacts == 0 and got.peak_force_n == 0.0
    assert got.out_of_band_s == 0.0 and got.integrated_force_ns == 0.0
    penalty = got.time_s / 60.0 + got.path_length_m / 0.1 + got.tremor_m / 2.0e-5
    assert got.score == pytest.approx(100.0 * math.exp(-penalty), rel=1e-12)


def test_navigation_out_of_order_counts_only_the_targets_in_order():
    task = TASKS.task("navigation")
    order = [0, 2, 1, 3]  # after 1 the next is 2 (index 1), then 3 (index 2) is never revisited
    tip = polyline(np.vstack([navigation_start(), task.targets[order]]), 0.002)
    got = score("navigation", tip)
    assert got.completion == pytest.approx(2 / 4)
    assert got.t_end_s == pytest.approx((len(tip) - 1) / FS)  # incomplete: to the last sample


def test_a_dip_into_the_retina_is_a_contact_with_its_force():
    task = TASKS.task("navigation")
    depth = 0.0002
    dip = eye_point(EYE, 0.1, 0.5, -depth)
    above = eye_point(EYE, 0.1, 0.5, 0.001)
    hold = np.repeat(dip[None], 500, axis=0)  # 0.5 s at the bottom, still
    path = np.vstack(
        [
            polyline(np.array([navigation_start(), above, dip]), 0.002),
            hold,
            polyline(np.array([dip, above, *task.targets]), 0.002),
        ]
    )
    got = score("navigation", path)
    assert got.completion == 1.0
    assert got.retina_contacts == 1
    k = EYE.retina_stiffness
    # peak: k depth at rest at the bottom (the approach adds b v = 0.02 x 2 mm/s = 40 uN at most)
    assert got.peak_force_n == pytest.approx(k * depth, abs=EYE.retina_damping * 0.002 * 1.01)
    assert got.integrated_force_ns >= k * depth * 0.5 * 0.99  # the hold alone
    # force band [0, 0]: out of band for as long as the tip is in the retina
    in_retina_s = 0.5 + 2 * depth / 0.002
    assert got.out_of_band_s == pytest.approx(in_retina_s, abs=3.0 / FS)
    clean = score("navigation", polyline(np.vstack([navigation_start(), task.targets]), 0.002))
    assert got.score < clean.score


# ------------------------------------------------------------------------------ anti-tremor
def _hold(amplitude: float, seconds: float, hz: float = 10.0) -> np.ndarray:
    task = TASKS.task("anti_tremor")
    t = np.arange(int(seconds * FS)) / FS
    axis = np.cross(EYE.anterior_axis, [0.0, 1.0, 0.0])
    axis /= np.linalg.norm(axis)  # across the posterior axis
    return task.targets[0] + amplitude * np.sin(2 * math.pi * hz * t)[:, None] * axis


def test_anti_tremor_hold_and_its_tremor_index():
    amplitude = 30e-6
    got = score("anti_tremor", _hold(amplitude, 6.0))
    assert got.completion == 1.0
    assert got.t_end_s == pytest.approx(TASKS.task("anti_tremor").hold, abs=1.0 / FS)
    # a 10 Hz sine of amplitude A passes the 8-12 Hz band: RMS A / sqrt(2)
    assert got.tremor_m == pytest.approx(amplitude / math.sqrt(2), rel=0.02)
    assert got.retina_contacts == 0
    steady = score("anti_tremor", _hold(3e-6, 6.0))
    assert steady.tremor_m == pytest.approx(3e-6 / math.sqrt(2), rel=0.02)
    assert steady.score > got.score


def test_anti_tremor_broken_by_a_tremor_wider_than_the_sphere():
    amplitude = 150e-6  # radius 100 um: inside only while |sin| <= 2/3
    got = score("anti_tremor", _hold(amplitude, 6.0))
    radius = TASKS.task("anti_tremor").radius
    longest = 2 * math.asin(radius / amplitude) / (2 * math.pi * 10.0)
    assert got.completion == pytest.approx(longest / 5.0, abs=2.0 / FS / 5.0)
    assert got.t_end_s == pytest.approx(6.0 - 1.0 / FS)


# ------------------------------------------------------------------------------------ peel
@functools.cache
def _peel_path(depth: float, speed: float) -> tuple[np.ndarray, float]:
    """The tip indented ``depth`` into the retina along the peel arc (polar 15 deg, azimuth
    -30 deg to +30 deg): ``(tip, arc radius)``; built once (read-only: the tests share it)."""
    polar = math.radians(15.0)
    arc_radius = (EYE.radius + depth) * math.sin(polar)
    span = math.radians(60.0)
    n = int(round(arc_radius * span / speed * FS))
    azimuth = math.radians(-30.0) + span * np.arange(n + 1) / n
    tip = np.array([eye_point(EYE, polar, a, -depth) for a in azimuth])
    tip.flags.writeable = False
    return tip, arc_radius


def _peel_end_time(depth: float, speed: float, arc_radius: float) -> float:
    """When the tip, projected onto the retina's sphere (R), comes within `radius` of the last
    waypoint: the chord 2 R sin(gamma / 2) = radius, cos(gamma) = 1 - radius^2 / (2 R^2)."""
    R, radius = EYE.radius, TASKS.task("peel").radius
    cos_gamma = 1.0 - radius**2 / (2 * R**2)
    s15 = math.sin(math.radians(15.0))
    c15 = math.cos(math.radians(15.0))
    # cos gamma = c15^2 + s15^2 cos(dphi)
    dphi = math.acos((cos_gamma - c15**2) / s15**2)
    return (math.radians(60.0) - dphi) * arc_radius / speed


@functools.cache
def _in_band_peel():
    return score("peel", _peel_path(0.0002, PEEL_SPEED)[0])


def test_peel_in_band_scores_its_time_force_and_no_out_of_band():
    depth, speed = 0.0002, PEEL_SPEED  # 10 mN at 50 N/m
    _, arc_radius = _peel_path(depth, speed)
    got = _in_band_peel()
    assert got.completion == 1.0
    assert got.time_s == pytest.approx(_peel_end_time(depth, speed, arc_radius), abs=2.0 / FS)
    assert got.peak_force_n == pytest.approx(EYE.retina_stiffness * depth, rel=1e-3)
    assert got.out_of_band_s == 0.0
    assert got.integrated_force_ns == pytest.approx(
        EYE.retina_stiffness * depth * got.time_s, rel=1e-3
    )
    assert got.retina_contacts == 1


def test_peel_too_deep_is_out_of_band_the_whole_time():
    depth, speed = 0.0004, PEEL_SPEED  # 20 mN: above the 15 mN band
    tip, _ = _peel_path(depth, speed)
    got = score("peel", tip)
    assert got.out_of_band_s == pytest.approx(got.time_s, abs=1.5 / FS)
    in_band = _in_band_peel()
    assert got.score < in_band.score


def test_peel_stopped_halfway_scores_the_arc_reached():
    depth, speed = 0.0002, PEEL_SPEED
    tip, _ = _peel_path(depth, speed)
    half = tip[: len(tip) // 2 + 1]  # to azimuth 0: the middle waypoint
    task = TASKS.task("peel")
    got = score("peel", half)
    assert got.completion == pytest.approx(0.5, abs=0.01)
    # without the fixture flags or scales changing anything: a task copy with no scales scores
    # 100 x completion
    bare = replace(task, scales={})
    assert score("peel", half, task=bare).score == pytest.approx(100.0 * got.completion)


def test_peel_counts_out_of_band_only_from_its_start_zone():
    # Approach 1 mm above the retina along a 2 mm tangent to above the first waypoint, descend
    # to 0.2 mm into the retina, then peel. The start zone (the tip projected onto the retina
    # within `radius` of the waypoint) is entered 11 mm x tan(gamma) before the waypoint's
    # normal, gamma = 2 asin(radius / 2R); from there the force is out of band (0 < 5 mN) until
    # the indentation reaches 5 mN / k (less the damping's b v).
    task = TASKS.task("peel")
    R, radius, k, b = EYE.radius, task.radius, EYE.retina_stiffness, EYE.retina_damping
    u0 = (task.targets[0] - EYE.centre) / R
    posterior = -EYE.anterior_axis
    tangent = posterior - np.dot(posterior, u0) * u0
    tangent /= np.linalg.norm(tangent)
    above = EYE.centre + (R - 0.001) * u0
    start = above + 0.002 * tangent
    pressed = EYE.centre + (R + 0.0002) * u0
    approach = polyline(np.array([start, above, pressed]), PEEL_SPEED)
    peel_tip, _ = _peel_path(0.0002, PEEL_SPEED)
    got = score("peel", np.vstack([approach, peel_tip[1:]]))
    gamma = 2 * math.asin(radius / (2 * R))
    in_zone_approach = (R - 0.001) * math.tan(gamma)
    descent = 0.001 + (task.force_band[0] - b * PEEL_SPEED) / k
    expected = (in_zone_approach + descent) / PEEL_SPEED
    assert got.out_of_band_s == pytest.approx(expected, abs=3.0 / FS)
    assert got.completion == 1.0


# ----------------------------------------------------------------------- the task window's start
@pytest.mark.parametrize("rest", [0.2, 1.7])
def test_a_tip_resting_at_the_port_is_not_in_the_eye_yet(rest):
    """The port lies on the globe, so a tip held there (the emulator's initial pose, d = 0,
    until the enable) is at the wall to rounding (2e-17 m inside): the window starts when the
    tip goes in, however long it rested first (seen: a lock-step session's time_s grew by the
    2.5 s its console waited for the enable)."""
    task = TASKS.task("anti_tremor")
    port = MODEL.tip_position([0.0, math.radians(15.0), 0.0])
    inward = polyline(np.vstack([port, task.targets[0]]), 0.01)
    tip = np.vstack(
        [np.tile(port, (int(rest * FS), 1)), inward, np.tile(task.targets[0], (6000, 1))]
    )
    got = score("anti_tremor", tip)
    assert got.completion == 1.0
    assert got.t_start_s == pytest.approx(rest, abs=1.5 / FS)
    # inward at 10 mm/s to `radius` short of the target, then the hold
    expected = (len(inward) - 1) / FS - task.radius / 0.01 + task.hold
    assert got.time_s == pytest.approx(expected, abs=2.0 / FS)
