"""A task's scores from a recorded session. No rclpy.

The tip path is the model's forward kinematics of ``<ns>/measured_js``; the tissue force at each
sample is the oracle's (:func:`~arash_control.eye.forces.render`) at the measured ``(q, qd)``,
so a session recorded before phase 2 (no ``eye/tissue_wrench`` topic) scores the same way.
Definitions (docs/eye.md#scores), over the task window ``[t_s, t_e]``:

- ``t_s``: the first sample with the tip in the eye (more than :data:`IN_EYE_DEPTH` inside the
  globe, past the port, or in the retina), else the first sample;
- ``t_e``: when the task is complete (navigation: the last target touched; anti-tremor: the hold
  reached; peel: the path's end zone reached after its start zone), else the last sample;
- ``completion`` in [0, 1]: navigation, the fraction of targets touched in order (target ``k``
  is touched at the first sample after target ``k-1``'s with ``|p - target_k| <= radius``);
  anti-tremor, the longest run of samples within ``radius`` of the target divided by ``hold``
  (capped at 1); peel, 1 once the end zone (``radius`` about the last waypoint) is reached after
  the start zone (about the first), else the farthest arc length along the path (the
  waypoints' polyline) reached within the corridor (``radius``) after the start zone, over the
  path's length; for peel the tip is projected radially onto the retina's sphere first, so
  that how deep it presses does not move it along the path;
- ``time_s = t_e - t_s``; ``path_length_m``: the sum of ``|p[k+1] - p[k]|`` in the window;
- ``retina_contacts``: the number of contact episodes (runs of samples with penetration > 0)
  that begin in the window (one already running at ``t_s`` counts);
- ``peak_force_n``: the largest ``|F_tissue|``; ``integrated_force_ns``: ``int |F_tissue| dt``
  (trapezoids) over the window;
- ``out_of_band_s``: the time (each sample holding until the next) with ``|F_tissue|`` outside
  the task's ``force_band``, over the window (peel: from the start zone on);
- ``tremor_m``: the RMS of the tip position band-passed to the tremor band (the training
  metrics' :func:`~arash_control.training.metrics.tremor`, ``tremor_settle`` left out at both
  ends) over the window; NaN when the window is shorter than ``2 tremor_settle``;
- ``score = 100 completion exp(-sum_i x_i / scale_i)`` over the task's ``scales`` (a NaN metric
  adds nothing).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from arash_dynamics.model import ConsoleModel, joint_vector

from ..session.bag_metadata import (
    EYE_TASK_KEY,
    BagError,
    eye_task_metadata,
    read_training_metadata,
)
from ..session.bag_reader import bag_info
from ..session.session_report import console_namespace, load_consoles
from ..training.metrics import MetricsError, path_length, tremor
from arash_dynamics.eye_config import EyeConfig, ScoringConfig, TaskConfig, TasksConfig
from .forces import tissue_force
from .geometry import tip_geometry, tip_geometry_many


#: [m] inside the globe beyond which the tip is in the eye (the task window's start). The port
#: lies on the globe, so a tip resting there (the emulator's initial pose until the enable) is at
#: the wall to rounding (2e-17 m inside): 1 um is far above that and below every task's scale.
IN_EYE_DEPTH = 1e-6
#: [m], [rad]: how far inside the wall, and off the retina's cap, a sample may lie by the batch
#: geometry (:func:`tip_geometry_many`) and still get the oracle's force one by one
#: (:func:`tip_samples`): the batch and the single geometry differ by rounding (1e-16 m).
_CONTACT_MARGIN_M = 1e-9
_CONTACT_MARGIN_RAD = 1e-9


class ScoringError(ValueError):
    """A session cannot be scored; the message names the input and why."""


@dataclass(frozen=True)
class TipSamples:
    """A console's tip over a session: times [s] (n,), tip [m] (n, 3), tissue force [N] (n, 3),
    penetration [m] (n,), in the eye (n,) bool: more than :data:`IN_EYE_DEPTH` inside the globe,
    or in the retina."""

    t: np.ndarray
    tip: np.ndarray
    tissue_force: np.ndarray
    penetration: np.ndarray
    inside: np.ndarray


@dataclass(frozen=True)
class TaskScore:
    """The scores of one console in one task session (module docstring; SI units)."""

    task: str
    completion: float
    time_s: float
    path_length_m: float
    retina_contacts: int
    peak_force_n: float
    integrated_force_ns: float
    out_of_band_s: float
    tremor_m: float
    score: float
    t_start_s: float  #: t_s, from the first sample
    t_end_s: float  #: t_e, from the first sample

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        return {
            k: (None if isinstance(v, float) and math.isnan(v) else v)
            for k, v in asdict(self).items()
        }


def tip_samples(
    model: ConsoleModel,
    eye: EyeConfig,
    task: TaskConfig,
    t: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
) -> TipSamples:
    """The tip and the oracle's tissue force at each joint sample (times ``t`` [s] (n,),
    ``q``, ``qd`` (n, 3)).

    Raises:
        ScoringError: shapes disagree, fewer than 2 samples, or times not increasing.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    if q.shape != (len(t), 3) or qd.shape != (len(t), 3):
        raise ScoringError(f"q and qd must be ({len(t)}, 3), got {q.shape} and {qd.shape}")
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ScoringError("need at least 2 samples with strictly increasing times")
    if not (np.isfinite(q).all() and np.isfinite(qd).all()):
        for k in range(len(t)):  # the first malformed sample's error, as render raises it
            joint_vector(qd[k], "qd")
            model.forward_kinematics(q[k])
    # The oracle's tissue force is zero off the retina (penetration 0): render() one by one only
    # the samples the batch geometry puts at the wall or beyond over the retina's cap (with a
    # margin far above its rounding), each exactly as render() does; the tip and the linear
    # Jacobian from the one call render() makes, once per distinct joint vector (a console at
    # rest reads the same encoder counts for seconds): the same figures, bit for bit.
    q = np.ascontiguousarray(q)
    rows = q.view(np.dtype((np.void, q.dtype.itemsize * 3))).ravel()  # each row's bytes
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    tip_of = np.empty((len(first), 3))
    linear_of = np.empty((len(first), 3, 3))
    for j, k in enumerate(first):
        tip_of[j], _, jacobian = model.forward_kinematics_and_jacobian(q[k])
        linear_of[j] = jacobian[:3]
    tip, linear = tip_of[inverse.ravel()], linear_of[inverse.ravel()]
    geometry = tip_geometry_many(eye, tip)
    force = np.zeros((len(t), 3))
    near = (geometry["r"] > eye.radius - _CONTACT_MARGIN_M) & (
        geometry["retina_angle"] <= eye.retina_cap_half_angle + _CONTACT_MARGIN_RAD
    )
    for k in np.flatnonzero(near):
        v = linear[k] @ joint_vector(qd[k], "qd")
        force[k] = tissue_force(eye, tip_geometry(eye, tip[k]), v)
    inside = (geometry["wall_distance"] > IN_EYE_DEPTH) | (geometry["penetration"] > 0.0)
    return TipSamples(t, tip, force, geometry["penetration"], inside)


def _contacts(in_contact: np.ndarray) -> int:
    if len(in_contact) == 0:
        return 0
    rising = np.count_nonzero(in_contact[1:] & ~in_contact[:-1])
    return int(rising + (1 if in_contact[0] else 0))


def _held_time(t: np.ndarray, mask: np.ndarray) -> float:
    """Time [s] of the samples in ``mask``, each holding until the next sample (the last: 0)."""
    dt = np.append(np.diff(t), 0.0)
    return float(np.sum(dt[mask]))


def _navigation(task: TaskConfig, t: np.ndarray, tip: np.ndarray) -> tuple[float, int | None]:
    touched = 0
    end = None
    for k in range(len(t)):
        if touched < len(task.targets) and (
            np.linalg.norm(tip[k] - task.targets[touched]) <= task.radius
        ):
            touched += 1
            if touched == len(task.targets):
                end = k
                break
    return touched / len(task.targets), end


def _anti_tremor(task: TaskConfig, t: np.ndarray, tip: np.ndarray) -> tuple[float, int | None]:
    assert task.hold is not None  # the loader requires it for anti_tremor
    inside = np.linalg.norm(tip - task.targets[0], axis=1) <= task.radius
    longest = 0.0
    run_start = None
    for k in range(len(t)):
        if not inside[k]:
            run_start = None
            continue
        if run_start is None:
            run_start = k
        held = t[k] - t[run_start]
        longest = max(longest, held)
        if held >= task.hold:
            return 1.0, k
    return min(1.0, longest / task.hold), None


def _peel(
    eye: EyeConfig, task: TaskConfig, t: np.ndarray, tip: np.ndarray
) -> tuple[float, int | None, int | None]:
    """``(completion, end index, start-zone index)``; the tip projected radially onto the
    retina's sphere, so that how deep it presses does not move it along the path."""
    offset = tip - eye.centre
    tip = eye.centre + eye.radius * offset / np.linalg.norm(offset, axis=1)[:, None]
    near_start = np.flatnonzero(np.linalg.norm(tip - task.targets[0], axis=1) <= task.radius)
    if len(near_start) == 0:
        return 0.0, None, None
    begin = int(near_start[0])
    after = tip[begin:]
    at_end = np.flatnonzero(np.linalg.norm(after - task.targets[-1], axis=1) <= task.radius)
    if len(at_end):
        return 1.0, begin + int(at_end[0]), begin
    # the farthest arc length reached within the corridor, segment by segment
    path = task.targets
    cumulative = path_length(path)
    best = 0.0
    for j in range(len(path) - 1):
        step = path[j + 1] - path[j]
        length2 = float(np.dot(step, step))
        along = np.clip((after - path[j]) @ step / length2, 0.0, 1.0)
        near = np.linalg.norm(path[j] + along[:, None] * step - after, axis=1) <= task.radius
        if np.any(near):
            best = max(best, float(cumulative[j] + np.max(along[near]) * math.sqrt(length2)))
    return best / cumulative[-1], None, begin


def score_task(
    eye: EyeConfig, task: TaskConfig, scoring: ScoringConfig, samples: TipSamples
) -> TaskScore:
    """The scores of ``samples`` in ``task`` (module docstring)."""
    t, tip = samples.t, samples.tip
    inside = np.flatnonzero(samples.inside)
    start = int(inside[0]) if len(inside) else 0
    band_start = start
    rel_t, rel_tip = t[start:], tip[start:]
    if task.name == "navigation":
        completion, end = _navigation(task, rel_t, rel_tip)
    elif task.name == "anti_tremor":
        completion, end = _anti_tremor(task, rel_t, rel_tip)
    else:
        completion, end, zone = _peel(eye, task, rel_t, rel_tip)
        band_start = start + zone if zone is not None else len(t)  # no zone: no band window
    stop = start + end if end is not None else len(t) - 1
    window = slice(start, stop + 1)
    tw, pw = t[window], tip[window]
    force = np.linalg.norm(samples.tissue_force[window], axis=1)
    lo, hi = task.force_band
    outside = (force < lo) | (force > hi)
    outside &= np.arange(start, stop + 1) >= band_start
    try:
        tremor_m = (
            tremor(
                tw,
                pw,
                band=scoring.tremor_band,
                order=scoring.tremor_filter_order,
                settle=scoring.tremor_settle,
            ).rms
            if len(tw) >= 2
            else math.nan
        )
    except MetricsError:
        tremor_m = math.nan
    metrics = {
        "time_s": float(tw[-1] - tw[0]),
        "path_length_m": float(path_length(pw)[-1]),
        "retina_contacts": _contacts(samples.penetration[window] > 0.0),
        "peak_force_n": float(np.max(force)) if len(force) else 0.0,
        "integrated_force_ns": float(np.trapezoid(force, tw)) if len(tw) >= 2 else 0.0,
        "out_of_band_s": _held_time(tw, outside),
        "tremor_m": float(tremor_m),
    }
    penalty = sum(
        metrics[name] / scale
        for name, scale in task.scales.items()
        if not math.isnan(metrics[name])
    )
    return TaskScore(
        task=task.name,
        completion=float(completion),
        score=100.0 * float(completion) * math.exp(-penalty),
        t_start_s=float(t[start] - t[0]),
        t_end_s=float(t[stop] - t[0]),
        **metrics,
    )


# ------------------------------------------------------------------------------ from a bag
@dataclass(frozen=True)
class ConsoleScore:
    """One console's score in a session bag: its role (trainer or trainee), who operated it."""

    role: str
    person: str
    namespace: str
    score: TaskScore


@dataclass(frozen=True)
class SessionScores:
    """The scores of a task session bag."""

    bag: Path
    start_ns: int
    task: str
    trainee: str
    trainer: str
    consoles: tuple[ConsoleScore, ...]


def session_task_metadata(custom: dict[str, str]) -> dict[str, Any] | None:
    """The task session's ``eye_task`` mapping of a bag's custom data
    (:func:`~arash_control.session.bag_metadata.eye_task_metadata`; a plain task name is
    ``{"name": name}``), None for no task session.

    Raises:
        ScoringError: the value is malformed or names no task.
    """
    text = custom.get(EYE_TASK_KEY)
    if not text:
        return None
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScoringError(f"custom data {EYE_TASK_KEY} is not YAML: {exc}") from exc
    if isinstance(value, str):
        value = {"name": value}
    try:
        return eye_task_metadata(value if isinstance(value, dict) else {"name": value})
    except BagError as exc:
        raise ScoringError(f"custom data {EYE_TASK_KEY}: {exc}") from exc


def session_task(custom: dict[str, str]) -> str | None:
    """The task a bag's custom data names (:data:`EYE_TASK_KEY`), None for no task session.

    Raises:
        ScoringError: the value is not a task name.
    """
    value = session_task_metadata(custom)
    return None if value is None else value["name"]


def task_metadata(task: TaskConfig, hands: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``eye_task`` custom data of a session doing ``task``: its name, what scoring needs
    of it (targets [m, base frame], radius [m], hold [s], force_band [N]) and the emulated
    ``hands`` (role -> spec) that did it. A JSON object for the recorder's ``eye_task``."""
    return {
        "name": task.name,
        "targets": task.targets.tolist(),
        "radius": task.radius,
        "hold": task.hold,
        "force_band": list(task.force_band),
        "hands": dict(hands or {}),
    }


def recorded_task(task: TaskConfig, recorded: dict[str, Any]) -> TaskConfig:
    """``task`` (config/tasks.yaml's) with what the bag recorded of it (targets, radius, hold,
    force_band): the bag is the source of truth, so a later change of tasks.yaml does not change
    an old session's score. The scales and fixtures stay the config's.

    Raises:
        ScoringError: the recorded targets are not (n, 3), or a value not a number.
    """
    changes: dict[str, Any] = {}
    try:
        if recorded.get("targets") is not None:
            targets = np.asarray(recorded["targets"], dtype=float)
            if targets.ndim != 2 or targets.shape[1] != 3:
                raise ScoringError(f"recorded targets must be (n, 3), got {targets.shape}")
            changes["targets"] = targets
        if recorded.get("radius") is not None:
            changes["radius"] = float(recorded["radius"])
        if recorded.get("hold") is not None:
            changes["hold"] = float(recorded["hold"])
        if recorded.get("force_band") is not None:
            lo, hi = (float(x) for x in recorded["force_band"])
            changes["force_band"] = (lo, hi)
    except (TypeError, ValueError) as exc:
        raise ScoringError(f"the recorded task {task.name!r} is malformed: {exc}") from exc
    return replace(task, **changes) if changes else task


def score_bag(
    bag: str | Path, *, model: ConsoleModel, eye: EyeConfig, tasks: TasksConfig
) -> SessionScores | None:
    """Score every console of a task session bag; None when the bag names no task. The task's
    targets, radius, hold and force band are the bag's where it recorded them
    (:func:`recorded_task`), else config/tasks.yaml's.

    A training bag (custom data ``training``) scores its trainer's and trainee's consoles (its
    namespaces), a one-console bag its console as the trainee's (``trainee`` of the custom data).

    Raises:
        BagError: the bag cannot be read.
        ScoringError: an unknown task, or a console with fewer than 2 samples.
    """
    bag = Path(bag)
    info = bag_info(bag)
    recorded = session_task_metadata(info.custom_data)
    if recorded is None:
        return None
    name = recorded["name"]
    if name not in tasks.tasks:
        raise ScoringError(f"{bag}: unknown task {name!r} (config: {list(tasks.tasks)})")
    task = recorded_task(tasks.tasks[name], recorded)
    training = read_training_metadata(info.custom_data)
    trainee = info.custom_data.get("trainee", "")
    trainer = info.custom_data.get("trainer", "")
    if training is not None:
        trainee, trainer = training["trainee"] or trainee, training["trainer"] or trainer
        roles = {role: training["namespaces"][role] for role in ("trainer", "trainee")}
        people = {"trainer": trainer, "trainee": trainee}
    else:
        roles = {"trainee": console_namespace(info)}
        people = {"trainee": trainee}
    data = load_consoles(bag, list(roles.values()), info=info)
    consoles = []
    for role, namespace in roles.items():
        console = data[namespace]
        if console.position is None or len(console.position) < 2:
            raise ScoringError(f"{bag}: {namespace}/measured_js has fewer than 2 samples")
        t = (console.position.t_ns - console.position.t_ns[0]) * 1e-9
        q = console.position.values
        if console.velocity is not None and len(console.velocity) == len(console.position):
            qd = console.velocity.values
        else:
            qd = np.gradient(q, t, axis=0)
        keep = np.concatenate([[True], np.diff(t) > 0])  # drop repeated stamps
        samples = tip_samples(model, eye, task, t[keep], q[keep], qd[keep])
        consoles.append(
            ConsoleScore(
                role, people[role], namespace, score_task(eye, task, tasks.scoring, samples)
            )
        )
    if not consoles:
        raise BagError(f"{bag}: no console to score")
    return SessionScores(bag, info.start_ns, name, trainee, trainer, tuple(consoles))


def report_task(
    bag: str | Path, *, model: ConsoleModel, eye: EyeConfig | None = None
) -> dict[str, Any] | None:
    """The ``task`` block of a session report's ``report.json`` (docs/eye.md#scores): the task's
    name and, per console role, who operated it, its namespace and its scores
    (:meth:`TaskScore.as_dict`); None when the bag is not a task session.

    Raises:
        BagError: the bag cannot be read.
        ScoringError: the task is unknown or a console cannot be scored.
        EyeConfigError: config/eye.yaml or config/tasks.yaml is malformed.
    """
    if session_task_metadata(bag_info(Path(bag)).custom_data) is None:
        return None
    eye = eye if eye is not None else EyeConfig.load()
    session = score_bag(bag, model=model, eye=eye, tasks=TasksConfig.load(eye))
    if session is None:
        return None
    return {
        "name": session.task,
        "consoles": {
            c.role: {"person": c.person, "namespace": c.namespace, **c.score.as_dict()}
            for c in session.consoles
        },
    }
