"""The console's controller: the native one (C++, ``arash_driver._native.control``).

:class:`NativeController` is what the console runs: every rule of the 1 kHz path (modes,
cross-fades, the start-up move and its check, fallback, follow, laws, feed-forward, clipping)
is the C++ ``arash::control::Controller`` (``arash_driver/native/control/controller.hpp``), stepped from
Python (the simulation, the executor path of the node); :class:`InCoreController` is the same
controller inside the driver's real-time core or the node's native loop, behind the same request
interface. What they share with the configuration is :mod:`arash_control.control.controller_config`:
the settings, gain sets and whole-trajectory checks (Python, not real-time, about 0.1 s per
trajectory). The Python oracle of the 1 kHz rules, which no node imports, is
:class:`arash_control.reference.controller.ControllerCore`.

What this module adds is conversion: the configuration (``control.yaml``, ``console.yaml``,
the model's workspace and losses) into a native :class:`ControllerConfig`, a law into native
:class:`Gains`, a :class:`~arash_control.control.controller_config.PreparedTrajectory` into a native
:class:`TrajectorySpec`, and reports from the native ring to the ``report(level, key, text)``
callback. The native values are plain copies that the real-time core's binding also takes
(:func:`native_config`, :func:`native_gains`, :func:`native_trajectory`; the model from
:func:`arash_driver.native_model.native_model`;
requests as :data:`NativeRequest` values, which the wrapper applies with ``Controller.apply`` as
the core does between samples).

Benchmark (native step vs the Python oracle, per mode)::

    python -m arash_control.tools.controller_benchmark [--samples 5000]
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from arash_driver._native import control as _control
from arash_driver.native_model import native_model
from arash_dynamics.config import ConsoleConfig
from arash_dynamics.model import ConsoleModel

from .controller_config import (
    MODES,
    ControllerError,
    ControllerSettings,
    PreparedTrajectory,
    Reporter,
    TrajectoryRefused,
    full_losses,
    law_from_config,
    position_offset,
    prepare_trajectory,
)
from .laws import ControlLaw, InverseDynamicsControl, JointLossFeedForward, SlotineLi
from .trajectories import FourierSeries, Sinusoid, TrajectorySample

#: The native value types (constructible from Python; the real-time core's binding takes them).
NativeControllerConfig = _control.ControllerConfig
NativeGains = _control.Gains
NativeLossFeedForward = _control.LossFeedForward
NativeTrajectorySpec = _control.TrajectorySpec
NativeSample = _control.Sample
NativeRequest = _control.Request

_OPERATING_STATES = {
    "ENABLED": _control.OperatingState.ENABLED,
    "DISABLED": _control.OperatingState.DISABLED,
    "FAULT": _control.OperatingState.FAULT,
}


#: The native controller's modes: the oracle's (:data:`~arash_control.control.controller_config.MODES`) and
#: ``couple``, dual-user training's coupling to the peer console (docs/training.md), which only
#: the native controller has (its oracle is :mod:`arash_control.training.coupling`).
NATIVE_MODES: tuple[str, ...] = MODES + ("couple",)

#: Coupling roles of a console in dual-user training.
ROLES: tuple[str, ...] = ("none", "trainer", "trainee")


def native_mode(mode: str) -> Any:
    """The native ``Mode`` of a mode name (:data:`NATIVE_MODES`).

    Raises:
        ControllerError: unknown mode.
    """
    if mode not in NATIVE_MODES:
        raise ControllerError(f"unknown mode {mode!r}: use one of {', '.join(NATIVE_MODES)}")
    return getattr(_control.Mode, mode)


def native_coupling(
    role: str, losses: Any, coupling: Any = None, authority: float | None = None
) -> Any:
    """The native ``CouplingConfig`` of a console with ``role`` (:data:`ROLES`): the coupling
    of :class:`arash_control.training.coupling.CouplingConfig` (None: loaded from
    ``config/training.yaml``), its loss feed-forward scaled from the identified ``losses``.

    Raises:
        ControllerError: unknown role.
        ConfigError: a malformed ``config/training.yaml``.
    """
    if role not in ROLES:
        raise ControllerError(f"unknown coupling role {role!r}: use one of {', '.join(ROLES)}")
    from ..training.coupling import CouplingConfig

    c = CouplingConfig.load() if coupling is None else coupling
    out = _control.CouplingConfig()
    out.role = getattr(_control.Role, role)
    out.stiffness = c.stiffness.tolist()
    out.damping = c.damping.tolist()
    out.force_limit = c.force_limit.tolist()
    out.catch_up_speed = c.catch_up_speed.tolist()
    out.peer_timeout = c.peer_timeout
    out.future_tolerance = c.peer_future_tolerance
    out.authority = c.authority_initial if authority is None else float(authority)
    out.ramp_time = c.ramp_time
    f = c.feedforward
    out.feedforward = native_feedforward(
        JointLossFeedForward.from_losses(
            losses,
            velocity_epsilon=f.velocity_epsilon,
            viscous=f.viscous,
            coulomb=f.coulomb,
            elasticity=f.elasticity,
        )
    )
    return out


def operating_state_code(state: str) -> Any:
    """The native ``OperatingState`` of the driver's state name (anything else: ``UNKNOWN``)."""
    return _OPERATING_STATES.get(state, _control.OperatingState.UNKNOWN)


def native_feedforward(feedforward: JointLossFeedForward) -> NativeLossFeedForward:
    """A native copy of a (scaled) joint-loss feed-forward."""
    out = NativeLossFeedForward()
    out.viscous = feedforward.viscous.tolist()
    out.coulomb = feedforward.coulomb.tolist()
    out.elasticity = feedforward.elasticity.tolist()
    out.velocity_epsilon = feedforward.velocity_epsilon.tolist()
    return out


def native_gains(law: ControlLaw) -> NativeGains:
    """A native copy of a law with its gain set (from :func:`~arash_control.control.controller_config.law_from_config`).

    Raises:
        ControllerError: a law the native controller does not have.
    """
    gains = NativeGains()
    gains.gain_set = law.gain_set
    gains.ki = law.ki.tolist()
    gains.integral_limit = law.integral_limit.tolist()
    if isinstance(law, InverseDynamicsControl):
        gains.law = _control.Law.idc
        gains.kp = law.kp.tolist()
        gains.kv = law.kv.tolist()
    elif isinstance(law, SlotineLi):
        gains.law = _control.Law.slotine_li
        gains.kd = law.kd.tolist()
        gains.lambda_ = law.lam.tolist()
    else:
        raise ControllerError(f"the native controller has no law {type(law).__name__}")
    return gains


def native_trajectory(prepared: PreparedTrajectory) -> NativeTrajectorySpec:
    """A native copy of an already checked trajectory (sinusoid or Fourier series).

    Raises:
        ControllerError: a kind of trajectory or a size the native controller cannot play.
    """
    traj = prepared.trajectory
    try:
        if isinstance(traj, Sinusoid):
            sinusoid = _control.Sinusoid(
                amplitude=traj.amplitude.tolist(),
                omega=traj.omega.tolist(),
                phase=traj.phase.tolist(),
                offset=traj.offset.tolist(),
                duration=traj.duration,
            )
            return NativeTrajectorySpec.from_sinusoid(traj.name, sinusoid, traj.period)
        if isinstance(traj, FourierSeries):
            fourier = _control.FourierSeries(
                a=traj.a.tolist(),
                b=traj.b.tolist(),
                q0=traj.q0.tolist(),
                period=traj.period,
                duration=traj.duration,
            )
            return NativeTrajectorySpec.from_fourier(traj.name, fourier)
    except ValueError as exc:
        raise ControllerError(
            f"trajectory {prepared.name!r} cannot be played natively: {exc}"
        ) from exc
    raise ControllerError(
        f"trajectory {prepared.name!r} is a {type(traj).__name__}: the native controller plays "
        "sinusoids and Fourier series"
    )


def native_config(
    settings: ControllerSettings, console: ConsoleConfig, model: ConsoleModel
) -> NativeControllerConfig:
    """Everything the native step needs of ``control.yaml``, ``console.yaml`` and the model
    (workspace, identified losses), as one native :class:`ControllerConfig` value.

    Raises:
        ControlConfigError: a malformed feed-forward entry.
    """
    s = settings
    losses = model.joint_losses
    config = NativeControllerConfig()
    config.effort_limit = console.effort_limit.tolist()
    config.velocity_limit = console.velocity_limit.tolist()
    config.lower = model.workspace_lower.tolist()
    config.position_offset = position_offset(s, console).tolist()
    config.upper = model.workspace_upper.tolist()
    config.crossfade_time = s.crossfade_time
    config.enable_fade_time = s.enable_fade_time
    config.fallback_mode = native_mode(s.fallback_mode)
    config.max_sample_gap = s.max_sample_gap
    config.move_velocity_fraction = s.move_velocity_fraction
    config.move_acceleration = s.move_acceleration.tolist()
    config.move_min_duration = s.move_min_duration
    config.hold_deceleration = s.hold_deceleration.tolist()
    config.hold_min_duration = s.hold_min_duration
    config.follow_timeout = s.follow_timeout
    config.follow_frequency = s.follow_frequency
    config.follow_velocity_fraction = s.follow_velocity_fraction
    config.follow_acceleration = s.follow_acceleration.tolist()
    config.follow_margin = s.follow_margin.tolist()
    config.check_effort_fraction = s.check_effort_fraction
    config.full_losses = native_feedforward(full_losses(s, losses))
    config.track_feedforward = native_feedforward(s.joint_loss_feedforward(losses))
    config.gravity_feedforward = native_feedforward(
        s.joint_loss_feedforward(losses, gravity_mode=True)
    )
    adaptation = _control.CoulombAdaptationConfig()
    adaptation.enabled = s.coulomb_adaptation.enabled
    adaptation.window = s.coulomb_adaptation.window
    adaptation.gain = s.coulomb_adaptation.gain
    adaptation.limit = s.coulomb_adaptation.limit
    adaptation.slope_span = s.coulomb_adaptation.slope_span
    adaptation.sign_speed = s.coulomb_adaptation.sign_speed
    config.coulomb_adaptation = adaptation
    return config


def follow_vectors(position, velocity) -> tuple[np.ndarray, np.ndarray]:
    """A follow setpoint as two arrays (3,): position, velocity (None: zero).

    Raises:
        ControllerError: a non-finite or malformed setpoint.
    """
    q = np.asarray(position, dtype=float)
    v = np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float)
    if q.shape != (3,) or v.shape != (3,) or not (np.isfinite(q).all() and np.isfinite(v).all()):
        raise ControllerError(
            f"follow setpoint must be 3 finite positions (and velocities), got {q!r}, {v!r}"
        )
    return q, v


class NativeController:
    """ControllerCore's interface (``step``, requests, ``setpoint``, ``segment``, ``status``, ...)
    on the native controller. Construction as :class:`~arash_control.reference.controller.ControllerCore`.

    Not thread-safe: one caller at a time (the node holds its lock). :meth:`prepare_trajectory`
    may run on another thread (own model copy), as with ControllerCore.

    Args (keyword-only):
        model: the controller's model (e.g. ``ConsoleModel.load("cad")``); the native model is
            built from its URDF.
        settings, console, mode, law, gain_set, trajectory, trajectory_omega,
        friction_feedforward, report: as ControllerCore (an initial trajectory that is refused
            leaves the controller in the config's ``fallback_mode``, reported).

    Raises:
        ControllerError: an unknown mode, law, gain set or trajectory name.
        ControlConfigError: a malformed ``control.yaml``.
    """

    def __init__(
        self,
        *,
        model: ConsoleModel,
        settings: ControllerSettings | None = None,
        console: ConsoleConfig | None = None,
        mode: str | None = None,
        law: str | None = None,
        gain_set: str | None = None,
        trajectory: str | None = None,
        trajectory_omega: float | None = None,
        friction_feedforward: bool | None = None,
        report: Reporter | None = None,
        coupling_role: str = "none",
        coupling_authority: float | None = None,
    ):
        self.settings = settings or ControllerSettings.load()
        self.console = console or ConsoleConfig.load()
        self.model = model
        self._check_model = (
            model.copy()
        )  # prepare_trajectory's scratch (another thread may call it)
        self._report_fn = report
        s = self.settings
        self.effort_limit = self.console.effort_limit.copy()
        self.velocity_limit = self.console.velocity_limit.copy()
        self.lower = model.workspace_lower.copy()
        self.upper = model.workspace_upper.copy()
        self.position_offset = position_offset(s, self.console)
        self._losses_full = full_losses(s, model.joint_losses)
        self.law: ControlLaw = self.check_law(law or s.default_law, gain_set)
        self.feedforward_enabled = (
            s.feedforward_enabled if friction_feedforward is None else bool(friction_feedforward)
        )
        initial_mode = mode if mode is not None else s.default_mode
        native_mode(initial_mode)
        self.trajectory: PreparedTrajectory | None = None
        self.trajectory_error: str | None = None
        try:
            self.trajectory = self.prepare_trajectory(
                trajectory or s.default_trajectory, trajectory_omega
            )
        except TrajectoryRefused as exc:
            self.trajectory_error = str(exc)
            self._report("error", "refused", str(exc))
            if initial_mode == "track":
                self._report(
                    "error",
                    "refused_fallback",
                    f"staying in {s.fallback_mode} mode instead of track",
                )
                initial_mode = s.fallback_mode
        #: The native configuration (a value the real-time core's binding takes as well).
        self.native_config: NativeControllerConfig = native_config(s, self.console, model)
        self.coupling_role = coupling_role
        if coupling_role != "none" or initial_mode == "couple":
            self.native_config.coupling = native_coupling(
                coupling_role, model.joint_losses, authority=coupling_authority
            )
        self._native_model = native_model(model)
        self._checker = self._native_model.copy()  # check_mode's scratch model
        #: The native controller itself.
        self.native = _control.Controller(
            self._native_model,
            self.native_config,
            native_mode(initial_mode),
            native_gains(self.law),
            self.feedforward_enabled,
            None if self.trajectory is None else native_trajectory(self.trajectory),
        )
        self._setpoint_cache: TrajectorySample | None = None
        self._setpoint_valid = False
        self._drain_reports()

    # ---------------------------------------------------------------- state
    @property
    def mode(self) -> str:
        """The mode the controller runs (after a fallback: the fallback mode)."""
        return self.native.mode.name

    @property
    def commanding(self) -> bool:
        """Whether the last cycle commanded (False after a stop, a fade-out, before enabling)."""
        return self.native.commanding

    @property
    def status(self) -> str:
        """One line: ``waiting for the first sample``, ``<mode>: entering``, ``<mode>``,
        ``disabled`` or ``not commanding: <reason>``."""
        return self.native.status

    @property
    def segment(self) -> str:
        """What the reference plays (``move``, the trajectory's name, ``hold``, ``follow``, ...)."""
        return self.native.segment_name

    @property
    def saturations(self) -> int:
        """Cycles whose effort was clipped to the rated limits."""
        return self.native.saturations

    @property
    def coulomb_correction(self) -> np.ndarray:
        """The Coulomb correction learned at reversals (3,) [N m, N m, N]."""
        return np.asarray(self.native.coulomb_correction)

    @property
    def setpoint(self) -> TrajectorySample | None:
        """The desired state of the last cycle (None in gravity mode and when not commanding)."""
        if not self._setpoint_valid:
            point = self.native.setpoint
            self._setpoint_cache = None if point is None else TrajectorySample(*point)
            self._setpoint_valid = True
        return self._setpoint_cache

    # ---------------------------------------------------------------- requests
    def _report(self, level: str, key: str, text: str) -> None:
        if self._report_fn is not None:
            self._report_fn(level, key, text)

    def _drain_reports(self) -> None:
        for level, key, text in self.native.pop_reports():
            self._report(level, key, text)

    def prepare_trajectory(self, name: str, omega: float | None = None) -> PreparedTrajectory:
        """Load a named trajectory and check it against the limits (no state change; Python,
        not real-time: about 0.1 s for a 12.6 s period).

        Raises:
            ControllerError: unknown name or bad parameter, or a trajectory the native
                controller cannot play.
            TrajectoryRefused: it breaks a limit (the message says which, where and when).
        """
        prepared = prepare_trajectory(
            name,
            omega,
            model=self._check_model,
            settings=self.settings,
            losses=self._losses_full,
            effort_limit=self.effort_limit,
            velocity_limit=self.velocity_limit,
        )
        native_trajectory(prepared)  # refuse here what the native controller could not play
        return prepared

    def set_trajectory(self, prepared: PreparedTrajectory) -> None:
        """Use an already checked trajectory; in track mode it starts (bumpless) at the next sample.

        Raises:
            ControllerError: a trajectory the native controller cannot play.
        """
        spec = native_trajectory(prepared)
        self.trajectory = prepared
        self.trajectory_error = None
        self.native.apply(_control.Request.set_trajectory(spec))

    def check_mode(self, mode: str, trajectory: PreparedTrajectory | None = None) -> None:
        """Raise what :meth:`set_mode` would raise for ``mode`` (with ``trajectory`` instead of
        the current one, if given); no state change. The start-up move is planned and checked
        by the native code the step runs, on its own model copy.

        Raises:
            ControllerError: unknown mode.
            TrajectoryRefused: ``track`` with a refused trajectory, or a move from the last
                measured state to its start that breaks a limit.
        """
        native_mode(mode)
        if mode == "couple" and self.coupling_role == "none":
            raise ControllerError(
                "couple mode needs a coupling role (trainer or trainee): this console has none"
            )
        if mode != "track":
            return
        prepared = trajectory if trajectory is not None else self.trajectory
        if prepared is None:
            raise TrajectoryRefused(
                self.trajectory_error or "no trajectory accepted: set one first"
            )
        last = self.native.last_sample
        if last is not None and last.state == _control.OperatingState.ENABLED:
            _, reason = _control.plan_track(
                self._checker, self.native_config, native_trajectory(prepared), last.q, last.qd
            )
            if reason is not None:
                raise TrajectoryRefused(reason)

    def set_mode(self, mode: str) -> None:
        """Switch mode at the next sample (bumpless). Raises as :meth:`check_mode`."""
        self.check_mode(mode)
        if not self.native.apply(_control.Request.set_mode(native_mode(mode))):
            raise TrajectoryRefused(
                self.trajectory_error or "no trajectory accepted: set one first"
            )

    def set_authority(self, authority: float, ramp_time: float = -1.0) -> None:
        """Ramp the coupling authority (as :meth:`InCoreController.set_authority`).

        Raises:
            ControllerError: out of [0, 1] or a bad ramp.
        """
        if not self.native.set_authority(float(authority), float(ramp_time)):
            raise ControllerError(
                f"authority {authority!r} refused: it must be in [0, 1], with a ramp of 0..600 s ({ramp_time!r} s asked)"
            )

    def set_peer(self, position, velocity, peer_stamp_ns: int) -> None:
        """The peer console's newest measured state (couple mode; the core does this itself)."""
        q, v = follow_vectors(position, velocity)
        self.native.set_peer(q.tolist(), v.tolist(), int(peer_stamp_ns))

    def check_law(self, law: str, gain_set: str | None = None) -> ControlLaw:
        """The law ``law`` with ``gain_set`` (None/"": its default); no state change.

        Raises:
            ControllerError: unknown law or gain set, or a malformed gain.
        """
        return law_from_config(self.settings, law, gain_set)

    def set_law(self, law: str, gain_set: str | None = None) -> None:
        """Use another law and/or gain set from the next sample (bumpless). Raises as :meth:`check_law`."""
        chosen = self.check_law(law, gain_set)
        self.native.apply(_control.Request.set_gains(native_gains(chosen)))
        self.law = chosen

    def set_friction_feedforward(self, enabled: bool) -> None:
        """Switch the joint-loss feed-forward on or off (bumpless)."""
        self.feedforward_enabled = bool(enabled)
        self.native.apply(_control.Request.set_feedforward(self.feedforward_enabled))

    def set_follow_target(self, position, velocity, received_ns: int) -> None:
        """Store the newest streamed setpoint (position, optional velocity) for ``follow``;
        ``received_ns`` is the measured-sample clock at its arrival.

        Raises:
            ControllerError: a non-finite or malformed setpoint.
        """
        q, v = follow_vectors(position, velocity)
        self.native.apply(
            _control.Request.set_follow_target(q.tolist(), v.tolist(), int(received_ns))
        )

    def stop(self, reason: str) -> None:
        """Stop commanding now; restart from the state at the next good sample."""
        self.native.stop(reason)
        self._setpoint_valid = False

    # ---------------------------------------------------------------- the cycle
    def step(self, sample) -> np.ndarray | None:
        """One control cycle (as ControllerCore.step): ``sample`` has ``stamp_ns``,
        ``position`` (3,), ``velocity`` (3,), ``operating_state`` and optionally
        ``tick_time_ns`` (then the trajectory clock); returns the effort (3,) or None.
        """
        position = np.asarray(sample.position, dtype=float)
        velocity = np.asarray(sample.velocity, dtype=float)
        self._setpoint_valid = False
        if position.shape != (3,) or velocity.shape != (3,):
            # The native sample holds exactly 3 + 3 values: a malformed one stops here.
            self.stop("non-finite or malformed measurement")
            self._report(
                "error",
                "bad_sample",
                f"measurement not usable (position {position.tolist()}, velocity "
                f"{velocity.tolist()}): not commanding",
            )
            return None
        stamp = int(sample.stamp_ns)
        clock = getattr(sample, "tick_time_ns", None)
        result = self.native.step_values(
            stamp,
            stamp if clock is None else int(clock),
            position,
            velocity,
            operating_state_code(sample.operating_state),
        )
        self._drain_reports()
        return result.effort if result.commanding else None


# -------------------------------------------------------------------------------- in the core
#: SegmentCode of the native StepResult (and of the core's sample records) -> Python's
#: ``ControllerCore.segment`` (code 4 is the trajectory's own name).
SEGMENT_NAMES: tuple[str, ...] = (
    "",
    "gravity",
    "follow",
    "move",
    "",
    "stop then hold",
    "stop",
    "hold",
    "fade to zero",
)
SEGMENT_TRAJECTORY = 4

#: ``send(request, check_only) -> (ok, message)``: a native controller request to the core.
Sender = Callable[[Any, bool], "tuple[bool, str]"]


class InCoreController:
    """The controller that runs inside the driver's real-time core (the combined arrangement),
    behind ControllerCore's request interface.

    Requests are checked here as :class:`NativeController` checks them (mode names, gain sets,
    whole trajectories: Python, not real-time), then sent to the core, which checks a start-up
    move against its newest measurement and applies the request between two samples; its
    refusal is raised here. The local :class:`NativeController` is never stepped: it gives the
    initial values the core is built with (:meth:`core_arguments`) and does the checks.

    Args (keyword-only):
        send: ``send(request, check_only) -> (ok, message)``, e.g. ``DriverNode.control``.
        follow: ``follow(position, velocity) -> bool``, the core's follow-target ring.
        other arguments: as :class:`NativeController`.
    """

    def __init__(self, *, send: Sender, follow: Callable[[Any, Any], bool], **kwargs: Any):
        self._local = NativeController(**kwargs)
        self.coupling_role = self._local.coupling_role
        self._send = send
        self._follow = follow
        self.mode = self._local.mode
        self.law = self._local.law
        self.feedforward_enabled = self._local.feedforward_enabled
        self.trajectory = self._local.trajectory
        self.trajectory_error = self._local.trajectory_error
        self.model = self._local.model
        self.settings = self._local.settings
        #: Updated by :meth:`observe` from the core's sample records.
        self.commanding = False
        self.saturations = 0
        self.segment = ""

    def core_arguments(self, _settings: Any = None) -> tuple:
        """``(model, controller_config, mode, gains, feedforward, trajectory)``: what
        ``DriverNode.attach_controller``'s factory returns to build the core with."""
        local = self._local
        trajectory = None if self.trajectory is None else native_trajectory(self.trajectory)
        return (
            local._native_model,
            local.native_config,
            native_mode(self.mode),
            native_gains(self.law),
            self.feedforward_enabled,
            trajectory,
        )

    def segment_name(self, code: int) -> str:
        """Python's segment string of a native SegmentCode."""
        if code == SEGMENT_TRAJECTORY:
            return "" if self.trajectory is None else self.trajectory.name
        return SEGMENT_NAMES[code] if 0 <= code < len(SEGMENT_NAMES) else ""

    def observe(self, batch: Any) -> None:
        """Follow the core's controller through its sample records (a ``SampleBatch``)."""
        if len(batch):
            self.commanding = bool(batch.commanding[-1])
            self.segment = self.segment_name(int(batch.segment[-1]))

    def _request(self, request: Any, *, check_only: bool = False) -> None:
        ok, message = self._send(request, check_only)
        if not ok:
            raise TrajectoryRefused(message)

    # ---------------------------------------------------------------- the requests
    def prepare_trajectory(self, name: str, omega: float | None = None) -> PreparedTrajectory:
        """As :meth:`NativeController.prepare_trajectory` (no state change)."""
        return self._local.prepare_trajectory(name, omega)

    def check_law(self, law: str, gain_set: str | None = None) -> ControlLaw:
        return self._local.check_law(law, gain_set)

    def check_mode(self, mode: str, trajectory: PreparedTrajectory | None = None) -> None:
        """Raise what :meth:`set_mode` would raise; the start-up move is checked by the core
        from its newest measurement.

        Raises:
            ControllerError: unknown mode.
            TrajectoryRefused: track with no trajectory, or a start-up move the core refuses.
        """
        self._local.check_mode(mode) if mode == "couple" else native_mode(mode)
        if mode != "track":
            return
        prepared = trajectory if trajectory is not None else self.trajectory
        if prepared is None:
            raise TrajectoryRefused(
                self.trajectory_error or "no trajectory accepted: set one first"
            )
        if trajectory is not None:
            self._request(
                _control.Request.set_trajectory(native_trajectory(trajectory)), check_only=True
            )
        else:
            self._request(_control.Request.set_mode(native_mode("track")), check_only=True)

    def set_mode(self, mode: str) -> None:
        self.check_mode(mode)
        self._request(_control.Request.set_mode(native_mode(mode)))
        self.mode = mode

    def set_trajectory(self, prepared: PreparedTrajectory) -> None:
        self._request(_control.Request.set_trajectory(native_trajectory(prepared)))
        self.trajectory = prepared
        self.trajectory_error = None

    def set_law(self, law: str, gain_set: str | None = None) -> None:
        chosen = self.check_law(law, gain_set)
        self._request(_control.Request.set_gains(native_gains(chosen)))
        self.law = chosen

    def set_friction_feedforward(self, enabled: bool) -> None:
        self._request(_control.Request.set_feedforward(bool(enabled)))
        self.feedforward_enabled = bool(enabled)

    def set_follow_target(self, position, velocity, received_ns: int) -> None:
        """The newest streamed setpoint for ``follow`` (the core stamps it with its clock).

        Raises:
            ControllerError: a non-finite or malformed setpoint, or a full follow ring.
        """
        q, v = follow_vectors(position, velocity)
        if not self._follow(tuple(q.tolist()), tuple(v.tolist())):
            raise ControllerError("the core's follow-target queue is full: setpoint dropped")

    def set_authority(self, authority: float, ramp_time: float = -1.0) -> None:
        """Ramp the coupling authority to ``authority`` over ``ramp_time`` s (< 0: the
        configured ramp).

        Raises:
            TrajectoryRefused: the core refused it (out of [0, 1], a bad ramp), with its reason.
        """
        self._request(_control.Request.set_authority(float(authority), float(ramp_time)))

    def stop(self, reason: str) -> None:
        self._request(_control.Request.stop(reason[:63]))
