"""The emulated hands doing a task of the virtual eye, so that every task runs without people.
No rclpy.

A task's **nominal tip path** (``config/tasks.yaml`` ``hands:``; docs/eye.md#the-emulated-hands):

1. the insertion: a minimum-jerk move **in joint space** from the emulator's initial pose (the
   tip at the port, the RCM, where the instrument's direction is free) to the task's first
   point, ``hands.approach_time`` of ``config/training.yaml`` long (a straight line from the
   port would turn the instrument by a step at ``d = 0``);
2. legs in the base frame, each a minimum-jerk move along a straight line (a dwell: a leg that
   does not move):

   - navigation: at each target in turn (``move_time`` per leg), ``dwell`` at each;
   - anti_tremor: the target held for ``hold + hold_margin``;
   - peel: from ``above`` the first waypoint pressed into the retina (``press_time``) for the tip
     to rest ``depth`` in against the rendered retina (:func:`aim_depth`),
     ``dwell``, along the path's polyline (``move_time`` per leg) with every point moved
     radially to the sphere of the aimed depth (a constant indentation: the tissue force
     in the band's middle), ``dwell``, lifted back ``above`` the last waypoint.

The joint path is the model's closed-form inverse kinematics of the tip path. The role's hand
of ``config/training.yaml`` plays it (:func:`arash_control.training.hands.build_table`: the grip
point, the stiffness and damping, the impairments lag, offset and tremor scaled by
``1 - skill``).

Raises :class:`~arash_dynamics.eye_config.EyeConfigError` for a malformed ``hands:`` block
(naming the key) and :class:`~arash_dynamics.model.WorkspaceError` for a path outside the
workspace.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from arash_dynamics.config import check_number, config_dir, load_yaml
from arash_dynamics.model import ConsoleModel

from ..training.hands import (
    ROLES,
    HandConfig,
    HandSpec,
    initial_pose,
    minimum_jerk,
    write_table,
)
from arash_dynamics.eye_config import EyeConfig, EyeConfigError, TaskConfig, TasksConfig

#: The fields of each task's entry in ``tasks.yaml`` ``hands:``.
HAND_FIELDS: Mapping[str, tuple[str, ...]] = {
    "navigation": ("move_time", "dwell"),
    "anti_tremor": ("hold_margin",),
    "peel": ("above", "depth", "press_time", "move_time", "dwell"),
}


@dataclass(frozen=True)
class Leg:
    """A minimum-jerk move of the tip [m] from ``start`` to ``end`` in ``duration`` [s];
    ``radius`` [m]: each point moved radially onto the sphere of this radius about the globe's
    centre (peel), None: the straight line itself."""

    start: np.ndarray
    end: np.ndarray
    duration: float
    radius: float | None = None


def load_hand_fields(task: str, path: str | Path | None = None) -> dict[str, float]:
    """The ``hands.<task>`` entry of ``tasks.yaml`` (default: the one in ``config/``) [s, m].

    Raises:
        EyeConfigError: the block or a field is missing, unknown or not a number > 0.
    """
    path = Path(path) if path is not None else config_dir() / "tasks.yaml"
    raw = load_yaml(path)
    where = f"{path}: hands.{task}"
    entry = (raw.get("hands") or {}).get(task) if isinstance(raw, Mapping) else None
    if not isinstance(entry, Mapping):
        raise EyeConfigError(f"{where} must be a mapping with {list(HAND_FIELDS[task])}")
    unknown = sorted(set(entry) - set(HAND_FIELDS[task]))
    missing = [k for k in HAND_FIELDS[task] if k not in entry]
    if unknown or missing:
        raise EyeConfigError(f"{where}: unknown key(s) {unknown} / missing key(s) {missing}")
    return {
        k: check_number(entry[k], f"{where}.{k}", positive=True, error=EyeConfigError)
        for k in HAND_FIELDS[task]
    }


def load_grip(path: str | Path | None = None) -> tuple[float, float]:
    """``(stiffness [N/m], damping [N s/m])`` of ``tasks.yaml`` ``hands:``: the grip of every
    non-passive hand doing a task.

    Raises:
        EyeConfigError: missing, or not a number > 0.
    """
    path = Path(path) if path is not None else config_dir() / "tasks.yaml"
    raw = load_yaml(path)
    hands = raw.get("hands") if isinstance(raw, Mapping) else None
    if not isinstance(hands, Mapping):
        raise EyeConfigError(f"{path}: hands must be a mapping")
    out = []
    for key in ("stiffness", "damping"):
        if key not in hands:
            raise EyeConfigError(f"{path}: hands.{key} is missing")
        out.append(
            check_number(hands[key], f"{path}: hands.{key}", positive=True, error=EyeConfigError)
        )
    return out[0], out[1]


def aim_depth(eye: EyeConfig, depth: float, grip_stiffness: float | None) -> float:
    """[m] how deep into the retina the hand aims for the tip to rest ``depth`` in: the core
    renders the retina at ``force_gain x stiffness`` against the hand's spring, so the hand aims
    deeper by what that force stretches its grip, ``depth g k / K``. None: no rendering (the
    tip goes where the hand aims)."""
    if grip_stiffness is None:
        return depth
    return depth * (1.0 + eye.force_gain * eye.retina_stiffness / grip_stiffness)


def task_legs(
    eye: EyeConfig,
    task: TaskConfig,
    fields: Mapping[str, float],
    *,
    grip_stiffness: float | None = None,
) -> list[Leg]:
    """The legs after the insertion (module docstring); the first starts at the task's first
    point. ``grip_stiffness`` [N/m]: of the hand against the rendered retina (peel,
    :func:`aim_depth`); None: no rendering."""
    legs: list[Leg] = []

    def dwell(point: np.ndarray, duration: float) -> None:
        legs.append(Leg(point, point, duration))

    if task.name == "navigation":
        targets = task.targets
        dwell(targets[0], fields["dwell"])
        for a, b in zip(targets[:-1], targets[1:]):
            legs.append(Leg(a, b, fields["move_time"]))
            dwell(b, fields["dwell"])
    elif task.name == "anti_tremor":
        assert task.hold is not None  # the loader requires it
        dwell(task.targets[0], task.hold + fields["hold_margin"])
    else:
        pressed = eye.radius + aim_depth(eye, fields["depth"], grip_stiffness)
        path = [_on_sphere(eye, w, pressed) for w in task.targets]
        first, last = (
            _on_sphere(eye, w, eye.radius - fields["above"]) for w in (path[0], path[-1])
        )
        legs.append(Leg(first, path[0], fields["press_time"]))
        dwell(path[0], fields["dwell"])
        for a, b in zip(task.targets[:-1], task.targets[1:]):
            legs.append(Leg(a, b, fields["move_time"], radius=pressed))
        dwell(path[-1], fields["dwell"])
        legs.append(Leg(path[-1], last, fields["press_time"]))
    return legs


def _on_sphere(eye: EyeConfig, point: np.ndarray, radius: float) -> np.ndarray:
    offset = np.asarray(point, dtype=float) - eye.centre
    return eye.centre + radius * offset / np.linalg.norm(offset, axis=-1, keepdims=True)


class TaskPath:
    """A task's nominal path: :meth:`tip` [m] and, as a callable, the joint path [rad, rad, m]
    (N, 3) at times [s] (N,) from the hand's start (the insertion included), what
    :func:`~arash_control.training.hands.build_table` plays."""

    def __init__(
        self,
        eye: EyeConfig,
        task: TaskConfig,
        *,
        model: ConsoleModel,
        pose: np.ndarray,
        approach_time: float,
        fields: Mapping[str, float],
        grip_stiffness: float | None = None,
    ):
        self.eye = eye
        self.task = task
        self.model = model
        self.pose = np.asarray(pose, dtype=float)
        self.approach_time = float(approach_time)
        self.legs = task_legs(eye, task, fields, grip_stiffness=grip_stiffness)
        self.ends = np.cumsum([leg.duration for leg in self.legs])
        self.q_first = model.inverse_kinematics(self.legs[0].start)

    @property
    def duration(self) -> float:
        """[s] from the hand's start to the end of the last leg."""
        return self.approach_time + float(self.ends[-1])

    def tip(self, times: np.ndarray) -> np.ndarray:
        """The nominal tip [m] (N, 3) at ``times`` [s] after the insertion (clipped to the
        legs: before, the first point; after, the last)."""
        t = np.clip(np.atleast_1d(np.asarray(times, dtype=float)), 0.0, self.ends[-1])
        out = np.empty((t.size, 3))
        index = np.minimum(np.searchsorted(self.ends, t, side="left"), len(self.legs) - 1)
        begins = np.concatenate([[0.0], self.ends[:-1]])
        for k, leg in enumerate(self.legs):
            here = index == k
            if not here.any():
                continue
            s = minimum_jerk((t[here] - begins[k]) / leg.duration)[:, None]
            points = leg.start + s * (leg.end - leg.start)
            if leg.radius is not None:
                points = _on_sphere(self.eye, points, leg.radius)
            out[here] = points
        return out

    def __call__(self, times: np.ndarray) -> np.ndarray:
        times = np.atleast_1d(np.asarray(times, dtype=float))
        out = np.empty((times.size, 3))
        inserting = times <= self.approach_time
        ramp = minimum_jerk(times[inserting] / self.approach_time)[:, None]
        out[inserting] = self.pose + ramp * (self.q_first - self.pose)
        rest = ~inserting
        if rest.any():
            tips = self.tip(times[rest] - self.approach_time)
            out[rest] = [self.model.inverse_kinematics(p, check_workspace=False) for p in tips]
        return out


def task_path(
    eye: EyeConfig,
    task: TaskConfig,
    *,
    model: ConsoleModel | None = None,
    hands: HandConfig | None = None,
    pose: np.ndarray | None = None,
    tasks_path: str | Path | None = None,
) -> TaskPath:
    """The nominal path of ``task`` (defaults: the ``cad`` model, ``config/training.yaml``'s
    hands, ``emulator.initial_pose``, ``config/tasks.yaml``'s ``hands:``), for a hand with the
    task grip (:func:`load_grip`) against the core's rendering (peel: :func:`aim_depth`).

    Raises:
        EyeConfigError: a malformed ``hands:`` entry.
    """
    hands = hands if hands is not None else HandConfig.load()
    return TaskPath(
        eye,
        task,
        model=model if model is not None else ConsoleModel.load("cad"),
        pose=initial_pose() if pose is None else np.asarray(pose, dtype=float),
        approach_time=hands.approach_time,
        fields=load_hand_fields(task.name, tasks_path),
        grip_stiffness=load_grip(tasks_path)[0],
    )


def task_hand(
    role: str,
    *,
    skill: float | None = None,
    hand: HandSpec | None = None,
    tasks_path: str | Path | None = None,
) -> HandSpec:
    """The hand of ``role`` doing a task: ``config/training.yaml``'s ``hands.<role>`` (or
    ``hand``) with the task grip of ``tasks.yaml`` (:func:`load_grip`) and ``skill`` when
    given; its impairments (lag, offset, tremor) stay. A passive hand (stiffness 0) stays as
    it is: it rests on the instrument.

    Raises:
        ConfigError: an unknown role, or a skill outside [0, 1].
    """
    if role not in ROLES:
        raise EyeConfigError(f"role must be one of {list(ROLES)}, got {role!r}")
    spec = hand if hand is not None else HandConfig.load().hands[role]
    if spec.stiffness == 0.0:
        return spec
    stiffness, damping = load_grip(tasks_path)
    spec = replace(spec, stiffness=stiffness, damping=damping)
    return spec if skill is None else replace(spec, skill=skill)


def write_task_hand(
    eye: EyeConfig,
    tasks: TasksConfig,
    task_name: str,
    role: str,
    out: str | Path,
    *,
    spec: HandSpec,
    duration: float | None = None,
) -> tuple[Path, TaskPath]:
    """Write ``role``'s hand table doing ``task_name`` to ``out`` (.npy, and its sidecar .json
    naming the task) and return the sidecar's path and the task's path. ``duration`` [s]: of
    the table (default: the path's; the emulator holds the last row after it).

    Raises:
        EyeConfigError: an unknown task, a malformed ``hands:`` entry.
        WorkspaceError: the path leaves the workspace.
        OSError, arash_driver.emulator_faults.EmulatorError: the files cannot be written.
    """
    from ..training.scenario import Scenario

    task = tasks.task(task_name)
    path = task_path(eye, task)
    length = max(path.duration, duration or 0.0)
    # write_table names the hand's scenario in the sidecar; here the task is the script
    scenario = Scenario(f"task:{task_name}", length, spec, spec, ((0.0, 1.0),))
    sidecar, _table, _spec = write_table(
        scenario,
        role,
        out,
        spec=spec,
        duration=length,
        joint_path=path,
        meta={"eye_task": task_name},
    )
    return sidecar, path


def hand_metadata(role: str, spec: HandSpec) -> dict[str, Any]:
    """What a session bag records of an emulated hand doing a task: its role and its spec."""
    return {"role": role, **spec.as_dict()}
