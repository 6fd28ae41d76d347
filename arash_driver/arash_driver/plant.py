"""The emulated console's physics as the emulator runs it: the native plant and its options.

:func:`native_plant` builds the native plant (``arash_driver._native.emulator.Plant``,
native/emulator/plant.cpp) from the configuration: :class:`PlantOptions` (which losses, end stops,
quantisation, sub-steps, the truth's parameter set and loss scales), :class:`EndStops`
(``mechanism.yaml``'s workspace and ``console.yaml``'s stop spring), a :class:`Perturbation`
(a console that is not its model). The physics (the equations, the integration) is described
with its Python oracle, :class:`arash_driver.reference.plant.ConsolePlant`, which the closed-loop
tools and the tests run beside it. No rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arash_dynamics.config import ConsoleConfig, JointLosses, MechanismConfig, vector
from arash_dynamics.model import ConsoleModel, joint_vector


class PlantError(ValueError):
    """Bad plant input (options, pose, effort, time step) or a non-finite state; says which."""


@dataclass(frozen=True)
class PlantOptions:
    """What the plant models. Every term is on by default (the faithful stand-in).

    Attributes:
        viscous, coulomb, elasticity: the three joint-loss terms of ``mechanism.yaml``.
        end_stops: the spring-dampers past the mechanical stops of ``console.yaml``.
        count_quantisation: False makes :meth:`ConsolePlant.measured_position` exact (the counts
            themselves stay integers).
        dac_quantisation: False applies fractional DAC codes as given (saturation stays).
        substeps: integration sub-steps per :meth:`ConsolePlant.step` (the emulator uses >= 10).
        truth_params: rigid-body parameter set, ``identified``, ``cad`` or a parameter file.
        encoder_scale: integer K: the emulated encoder has K times the resolution,
            ``counts = floor(K * motor position in counts)``.
        viscous_scale, coulomb_scale, elasticity_scale: per-joint factors (3 numbers >= 0) on the
            truth's joint losses (the truth file's own ``joint_losses``, else ``mechanism.yaml``'s):
            a perturbed console that no controller knows.
    """

    viscous: bool = True
    coulomb: bool = True
    elasticity: bool = True
    end_stops: bool = True
    count_quantisation: bool = True
    dac_quantisation: bool = True
    substeps: int = 10
    truth_params: str = "identified"
    encoder_scale: int = 1
    viscous_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    coulomb_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    elasticity_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        for name in ("substeps", "encoder_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise PlantError(f"PlantOptions.{name} must be an integer >= 1, got {value!r}")
        for name in ("viscous_scale", "coulomb_scale", "elasticity_scale"):
            value = getattr(self, name)
            try:
                scale = tuple(float(v) for v in value)
            except (TypeError, ValueError) as exc:
                raise PlantError(
                    f"PlantOptions.{name} must be 3 numbers >= 0, got {value!r}"
                ) from exc
            if len(scale) != 3 or not all(math.isfinite(v) and v >= 0.0 for v in scale):
                raise PlantError(
                    f"PlantOptions.{name} must be 3 finite numbers >= 0, got {value!r}"
                )
            object.__setattr__(self, name, scale)

    def truth_losses(self, losses: JointLosses) -> JointLosses:
        """The truth's joint losses: ``losses`` times the scales, zero where a term is off."""
        zeros = np.zeros(3)
        return JointLosses(
            viscous=losses.viscous * np.array(self.viscous_scale) if self.viscous else zeros,
            coulomb=losses.coulomb * np.array(self.coulomb_scale)
            if self.coulomb
            else zeros.copy(),
            elasticity=losses.elasticity * np.array(self.elasticity_scale)
            if self.elasticity
            else zeros.copy(),
        )


@dataclass(frozen=True)
class EndStops:
    """Mechanical end stops: positions [rad, rad, m], stiffness and damping acting past them."""

    lower: np.ndarray
    upper: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray

    @classmethod
    def from_config(cls, mechanism: MechanismConfig, console: ConsoleConfig) -> "EndStops":
        """Workspace of ``mechanism.yaml`` widened by ``emulator.end_stop_margin`` of ``console.yaml``.

        Raises:
            ConfigError: an ``emulator.end_stop_*`` key is missing or malformed.
        """
        where = f"{console.source}: emulator"
        margin = vector(console.emulator, "end_stop_margin", where, nonnegative=True)
        return cls(
            lower=mechanism.workspace_lower - margin,
            upper=mechanism.workspace_upper + margin,
            stiffness=vector(console.emulator, "end_stop_stiffness", where, nonnegative=True),
            damping=vector(console.emulator, "end_stop_damping", where, nonnegative=True),
        )

    def penetration(self, q: np.ndarray) -> np.ndarray:
        """How far each joint is past its stop (signed: negative below the lower stop), else 0."""
        return q - np.clip(q, self.lower, self.upper)


@dataclass(frozen=True)
class Perturbation:
    """A console that is not its model: ``emulator.perturbation`` of ``console.yaml``.

    Each body's mass (its inertia with it) times a seeded factor uniform in
    ``1 +- mass_fraction``, each joint-loss coefficient (viscous, Coulomb, elasticity per joint)
    times one in ``1 +- loss_fraction``: the truth files of identification
    (:func:`arash_dynamics.truths.perturbed_parameter_set`), with these ranges.
    """

    mass_fraction: float
    loss_fraction: float

    def __post_init__(self) -> None:
        for name in ("mass_fraction", "loss_fraction"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value < 1):
                raise PlantError(f"Perturbation.{name} must be a number in [0, 1), got {value!r}")

    @classmethod
    def from_config(cls, console: ConsoleConfig | None = None) -> "Perturbation":
        """``emulator.perturbation`` of ``console.yaml``.

        Raises:
            ConfigError: the block or a fraction is missing or malformed.
        """
        from arash_dynamics.config import ConfigError, number

        console = console if console is not None else ConsoleConfig.load()
        where = f"{console.source}: emulator.perturbation"
        entry = console.emulator.get("perturbation")
        if not isinstance(entry, dict):
            raise ConfigError(f"{where} must be a mapping with mass_fraction and loss_fraction")
        try:
            return cls(
                mass_fraction=number(entry, "mass_fraction", where),
                loss_fraction=number(entry, "loss_fraction", where),
            )
        except PlantError as exc:
            raise ConfigError(f"{where}: {exc}") from exc

    def truth(self, seed: int, base: ConsoleModel) -> tuple[ConsoleModel, dict]:
        """The console of ``seed`` drawn around ``base`` (its parameters and joint losses), and a
        record of what was drawn (ranges, factors, the resulting masses and losses) for logs.

        Raises:
            PlantError: a seed that is not an integer >= 0.
        """
        from arash_dynamics.truths import perturbation_factors, perturbed_parameter_set
        from arash_dynamics.urdf import generate_urdf

        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise PlantError(f"perturbation seed must be an integer >= 0, got {seed!r}")
        seed = int(seed)
        params = perturbed_parameter_set(
            base.params,
            base.joint_losses,
            seed,
            mass_fraction=self.mass_fraction,
            loss_fraction=self.loss_fraction,
            name=f"{base.params.name}_perturbed_seed{seed}",
        )
        masses, losses = perturbation_factors(
            len(base.params.bodies),
            seed,
            mass_fraction=self.mass_fraction,
            loss_fraction=self.loss_fraction,
        )
        mechanism = base.mechanism
        model = ConsoleModel(mechanism, params, generate_urdf(mechanism, params))
        truth_losses = model.joint_losses
        record = {
            "seed": seed,
            "base": base.params.name,
            "mass_fraction": self.mass_fraction,
            "loss_fraction": self.loss_fraction,
            "mass_factors": {b.name: float(f) for b, f in zip(base.params.bodies, masses)},
            "loss_factors": {
                term: losses[row].tolist()
                for row, term in enumerate(("viscous", "coulomb", "elasticity"))
            },
            "joint_losses": {
                term: getattr(truth_losses, term).tolist()
                for term in ("viscous", "coulomb", "elasticity")
            },
        }
        return model, record


def initial_pose_from_config(console: ConsoleConfig) -> np.ndarray:
    """``emulator.initial_pose`` of ``console.yaml`` [rad, rad, m].

    Raises:
        ConfigError: the key is missing or malformed.
    """
    return vector(console.emulator, "initial_pose", f"{console.source}: emulator").copy()


def native_plant(
    options: PlantOptions = PlantOptions(),
    *,
    initial_pose=None,
    model: ConsoleModel | None = None,
    mechanism: MechanismConfig | None = None,
    console: ConsoleConfig | None = None,
):
    """The native port of :class:`ConsolePlant` (``arash_driver._native.emulator.Plant``, the
    emulator's physics) for the same arguments: same configuration, same options, same truth.

    Its methods are :class:`ConsolePlant`'s (``step``, ``q``, ``qd``, ``time``, ``counts``,
    ``measured_position``, ``applied_effort``, ``realised_effort``, ``tip_force_torque``,
    ``energy``, ``loss_torque``, ``reset``); bad input raises ``ValueError``.

    Raises:
        PlantError: the initial pose is malformed or past an end stop.
        ConfigError, ParameterSetError: malformed configuration or unknown parameter set.
    """
    from arash_dynamics.urdf import BASE_FRAME, TIP_FRAME

    from . import _native

    if not isinstance(options, PlantOptions):
        raise PlantError(f"options must be PlantOptions, got {type(options).__name__}")
    if mechanism is None:
        mechanism = model.mechanism if model is not None else MechanismConfig.load()
    console = console if console is not None else ConsoleConfig.load()
    if model is None:
        model = ConsoleModel.load(options.truth_params, mechanism=mechanism)
    native = _native.emulator
    truth = _native.Model(model.urdf_xml, mechanism.gravity, TIP_FRAME, BASE_FRAME)
    stops = EndStops.from_config(mechanism, console)
    params = native.PlantParams()
    losses = options.truth_losses(model.joint_losses)
    params.viscous = np.array(losses.viscous, dtype=float)
    params.coulomb = np.array(losses.coulomb, dtype=float)
    params.elasticity = np.array(losses.elasticity, dtype=float)
    params.stop_lower, params.stop_upper = stops.lower, stops.upper
    params.stop_stiffness, params.stop_damping = stops.stiffness, stops.damping
    flags = native.PlantOptions()
    for name in (
        "viscous",
        "coulomb",
        "elasticity",
        "end_stops",
        "count_quantisation",
        "dac_quantisation",
        "substeps",
        "encoder_scale",
    ):
        setattr(flags, name, getattr(options, name))
    cal = console.calibration
    calibration = native.Calibration(
        tuple(float(x) for x in cal.counts_per_motor_rev),
        tuple(float(x) for x in cal.joint_per_motor_rev),
        tuple(float(x) for x in cal.torque_constant),
        tuple(float(x) for x in cal.full_scale_current),
        int(cal.dac_full_scale_code),
    )
    pose = initial_pose_from_config(console) if initial_pose is None else initial_pose
    try:
        pose = joint_vector(pose, "initial_pose")
        return native.Plant(truth, params, flags, calibration, pose)
    except ValueError as exc:
        raise PlantError(str(exc)) from exc
