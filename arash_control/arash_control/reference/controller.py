"""ORACLE: the Python twin of the native controller's 1 kHz rules (arash_driver/native/control/controller.cpp).

Not what the console runs (that is :mod:`arash_control.control.controller`, the native controller) and
imported by no node: the tests compare the native controller with it sample by sample
(test/native/test_controller_core.py, test_native_controller.py, test_native_trajectories.py),
and the closed-loop tools may run it beside the native one (:mod:`arash_control.reference.engines`).

Controller core of the console: modes, bumpless transfer, start-up moves, limit checks. No rclpy.

:class:`ControllerCore` turns one measured sample (stamp, position, velocity, operating state)
into one joint effort (or ``None``: not commanding). The node (``controller_node``) and the
closed-loop simulation (``simulate``) drive it the same way.

Modes (:data:`MODES`):

* ``disabled``: no commands;
* ``gravity``: ``g(q)`` of the model plus (when the feed-forward is on) the joint-loss
  feed-forward on the measured state (``friction_feedforward.gravity_mode`` of the config);
* ``hold``: brake smoothly to rest from the state at entry and hold that pose;
* ``track``: a quintic move from the console's state to the trajectory's start state, then the
  trajectory (checked against the limits before it is accepted);
* ``follow``: follow streamed setpoints (:meth:`ControllerCore.set_follow_target`) through a
  rate-limited reference filter; a stale or missing stream holds (the reason is reported).

Bumpless transfer: a change of mode, law, gain set, trajectory or feed-forward starts the new
activity from the console's current state and cross-fades the efforts of the old and the new one
over ``crossfade_time`` (``smoothstep``); starting to command (enable, after a bad sample) fades
in from zero over the shorter ``enable_fade_time`` (so the instrument does not drop while the
effort builds up), ``disabled`` fades out to zero and then stops commanding.

The console must be ``ENABLED`` (its operating state) for the core to command: before that
nothing runs ahead (a trajectory starts when the console becomes enabled, from where it is).

Coulomb adaptation (``friction_feedforward.coulomb_adaptation``; docs/control.md): in the law's
activities (hold, track, follow) with the feed-forward on, a reversal of the desired velocity of
a joint with ``Fc > 0`` and ``Ki > 0`` opens a window; at its end the integral's effort, its
line over the last ``slope_span`` s taken back to the reversal, has stepped by twice the Coulomb
mismatch, and ``gain`` of that moves from the integral into :attr:`ControllerCore.coulomb_correction`
(added to the feed-forward's ``Fc``) so that the effort does not change (only while no
cross-fade runs). The correction belongs to the console: it outlives activities.

Every effort is clipped to the rated limits of ``config/console.yaml``.
Errors: :class:`ControllerError` (bad request), :class:`TrajectoryRefused` (limits).
"""

from __future__ import annotations

import math

import numpy as np

from arash_dynamics.config import (
    ConsoleConfig,
    JOINT_NAMES,
)
from arash_dynamics.model import ConsoleModel
from arash_dynamics.operating_state import STATE_ENABLED

from ..control.laws import (
    ControlLaw,
)
from ..control.trajectories import (
    Sequence,
    Trajectory,
    TrajectoryError,
    TrajectorySample,
    plan_move,
    stop_and_hold,
)

from ..control.controller_config import (
    MODES,
    ControllerError,
    ControllerSettings,
    PreparedTrajectory,
    Reporter,
    Sample,
    TrajectoryRefused,
    check_trajectory,
    full_losses,
    law_from_config,
    position_offset,
    prepare_trajectory,
)


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class _Activity:
    """One running mode: its reference, its law and its integral state."""

    name = ""

    def __init__(self, core: "ControllerCore", law: ControlLaw | None):
        self.core = core
        self.law = law
        self.integral = np.zeros(3)
        self.setpoint: TrajectorySample | None = None
        self.segment = self.name  # what the reference is playing (e.g. "move", "tracking", "hold")
        # Coulomb adaptation, per joint: the desired velocity's last sign (0: none yet) and the
        # integral's effort at its last sample; the window after a reversal (start, that effort).
        self.reversal_sign = np.zeros(3)
        self.reversal_effort = np.zeros(3)
        self.window_open = [False, False, False]
        self.window_start = np.zeros(3)
        self.window_effort = np.zeros(3)
        self.slope_open = [False, False, False]  # the window's last slope_span s: its start
        self.slope_start = np.zeros(3)
        self.slope_effort = np.zeros(3)

    def reference(self, t: float, sample) -> TrajectorySample | None:
        raise NotImplementedError

    def effort(self, t: float, dt: float, sample, M, C, g) -> np.ndarray:
        ref = self.reference(t, sample)
        self.setpoint = ref
        law = self.law
        assert law is not None and ref is not None
        if dt > 0.0 and law.ki.any():
            self.integral = np.clip(
                self.integral + (ref.q - sample.position) * dt,
                -law.integral_limit,
                law.integral_limit,
            )
        ff = self.core._feedforward
        if ff is not None and self.core._adapts.any():
            self._adapt_coulomb(t, ref, M, ff.velocity_epsilon)
        tau = law.effort(M, C, g, sample.position, sample.velocity, ref, self.integral)
        if ff is None:
            return tau
        smooth_sign = np.tanh(ref.qd / ff.velocity_epsilon)
        return tau + ff.effort(ref.q, ref.qd) + self.core.coulomb_correction * smooth_sign

    def _adapt_coulomb(self, t: float, ref: TrajectorySample, M, epsilon: np.ndarray) -> None:
        """Learn the Coulomb mismatch from the integral at reversals (ControllerCore docstring)."""
        core = self.core
        law = self.law
        settings = core.settings.coulomb_adaptation
        alone = core._active is self  # no cross-fade: a transfer is exactly bumpless
        u_int = law.integral_effort(M, self.integral)
        for j in range(3):
            if not (core._adapts[j] and law.ki[j] > 0):
                continue
            threshold = settings.sign_speed * epsilon[j]
            v = ref.qd[j]
            sign = 1.0 if v >= threshold else (-1.0 if v <= -threshold else 0.0)
            if sign == 0.0:
                self.window_open[j] = False  # back inside the band: not one clean reversal
                continue
            if self.reversal_sign[j] != 0.0 and sign != self.reversal_sign[j]:
                self.window_open[j] = True
                self.slope_open[j] = False
                self.window_start[j] = t
                self.window_effort[j] = self.reversal_effort[j]
            elif self.window_open[j] and t - self.window_start[j] >= settings.window:
                self.window_open[j] = False
                if alone and self.slope_open[j] and t > self.slope_start[j]:
                    # The integral's line over the window's end, back at the reversal, less its
                    # value there: the step (a slow term's trend is not read as the step).
                    slope = (u_int[j] - self.slope_effort[j]) / (t - self.slope_start[j])
                    at_reversal = u_int[j] - slope * (t - self.window_start[j])
                    moved = core._learn_coulomb(j, sign, at_reversal - self.window_effort[j])
                    change = np.zeros(3)
                    change[j] = -sign * moved
                    self.integral = np.clip(
                        self.integral + law.integral_change(M, change),
                        -law.integral_limit,
                        law.integral_limit,
                    )
                    u_int = law.integral_effort(M, self.integral)
            elif (
                self.window_open[j]
                and not self.slope_open[j]
                and t - self.window_start[j] >= settings.window - settings.slope_span
            ):
                self.slope_open[j] = True
                self.slope_start[j] = t
                self.slope_effort[j] = u_int[j]
            self.reversal_sign[j] = sign
            self.reversal_effort[j] = u_int[j]


class _Gravity(_Activity):
    name = "gravity"

    def __init__(self, core, law):
        super().__init__(core, law)
        self.segment = "gravity"

    def effort(self, t, dt, sample, M, C, g) -> np.ndarray:
        self.setpoint = None
        ff = self.core._gravity_feedforward
        return g if ff is None else g + ff.effort(sample.position, sample.velocity)


class _Planned(_Activity):
    """An activity that plays a trajectory from its entry time (hold, track)."""

    def __init__(self, core, law, plan: Trajectory, name: str, t0: float):
        super().__init__(core, law)
        self.plan = plan
        self.name = self.segment = name
        self.t0 = t0

    def reference(self, t, sample) -> TrajectorySample:
        plan = self.plan
        if isinstance(plan, Sequence):
            index, local = plan.segment_at(t - self.t0)
            self.segment = plan.segments[index].name
            return plan.segments[index].sample(local)
        return plan.sample(t - self.t0)


class _Follow(_Activity):
    """Rate-limited critically damped 2nd-order filter towards the streamed target; holds when stale."""

    name = "follow"

    def __init__(self, core, law, start: TrajectorySample, t0: float):
        super().__init__(core, law)
        self.r = start.q.copy()
        self.rd = start.qd.copy()
        self.last_t = t0
        self.hold: Trajectory | None = None
        self.hold_t0 = t0

    def reference(self, t, sample) -> TrajectorySample:
        core = self.core
        dt = max(t - self.last_t, 0.0)
        self.last_t = t
        target = core._follow_target
        stale = (
            target is None or (sample.stamp_ns - target[2]) * 1e-9 > core.settings.follow_timeout
        )
        if stale:
            if self.hold is None:
                state = TrajectorySample(self.r, self.rd, np.zeros(3))
                self.hold = stop_and_hold(
                    state,
                    deceleration=core.settings.hold_deceleration,
                    min_duration=core.settings.hold_min_duration,
                )
                self.hold_t0 = t
                core._report(
                    "warn",
                    "follow_stale",
                    "follow: servo_jp stream "
                    + (
                        "missing"
                        if target is None
                        else f"stale ({(sample.stamp_ns - target[2]) * 1e-9:.3f} s old)"
                    )
                    + ": holding",
                )
            ref = self.hold.sample(t - self.hold_t0)
            self.r, self.rd = ref.q, ref.qd
            return ref
        if self.hold is not None:
            self.hold = None
            core._report("info", "follow_resumed", "follow: servo_jp stream resumed")
        goal = np.clip(target[0], core._follow_lower, core._follow_upper)
        goal_v = target[1]
        w = core._follow_omega
        acc = np.clip(
            w * w * (goal - self.r) + 2.0 * w * (goal_v - self.rd),
            -core._follow_acc,
            core._follow_acc,
        )
        self.rd = np.clip(self.rd + acc * dt, -core._follow_speed, core._follow_speed)
        self.r = self.r + self.rd * dt
        return TrajectorySample(self.r.copy(), self.rd.copy(), acc)


class _Blend:
    """The efforts of ``old`` fading out and ``new`` fading in over ``duration`` from ``t0``.

    ``old`` is None for a fade-in from zero; ``new`` is None for a fade-out to zero.
    """

    def __init__(self, old, new, t0: float, duration: float):
        self.old, self.new, self.t0, self.duration = old, new, t0, duration

    @property
    def setpoint(self):
        return None if self.new is None else self.new.setpoint

    @property
    def segment(self) -> str:
        return "fade to zero" if self.new is None else self.new.segment

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    def effort(self, t, dt, sample, M, C, g) -> np.ndarray:
        a = _smoothstep((t - self.t0) / self.duration)
        new = self.new.effort(t, dt, sample, M, C, g) if self.new is not None else 0.0
        old = self.old.effort(t, dt, sample, M, C, g) if self.old is not None else 0.0
        return a * new + (1.0 - a) * old


class ControllerCore:
    """Modes, laws and trajectories of one console, one sample at a time (module docstring).

    Not thread-safe: the node calls it under one lock. Construction loads and checks the
    default trajectory (about 0.1 s of computation).

    Args (keyword-only):
        model: the controller's model (e.g. ``ConsoleModel.load("cad")``).
        settings: ``config/control.yaml`` (default: load it).
        console: ``config/console.yaml`` (default: load it): rated effort and speed limits.
        mode, law, gain_set, trajectory, trajectory_omega, friction_feedforward: the initial
            choices (default: the config's). An initial trajectory that is refused leaves the
            core in the config's ``fallback_mode`` (reported), a track request then fails.
        report: ``report(level, key, text)`` for events (default: discard).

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
    ):
        self.settings = settings or ControllerSettings.load()
        self.console = console or ConsoleConfig.load()
        self.model = model
        # prepare_trajectory may run on another thread than step (the node's parameter
        # callback): it checks with its own copy of the model (Pinocchio data is not shared).
        self._check_model = model.copy()
        self._report_fn = report
        s = self.settings
        self.effort_limit = self.console.effort_limit.copy()
        self.velocity_limit = self.console.velocity_limit.copy()
        self.lower = model.workspace_lower.copy()
        self.upper = model.workspace_upper.copy()
        self.position_offset = position_offset(s, self.console)
        losses = model.joint_losses
        self._losses_full = full_losses(s, losses)
        self._ff_config = s.joint_loss_feedforward(losses)
        self._gravity_ff_config = s.joint_loss_feedforward(losses, gravity_mode=True)
        # The learned Coulomb correction [N m, N m, N], added to the track feed-forward's Fc.
        self.coulomb_correction = np.zeros(3)
        adaptation = s.coulomb_adaptation
        self._coulomb_limit = adaptation.limit * self._ff_config.coulomb
        self._adapts = (
            self._ff_config.coulomb > 0 if adaptation.enabled else np.zeros(3, dtype=bool)
        )
        self._follow_omega = 2.0 * math.pi * s.follow_frequency
        self._follow_speed = s.follow_velocity_fraction * self.velocity_limit
        self._follow_acc = s.follow_acceleration
        self._follow_lower = self.lower + s.follow_margin
        self._follow_upper = self.upper - s.follow_margin
        self._follow_target: tuple[np.ndarray, np.ndarray, int] | None = None
        self.law: ControlLaw = self.check_law(law or s.default_law, gain_set)
        self.feedforward_enabled = (
            s.feedforward_enabled if friction_feedforward is None else bool(friction_feedforward)
        )
        self._apply_feedforward_choice()
        requested_mode = mode if mode is not None else s.default_mode
        self._validate_mode(requested_mode)
        self.mode = requested_mode
        self.trajectory: PreparedTrajectory | None = None
        self.trajectory_error: str | None = None
        try:
            self.trajectory = self.prepare_trajectory(
                trajectory or s.default_trajectory, trajectory_omega
            )
        except TrajectoryRefused as exc:
            self.trajectory_error = str(exc)
            self._report("error", "refused", str(exc))
            if self.mode == "track":
                self._report(
                    "error",
                    "refused_fallback",
                    f"staying in {s.fallback_mode} mode instead of track",
                )
                self.mode = s.fallback_mode
        self._active = None  # _Activity or _Blend
        self._restart = True  # (re)enter the mode at the next good sample
        self._last_stamp: int | None = None
        self._epoch: int | None = (
            None  # first clock value: times are kept relative to it (float precision)
        )
        self._last_clock: int | None = None  # trajectory clock of the previous sample [ns] (step)
        self._last_sample = None
        self.setpoint: TrajectorySample | None = None
        self.segment = ""  # what the reference plays now ("move", "tracking", ...)
        self.commanding = False
        self.status = "waiting for the first sample"
        self.saturations = 0

    # ---------------------------------------------------------------- requests
    def _report(self, level: str, key: str, text: str) -> None:
        if self._report_fn is not None:
            self._report_fn(level, key, text)

    @staticmethod
    def _validate_mode(mode: str) -> None:
        if mode not in MODES:
            raise ControllerError(f"unknown mode {mode!r}: use one of {', '.join(MODES)}")

    def _learn_coulomb(self, joint: int, sign: float, integral_change: float) -> float:
        """Take ``gain`` of the Coulomb mismatch that the integral's change over a reversal's
        window shows (``sign`` of the desired velocity after it); returns the change of the
        correction (after the limit) [N m or N]."""
        settings = self.settings.coulomb_adaptation
        old = self.coulomb_correction[joint]
        limit = self._coulomb_limit[joint]
        new = min(max(old + settings.gain * sign * integral_change / 2.0, -limit), limit)
        self.coulomb_correction[joint] = new
        unit = "N" if joint == 2 else "N m"
        base = self._ff_config.coulomb[joint]
        self._report(
            "info",
            "coulomb_learned",
            f"Coulomb friction of {JOINT_NAMES[joint]}: {base + new:.4g} {unit} "
            f"({100.0 * new / base:+.1f} % of the model's) after a reversal",
        )
        return new - old

    def _apply_feedforward_choice(self) -> None:
        self._feedforward = self._ff_config if self.feedforward_enabled else None
        self._gravity_feedforward = self._gravity_ff_config if self.feedforward_enabled else None

    def prepare_trajectory(self, name: str, omega: float | None = None) -> PreparedTrajectory:
        """Load a named trajectory and check it against the limits (no state change).

        Thread-safe with respect to :meth:`step` (own model copy); about 0.1 s for a 12.6 s period.

        Raises:
            ControllerError: unknown name or bad parameter.
            TrajectoryRefused: it breaks a limit (the message says which, where and when).
        """
        return prepare_trajectory(
            name,
            omega,
            model=self._check_model,
            settings=self.settings,
            losses=self._losses_full,
            effort_limit=self.effort_limit,
            velocity_limit=self.velocity_limit,
        )

    def set_trajectory(self, prepared: PreparedTrajectory) -> None:
        """Use an already checked trajectory; in track mode it starts (bumpless) at the next sample."""
        self.trajectory = prepared
        self.trajectory_error = None
        if self.mode == "track":
            self._restart_from_current()

    def check_mode(self, mode: str, trajectory: PreparedTrajectory | None = None) -> None:
        """Raise what :meth:`set_mode` would raise for ``mode`` (with ``trajectory`` instead of
        the current one, if given); no state change.

        Raises:
            ControllerError: unknown mode.
            TrajectoryRefused: ``track`` with a refused trajectory, or a move from the last
                measured state to its start that breaks a limit.
        """
        self._validate_mode(mode)
        if mode != "track":
            return
        prepared = trajectory if trajectory is not None else self.trajectory
        if prepared is None:
            raise TrajectoryRefused(
                self.trajectory_error or "no trajectory accepted: set one first"
            )
        if self._last_sample is not None and self._last_sample.operating_state == STATE_ENABLED:
            self._plan_track(
                self._state_of(self._last_sample), prepared
            )  # raises if the move breaks a limit

    def set_mode(self, mode: str) -> None:
        """Switch mode at the next sample (bumpless). Raises as :meth:`check_mode`."""
        self.check_mode(mode)
        if mode != self.mode:
            self.mode = mode
            self._restart_from_current()

    def check_law(self, law: str, gain_set: str | None = None) -> ControlLaw:
        """The law ``law`` with ``gain_set`` (None/"": its default); no state change.

        Raises:
            ControllerError: unknown law or gain set, or a malformed gain.
        """
        return law_from_config(self.settings, law, gain_set)

    def set_law(self, law: str, gain_set: str | None = None) -> None:
        """Use another law and/or gain set from the next sample (bumpless). Raises as :meth:`check_law`."""
        self.law = self.check_law(law, gain_set)
        if self.mode in ("hold", "track", "follow"):
            self._restart_from_current()

    def set_friction_feedforward(self, enabled: bool) -> None:
        """Switch the joint-loss feed-forward on or off (bumpless)."""
        if bool(enabled) != self.feedforward_enabled:
            self.feedforward_enabled = bool(enabled)
            self._apply_feedforward_choice()
            if self.mode != "disabled":
                self._restart_from_current()

    def set_follow_target(self, position, velocity, received_ns: int) -> None:
        """Store the newest streamed setpoint (position, optional velocity) for ``follow``.

        ``received_ns`` is the measured-sample clock at its arrival (its age is judged on that
        clock). Raises ControllerError for a non-finite or malformed setpoint.
        """
        q = np.asarray(position, dtype=float)
        v = np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float)
        if (
            q.shape != (3,)
            or v.shape != (3,)
            or not (np.isfinite(q).all() and np.isfinite(v).all())
        ):
            raise ControllerError(
                f"follow setpoint must be 3 finite positions (and velocities), got {q!r}, {v!r}"
            )
        self._follow_target = (q.copy(), v.copy(), int(received_ns))

    def stop(self, reason: str) -> None:
        """Stop commanding now (e.g. a malformed measurement); restart from the state at the next good sample."""
        self._active = None
        self._restart = True
        self.commanding = False
        self.setpoint = None
        self.status = f"not commanding: {reason}"

    def _restart_from_current(self) -> None:
        self._restart = True

    # ---------------------------------------------------------------- activities
    @staticmethod
    def _state_of(sample) -> TrajectorySample:
        return TrajectorySample(
            np.array(sample.position, dtype=float),
            np.array(sample.velocity, dtype=float),
            np.zeros(3),
        )

    def _plan_track(
        self, state: TrajectorySample, prepared: PreparedTrajectory | None = None
    ) -> Trajectory:
        """Move from ``state`` to the trajectory's start, then the trajectory (then brake, if it ends).

        Raises:
            TrajectoryRefused: the state is outside the workspace, or the move breaks a limit.
        """
        prepared = prepared if prepared is not None else self.trajectory
        assert prepared is not None
        s = self.settings
        traj = prepared.trajectory
        if np.any(state.q < self.lower) or np.any(state.q > self.upper):
            raise TrajectoryRefused(
                f"the console at q = {np.round(state.q, 5).tolist()} is outside the workspace "
                f"[{self.lower.tolist()}, {self.upper.tolist()}]: no trajectory starts from there"
            )
        try:
            move = plan_move(
                state,
                traj.start,
                velocity_limit=s.move_velocity_fraction * self.velocity_limit,
                acceleration_limit=s.move_acceleration,
                min_duration=s.move_min_duration,
            )
        except TrajectoryError as exc:
            raise TrajectoryRefused(
                f"no start-up move to trajectory {prepared.name!r}: {exc}"
            ) from exc
        check_trajectory(
            move,
            model=self.model,
            losses=self._losses_full,
            lower=self.lower,
            upper=self.upper,
            velocity_limit=self.velocity_limit,
            effort_limit=s.check_effort_fraction * self.effort_limit,
            sample_period=move.duration / 24.0,
            max_horizon=move.duration,
            what=f"start-up move to trajectory {prepared.name!r}",
        )
        segments: list[Trajectory] = [move, traj]
        if math.isfinite(traj.duration):
            segments.append(
                stop_and_hold(
                    traj.end, deceleration=s.hold_deceleration, min_duration=s.hold_min_duration
                )
            )
        return Sequence(segments, tolerance=1e-7, name=f"move then {prepared.name}")

    def _enter(self, mode: str, sample, t: float):
        """A new activity for ``mode`` starting from ``sample`` (None for disabled)."""
        s = self.settings
        if mode == "disabled":
            return None
        if mode == "gravity":
            return _Gravity(self, None)
        state = self._state_of(sample)
        if mode == "track":
            try:
                return _Planned(self, self.law, self._plan_track(state), "track", t)
            except TrajectoryRefused as exc:
                self._report("error", "refused", f"{exc}; falling back to {s.fallback_mode}")
                self.mode = s.fallback_mode
                return self._enter(s.fallback_mode, sample, t)
        if mode == "follow":
            return _Follow(self, self.law, state, t)
        plan = stop_and_hold(
            state, deceleration=s.hold_deceleration, min_duration=s.hold_min_duration
        )
        return _Planned(self, self.law, plan, "hold", t)

    # ---------------------------------------------------------------- the cycle
    def step(self, sample) -> np.ndarray | None:
        """One control cycle for ``sample`` (attributes ``stamp_ns``, ``position`` (3,),
        ``velocity`` (3,), ``operating_state``, optionally ``tick_time_ns``, the driver's
        tick-counted time, which then drives the trajectory; see ``MeasuredSample``); returns the
        effort (3,) or None (not commanding).

        A sample that is not newer than the previous one, or has a NaN/inf, is not used (None);
        a non-finite one also stops commanding until the next good sample (restart, fade-in).
        """
        stamp = int(sample.stamp_ns)
        position = sample.position
        velocity = sample.velocity
        if (
            len(position) != 3
            or len(velocity) != 3
            or not (np.isfinite(position).all() and np.isfinite(velocity).all())
        ):
            self.stop("non-finite or malformed measurement")
            self._report(
                "error",
                "bad_sample",
                f"measurement not usable (position {list(position)}, velocity {list(velocity)}): not commanding",
            )
            return None
        last = self._last_stamp
        if last is not None and stamp <= last:
            self._report(
                "warn",
                "stale_sample",
                f"measurement stamp {stamp} is not newer than {last}: skipped",
            )
            return None
        gap = 0.0 if last is None else (stamp - last) * 1e-9
        # Trajectory time: the board's tick count where the sample has one (in-process driver),
        # else the stamp. They agree on a board; an emulator stall pauses only the former.
        clock = getattr(sample, "tick_time_ns", None)
        clock = stamp if clock is None else int(clock)
        # From here on the centre of the count (position_estimate).
        sample = Sample(
            stamp,
            np.asarray(position, dtype=float) + self.position_offset,
            np.asarray(velocity, dtype=float),
            sample.operating_state,
        )
        position = sample.position
        self._last_stamp = stamp
        self._last_sample = sample
        if self._epoch is None:
            self._epoch = clock
        last_clock, self._last_clock = self._last_clock, clock
        dt = 0.0 if last_clock is None else max(0.0, (clock - last_clock) * 1e-9)
        t = (clock - self._epoch) * 1e-9
        if sample.operating_state != STATE_ENABLED:
            if self.commanding or self._active is not None:
                self._report(
                    "info", "not_enabled", f"console {sample.operating_state}: not commanding"
                )
            self.stop(f"console {sample.operating_state}")
            return None
        if gap > self.settings.max_sample_gap:
            self._report(
                "warn",
                "gap",
                f"{gap:.3f} s without a measurement: restarting {self.mode} from the console's state",
            )
            self.stop("measurement gap")
        if self._restart:
            self._restart = False
            new = self._enter(self.mode, sample, t)
            old = self._active
            if old is None and new is None:
                self.commanding = False
                self.setpoint = None
                self.status = "disabled"
                return None
            # From not commanding (enable, after a bad sample) the fade is short: with the
            # amplifiers just on, a slow fade-in would let the instrument drop (a frictionless d
            # axis reaches the speed limit in ~13 ms); between two commanding modes it is long.
            fade = (
                self.settings.crossfade_time if old is not None else self.settings.enable_fade_time
            )
            self._active = _Blend(old, new, t, fade)
            self.status = f"{self.mode}: entering"
            dt = 0.0
        active = self._active
        if active is None:
            return None
        M, C, g = self.model.dynamics_terms(position, velocity)
        effort = active.effort(t, dt, sample, M, C, g)
        if isinstance(active, _Blend) and active.done(t):
            self._active = active.new
            self.status = self.mode
            if active.new is None:
                self.commanding = False
                self.setpoint = None
                return None
        self.setpoint = self._active.setpoint if self._active is not None else None
        self.segment = self._active.segment if self._active is not None else ""
        limit = self.effort_limit
        if np.any(np.abs(effort) > limit):
            self.saturations += 1
            self._report(
                "warn",
                "saturated",
                f"effort {np.round(effort, 4).tolist()} clipped to the limits {limit.tolist()}",
            )
            effort = np.clip(effort, -limit, limit)
        self.commanding = True
        return effort
