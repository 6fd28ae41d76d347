"""The emulated operators' hands: the target tables each emulator's hand plays. No rclpy.

A hand is a spring-damper between the instrument, where the hand holds it, and a target: the
emulator applies ``F = K (x_target - x) + B (xd_target - xd)`` at the grip point, ``hands.grip``
m back from the tip along the instrument (outside the RCM; 0: the tip), through its Jacobian
(``--hand-table``). Held at the tip, a hand would turn the instrument about the RCM with a lever
of only |d| <= 27 mm (an angular stiffness K d^2: 0.05 N m/rad at 300 N/m and 13 mm, less than
psi's Coulomb friction needs); at the grip the lever is ``grip - d``, as for a surgeon's hand on
the handle. This module builds the target, a table of grip-point positions [m, base frame] every
``hands.table_period`` s:

* the nominal path (``HandSpec.path``), in joint space: ``tracking`` (``config/trajectories.yaml``'s
  ``tracking``), ``tasks`` (the reach / hold / circle segments of ``config/training.yaml``'s
  ``tasks:``) or ``passive`` (the hand rests: stiffness 0, only damping, so the table does not
  matter). Every path starts with a minimum-jerk approach (joint space) from the emulator's
  initial pose (``config/console.yaml`` ``emulator.initial_pose``) to the path's start,
  ``hands.approach_time`` s long; the table holds the grip point of each joint vector;
* the impairments, scaled by ``1 - skill``: a lag (the path is played late by exactly
  ``lag (1 - skill)``), a constant offset and a tremor of the hand (a sum of
  ``hands.tremor_components`` sinusoids per axis, seeded frequencies in the band and seeded
  phases). Offset and tremor fade in with the approach's minimum-jerk profile, so every table
  starts at the initial grip point at rest and is continuous.

``build_table(spec, duration, period)`` returns the table (N x 3, m); the command line
``python -m arash_control.training.hands --role trainer|trainee --scenario NAME_OR_FILE --out
FILE.npy`` writes it with its sidecar ``FILE.json`` (``arash_driver.emulator_faults``'s format).

Raises :class:`~arash_dynamics.config.ConfigError` for a bad hand or task entry (naming it) and
:class:`~arash_dynamics.model.WorkspaceError` for a path that leaves the workspace.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from arash_dynamics.config import (
    ConfigError,
    ConsoleConfig,
    check_integer,
    check_number,
    check_vector,
    config_dir,
    load_yaml,
)
from arash_dynamics.model import ConsoleModel, WorkspaceError

from ..control.trajectories import TrajectoryError, load_trajectory

if TYPE_CHECKING:
    from .scenario import Scenario

#: The paths a hand can follow.
PATHS: tuple[str, ...] = ("tracking", "tasks", "passive")
#: The two roles of a training session (namespaces /trainer and /trainee).
ROLES: tuple[str, ...] = ("trainer", "trainee")
_HAND_KEYS = (
    "stiffness",
    "damping",
    "path",
    "lag",
    "offset_um",
    "tremor_band",
    "tremor_amplitude_um",
    "skill",
    "seed",
)
_UM = 1e-6


def training_path() -> Path:
    """``config/training.yaml``."""
    return config_dir() / "training.yaml"


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """The minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of ``s = clip(tau, 0, 1)``: 0 -> 1
    with zero velocity and acceleration at both ends."""
    s = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


# ---------------------------------------------------------------------- the hand's parameters
@dataclass(frozen=True)
class HandSpec:
    """One operator's hand.

    Attributes:
        stiffness: K [N/m] (isotropic); 0: a passive damper resting on the instrument.
        damping: B [N s/m] (isotropic).
        path: one of :data:`PATHS`.
        lag: [s] at skill 0; the path is played ``lag (1 - skill)`` late.
        offset_um: constant target offset [um, x y z, base frame] at skill 0.
        tremor_band: [low, high] [Hz] of the tremor's frequencies.
        tremor_amplitude_um: [um] at skill 0: per axis the tremor has the power of one sinusoid
            of this amplitude (its RMS is amplitude / sqrt 2).
        skill: in [0, 1]; scales lag, offset and tremor by ``1 - skill`` (1: none).
        seed: of the tremor's frequencies and phases.

    Raises:
        ConfigError: a value out of range, naming the field.
    """

    stiffness: float
    damping: float
    path: str
    lag: float = 0.0
    offset_um: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tremor_band: tuple[float, float] = (8.0, 12.0)
    tremor_amplitude_um: float = 0.0
    skill: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        where = "hand"
        set_ = object.__setattr__
        set_(
            self, "stiffness", check_number(self.stiffness, f"{where} stiffness", nonnegative=True)
        )
        set_(self, "damping", check_number(self.damping, f"{where} damping", nonnegative=True))
        if self.path not in PATHS:
            raise ConfigError(f"{where} path must be one of {list(PATHS)}, got {self.path!r}")
        set_(self, "lag", check_number(self.lag, f"{where} lag", nonnegative=True))
        set_(self, "offset_um", tuple(check_vector(self.offset_um, f"{where} offset_um").tolist()))
        band = check_vector(self.tremor_band, f"{where} tremor_band", 2, positive=True)
        if not band[0] < band[1]:
            raise ConfigError(
                f"{where} tremor_band must be [low, high] with low < high, got {band}"
            )
        set_(self, "tremor_band", tuple(band.tolist()))
        set_(
            self,
            "tremor_amplitude_um",
            check_number(
                self.tremor_amplitude_um, f"{where} tremor_amplitude_um", nonnegative=True
            ),
        )
        skill = check_number(self.skill, f"{where} skill")
        if not 0.0 <= skill <= 1.0:
            raise ConfigError(f"{where} skill must be in [0, 1], got {self.skill!r}")
        set_(self, "skill", skill)
        set_(self, "seed", check_integer(self.seed, f"{where} seed", 0, 2**63 - 1))

    @classmethod
    def from_mapping(cls, raw: Any, where: str, base: "HandSpec | None" = None) -> "HandSpec":
        """A hand from a config mapping; with ``base``, the mapping overrides its fields.

        Raises:
            ConfigError: not a mapping, an unknown key, a missing key (without ``base``) or a bad
                value; the message names ``where`` and the key.
        """
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{where} must be a mapping of hand fields, got {raw!r}")
        unknown = sorted(set(raw) - set(_HAND_KEYS))
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {unknown}; a hand has {list(_HAND_KEYS)}")
        if base is None:
            missing = [key for key in _HAND_KEYS if key not in raw]
            if missing:
                raise ConfigError(f"{where}: missing key(s) {missing}")
            fields = dict(raw)
        else:
            fields = {**asdict(base), **raw}
        try:
            return cls(**fields)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None

    def as_dict(self) -> dict[str, Any]:
        """The fields as plain YAML/JSON values (the sidecar's and the bag metadata's)."""
        out = asdict(self)
        out["offset_um"] = list(self.offset_um)
        out["tremor_band"] = list(self.tremor_band)
        return out

    @property
    def impairment(self) -> float:
        """``1 - skill``: the factor of lag, offset and tremor."""
        return 1.0 - self.skill

    @property
    def effective_lag(self) -> float:
        """[s] the path is played late."""
        return self.lag * self.impairment

    @property
    def effective_offset(self) -> np.ndarray:
        """[m] x y z, base frame."""
        return np.array(self.offset_um) * _UM * self.impairment

    @property
    def effective_tremor(self) -> float:
        """[m] the tremor's amplitude."""
        return self.tremor_amplitude_um * _UM * self.impairment


# ---------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class TaskSegment:
    """One segment of the ``tasks`` path: ``reach`` (to: a joint vector), ``hold``, ``circle``
    (axis: [phi, psi] of the instrument direction through the RCM, turns); duration [s]."""

    kind: str
    duration: float
    to: tuple[float, float, float] | None = None
    axis: tuple[float, float] | None = None
    turns: float = 1.0


def parse_tasks(raw: Any, where: str) -> tuple[TaskSegment, ...]:
    """The ``tasks:`` list of ``training.yaml``.

    Raises:
        ConfigError: not a non-empty list, or a malformed segment (naming its index and key).
    """
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: 'tasks' must be a non-empty list of segments")
    keys = {"reach": {"kind", "to", "duration"}, "hold": {"kind", "duration"}}
    keys["circle"] = {"kind", "axis", "turns", "duration"}
    segments = []
    for index, entry in enumerate(raw):
        at = f"{where}: tasks[{index}]"
        if not isinstance(entry, Mapping) or entry.get("kind") not in keys:
            raise ConfigError(
                f"{at} must be a mapping with kind one of {sorted(keys)}, got {entry!r}"
            )
        kind = entry["kind"]
        extra = sorted(set(entry) - keys[kind])
        missing = sorted(keys[kind] - set(entry))
        if extra or missing:
            raise ConfigError(
                f"{at} ({kind}): unknown key(s) {extra} / missing key(s) {missing}; "
                f"a {kind} has {sorted(keys[kind])}"
            )
        duration = check_number(entry["duration"], f"{at} duration", positive=True)
        if kind == "reach":
            to = tuple(check_vector(entry["to"], f"{at} to", shape_hint=" [phi, psi, d]").tolist())
            segments.append(TaskSegment(kind, duration, to=to))
        elif kind == "hold":
            segments.append(TaskSegment(kind, duration))
        else:
            axis = tuple(check_vector(entry["axis"], f"{at} axis", 2, shape_hint=" [phi, psi]"))
            turns = check_number(entry["turns"], f"{at} turns")
            segments.append(TaskSegment(kind, duration, axis=axis, turns=turns))
    return tuple(segments)


# ---------------------------------------------------------------------- the hands: block
@dataclass(frozen=True)
class HandConfig:
    """The ``hands:`` and ``tasks:`` blocks of ``config/training.yaml``."""

    table_period: float
    approach_time: float
    tremor_components: int
    grip: float
    hands: Mapping[str, HandSpec]
    tasks: tuple[TaskSegment, ...]
    source: str = "training.yaml"

    @classmethod
    def load(cls, path: str | Path | None = None) -> "HandConfig":
        """Read ``config/training.yaml`` (or ``path``).

        Raises:
            ConfigError: the file, ``hands`` (``table_period``, ``approach_time``,
                ``tremor_components``, ``grip``, ``trainer``, ``trainee``, ``passive``) or ``tasks`` is
                missing or malformed, naming the key.
        """
        path = Path(path) if path is not None else training_path()
        raw = load_yaml(path)
        return cls.from_mapping(raw, str(path))

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], where: str) -> "HandConfig":
        """The blocks of an already read ``training.yaml`` mapping (see :meth:`load`)."""
        hands = raw.get("hands")
        if not isinstance(hands, Mapping):
            raise ConfigError(f"{where}: 'hands' must be a mapping")
        at = f"{where}: hands"
        globals_ = ("table_period", "approach_time", "tremor_components", "grip")
        for key in globals_:
            if key not in hands:
                raise ConfigError(f"{at}: missing field '{key}'")
        period = check_number(hands["table_period"], f"{at}: field 'table_period'", positive=True)
        approach = check_number(
            hands["approach_time"], f"{at}: field 'approach_time'", positive=True
        )
        components = check_integer(
            hands["tremor_components"], f"{at}: field 'tremor_components'", 1, 64
        )
        specs = {}
        for name, entry in hands.items():
            if name in globals_:
                continue
            specs[str(name)] = HandSpec.from_mapping(entry, f"{at}.{name}")
        for name in (*ROLES, "passive"):
            if name not in specs:
                raise ConfigError(f"{at}: missing hand '{name}'")
        return cls(
            table_period=period,
            approach_time=approach,
            tremor_components=components,
            grip=check_number(hands["grip"], f"{at}: field 'grip'", nonnegative=True),
            hands=specs,
            tasks=parse_tasks(raw.get("tasks"), where),
            source=where,
        )


# ---------------------------------------------------------------------- paths
def initial_pose() -> np.ndarray:
    """``emulator.initial_pose`` of ``config/console.yaml`` [rad, rad, m]."""
    console = ConsoleConfig.load()
    return check_vector(
        console.emulator.get("initial_pose"), f"{console.source}: emulator: 'initial_pose'"
    )


class _Paths:
    """Nominal (unimpaired) joint paths [rad, rad, m] at times [s] from the table's start: the
    approach from the initial pose, then the path itself."""

    def __init__(self, config: HandConfig, model: ConsoleModel, pose: np.ndarray):
        self.config = config
        self.model = model
        self.pose = np.array(pose, dtype=float)
        self.rcm = model.rcm_position()

    def __call__(self, path: str, times: np.ndarray) -> np.ndarray:
        approach = self.config.approach_time
        times = np.asarray(times, dtype=float)
        if path == "passive":
            return np.tile(self.pose, (times.size, 1))
        inner = self._tracking if path == "tracking" else self._tasks
        start = inner(np.zeros(1))[0]
        ramp = minimum_jerk(times / approach)[:, None]
        out = self.pose + ramp * (start - self.pose)
        after = times > approach
        if after.any():
            out[after] = inner(times[after] - approach)
        return out

    def _tracking(self, t: np.ndarray) -> np.ndarray:
        try:
            trajectory = load_trajectory("tracking")
        except TrajectoryError as exc:
            raise ConfigError(str(exc)) from exc
        return trajectory.sample_many(t).q.reshape(-1, 3)

    def direction(self, phi: float, psi: float) -> np.ndarray:
        """The unit instrument direction at (phi, psi): the tip is at rcm + d direction."""
        reach = 0.01
        return (self.model.tip_position([phi, psi, reach]) - self.rcm) / reach

    def angles(self, direction: np.ndarray) -> np.ndarray:
        """(phi, psi) of a unit instrument direction (inverse kinematics of a point on it)."""
        q = self.model.inverse_kinematics(self.rcm + 0.01 * direction, check_workspace=False)
        return q[:2]

    def _tasks(self, t: np.ndarray) -> np.ndarray:
        out = np.empty((t.size, 3))
        q = self.pose.copy()  # the tasks start where the approach ends: the initial pose
        start = 0.0
        done = np.zeros(t.size, dtype=bool)
        for segment in self.config.tasks:
            end = start + segment.duration
            inside = (~done) & (t <= end)
            tau = (t[inside] - start) / segment.duration
            if segment.kind == "reach":
                goal = np.array(segment.to)
                out[inside] = q + minimum_jerk(tau)[:, None] * (goal - q)
                q = goal
            elif segment.kind == "hold":
                out[inside] = q
            else:
                # The instrument's direction turns about the axis; d (the depth) stays.
                axis = self.direction(*segment.axis)
                here = self.direction(q[0], q[1])
                angle = 2.0 * math.pi * segment.turns * minimum_jerk(tau)
                turned = _rotate(here, axis, angle)
                out[inside] = np.array([[*self.angles(u), q[2]] for u in turned]).reshape(-1, 3)
                q = np.array(
                    [*self.angles(_rotate(here, axis, 2.0 * math.pi * segment.turns)[0]), q[2]]
                )
            done |= inside
            start = end
        out[~done] = q  # after the last segment: hold its end
        return out


def _rotate(vector: np.ndarray, axis: np.ndarray, angle) -> np.ndarray:
    """Rodrigues: ``vector`` turned about the unit ``axis`` by each ``angle`` [rad] -> (N, 3)."""
    angle = np.atleast_1d(np.asarray(angle, dtype=float))[:, None]
    cross = np.cross(axis, vector)
    along = axis * float(np.dot(axis, vector))
    return vector * np.cos(angle) + cross * np.sin(angle) + along * (1.0 - np.cos(angle))


def grip_point(model: ConsoleModel, q: np.ndarray, grip: float) -> np.ndarray:
    """Where the hand holds the instrument [m] (N, 3) at joint vectors ``q`` (N, 3): ``grip`` m
    back from the tip along the instrument, i.e. the tip of ``q - grip e_d``."""
    shifted = np.array(q, dtype=float).reshape(-1, 3) - [0.0, 0.0, grip]
    return np.array([model.tip_position(row) for row in shifted]).reshape(-1, 3)


def tremor(spec: HandSpec, times: np.ndarray, components: int) -> np.ndarray:
    """The hand's tremor [m] (N, 3): per axis ``components`` sinusoids of amplitude
    ``A / sqrt(components)`` (A: ``effective_tremor``) at seeded frequencies uniform in the band,
    seeded phases; per axis its power is that of one sinusoid of amplitude A."""
    rng = np.random.default_rng(spec.seed)
    low, high = spec.tremor_band
    frequencies = rng.uniform(low, high, size=(3, components))
    phases = rng.uniform(0.0, 2.0 * math.pi, size=(3, components))
    amplitude = spec.effective_tremor / math.sqrt(components)
    t = np.asarray(times, dtype=float)[:, None, None]
    return amplitude * np.sin(2.0 * math.pi * frequencies * t + phases).sum(axis=2)


def check_path_in_workspace(model: ConsoleModel, q: np.ndarray, period: float, what: str) -> None:
    """Every joint vector of ``q`` (N, 3) lies in the workspace.

    Raises:
        WorkspaceError: naming the first row outside and its time.
    """
    inside = np.all((q >= model.workspace_lower) & (q <= model.workspace_upper), axis=1)
    if not inside.all():
        index = int(np.argmin(inside))
        try:
            model.check_workspace(q[index])
        except WorkspaceError as exc:
            raise WorkspaceError(
                f"{what} leaves the workspace at t = {index * period:.3f} s: {exc}"
            ) from None


def nominal_joints(
    spec: HandSpec,
    times: np.ndarray,
    *,
    config: HandConfig,
    model: ConsoleModel,
    pose: Sequence[float],
) -> np.ndarray:
    """The hand's nominal joint path [rad, rad, m] (N, 3) at ``times`` [s] (approach included,
    no impairments): what its target table is the grip point of."""
    return _Paths(config, model, np.asarray(pose, dtype=float))(spec.path, times)


def build_table(
    spec: HandSpec,
    duration: float,
    period: float | None = None,
    *,
    config: HandConfig | None = None,
    model: ConsoleModel | None = None,
    pose: Sequence[float] | None = None,
    joint_path: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """The hand's target table: positions [m, base frame] (N x 3) of the instrument's grip point
    (``hands.grip`` m back from the tip) at ``k period`` s, ``k = 0 .. round(duration / period)``.

    Row k is ``P(path(t_k - lag')) + m(t_k) (offset' + tremor'(t_k))``: ``path`` the nominal
    joint path (approach included; its start before t = 0), ``P`` the grip point of a joint
    vector, the primed impairments scaled by ``1 - skill`` and ``m`` the approach's minimum-jerk
    ramp (0 at t = 0, 1 from ``approach_time``).

    Args:
        spec: the hand.
        duration: [s] > 0.
        period: [s] between rows (default: ``hands.table_period``).
        config: the ``hands``/``tasks`` blocks (default: :meth:`HandConfig.load`).
        model: for forward and inverse kinematics (default: the ``cad`` model; kinematics do not
            depend on the parameter set).
        pose: the emulator's initial pose [rad, rad, m] (default: ``emulator.initial_pose``).
        joint_path: the nominal joint path [rad, rad, m] (N, 3) at times [s] (N,), approach
            included, instead of ``spec.path`` (a task of the virtual eye:
            :mod:`arash_control.eye.task_hands`); it must start at ``pose``.

    Raises:
        ConfigError: a bad duration, period or configuration.
        WorkspaceError: the nominal joint path leaves the workspace (naming the time).
    """
    config = config if config is not None else HandConfig.load()
    model = model if model is not None else ConsoleModel.load("cad")
    pose = np.asarray(initial_pose() if pose is None else pose, dtype=float)
    duration = check_number(duration, "hand table duration [s]", positive=True)
    period = (
        config.table_period
        if period is None
        else check_number(period, "hand table period [s]", positive=True)
    )
    rows = int(round(duration / period)) + 1
    times = np.arange(rows) * period
    if joint_path is None:
        paths = _Paths(config, model, pose)
        path, what = (lambda t: paths(spec.path, t)), f"the {spec.path} path"
    else:
        path, what = joint_path, "the task's path"
    check_path_in_workspace(model, path(times), period, what)
    lagged = np.maximum(times - spec.effective_lag, 0.0)
    table = grip_point(model, path(lagged), config.grip)
    ramp = minimum_jerk(times / config.approach_time)[:, None]
    table += ramp * (spec.effective_offset + tremor(spec, times, config.tremor_components))
    return table


def write_table(
    scenario: "Scenario",
    role: str,
    out: str | Path,
    *,
    spec: HandSpec | None = None,
    duration: float | None = None,
    period: float | None = None,
    pose: Sequence[float] | None = None,
    config: HandConfig | None = None,
    joint_path: Callable[[np.ndarray], np.ndarray] | None = None,
    meta: Mapping[str, Any] | None = None,
) -> tuple[Path, np.ndarray, HandSpec]:
    """Build ``role``'s hand of ``scenario`` (or ``spec``) and write it to ``out`` (.npy) with
    its sidecar (``arash_driver.emulator_faults.write_hand_table``). Returns the sidecar's path,
    the table and the hand. ``joint_path``: as :func:`build_table`; ``meta``: more sidecar
    fields (a task's name).

    Raises:
        ConfigError: a bad role, scenario value or configuration.
        WorkspaceError: the path leaves the workspace.
        arash_driver.emulator_faults.EmulatorError, OSError: the files cannot be written.
    """
    from arash_driver.emulator_faults import write_hand_table

    config = config if config is not None else HandConfig.load()
    spec = spec if spec is not None else scenario.hand(role)
    duration = scenario.duration if duration is None else duration
    period = config.table_period if period is None else period
    pose = np.asarray(initial_pose() if pose is None else pose, dtype=float)
    table = build_table(spec, duration, period, config=config, pose=pose, joint_path=joint_path)
    sidecar = write_hand_table(
        out,
        table,
        period=period,
        stiffness=spec.stiffness,
        damping=spec.damping,
        grip=config.grip,
        role=role,
        scenario=scenario.name,
        duration=float(duration),
        initial_pose=pose.tolist(),
        approach_time=config.approach_time,
        hand=spec.as_dict(),
        **dict(meta or {}),
    )
    return sidecar, table, spec


def emulator_arguments(
    scenario: "Scenario", role: str, out: str | Path, *, epoch_ns: int = 0
) -> list[str]:
    """Write ``role``'s hand table of ``scenario`` to ``out`` and return the options that give
    ``python -m arash_driver.emulator`` that hand (stiffness, damping, grip and period travel in
    the sidecar). ``epoch_ns`` > 0: hand time on CLOCK_MONOTONIC from it (give both emulators
    the same); 0: from each console's first enabled tick.

    Raises:
        as :func:`write_table`.
    """
    write_table(scenario, role, out)
    arguments = ["--hand-table", str(out)]
    if epoch_ns:
        arguments += ["--hand-epoch-ns", str(int(epoch_ns))]
    return arguments


# ---------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.training.hands",
        description="Write one operator's hand table (.npy, N x 3 grip-point targets [m]) and its sidecar "
        "(.json) for python -m arash_driver.emulator --hand-table.",
    )
    parser.add_argument("--role", choices=ROLES, required=True)
    parser.add_argument(
        "--scenario",
        required=True,
        metavar="NAME_OR_FILE",
        help="a scenario of training.yaml or a YAML file of the same schema",
    )
    parser.add_argument("--out", required=True, metavar="FILE.npy")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="seconds of table (default: the scenario's duration)",
    )
    parser.add_argument(
        "--period",
        type=float,
        default=None,
        metavar="S",
        help="seconds between rows (default: hands.table_period)",
    )
    parser.add_argument(
        "--initial-pose",
        type=float,
        nargs=3,
        default=None,
        metavar=("PHI", "PSI", "D"),
        help="the emulator's initial pose [rad, rad, m] (default: console.yaml)",
    )
    hand = parser.add_argument_group("overrides of the role's hand in the scenario")
    hand.add_argument("--path", choices=PATHS, default=None)
    hand.add_argument("--stiffness", type=float, default=None, metavar="N_PER_M")
    hand.add_argument("--damping", type=float, default=None, metavar="NS_PER_M")
    hand.add_argument("--lag", type=float, default=None, metavar="S")
    hand.add_argument("--offset-um", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"))
    hand.add_argument("--tremor-band", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"))
    hand.add_argument("--tremor-amplitude-um", type=float, default=None, metavar="UM")
    hand.add_argument("--skill", type=float, default=None)
    hand.add_argument("--seed", type=int, default=None)
    return parser


def main(args: Sequence[str] | None = None) -> int:
    """Entry point. Exit codes: 0 written; 2 a bad option, scenario or configuration, or a path
    outside the workspace; 1 the files cannot be written."""
    from arash_driver.emulator_faults import EmulatorError

    from .scenario import load_scenario

    parser = _parser()
    options = parser.parse_args(args)
    overrides = {
        key: getattr(options, key) for key in _HAND_KEYS if getattr(options, key) is not None
    }
    try:
        config = HandConfig.load()
        scenario = load_scenario(options.scenario)
        spec = scenario.hand(options.role)
        if overrides:
            spec = replace(spec, **overrides)
        duration = scenario.duration if options.duration is None else options.duration
        period = config.table_period if options.period is None else options.period
        pose = initial_pose() if options.initial_pose is None else np.array(options.initial_pose)
        out = Path(options.out)
        # the table is built (and refused) before anything is written
        sidecar, table, spec = write_table(
            scenario,
            options.role,
            out,
            spec=spec,
            duration=duration,
            period=period,
            pose=pose,
            config=config,
        )
    except (ConfigError, WorkspaceError) as exc:
        parser.error(str(exc))
    except (OSError, EmulatorError) as exc:
        print(f"hands: cannot write {options.out}: {exc}", file=sys.stderr)
        return 1
    print(
        f"hands: wrote {out} ({len(table)} rows x 3, every {period} s, {duration} s) and {sidecar}: "
        f"{options.role} of scenario {scenario.name!r}, path {spec.path}, K {spec.stiffness} N/m, "
        f"B {spec.damping} N s/m, skill {spec.skill}, lag {spec.effective_lag:.3f} s, offset "
        f"{(spec.effective_offset * 1e6).round(1).tolist()} um, tremor "
        f"{spec.effective_tremor * 1e6:.1f} um in {list(spec.tremor_band)} Hz",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
