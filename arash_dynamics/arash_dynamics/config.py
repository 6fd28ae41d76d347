"""Configuration of the console: where `config/` is, and typed views of its YAML files.

Every number of the mechanism lives in ``config/mechanism.yaml`` and every number of the drive
train in ``config/console.yaml``; this module is the only reader of those files. No rclpy here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

JOINT_NAMES: tuple[str, str, str] = ("phi", "psi", "d")

#: PyYAML's safe loader on libyaml's parser when PyYAML has it (the same data: the constructor
#: is the same Python one; about ten times faster, and every process reads several files).
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

#: Body names in the authors' numbering 0..7 (docs/spec/mechanism.md, body table).
BODY_NAMES: tuple[str, ...] = (
    "counterweight_arm",
    "yoke",
    "parallelogram_link",
    "parallelogram_link_2",
    "coupler_a",
    "coupler_b",
    "tool_holder",
    "insertion_carriage",
)

_CONFIG_ENV = "ARASH_CONFIG_DIR"
_MOMENTS = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")


class ConfigError(ValueError):
    """A configuration file is missing, malformed, or holds an impossible value.

    The message names the file and the offending field.
    """


class ParameterSetError(ConfigError):
    """A rigid-body parameter set is unknown or malformed."""


def config_dir() -> Path:
    """Return the folder that holds the console's configuration files.

    Search order: ``$ARASH_CONFIG_DIR``; the ``config/`` folder of the source tree this package
    was imported from (editable install, the normal case here); the installed share folder of
    the ``arash_dynamics`` ament package (a colcon build on a lab machine).

    Raises:
        ConfigError: no configuration folder is found.
    """
    env = os.environ.get(_CONFIG_ENV)
    if env:
        path = Path(env)
        if not (path / "mechanism.yaml").is_file():
            raise ConfigError(f"${_CONFIG_ENV}={env!r} holds no mechanism.yaml")
        return path
    source_tree = Path(__file__).resolve().parents[2] / "config"
    if (source_tree / "mechanism.yaml").is_file():
        return source_tree
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("arash_dynamics")) / "config"
        if (share / "mechanism.yaml").is_file():
            return share
    except (ImportError, LookupError):
        pass
    raise ConfigError(
        f"no config folder found: set ${_CONFIG_ENV} or run from the arash-console source tree"
    )


def load_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read one YAML mapping.

    Raises:
        ConfigError: the file is missing, unreadable, not YAML, or not a mapping.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror or exc}") from exc
    try:
        data = yaml.load(text, Loader=YAML_LOADER)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(
            f"{path} must hold a YAML mapping at top level, not {type(data).__name__}"
        )
    return data


def _field(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    if not isinstance(mapping, Mapping) or key not in mapping:
        raise ConfigError(f"{where}: missing field '{key}'")
    return mapping[key]


# ---------------------------------------------------------------------- value checks
# One home for checking a configured value: the config files' fields (number, integer, vector
# below) and the driver's ROS parameters (arash_driver.settings) both use these. ``what`` names
# the value in the message ("config/x.yaml: field 'mass'", "parameter period"); ``error`` is the
# caller's domain exception.
def check_number(
    value: Any,
    what: str,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    error: type[Exception] = ConfigError,
) -> float:
    """A finite number (optionally > 0 or >= 0) as a float.

    Raises:
        error: not a finite number (a bool is not a number), or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise error(f"{what} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise error(f"{what} must be > 0, got {value!r}")
    if nonnegative and value < 0:
        raise error(f"{what} must be >= 0, got {value!r}")
    return float(value)


def check_integer(
    value: Any, what: str, lo: int, hi: int, *, error: type[Exception] = ConfigError
) -> int:
    """An integer in lo..hi (both included).

    Raises:
        error: not an integer (a bool is not one), or outside lo..hi.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise error(f"{what} must be an integer in {lo}..{hi}, got {value!r}")
    return int(value)


def check_vector(
    value: Any,
    what: str,
    length: int = 3,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    error: type[Exception] = ConfigError,
    shape_hint: str = "",
) -> np.ndarray:
    """A read-only float vector of ``length`` finite entries (optionally all > 0 or >= 0);
    ``shape_hint`` follows "numbers" in the message (e.g. " [phi, psi, d]").

    Raises:
        error: not a list of that length, a non-finite entry, or out of range.
    """
    if (
        isinstance(value, (str, bytes))
        or not isinstance(value, (Sequence, np.ndarray))
        or len(value) != length
    ):
        raise error(f"{what} must be a list of {length} numbers{shape_hint}, got {value!r}")
    out = np.empty(length)
    for i, item in enumerate(value):
        if (
            isinstance(item, bool)
            or not isinstance(item, (int, float, np.integer, np.floating))
            or not math.isfinite(item)
        ):
            raise error(f"{what}[{i}] must be a finite number, got {item!r}")
        out[i] = float(item)
    if positive and np.any(out <= 0):
        raise error(f"{what} must be > 0, got {out.tolist()}")
    if nonnegative and np.any(out < 0):
        raise error(f"{what} must be >= 0, got {out.tolist()}")
    out.setflags(write=False)
    return out


def check_at_most(
    values: Any,
    bound: Any,
    what: str,
    bound_name: str,
    *,
    error: type[Exception] = ConfigError,
) -> None:
    """``values`` (a number or a vector) at most ``bound`` entry by entry: a limit may be
    lowered, never raised. ``bound_name`` says where the bound comes from.

    Raises:
        error: an entry above its bound (the message gives both).
    """
    given = np.atleast_1d(np.asarray(values, dtype=float))
    limit = np.atleast_1d(np.asarray(bound, dtype=float))
    if np.any(given > limit * (1.0 + 1e-12)):
        raise error(
            f"{what} {given.tolist() if given.size > 1 else given[0]} exceeds "
            f"{limit.tolist() if limit.size > 1 else limit[0]} of {bound_name}"
        )


def check_loss_factor(value: Any, what: str, *, error: type[Exception] = ConfigError) -> float:
    """A joint-loss feed-forward factor: a number in [0, 1]. Above 1 the feed-forward puts in
    more than the identified loss takes out: on a measured or shared velocity (gravity mode,
    the coupling) that is negative damping, a runaway the speed guard can only end with a FAULT.

    Raises:
        error: not a finite number, or outside [0, 1].
    """
    factor = check_number(value, what, nonnegative=True, error=error)
    if factor > 1.0:
        raise error(
            f"{what} must be at most 1 (the whole identified loss), got {value!r}: "
            "more is negative damping"
        )
    return factor


def number(mapping: Mapping[str, Any], key: str, where: str, *, positive: bool = False) -> float:
    """A finite float field of a mapping, optionally > 0."""
    return check_number(_field(mapping, key, where), f"{where}: field '{key}'", positive=positive)


def integer(mapping: Mapping[str, Any], key: str, where: str, lo: int, hi: int) -> int:
    """An integer field of a mapping within [lo, hi]."""
    return check_integer(_field(mapping, key, where), f"{where}: field '{key}'", lo, hi)


def vector(
    mapping: Mapping[str, Any], key: str, where: str, length: int = 3, *, nonnegative: bool = False
) -> np.ndarray:
    """A finite float vector field of a mapping with a fixed length."""
    return check_vector(
        _field(mapping, key, where), f"{where}: field '{key}'", length, nonnegative=nonnegative
    )


@dataclass(frozen=True)
class Geometry:
    """Constant geometry of the mechanism [m, rad] (paper Table II, spec body table)."""

    theta: float
    alpha: float
    l1: float
    l2: float
    l3: float
    l4: float
    l5: float
    lx46: float
    lz46: float

    @property
    def l1234(self) -> float:
        """Distance from the base origin to the RCM along the mechanism's z axis [m]."""
        return self.l1 + self.l2 + self.l3 + self.l4


@dataclass(frozen=True)
class JointLosses:
    """Identified per-joint losses: ``tau_loss = viscous*qd + coulomb*sign(qd) + elasticity*q``."""

    viscous: np.ndarray
    coulomb: np.ndarray
    elasticity: np.ndarray


def parse_joint_losses(raw: Any, where: str) -> JointLosses:
    """A ``joint_losses`` mapping (``viscous``, ``coulomb``, ``elasticity``: 3 numbers >= 0 each).

    Raises:
        ConfigError: naming ``where`` and the field.
    """
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where} must be a mapping with viscous, coulomb, elasticity")
    return JointLosses(
        viscous=vector(raw, "viscous", where, nonnegative=True),
        coulomb=vector(raw, "coulomb", where, nonnegative=True),
        elasticity=vector(raw, "elasticity", where, nonnegative=True),
    )


@dataclass(frozen=True)
class Body:
    """One rigid body: mass [kg], centre of mass in its frame [m], the six listed moments [kg m^2]."""

    name: str
    mass: float
    com: np.ndarray
    ixx: float
    iyy: float
    izz: float
    ixy: float
    ixz: float
    iyz: float

    def inertia_tensor(self) -> np.ndarray:
        """Inertia about the centre of mass in the body frame; listed products enter negated."""
        return np.array(
            [
                [self.ixx, -self.ixy, -self.ixz],
                [-self.ixy, self.iyy, -self.iyz],
                [-self.ixz, -self.iyz, self.izz],
            ]
        )


@dataclass(frozen=True)
class ParameterSet:
    """A rigid-body parameter set: eight bodies and the counterweight offset ``psi0`` [rad].

    ``losses``: the joint losses that belong to this set (a parameter file written by
    identification carries its own ``joint_losses``); None means the ``joint_losses`` of
    ``mechanism.yaml`` (:meth:`ConsoleModel.joint_losses` resolves it).
    """

    name: str
    description: str
    psi0: float
    bodies: tuple[Body, ...]
    source: str
    losses: JointLosses | None = None

    def masses(self) -> np.ndarray:
        return np.array([body.mass for body in self.bodies])

    def to_mapping(self) -> dict[str, Any]:
        """This set in the layout of one entry of ``parameter_sets`` (bodies written out, no
        ``inherits``), with a top-level ``name`` and, if the set has its own, ``joint_losses``:
        plain YAML types, floats exact."""
        return {
            "name": self.name,
            "description": self.description,
            "psi0": float(self.psi0),
            "bodies": [
                {
                    "name": body.name,
                    "mass": float(body.mass),
                    "com": [float(v) for v in body.com],
                    "inertia": {key: float(getattr(body, key)) for key in _MOMENTS},
                }
                for body in self.bodies
            ],
            **(
                {}
                if self.losses is None
                else {
                    "joint_losses": {
                        key: [float(v) for v in getattr(self.losses, key)]
                        for key in ("viscous", "coulomb", "elasticity")
                    }
                }
            ),
        }


def save_parameter_set(params: ParameterSet, path: str | os.PathLike[str]) -> Path:
    """Write a parameter file that ``ConsoleModel.load(params=path)`` loads back unchanged.

    The layout is that of one entry of ``parameter_sets`` in ``mechanism.yaml`` (see
    :meth:`ParameterSet.to_mapping`); e.g. for a set produced by identification.

    Raises:
        ConfigError: the file cannot be written.
    """
    path = Path(path)
    header = (
        "# ARASH:ASiST rigid-body parameter set (layout of one entry of parameter_sets in\n"
        "# config/mechanism.yaml). SI units: kg, m, kg m^2, rad. Load it with\n"
        '# ConsoleModel.load(params="<this file>").\n'
    )
    text = header + yaml.safe_dump(
        params.to_mapping(), sort_keys=False, default_flow_style=None, width=120
    )
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return path


@dataclass(frozen=True)
class MechanismConfig:
    """Typed view of ``mechanism.yaml``."""

    gravity: float
    geometry: Geometry
    workspace_lower: np.ndarray
    workspace_upper: np.ndarray
    rcm_tolerance: float
    losses: JointLosses
    parameter_sets: Mapping[str, Any]
    source: str

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> "MechanismConfig":
        """Load ``mechanism.yaml`` (default: the one in :func:`config_dir`).

        Raises:
            ConfigError: the file is missing or a field is malformed (the message names it).
        """
        path = Path(path) if path is not None else config_dir() / "mechanism.yaml"
        raw = load_yaml(path)
        where = str(path)
        geo_raw = _field(raw, "geometry", where)
        geo_where = f"{where}: geometry"
        geometry = Geometry(
            **{
                key: number(geo_raw, key, geo_where, positive=key != "theta")
                for key in ("theta", "alpha", "l1", "l2", "l3", "l4", "l5", "lx46", "lz46")
            }
        )
        joints = _field(raw, "joints", where)
        if list(joints) != list(JOINT_NAMES):
            raise ConfigError(f"{where}: joints must be {list(JOINT_NAMES)}, got {joints!r}")
        ws = _field(raw, "workspace", where)
        lower = vector(ws, "lower", f"{where}: workspace")
        upper = vector(ws, "upper", f"{where}: workspace")
        if np.any(lower >= upper):
            raise ConfigError(
                f"{where}: workspace lower {lower.tolist()} must be below upper {upper.tolist()}"
            )
        losses = parse_joint_losses(_field(raw, "joint_losses", where), f"{where}: joint_losses")
        sets = _field(raw, "parameter_sets", where)
        if not isinstance(sets, Mapping) or not sets:
            raise ConfigError(f"{where}: parameter_sets must be a non-empty mapping")
        return cls(
            gravity=number(raw, "gravity", where, positive=True),
            geometry=geometry,
            workspace_lower=lower,
            workspace_upper=upper,
            rcm_tolerance=number(raw, "rcm_tolerance", where, positive=True),
            losses=losses,
            parameter_sets=sets,
            source=where,
        )

    def parameter_set(self, params: str | os.PathLike[str]) -> ParameterSet:
        """Resolve a parameter set by name (``cad``, ``identified``) or by the path of a file.

        Raises:
            ParameterSetError: unknown name, missing file, or malformed set.
        """
        key = os.fspath(params)
        if key in self.parameter_sets:
            return self._build_set(
                key, self.parameter_sets[key], f"{self.source}: parameter_sets.{key}", ()
            )
        path = Path(key)
        if path.suffix in (".yaml", ".yml") or path.exists():
            if not path.is_file():
                raise ParameterSetError(f"parameter file {key!r} does not exist")
            try:
                raw = load_yaml(path)
            except ConfigError as exc:
                raise ParameterSetError(str(exc)) from exc
            name = raw.get("name", path.stem)
            return self._build_set(str(name), raw, str(path), ())
        known = ", ".join(sorted(self.parameter_sets))
        raise ParameterSetError(
            f"unknown parameter set {key!r}: use one of {known}, or the path of a parameter file (.yaml)"
        )

    def _build_set(self, name: str, raw: Any, where: str, chain: tuple[str, ...]) -> ParameterSet:
        if not isinstance(raw, Mapping):
            raise ParameterSetError(f"{where}: a parameter set must be a mapping")
        try:
            if "inherits" in raw:
                parent_name = raw["inherits"]
                if parent_name in chain or parent_name == name:
                    raise ParameterSetError(f"{where}: 'inherits' loops through {parent_name!r}")
                if parent_name not in self.parameter_sets:
                    raise ParameterSetError(
                        f"{where}: inherits unknown parameter set {parent_name!r}"
                    )
                parent = self._build_set(
                    parent_name,
                    self.parameter_sets[parent_name],
                    f"{self.source}: parameter_sets.{parent_name}",
                    chain + (name,),
                )
                bodies = parent.bodies
                if "masses" in raw:
                    masses = vector(raw, "masses", where, length=len(BODY_NAMES))
                    bodies = tuple(
                        Body(**{**body.__dict__, "mass": float(mass)})
                        for body, mass in zip(bodies, masses)
                    )
                psi0 = number(raw, "psi0", where) if "psi0" in raw else parent.psi0
            else:
                bodies = self._parse_bodies(_field(raw, "bodies", where), where)
                psi0 = number(raw, "psi0", where)
            losses = (
                parse_joint_losses(raw["joint_losses"], f"{where}: joint_losses")
                if "joint_losses" in raw
                else None
            )
        except ParameterSetError:
            raise
        except ConfigError as exc:
            raise ParameterSetError(str(exc)) from exc
        for body in bodies:
            if body.mass <= 0:
                raise ParameterSetError(
                    f"{where}: body {body.name} mass must be > 0, got {body.mass}"
                )
        return ParameterSet(
            name=name,
            description=str(raw.get("description", "")),
            psi0=psi0,
            bodies=bodies,
            source=where,
            losses=losses,
        )

    @staticmethod
    def _parse_bodies(raw_bodies: Any, where: str) -> tuple[Body, ...]:
        if not isinstance(raw_bodies, Sequence) or len(raw_bodies) != len(BODY_NAMES):
            raise ParameterSetError(
                f"{where}: 'bodies' must list the {len(BODY_NAMES)} bodies {list(BODY_NAMES)}"
            )
        bodies = []
        for index, (entry, expected) in enumerate(zip(raw_bodies, BODY_NAMES)):
            bw = f"{where}: bodies[{index}]"
            if not isinstance(entry, Mapping):
                raise ParameterSetError(f"{bw} must be a mapping")
            if entry.get("name") != expected:
                raise ParameterSetError(
                    f"{bw}: name must be {expected!r} (authors' order), got {entry.get('name')!r}"
                )
            inertia_raw = _field(entry, "inertia", bw)
            moments = {key: number(inertia_raw, key, f"{bw}.inertia") for key in _MOMENTS}
            body = Body(
                name=expected,
                mass=number(entry, "mass", bw, positive=True),
                com=vector(entry, "com", bw),
                **moments,
            )
            eigenvalues = np.linalg.eigvalsh(body.inertia_tensor())
            if eigenvalues[0] <= 0:
                raise ParameterSetError(
                    f"{bw}: inertia tensor is not positive definite (eigenvalues {eigenvalues})"
                )
            bodies.append(body)
        return tuple(bodies)


@dataclass(frozen=True)
class Calibration:
    """Drive-train calibration of ``console.yaml`` (counts, DAC, torque constants)."""

    counts_per_motor_rev: np.ndarray
    joint_per_motor_rev: np.ndarray
    torque_constant: np.ndarray
    full_scale_current: np.ndarray
    dac_full_scale_code: int

    @property
    def joint_per_count(self) -> np.ndarray:
        """Joint travel of one encoder count: rad (phi, psi), m (d)."""
        return self.joint_per_motor_rev / self.counts_per_motor_rev

    @property
    def motor_torque_per_effort(self) -> np.ndarray:
        """Motor torque [N m] per unit joint effort (N m for phi, psi; N for d).

        A joint travel of ``j`` per motor revolution gives ``tau_motor = effort * j / (2 pi)``
        (phi, psi: ``tau / n``; d: ``f_d * lead / (2 pi)``).
        """
        return self.joint_per_motor_rev / (2.0 * math.pi)

    @property
    def effort_per_dac_code(self) -> np.ndarray:
        """Joint effort of one DAC code."""
        current_per_code = self.full_scale_current / self.dac_full_scale_code
        return current_per_code * self.torque_constant / self.motor_torque_per_effort


_SPEC = "docs/spec/console.md"


def _check_against_the_spec(
    calibration: Calibration, effort: np.ndarray, velocity: np.ndarray, where: str
) -> None:
    """console.yaml against the spec's own numbers (:mod:`arash_dynamics.console_spec`): the
    rated limits may be lowered, never raised; the calibration the spec fixes by part number
    must be the spec's (a wrong one lets a "5 N" become 50 N at the board, or shows the guards
    a quarter of the true speed). The torque constants, an assumption of the spec, may differ:
    the rated DAC cap bounds the current by the spec's calibration all the same.

    Raises:
        ConfigError: naming the file, the key and the spec's value.
    """
    from . import console_spec as spec

    check_at_most(effort, spec.RATED_EFFORT, f"{where}: limits.effort", f"{_SPEC} (rated)")
    check_at_most(velocity, spec.RATED_VELOCITY, f"{where}: limits.velocity", f"{_SPEC} (rated)")
    for key, value in spec.FIXED_CALIBRATION.items():
        given = getattr(calibration, key)
        if not np.allclose(given, value, rtol=1e-9, atol=0.0):
            raise ConfigError(
                f"{where}: calibration.{key} {given.tolist()} differs from {list(value)} of {_SPEC}: "
                "the spec fixes it (encoders, gear ratio, capstan, amplifier scaling); a console "
                "built otherwise needs the spec changed first"
            )
    if calibration.dac_full_scale_code != spec.DAC_FULL_SCALE_CODE:
        raise ConfigError(
            f"{where}: calibration.dac_full_scale_code {calibration.dac_full_scale_code} differs "
            f"from {spec.DAC_FULL_SCALE_CODE} of docs/spec/protocol.md (COMMAND dac: full scale)"
        )


@dataclass(frozen=True)
class ConsoleConfig:
    """Typed view of ``console.yaml``: calibration, rated limits, emulator settings (raw)."""

    calibration: Calibration
    effort_limit: np.ndarray
    velocity_limit: np.ndarray
    emulator: Mapping[str, Any]
    source: str

    def check_effort(
        self, values: Any, what: str, *, error: type[Exception] = ConfigError
    ) -> None:
        """An effort bound (a clamp, a coupling's force limit) at most the rated effort of this
        file [N m, N m, N]: the one rule every such bound of the driver, the controller and
        the training goes through.

        Raises:
            error: an entry above the rating (named with ``what``).
        """
        check_at_most(values, self.effort_limit, what, f"{self.source} (rated)", error=error)

    def check_velocity(
        self, values: Any, what: str, *, error: type[Exception] = ConfigError
    ) -> None:
        """A speed bound at most the rated joint speed of this file [rad/s, rad/s, m/s].

        Raises:
            error: an entry above the rating (named with ``what``).
        """
        check_at_most(values, self.velocity_limit, what, f"{self.source} (rated)", error=error)

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> "ConsoleConfig":
        """Load ``console.yaml`` (default: the one in :func:`config_dir`).

        Raises:
            ConfigError: the file is missing or a field is malformed.
        """
        path = Path(path) if path is not None else config_dir() / "console.yaml"
        raw = load_yaml(path)
        where = str(path)
        cal = _field(raw, "calibration", where)
        cw = f"{where}: calibration"
        code = _field(cal, "dac_full_scale_code", cw)
        if not isinstance(code, int) or isinstance(code, bool) or not 0 < code <= 32767:
            raise ConfigError(
                f"{cw}: dac_full_scale_code must be an integer in 1..32767, got {code!r}"
            )
        calibration = Calibration(
            counts_per_motor_rev=vector(cal, "counts_per_motor_rev", cw, nonnegative=True),
            joint_per_motor_rev=vector(cal, "joint_per_motor_rev", cw, nonnegative=True),
            torque_constant=vector(cal, "torque_constant", cw, nonnegative=True),
            full_scale_current=vector(cal, "full_scale_current", cw, nonnegative=True),
            dac_full_scale_code=code,
        )
        for key in (
            "counts_per_motor_rev",
            "joint_per_motor_rev",
            "torque_constant",
            "full_scale_current",
        ):
            if np.any(getattr(calibration, key) <= 0):
                raise ConfigError(f"{cw}: {key} must be > 0")
        limits = _field(raw, "limits", where)
        lw = f"{where}: limits"
        effort = vector(limits, "effort", lw, nonnegative=True)
        velocity = vector(limits, "velocity", lw, nonnegative=True)
        _check_against_the_spec(calibration, effort, velocity, where)
        emulator = raw.get("emulator", {})
        if not isinstance(emulator, Mapping):
            raise ConfigError(f"{where}: emulator must be a mapping")
        return cls(
            calibration=calibration,
            effort_limit=effort,
            velocity_limit=velocity,
            emulator=emulator,
            source=where,
        )
