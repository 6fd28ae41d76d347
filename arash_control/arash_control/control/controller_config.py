"""What the console's controller is configured with and prepares off the 1 kHz path. No rclpy.

:class:`ControllerSettings` (``config/control.yaml``: modes, fades, the start-up move and its
check, follow, the laws' gain sets, the feed-forward), :class:`Sample` (one measurement as the
controller sees it), the errors (:class:`ControllerError`, :class:`TrajectoryRefused`), and what
is built from the settings before a mode runs: the law of a gain set (:func:`law_from_config`),
the joint-loss feed-forward (:func:`full_losses`), the encoder's position offset
(:func:`position_offset`) and whole trajectories checked against the limits
(:func:`check_trajectory`, :func:`prepare_trajectory`, about 0.1 s per trajectory).

The controller that runs is the native one (:mod:`arash_control.control.controller`); these are the
values it is built from. The Python oracle of its 1 kHz rules is
:mod:`arash_control.reference.controller`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from arash_dynamics.config import (
    ConfigError,
    ConsoleConfig,
    JOINT_NAMES,
    config_dir,
    load_yaml,
    number,
    vector,
)
from arash_dynamics.realtime_plan import RealtimeConfig
from arash_dynamics.model import ConsoleModel

from .laws import (
    LAW_NAMES,
    ControlConfigError,
    ControlLaw,
    CoulombAdaptation,
    JointLossFeedForward,
    make_law,
)
from .trajectories import (
    Trajectory,
    TrajectoryError,
    load_trajectory,
)

MODES: tuple[str, ...] = ("disabled", "gravity", "hold", "track", "follow")
#: ``controller.position_estimate`` of control.yaml: where in an encoder count the joint is taken.
POSITION_ESTIMATES: tuple[str, ...] = ("count_centre", "count_edge")

#: ``report(level, key, text)``: level ``info``/``warn``/``error``; ``key`` groups repeats (throttling).
Reporter = Callable[[str, str, str], None]


@dataclass(frozen=True, slots=True)
class Sample:
    """One measurement as the controller sees it (the node and the simulation build these).

    ``stamp_ns``: the measurement's time [ns]; ``position`` [rad, rad, m] and ``velocity``
    [rad/s, rad/s, m/s], arrays (3,); ``operating_state``: the driver's (``ENABLED`` to command).
    """

    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    operating_state: str


class ControllerError(ValueError):
    """A request to the controller is invalid (mode, law, gain set, trajectory name, sample)."""


class TrajectoryRefused(ControllerError):
    """A trajectory (or the move to its start) would leave the workspace, speed or effort limits."""


def _section(raw: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = raw.get(key)
    if not isinstance(value, Mapping):
        raise ControlConfigError(f"{where}: missing mapping '{key}'")
    return value


def _choice(raw: Mapping[str, Any], key: str, choices, where: str) -> str:
    value = raw.get(key)
    if value not in choices:
        raise ControlConfigError(f"{where}: '{key}' must be one of {list(choices)}, got {value!r}")
    return str(value)


@dataclass(frozen=True, kw_only=True)
class ControllerSettings:
    """Typed view of ``config/control.yaml`` (see the file for each entry's meaning)."""

    laws: Mapping[str, Any]
    default_mode: str
    default_law: str
    default_trajectory: str
    feedforward_enabled: bool
    feedforward: Mapping[str, Any]
    gravity_feedforward: Mapping[str, Any]
    coulomb_adaptation: CoulombAdaptation
    crossfade_time: float
    enable_fade_time: float
    fallback_mode: str
    max_sample_gap: float
    future_stamp_tolerance: float
    position_estimate: str
    loop_priority: int
    move_velocity_fraction: float
    move_acceleration: np.ndarray
    move_min_duration: float
    hold_deceleration: np.ndarray
    hold_min_duration: float
    follow_timeout: float
    follow_frequency: float
    follow_velocity_fraction: float
    follow_acceleration: np.ndarray
    follow_margin: np.ndarray
    check_sample_period: float
    check_max_horizon: float
    check_margin: np.ndarray
    check_velocity_fraction: float
    check_effort_fraction: float
    source: str

    @classmethod
    def load(cls, path=None) -> "ControllerSettings":
        """Read ``config/control.yaml`` (default: the one of :func:`config_dir`).

        Raises:
            ControlConfigError: the file is missing or an entry is malformed (named).
        """
        path = Path(path) if path is not None else config_dir() / "control.yaml"
        try:
            raw = load_yaml(path)
            where = str(path)
            laws = _section(raw, "laws", where)
            for law in LAW_NAMES:
                make_law(law, None, laws_config=laws)  # every default gain set must load
            ff = _section(raw, "friction_feedforward", where)
            gravity_ff = _section(ff, "gravity_mode", f"{where}: friction_feedforward")
            adaptation = CoulombAdaptation.from_config(
                ff.get("coulomb_adaptation"), f"{where}: friction_feedforward.coulomb_adaptation"
            )
            ctl = _section(raw, "controller", where)
            cw = f"{where}: controller"
            move = _section(ctl, "move", cw)
            hold = _section(ctl, "hold", cw)
            follow = _section(ctl, "follow", cw)
            check = _section(raw, "trajectory_check", where)
            kw = f"{where}: trajectory_check"
            enabled = ff.get("enabled")
            if not isinstance(enabled, bool):
                raise ControlConfigError(
                    f"{where}: friction_feedforward.enabled must be true or false"
                )
            settings = cls(
                laws=laws,
                default_mode=_choice(ctl, "default_mode", MODES, cw),
                default_law=_choice(ctl, "default_law", LAW_NAMES, cw),
                default_trajectory=str(ctl.get("default_trajectory", "")),
                feedforward_enabled=enabled,
                feedforward=ff,
                gravity_feedforward=gravity_ff,
                coulomb_adaptation=adaptation,
                crossfade_time=number(ctl, "crossfade_time", cw, positive=True),
                enable_fade_time=number(ctl, "enable_fade_time", cw, positive=True),
                fallback_mode=_choice(ctl, "fallback_mode", ("disabled", "gravity", "hold"), cw),
                max_sample_gap=number(ctl, "max_sample_gap", cw, positive=True),
                future_stamp_tolerance=number(ctl, "future_stamp_tolerance", cw, positive=True),
                position_estimate=_choice(ctl, "position_estimate", POSITION_ESTIMATES, cw),
                loop_priority=RealtimeConfig.load().priorities.loop,  # the CPU plan's
                move_velocity_fraction=number(
                    move, "velocity_fraction", f"{cw}.move", positive=True
                ),
                move_acceleration=vector(move, "acceleration", f"{cw}.move", nonnegative=True),
                move_min_duration=number(move, "min_duration", f"{cw}.move", positive=True),
                hold_deceleration=vector(hold, "deceleration", f"{cw}.hold", nonnegative=True),
                hold_min_duration=number(hold, "min_duration", f"{cw}.hold", positive=True),
                follow_timeout=number(follow, "timeout", f"{cw}.follow", positive=True),
                follow_frequency=number(follow, "frequency", f"{cw}.follow", positive=True),
                follow_velocity_fraction=number(
                    follow, "velocity_fraction", f"{cw}.follow", positive=True
                ),
                follow_acceleration=vector(
                    follow, "acceleration", f"{cw}.follow", nonnegative=True
                ),
                follow_margin=vector(follow, "workspace_margin", f"{cw}.follow", nonnegative=True),
                check_sample_period=number(check, "sample_period", kw, positive=True),
                check_max_horizon=number(check, "max_horizon", kw, positive=True),
                check_margin=vector(check, "workspace_margin", kw, nonnegative=True),
                check_velocity_fraction=number(check, "velocity_fraction", kw, positive=True),
                check_effort_fraction=number(check, "effort_fraction", kw, positive=True),
                source=where,
            )
        except ControlConfigError:
            raise
        except ConfigError as exc:
            raise ControlConfigError(str(exc)) from exc
        # A fraction "of the rated" speed or effort is at most the whole rating.
        for label, fraction, rating in (
            ("controller.move.velocity_fraction", settings.move_velocity_fraction, "rated speed"),
            (
                "controller.follow.velocity_fraction",
                settings.follow_velocity_fraction,
                "rated speed",
            ),
            ("trajectory_check.velocity_fraction", settings.check_velocity_fraction, "rating"),
            ("trajectory_check.effort_fraction", settings.check_effort_fraction, "rating"),
        ):
            if fraction > 1.0:
                raise ControlConfigError(
                    f"{where}: {label} {fraction!r} must be at most 1 (of the {rating})"
                )
        for label, values in (
            ("move.acceleration", settings.move_acceleration),
            ("hold.deceleration", settings.hold_deceleration),
            ("follow.acceleration", settings.follow_acceleration),
        ):
            if np.any(values <= 0):
                raise ControlConfigError(
                    f"{where}: controller.{label} must be > 0, got {values.tolist()}"
                )
        return settings

    def joint_loss_feedforward(
        self, losses, *, gravity_mode: bool = False
    ) -> JointLossFeedForward:
        """The feed-forward of the config for the identified ``losses``.

        Raises:
            ControlConfigError: a malformed factor or epsilon.
        """
        entry = self.gravity_feedforward if gravity_mode else self.feedforward
        where = f"{self.source}: friction_feedforward" + (".gravity_mode" if gravity_mode else "")
        try:
            return JointLossFeedForward.from_losses(
                losses,
                velocity_epsilon=vector(entry, "velocity_epsilon", where),
                viscous=number(entry, "viscous", where),
                coulomb=number(entry, "coulomb", where),
                elasticity=number(entry, "elasticity", where),
            )
        except ConfigError as exc:
            raise ControlConfigError(str(exc)) from exc


@dataclass(frozen=True)
class CheckReport:
    """Peaks of a checked trajectory, as fractions of the limits it was checked against."""

    horizon: float  #: s sampled
    samples: int
    peak_speed: np.ndarray  #: |qd| max per joint
    peak_effort: np.ndarray  #: |tau| max per joint (inverse dynamics + joint losses)
    q_min: np.ndarray
    q_max: np.ndarray


def check_trajectory(
    traj: Trajectory,
    *,
    model: ConsoleModel,
    losses: JointLossFeedForward,
    lower: np.ndarray,
    upper: np.ndarray,
    velocity_limit: np.ndarray,
    effort_limit: np.ndarray,
    sample_period: float,
    max_horizon: float,
    what: str | None = None,
) -> CheckReport:
    """Sample ``traj`` every ``sample_period`` s over its duration (a periodic one over one
    period, an endless aperiodic one over ``max_horizon``) and check the workspace, the speed and
    the effort ``inverse_dynamics(q, qd, qdd) + losses(q, qd)`` against the given bounds.

    Raises:
        TrajectoryRefused: naming the trajectory, the first joint and time that breaks each
            limit, the value and the limit.
    """
    horizon = min(traj.duration, traj.period, max_horizon)
    count = max(2, int(math.ceil(horizon / sample_period)) + 1)
    times = np.linspace(0.0, horizon, count)
    s = traj.sample_many(times)
    label = what or f"trajectory {traj.name!r}"
    problems: list[str] = []

    def first_violation(values: np.ndarray, bound_low, bound_high, quantity: str, unit_of) -> None:
        bad = (values < bound_low) | (values > bound_high)
        if not bad.any():
            return
        index = int(np.argmax(bad.any(axis=1)))
        joint = int(np.argmax(bad[index]))
        worst = float(np.max(np.abs(values[:, joint])))
        problems.append(
            f"{quantity} of {JOINT_NAMES[joint]} = {values[index, joint]:.6g} {unit_of(joint)} at t = {times[index]:.3f} s "
            f"is outside [{np.broadcast_to(bound_low, 3)[joint]:.6g}, {np.broadcast_to(bound_high, 3)[joint]:.6g}] "
            f"(peak |value| {worst:.4g})"
        )

    def position_unit(j: int) -> str:
        return "m" if j == 2 else "rad"

    first_violation(s.q, lower, upper, "position", position_unit)
    first_violation(
        s.qd, -velocity_limit, velocity_limit, "speed", lambda j: position_unit(j) + "/s"
    )
    efforts = np.array(
        [model.inverse_dynamics(q, qd, qdd) for q, qd, qdd in zip(*s)]
    ) + losses.effort(s.q, s.qd)
    first_violation(
        efforts, -effort_limit, effort_limit, "effort", lambda j: "N" if j == 2 else "N m"
    )
    if problems:
        raise TrajectoryRefused(f"{label} refused: " + "; ".join(problems))
    return CheckReport(
        horizon=float(horizon),
        samples=count,
        peak_speed=np.abs(s.qd).max(axis=0),
        peak_effort=np.abs(efforts).max(axis=0),
        q_min=s.q.min(axis=0),
        q_max=s.q.max(axis=0),
    )


@dataclass(frozen=True)
class PreparedTrajectory:
    """A trajectory that passed :func:`check_trajectory`, with its name and parameters."""

    name: str
    omega: float | None
    trajectory: Trajectory
    report: CheckReport


def position_offset(settings: ControllerSettings, console: ConsoleConfig) -> np.ndarray:
    """What the controller adds to every measured joint position [rad, rad, m] (3,): half an
    encoder count (``console.yaml``'s calibration) for ``count_centre``, else zero.

    The encoders truncate toward -inf, so a joint read as ``q`` lies in ``[q, q + 1 count)``;
    its centre halves the worst quantisation error (and removes the mean one).
    """
    if settings.position_estimate == "count_centre":
        return 0.5 * console.calibration.joint_per_count
    return np.zeros(3)


def full_losses(settings: ControllerSettings, losses) -> JointLossFeedForward:
    """The identified joint losses, unscaled, with the feed-forward's smooth sign: what the limit
    checks add to the inverse dynamics.

    Raises:
        ControlConfigError: a malformed ``friction_feedforward.velocity_epsilon``.
    """
    try:
        epsilon = vector(settings.feedforward, "velocity_epsilon", settings.source)
    except ConfigError as exc:
        raise ControlConfigError(str(exc)) from exc
    return JointLossFeedForward.from_losses(losses, velocity_epsilon=epsilon)


def law_from_config(
    settings: ControllerSettings, law: str, gain_set: str | None = None
) -> ControlLaw:
    """The law ``law`` with ``gain_set`` (None/"": its default) of ``config/control.yaml``.

    Raises:
        ControllerError: unknown law or gain set, or a malformed gain.
    """
    try:
        return make_law(law, gain_set, laws_config=settings.laws)
    except ControlConfigError as exc:
        raise ControllerError(str(exc)) from exc


def prepare_trajectory(
    name: str,
    omega: float | None = None,
    *,
    model: ConsoleModel,
    settings: ControllerSettings,
    losses: JointLossFeedForward,
    effort_limit: np.ndarray,
    velocity_limit: np.ndarray,
) -> PreparedTrajectory:
    """Load a named trajectory and check it against the limits (the non-real-time check every
    controller uses before it accepts a trajectory; ``model`` is used as scratch).

    Raises:
        ControllerError: unknown name or bad parameter.
        TrajectoryRefused: it breaks a limit (the message says which, where and when).
    """
    try:
        traj = load_trajectory(name, omega=omega)
    except TrajectoryError as exc:
        raise ControllerError(str(exc)) from exc
    s = settings
    report = check_trajectory(
        traj,
        model=model,
        losses=losses,
        lower=model.workspace_lower + s.check_margin,
        upper=model.workspace_upper - s.check_margin,
        velocity_limit=s.check_velocity_fraction * velocity_limit,
        effort_limit=s.check_effort_fraction * effort_limit,
        sample_period=s.check_sample_period,
        max_horizon=s.check_max_horizon,
        what=f"trajectory {name!r}" + (f" (omega {omega} rad/s)" if omega is not None else ""),
    )
    return PreparedTrajectory(name=name, omega=omega, trajectory=traj, report=report)
