"""ORACLE: the dual-user coupling law, the Python twin of the native controller's mode ``couple``
(arash_driver/native/control/controller.cpp). No node imports it; its configuration is
:class:`arash_control.training.coupling.CouplingConfig`. No rclpy.

Two consoles, the trainer's and the trainee's, each run this law in its own core at 1 kHz toward
the other's latest measured state (the *peer*). With the authority ``a`` in [0, 1] (1: the trainer
leads) and the weights ``w_trainer = 1 - a``, ``w_trainee = a``, console ``i`` with peer ``j``
applies (SI units, joint order ``[phi, psi, d]``; efforts N m, N m, N)::

    driven_i = K (q_j - q_i) + B (qd_j - qd_i) + f_v Fv qd_j + f_c Fc tanh(qd_j / v_eps)
    tau_i    = g(q_i) + f_v Fv (1 - w_i) qd_i + f_e Ke q_i + w_i * clip(driven_i, +-force_limit)

``driven_i`` is everything the peer's state drives, per unit weight: the spring-damper toward it
and the follower's friction fed forward on its velocity (viscous and Coulomb). Order of
operations: clipped per joint first, then weighted, so whatever the peer says the largest
coupling effort on console ``i`` is ``w_i * force_limit``. With the feed-forward off,
``driven_i`` is the spring-damper alone and the own-velocity and elasticity terms are absent.
The viscous terms together are ``f_v Fv qd_v`` on the virtual instrument's velocity
``qd_v = a qd_trainer + (1 - a) qd_trainee``. ``K``, ``B``, ``force_limit``
are diagonal (one number per joint) from ``config/training.yaml`` ``coupling``; ``Fv, Fc, Ke`` are
the controller model's ``joint_losses`` (``config/mechanism.yaml``), ``f_v, f_c, f_e`` and
``v_eps`` are the ``coupling.feedforward`` block's own (not ``control.yaml``'s). ``q_i, qd_i`` are
console ``i``'s own sample (counts-quantised position, the driver's filtered velocity) and
``q_j, qd_j`` the peer's latest sample, as old as the transport made it; a peer state no console
can be in (:func:`peer_problem`: non-finite, beyond the rated speed, stamped in the future) is
never used: the native controller keeps the last valid one. The native controller
clips the final ``tau_i`` to the rated efforts of ``config/console.yaml`` like every mode; this
oracle does not (so that a test can see how far inside the limits the law stays).

This is the dominance-factor scheme of dual-user shared control (Khademian and Hashtrudi-Zaad,
"Dual-user teleoperation systems: new multilateral shared control architecture and kinesthetic
performance measures", IEEE/ASME Trans. Mechatronics 17(5), 2012: the dominance factor ``alpha``
weights what each user feels of the other) for the training scheme of the seed paper's refs. 13
(Heidari, Motaharifar, Taghirad, ICROM 2019) and 14 (Motaharifar, Taghirad, MSSP 135, 2020, which
also adjusts the authority online), here in joint space between two identical consoles. Both
consoles are drawn toward the virtual instrument ``x_v = a x_trainer + (1 - a) x_trainee``:
``x_v - x_i = w_i (x_j - x_i)``, so (before the clip) ``w_i K (x_j - x_i) = K (x_v - x_i)``: each
console is impedance-controlled toward the virtual instrument with the full ``K, B``; the trainer
at ``a = 1`` feels nothing while the trainee is pulled along (docs/training.md, section coupling).

:class:`AuthorityRamp` is the run-time change of ``a``: a linear ramp over
``authority.ramp_time`` (no step in force). Errors: :class:`CouplingError` (a ValueError) names the
bad input; configuration errors are :class:`~arash_dynamics.config.ConfigError` naming the key.
"""

from __future__ import annotations


import numpy as np

from arash_dynamics.config import (
    check_number,
)
from arash_dynamics.model import ConsoleModel, joint_vector


from ..training.coupling import (
    ROLES,
    CouplingConfig,
    CouplingError,
    LossFeedForward,
    check_authority,
)


def weight(role: str, authority: float) -> float:
    """The coupling weight of console ``role``: ``1 - a`` for the trainer, ``a`` for the trainee.

    Raises:
        CouplingError: unknown role or an authority outside [0, 1].
    """
    a = check_authority(authority)
    if role == "trainer":
        return 1.0 - a
    if role == "trainee":
        return a
    raise CouplingError(f"role must be one of {', '.join(ROLES)}, got {role!r}")


def coupling_term(
    config: CouplingConfig, q, qd, q_peer, qd_peer, peer_feedforward=None
) -> np.ndarray:
    """``clip(K (q_peer - q) + B (qd_peer - qd) + peer_feedforward, +-force_limit)`` per joint,
    before the weight.

    Args:
        config: the coupling gains.
        q, qd: this console's position [rad, rad, m] and (filtered) velocity [rad/s, rad/s, m/s].
        q_peer, qd_peer: the peer console's latest sample (or the anchor), the same units.
        peer_feedforward: the feed-forward the peer's velocity drives (:func:`peer_feedforward`)
            [N m, N m, N], inside the clip; None: none.

    Returns:
        (3,) effort [N m, N m, N], each entry within ``[-force_limit_k, +force_limit_k]``.

    Raises:
        CouplingError: an argument is not 3 finite numbers (named).
    """
    q, qd, q_peer, qd_peer = _states(q=q, qd=qd, q_peer=q_peer, qd_peer=qd_peer)
    raw = config.stiffness * (q_peer - q) + config.damping * (qd_peer - qd)
    if peer_feedforward is not None:
        (driven,) = _states(peer_feedforward=peer_feedforward)
        raw = raw + driven
    return np.clip(raw, -config.force_limit, config.force_limit)


def peer_feedforward(model: ConsoleModel, feedforward: LossFeedForward, qd_peer) -> np.ndarray:
    """``f_v Fv qd_peer + f_c Fc tanh(qd_peer / v_eps)`` (3,): the follower's friction fed forward
    on the peer's velocity, per unit weight (it goes inside the clip of :func:`coupling_term`).

    Raises:
        CouplingError: ``qd_peer`` is not 3 finite numbers.
    """
    (qd_peer,) = _states(qd_peer=qd_peer)
    losses = model.joint_losses
    return feedforward.viscous * losses.viscous * qd_peer + (
        feedforward.coulomb * losses.coulomb * np.tanh(qd_peer / feedforward.velocity_epsilon)
    )


#: Why a peer state is not a console's (:func:`peer_problem`), as the native controller names it.
PEER_PROBLEMS: tuple[str, ...] = ("non_finite", "speed", "future")


def peer_problem(config: CouplingConfig, q_peer, qd_peer, peer_age: float, velocity_limit):
    """Why the peer state is not one a console can be in, or None (the native ``peer_problem``).

    In this order: ``"non_finite"`` (an entry of ``q_peer`` or ``qd_peer`` is not finite),
    ``"speed"`` (``|qd_peer_k| > velocity_limit_k`` on some joint: the driver's speed guard turns
    a console off there), ``"future"`` (``peer_age < -peer_future_tolerance``: stamped after the
    console's own sample by more than the tolerance; a future stamp would keep a silent peer
    fresh for as long as it is ahead).

    Args:
        config: the coupling configuration (its ``peer_future_tolerance``).
        q_peer, qd_peer: the peer's state [rad, rad, m], [rad/s, rad/s, m/s] (any values).
        peer_age: this console's sample stamp minus the peer's [s].
        velocity_limit: (3,) the console's rated speed [rad/s, rad/s, m/s] (console.yaml).
    """
    q_peer = np.asarray(q_peer, dtype=float)
    qd_peer = np.asarray(qd_peer, dtype=float)
    if not (np.all(np.isfinite(q_peer)) and np.all(np.isfinite(qd_peer))):
        return "non_finite"
    if not np.all(np.abs(qd_peer) <= np.asarray(velocity_limit, dtype=float)):
        return "speed"
    if peer_age < -config.peer_future_tolerance:
        return "future"
    return None


def virtual_instrument(authority: float, q_trainer, qd_trainer, q_trainee, qd_trainee):
    """The shared virtual instrument ``(q_v, qd_v) = a x_trainer + (1 - a) x_trainee``.

    Returns:
        ``(q_v, qd_v)``, two (3,) arrays [rad, rad, m] and [rad/s, rad/s, m/s].

    Raises:
        CouplingError: an authority outside [0, 1] or a state that is not 3 finite numbers.
    """
    a = check_authority(authority)
    q_t, qd_t, q_s, qd_s = _states(
        q_trainer=q_trainer, qd_trainer=qd_trainer, q_trainee=q_trainee, qd_trainee=qd_trainee
    )
    return a * q_t + (1.0 - a) * q_s, a * qd_t + (1.0 - a) * qd_s


def loss_feedforward(
    model: ConsoleModel, feedforward: LossFeedForward, q, qd_v, qd_peer=None, weight: float = 0.0
) -> np.ndarray:
    """``f_v Fv qd_v + f_e Ke q + w f_c Fc tanh(qd_peer / v_eps)`` with ``model.joint_losses`` (3,).

    The elasticity acts on the console's own ``q``, viscous friction on the virtual
    instrument's velocity, Coulomb friction only on the peer's velocity and weighted by the
    console's coupling weight ``w`` (none without a peer): fed forward on the console's own
    filtered velocity, the smooth sign is a steep positive feedback around rest (it excited an
    8-12 Hz oscillation of the leading console with its operator's hand).

    Raises:
        CouplingError: ``q``, ``qd_v`` or ``qd_peer`` is not 3 finite numbers.
    """
    q, qd_v = _states(q=q, qd_v=qd_v)
    losses = model.joint_losses
    out = (
        feedforward.viscous * losses.viscous * qd_v
        + feedforward.elasticity * losses.elasticity * q
    )
    if qd_peer is not None:
        (qd_peer,) = _states(qd_peer=qd_peer)
        out = out + weight * feedforward.coulomb * losses.coulomb * np.tanh(
            qd_peer / feedforward.velocity_epsilon
        )
    return out


def coupling_effort(
    config: CouplingConfig,
    role: str,
    authority: float,
    model: ConsoleModel,
    q,
    qd,
    q_peer,
    qd_peer,
    feedforward: bool = True,
    *,
    peer_age: float | None = None,
    anchor: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The whole effort ``tau_i`` of console ``role`` (module docstring), before the rated clip.

    ``tau_i = g(q) + f_v Fv (1 - w_i) qd + f_e Ke q + w_i * coupling_term(..., peer_feedforward)``
    with ``g`` of ``model`` (the controller's model, ``cad`` by default); the feed-forward terms
    only when ``feedforward``. A stale peer (``peer_age`` > ``config.peer_timeout``; ``None`` =
    fresh), as the native controller does: no coupling term and the losses of the console's own
    state (``f_v Fv qd + f_e Ke q``, no Coulomb term).

    Args:
        config: the coupling configuration.
        role: ``"trainer"`` or ``"trainee"``.
        authority: ``a`` in [0, 1].
        model: the console's controller model (gravity, joint losses).
        q, qd: this console's sample [rad, rad, m], [rad/s, rad/s, m/s] (filtered velocity).
        q_peer, qd_peer: the peer console's latest sample, the same units.
        feedforward: add the joint-loss feed-forward.
        peer_age: how old the peer sample is [s] (>= -peer_future_tolerance: a peer stamped a
            little after this sample is fresh), or None.
        anchor: the spring's ``(r, rd)`` (:class:`Anchor`) in place of the peer's state in the
            term (the native controller's; the virtual instrument keeps the peer's velocity);
            None: the peer's state itself (a caught-up anchor).

    Returns:
        (3,) effort [N m, N m, N].

    Raises:
        CouplingError: unknown role, authority outside [0, 1], a malformed state or peer age
            (one from the future beyond ``peer_future_tolerance``: such a peer is never used).
    """
    w = weight(role, authority)
    q, qd, q_peer, qd_peer = _states(q=q, qd=qd, q_peer=q_peer, qd_peer=qd_peer)
    stale = False
    if peer_age is not None:
        age = check_number(peer_age, "peer_age", error=CouplingError)
        if age < -config.peer_future_tolerance:
            raise CouplingError(
                f"peer_age {age!r} s: a peer state from the future (tolerance "
                f"{config.peer_future_tolerance} s) is never used"
            )
        stale = age > config.peer_timeout
    if stale:
        term, own_share = np.zeros(3), 1.0
    else:
        r, rd = (q_peer, qd_peer) if anchor is None else anchor
        driven = peer_feedforward(model, config.feedforward, qd_peer) if feedforward else None
        term = coupling_term(config, q, qd, r, rd, driven)
        own_share = 1.0 - w
    tau = model.gravity(q) + w * term
    if feedforward:
        tau = tau + loss_feedforward(model, config.feedforward, q, own_share * qd)
    return tau


class Anchor:
    """The coupling spring's anchor ``r`` (the native controller's): the peer's position reached
    at no more than ``catch_up_speed`` per joint, so a large disagreement (engaging, a peer back
    after a gap) closes at that speed instead of a yank. Its velocity ``rd`` is the peer's once
    caught up, +-catch_up_speed while catching up, and 0 on a sample with ``dt = 0`` (entry).

    Args:
        q: this console's position when the coupling engages (the anchor starts there).
        catch_up_speed: (3,) [rad/s, rad/s, m/s], > 0.
    """

    def __init__(self, q, catch_up_speed) -> None:
        (self.r,) = _states(q=q)
        self.speed = np.asarray(catch_up_speed, dtype=float)

    def advance(self, q_peer, qd_peer, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Move toward the peer for ``dt`` s [>= 0]; returns ``(r, rd)``."""
        q_peer, qd_peer = _states(q_peer=q_peer, qd_peer=qd_peer)
        gap = q_peer - self.r
        reach = self.speed * dt
        caught = np.abs(gap) <= reach
        self.r = np.where(caught, q_peer, self.r + np.sign(gap) * reach)
        moving = np.sign(gap) * self.speed if dt > 0 else np.zeros(3)
        return self.r.copy(), np.where(caught, qd_peer, moving)


def _states(**values) -> list[np.ndarray]:
    out = []
    for name, value in values.items():
        try:
            out.append(joint_vector(value, name))
        except ValueError as exc:
            raise CouplingError(str(exc)) from exc
    return out


# ---------------------------------------------------------------------- authority ramp
class AuthorityRamp:
    """The authority ``a`` with linear ramps: no step in force when it changes.

    :meth:`set_target` starts a ramp from the current value to the target at the rate
    ``|target - value| / ramp_time`` (so every change, however large, takes ``ramp_time``; a new
    target mid-ramp starts a new ramp from where the value is). :meth:`advance` moves the value
    by ``rate * dt`` toward the target and stops exactly on it. With the 1 kHz tick ``T`` the value
    changes per tick by at most ``T / ramp_time`` (the whole range in ``ramp_time``).
    A ``ramp_time`` of 0 sets the value at once.
    """

    def __init__(self, initial: float, ramp_time: float):
        """
        Args:
            initial: ``a`` at start, in [0, 1].
            ramp_time: default duration of a change [s], >= 0.

        Raises:
            CouplingError: ``initial`` outside [0, 1], or ``ramp_time`` negative or not finite.
        """
        self._value = check_authority(initial, "initial authority")
        self.ramp_time = self._check_ramp_time(ramp_time)
        self._target = self._value
        self._rate = 0.0

    @classmethod
    def from_config(cls, config: CouplingConfig) -> "AuthorityRamp":
        """The ramp at ``authority.initial`` with ``authority.ramp_time``."""
        return cls(config.authority_initial, config.ramp_time)

    @property
    def value(self) -> float:
        """The current authority ``a``."""
        return self._value

    @property
    def target(self) -> float:
        """Where the ramp is heading."""
        return self._target

    @property
    def ramping(self) -> bool:
        return self._value != self._target

    def set_target(self, target: float, ramp_time: float | None = None) -> None:
        """Ramp from the current value to ``target`` over ``ramp_time`` [s] (default: the
        configured one).

        Raises:
            CouplingError: ``target`` outside [0, 1] (refused: the ramp is left as it was), or a
                bad ``ramp_time``.
        """
        target = check_authority(target, "authority target")
        duration = self.ramp_time if ramp_time is None else self._check_ramp_time(ramp_time)
        self._target = target
        if duration == 0.0:
            self._value, self._rate = target, 0.0
        else:
            self._rate = abs(target - self._value) / duration

    def advance(self, dt: float) -> float:
        """Move ``dt`` seconds (>= 0) along the ramp; returns the new value.

        Raises:
            CouplingError: ``dt`` negative or not finite.
        """
        dt = check_number(dt, "dt", nonnegative=True, error=CouplingError)
        step = self._rate * dt
        if abs(self._target - self._value) <= step:
            self._value = self._target
        elif self._target > self._value:
            self._value += step
        else:
            self._value -= step
        return self._value

    @staticmethod
    def _check_ramp_time(ramp_time: float) -> float:
        return check_number(ramp_time, "ramp_time", nonnegative=True, error=CouplingError)
