"""``config/eye.yaml`` and ``config/tasks.yaml``: typed, checked views. No rclpy.

Every number of the virtual eye lives in those two files (with its source); this module is their
only reader. Errors are :class:`EyeConfigError` (a :class:`~arash_dynamics.config.ConfigError`)
naming the file and the dotted key, e.g. ``config/eye.yaml: globe.radius must be > 0``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from arash_dynamics.config import (
    ConfigError,
    MechanismConfig,
    check_number,
    check_vector,
    config_dir,
    load_yaml,
)

#: Tolerance of the unit vectors' norm and of globe.centre against the port [-, m].
UNIT_TOLERANCE = 1e-9
CENTRE_TOLERANCE = 1e-6
#: The longest render.prediction_horizon [s] accepted: ten ticks; a first-order prediction
#: further ahead than the contact's own period (about 30 ms) is no compensation of a delay.
MAX_PREDICTION_HORIZON = 0.01
TASK_NAMES = ("navigation", "anti_tremor", "peel")
#: The metrics a task's ``scales`` may name (scoring.TaskScore's fields).
SCORED_METRICS = (
    "time_s",
    "path_length_m",
    "retina_contacts",
    "peak_force_n",
    "integrated_force_ns",
    "out_of_band_s",
    "tremor_m",
)
FIXTURE_NAMES = ("lens", "no_fly")


class EyeConfigError(ConfigError):
    """``eye.yaml`` or ``tasks.yaml`` is missing, malformed or inconsistent; the message names
    the file and the key."""


def _get(raw: Any, dotted: str, where: str) -> Any:
    node = raw
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise EyeConfigError(f"{where}: missing key '{dotted}'")
        node = node[part]
    return node


def _number(raw: Any, dotted: str, where: str, **kw: bool) -> float:
    return check_number(_get(raw, dotted, where), f"{where}: {dotted}", error=EyeConfigError, **kw)


def _vector(raw: Any, dotted: str, where: str) -> np.ndarray:
    return check_vector(_get(raw, dotted, where), f"{where}: {dotted}", error=EyeConfigError)


def _unit(raw: Any, dotted: str, where: str) -> np.ndarray:
    value = _vector(raw, dotted, where)
    norm = float(np.linalg.norm(value))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise EyeConfigError(f"{where}: {dotted} must be a unit vector, its norm is {norm:.12g}")
    return value


def _flag(raw: Any, dotted: str, where: str) -> bool:
    value = _get(raw, dotted, where)
    if not isinstance(value, bool):
        raise EyeConfigError(f"{where}: {dotted} must be true or false, got {value!r}")
    return value


def rcm_position(mechanism: MechanismConfig) -> np.ndarray:
    """The RCM (the port) in the base frame [m]: ``l1234 [sin theta, 0, cos theta]``
    (mechanism.md, eq. 1-4 at d = 0; the same as ``ConsoleModel.rcm_position``)."""
    geo = mechanism.geometry
    return geo.l1234 * np.array([math.sin(geo.theta), 0.0, math.cos(geo.theta)])


def _load(path: Path) -> Any:
    """The YAML at ``path``; its loading errors as :class:`EyeConfigError`."""
    try:
        return load_yaml(path)
    except EyeConfigError:
        raise
    except ConfigError as exc:
        raise EyeConfigError(str(exc)) from exc


@dataclass(frozen=True)
class EyeConfig:
    """Typed view of ``config/eye.yaml`` (units in the file's comments; base frame)."""

    port: np.ndarray  #: the RCM [m]
    insertion_direction: np.ndarray  #: unit, from the port into the eye
    port_to_centre: float  #: [m]
    radius: float  #: globe.radius [m]
    centre: np.ndarray  #: globe.centre [m]
    anterior_axis: np.ndarray  #: unit, from the centre toward the cornea
    retina_cap_half_angle: float  #: [rad] from the posterior pole
    retina_thickness: float  #: [m]
    retina_stiffness: float  #: [N/m]
    retina_damping: float  #: [N s/m]
    lens_radius: float  #: [m]
    lens_depth: float  #: [m] behind the anterior pole
    fixture_stiffness: float  #: [N/m]
    fixture_damping: float  #: [N s/m]
    no_fly_margin: float  #: [m]
    force_gain: float  #: render.force_gain [-]
    force_clip: float  #: render.force_clip [N]
    prediction_horizon: float  #: render.prediction_horizon [s]
    index_path: str  #: index.path (relative: to the sessions folder)
    source: str

    @property
    def lens_centre(self) -> np.ndarray:
        """Centre of the lens' forbidden sphere [m]: ``depth`` in from the anterior pole."""
        return self.centre + (self.radius - self.lens_depth) * self.anterior_axis

    @property
    def posterior_pole(self) -> np.ndarray:
        """The retina's centre point [m]: ``centre - radius * anterior_axis``."""
        return self.centre - self.radius * self.anterior_axis

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str] | None = None,
        *,
        mechanism: MechanismConfig | None = None,
    ) -> "EyeConfig":
        """Load ``eye.yaml`` (default: the one in :func:`config_dir`), the port from
        ``mechanism.yaml`` (default: load it).

        Raises:
            EyeConfigError: missing file or key, a value out of range, a direction that is not a
                unit vector, ``globe.centre`` not ``port + port_to_centre * insertion.direction``
                (within 1 um), the port outside the retina's reach, the lens off the globe, or
                ``render.prediction_horizon`` outside [0, :data:`MAX_PREDICTION_HORIZON`] s.
            ConfigError: from ``mechanism.yaml``.
        """
        path = Path(path) if path is not None else config_dir() / "eye.yaml"
        raw = _load(path)
        where = str(path)
        mechanism = mechanism if mechanism is not None else MechanismConfig.load()
        port = rcm_position(mechanism)
        direction = _unit(raw, "insertion.direction", where)
        port_to_centre = _number(raw, "insertion.port_to_centre", where, positive=True)
        radius = _number(raw, "globe.radius", where, positive=True)
        centre = _vector(raw, "globe.centre", where)
        expected = port + port_to_centre * direction
        off = float(np.linalg.norm(centre - expected))
        if off > CENTRE_TOLERANCE:
            raise EyeConfigError(
                f"{where}: globe.centre {centre.tolist()} is {off * 1e3:.4g} mm from "
                f"port + insertion.port_to_centre * insertion.direction = {expected.tolist()}"
            )
        cap = _number(raw, "retina.cap_half_angle", where, positive=True)
        if cap > math.pi:
            raise EyeConfigError(f"{where}: retina.cap_half_angle must be <= pi, got {cap!r}")
        lens_radius = _number(raw, "lens.radius", where, positive=True)
        lens_depth = _number(raw, "lens.depth", where, positive=True)
        if lens_depth + lens_radius > 2.0 * radius:
            raise EyeConfigError(
                f"{where}: lens.depth + lens.radius ({lens_depth + lens_radius} m) reach beyond "
                f"the globe's diameter {2.0 * radius} m"
            )
        horizon = _number(raw, "render.prediction_horizon", where, nonnegative=True)
        if horizon > MAX_PREDICTION_HORIZON:
            raise EyeConfigError(
                f"{where}: render.prediction_horizon must be <= {MAX_PREDICTION_HORIZON} s, "
                f"got {horizon!r}"
            )
        index_path = _get(raw, "index.path", where)
        if not isinstance(index_path, str) or not index_path:
            raise EyeConfigError(f"{where}: index.path must be a file name, got {index_path!r}")
        config = cls(
            port=port,
            insertion_direction=direction,
            port_to_centre=port_to_centre,
            radius=radius,
            centre=centre,
            anterior_axis=_unit(raw, "globe.anterior_axis", where),
            retina_cap_half_angle=cap,
            retina_thickness=_number(raw, "retina.thickness", where, positive=True),
            retina_stiffness=_number(raw, "retina.stiffness", where, positive=True),
            retina_damping=_number(raw, "retina.damping", where, nonnegative=True),
            lens_radius=lens_radius,
            lens_depth=lens_depth,
            fixture_stiffness=_number(raw, "fixtures.stiffness", where, positive=True),
            fixture_damping=_number(raw, "fixtures.damping", where, nonnegative=True),
            no_fly_margin=_number(raw, "fixtures.no_fly_margin", where, positive=True),
            force_gain=_number(raw, "render.force_gain", where, positive=True),
            force_clip=_number(raw, "render.force_clip", where, positive=True),
            prediction_horizon=horizon,
            index_path=index_path,
            source=where,
        )
        # The port must not lie on the retina: the tip enters the eye without touching it.
        port_angle = _angle(config.port - config.centre, -config.anterior_axis)
        if port_angle <= cap:
            raise EyeConfigError(
                f"{where}: retina.cap_half_angle {cap:.4g} rad reaches the port "
                f"({port_angle:.4g} rad from the posterior pole)"
            )
        return config


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    cosine = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.acos(max(-1.0, min(1.0, cosine)))


@dataclass(frozen=True)
class Fixtures:
    """Which virtual fixtures a task switches on."""

    lens: bool = True
    no_fly: bool = False


@dataclass(frozen=True)
class TaskConfig:
    """One task of ``tasks.yaml``: targets in the base frame [m], its scoring parameters."""

    name: str
    description: str
    fixtures: Fixtures
    radius: float  #: [m] target (navigation, anti-tremor) or corridor (peel) radius
    targets: np.ndarray  #: (n, 3) [m], base frame
    heights: np.ndarray  #: (n,) [m] above the retina
    force_band: tuple[float, float]  #: [N] allowed tissue force
    scales: Mapping[str, float]  #: metric -> the value that alone costs a factor e
    hold: float | None  #: [s] anti-tremor only


@dataclass(frozen=True)
class ScoringConfig:
    """The ``scoring`` block shared by the tasks."""

    tremor_band: tuple[float, float]  #: [Hz]
    tremor_filter_order: int
    tremor_settle: float  #: [s]


@dataclass(frozen=True)
class TasksConfig:
    """Typed view of ``config/tasks.yaml``."""

    scoring: ScoringConfig
    tasks: Mapping[str, TaskConfig]
    source: str

    def task(self, name: str) -> TaskConfig:
        """The task called ``name``.

        Raises:
            EyeConfigError: no such task (the message lists the known ones).
        """
        if name not in self.tasks:
            raise EyeConfigError(
                f"{self.source}: unknown task {name!r}: use one of {list(self.tasks)}"
            )
        return self.tasks[name]

    @classmethod
    def load(cls, eye: EyeConfig, path: str | os.PathLike[str] | None = None) -> "TasksConfig":
        """Load ``tasks.yaml`` (default: the one in :func:`config_dir`), placing the targets
        with ``eye`` (:func:`eye_point`).

        Raises:
            EyeConfigError: missing file or key, an unknown task or metric, a value out of range,
                a target not on or above the retina (height < 0, or polar angle outside the
                retina's cap), a band with ``lo > hi``, an anti-tremor task without ``hold``.
        """
        path = Path(path) if path is not None else config_dir() / "tasks.yaml"
        raw = _load(path)
        where = str(path)
        band = _get(raw, "scoring.tremor_band", where)
        band = check_vector(
            band, f"{where}: scoring.tremor_band", 2, positive=True, error=EyeConfigError
        )
        if not band[0] < band[1]:
            raise EyeConfigError(f"{where}: scoring.tremor_band must be [low, high], low < high")
        order = _get(raw, "scoring.tremor_filter_order", where)
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= 10:
            raise EyeConfigError(
                f"{where}: scoring.tremor_filter_order must be an integer in 1..10, got {order!r}"
            )
        scoring = ScoringConfig(
            (float(band[0]), float(band[1])),
            order,
            _number(raw, "scoring.tremor_settle", where, nonnegative=True),
        )
        tasks_raw = _get(raw, "tasks", where)
        if not isinstance(tasks_raw, Mapping) or not tasks_raw:
            raise EyeConfigError(f"{where}: tasks must be a non-empty mapping")
        tasks = {}
        for name in tasks_raw:
            if name not in TASK_NAMES:
                raise EyeConfigError(f"{where}: tasks.{name}: unknown task (known: {TASK_NAMES})")
            tasks[name] = _task(tasks_raw, name, eye, where)
        return cls(scoring, tasks, where)


def _task(tasks_raw: Mapping[str, Any], name: str, eye: EyeConfig, where: str) -> TaskConfig:
    key = f"tasks.{name}"
    raw = {"tasks": tasks_raw}
    fixtures = Fixtures(
        lens=_flag(raw, f"{key}.fixtures.lens", where),
        no_fly=_flag(raw, f"{key}.fixtures.no_fly", where),
    )
    targets_raw = _get(raw, f"{key}.targets", where)
    if not isinstance(targets_raw, list) or not targets_raw:
        raise EyeConfigError(f"{where}: {key}.targets must be a non-empty list")
    points, heights = [], []
    for k, target in enumerate(targets_raw):
        tkey = f"{key}.targets[{k}]"
        polar = check_number(
            _get({"t": target}, "t.polar", where),
            f"{where}: {tkey}.polar",
            nonnegative=True,
            error=EyeConfigError,
        )
        azimuth = check_number(
            _get({"t": target}, "t.azimuth", where),
            f"{where}: {tkey}.azimuth",
            error=EyeConfigError,
        )
        height = check_number(
            _get({"t": target}, "t.height", where),
            f"{where}: {tkey}.height",
            nonnegative=True,
            error=EyeConfigError,
        )
        if polar > eye.retina_cap_half_angle:
            raise EyeConfigError(
                f"{where}: {tkey}.polar {polar:.4g} rad lies outside the retina "
                f"(retina.cap_half_angle {eye.retina_cap_half_angle:.4g} rad)"
            )
        if height >= eye.radius:
            raise EyeConfigError(f"{where}: {tkey}.height {height} m is not inside the globe")
        points.append(eye_point(eye, polar, azimuth, height))
        heights.append(height)
    lo_hi = check_vector(
        _get(raw, f"{key}.force_band", where),
        f"{where}: {key}.force_band",
        2,
        nonnegative=True,
        error=EyeConfigError,
    )
    if lo_hi[0] > lo_hi[1]:
        raise EyeConfigError(f"{where}: {key}.force_band must be [lo, hi] with lo <= hi")
    scales_raw = _get(raw, f"{key}.scales", where)
    if not isinstance(scales_raw, Mapping):
        raise EyeConfigError(f"{where}: {key}.scales must be a mapping metric -> scale")
    scales = {}
    for metric, value in scales_raw.items():
        if metric not in SCORED_METRICS:
            raise EyeConfigError(
                f"{where}: {key}.scales.{metric}: unknown metric (known: {SCORED_METRICS})"
            )
        scales[metric] = check_number(
            value, f"{where}: {key}.scales.{metric}", positive=True, error=EyeConfigError
        )
    hold = None
    if name == "anti_tremor":
        hold = _number(raw, f"{key}.hold", where, positive=True)
    description = (
        tasks_raw[name].get("description", "") if isinstance(tasks_raw[name], Mapping) else ""
    )
    return TaskConfig(
        name=name,
        description=str(description),
        fixtures=fixtures,
        radius=_number(raw, f"{key}.radius", where, positive=True),
        targets=np.array(points),
        heights=np.array(heights),
        force_band=(float(lo_hi[0]), float(lo_hi[1])),
        scales=scales,
        hold=hold,
    )


def eye_frame(eye: EyeConfig) -> np.ndarray:
    """The eye's frame as a rotation (3, 3), columns ``[e_x, e_y, e_z]`` in the base frame:
    ``e_z = -anterior_axis`` (toward the posterior pole), ``e_x`` the port's direction from the
    centre with its ``e_z`` component removed, ``e_y = e_z x e_x``.

    Raises:
        EyeConfigError: the port lies on the optical axis (e_x undefined).
    """
    e_z = -eye.anterior_axis
    to_port = eye.port - eye.centre
    e_x = to_port - np.dot(to_port, e_z) * e_z
    norm = float(np.linalg.norm(e_x))
    if norm < 1e-9:
        raise EyeConfigError(f"{eye.source}: the port lies on globe.anterior_axis")
    e_x = e_x / norm
    return np.column_stack([e_x, np.cross(e_z, e_x), e_z])


def eye_point(eye: EyeConfig, polar: float, azimuth: float, height: float) -> np.ndarray:
    """The point [m, base frame] ``height`` above the retina at ``polar`` [rad] from the
    posterior pole and ``azimuth`` [rad] about the posterior axis from the port's side."""
    direction = eye_frame(eye) @ np.array(
        [
            math.sin(polar) * math.cos(azimuth),
            math.sin(polar) * math.sin(azimuth),
            math.cos(polar),
        ]
    )
    return eye.centre + (eye.radius - height) * direction
