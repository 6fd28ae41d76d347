"""The virtual eye for the native core: ``config/eye.yaml`` and a task's fixtures as the core's
``EyeSettings``, and the renderer's construction values. No rclpy.

The core renders the eye's force law every tick (``arash_driver/native/control/eye_render.cpp``,
docs/eye.md#rendering-in-the-core); :mod:`arash_control.eye.forces` is its Python twin, the
oracle it is tested against. This module is the one path from the config files to the core: the
driver calls :func:`renderer_arguments` at configure when its ``eye_task`` parameter names a
task. The config reader is :mod:`arash_dynamics.eye_config`, so the driver imports nothing of
arash_control.
"""

from __future__ import annotations

from typing import Any

from arash_dynamics.config import MechanismConfig
from arash_dynamics.eye_config import EyeConfig, EyeConfigError, Fixtures, TasksConfig
from arash_dynamics.model import ConsoleModel

from . import _native
from .native_model import native_model


def eye_settings(eye: EyeConfig, fixtures: Fixtures) -> Any:
    """The native ``EyeSettings`` of ``eye`` with ``fixtures`` switched as given.

    Raises:
        EyeConfigError: the core refuses the values (its own check, ``settings_problem``).
    """
    out = _native.eye.EyeSettings()
    out.centre = [float(v) for v in eye.centre]
    out.radius = float(eye.radius)
    out.anterior_axis = [float(v) for v in eye.anterior_axis]
    out.retina_cap_half_angle = float(eye.retina_cap_half_angle)
    out.retina_stiffness = float(eye.retina_stiffness)
    out.retina_damping = float(eye.retina_damping)
    out.lens_radius = float(eye.lens_radius)
    out.lens_depth = float(eye.lens_depth)
    out.fixture_stiffness = float(eye.fixture_stiffness)
    out.fixture_damping = float(eye.fixture_damping)
    out.no_fly_margin = float(eye.no_fly_margin)
    out.force_gain = float(eye.force_gain)
    out.force_clip = float(eye.force_clip)
    out.prediction_horizon = float(eye.prediction_horizon)
    out.lens = bool(fixtures.lens)
    out.no_fly = bool(fixtures.no_fly)
    problem = _native.eye.settings_problem(out)
    if problem:
        raise EyeConfigError(f"{eye.source}: {problem}")
    return out


def task_settings(
    task: str, *, eye: EyeConfig | None = None, tasks: TasksConfig | None = None
) -> Any:
    """The native settings of the eye with task ``task``'s fixtures (``tasks.yaml``).

    Raises:
        EyeConfigError: no such task, or a config file missing or malformed.
    """
    eye = eye if eye is not None else EyeConfig.load(mechanism=MechanismConfig.load())
    tasks = tasks if tasks is not None else TasksConfig.load(eye)
    return eye_settings(eye, tasks.task(task).fixtures)


def renderer_arguments(task: str, model_params: str = "cad") -> tuple[Any, Any]:
    """``(native model, settings)`` for ``Core.set_renderer``: the model of ``model_params``
    (only its kinematics count: the tip and the Jacobian) and :func:`task_settings`.

    Raises:
        EyeConfigError: no such task, or the eye's config malformed.
        ConfigError: the model's files.
    """
    model = ConsoleModel.load(model_params)
    eye = EyeConfig.load(mechanism=model.mechanism)
    return native_model(model), task_settings(task, eye=eye)
