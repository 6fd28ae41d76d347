"""Control laws of the console and the joint-loss feed-forward. No rclpy.

Both laws take the model terms ``(M, C, g)`` at the measured state (one
:meth:`arash_dynamics.ConsoleModel.dynamics_terms` call per cycle), the measured ``q, qd`` and the
desired :class:`~arash_control.control.trajectories.TrajectorySample` ``(q_d, qd_d, qdd_d)``; efforts in
N m (phi, psi) and N (d).

* :class:`InverseDynamicsControl`, the paper's eq. 13 with ``e = q_d - q``::

      tau = M (qdd_d + Kv e_dot + Kp e + Ki z) + C qd + g

* :class:`SlotineLi`, the follow-up study's robust law with ``e = q - q_d``::

      qd_r = qd_d - L e,  qdd_r = qdd_d - L e_dot,  s = e_dot + L e
      tau  = M qdd_r + C qd_r + g - Kd s + Ki z

``z`` is the integral of ``q_d - q`` [rad s, m s] that the controller keeps (``Ki = 0``, the
papers' laws, in the ``paper`` gain sets). Units of the gains: IDC ``Kp`` 1/s^2, ``Kv`` 1/s,
``Ki`` 1/s^3 (acceleration level, scaled by M); Slotine-Li ``L`` 1/s, ``Kd`` N m s/rad and
N s/m, ``Ki`` N m/(rad s) and N/(m s) (effort level).

* :class:`JointLossFeedForward`: ``Fv qd + Fc tanh(qd / v_eps) + Ke q`` with the identified
  ``joint_losses`` of ``config/mechanism.yaml`` (a smooth sign: the ``tanh`` reaches 76 % of
  ``Fc`` at ``qd = v_eps``).

* :class:`CoulombAdaptation`: the settings of the Coulomb level learned at reversals (the rule
  is the native controller's; its oracle :mod:`arash_control.reference.controller`'s); the laws' ``integral_effort`` / ``integral_change`` are
  what it reads and moves.

Gains live in ``config/control.yaml`` (``laws.<law>.gain_sets``); :func:`make_law` builds a law
from a named set. Raises :class:`ControlConfigError` naming the bad entry.

What runs and what is the oracle: the console's controller (:mod:`arash_control.control.controller`)
converts these gain sets into the native controller's (``native_gains``), and the whole-trajectory
check (:mod:`arash_control.control.controller_config`) evaluates the feed-forward's :meth:`effort`. The
laws' own ``effort``, ``integral_effort`` and ``integral_change`` are evaluated only by the Python
oracle (:mod:`arash_control.reference.controller`) and the tests: the native laws are
arash_driver/native/control/controller.cpp's. They stay on the gain sets they read (a few lines each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import numpy as np

from arash_dynamics.config import ConfigError, JointLosses, check_loss_factor, vector

from .trajectories import TrajectorySample

LAW_NAMES: tuple[str, ...] = ("idc", "slotine_li")


class ControlConfigError(ConfigError):
    """``config/control.yaml`` or a law/gain choice is invalid; the message names the entry."""


class ControlLaw(Protocol):
    """What the controller needs of a law."""

    name: str
    gain_set: str
    ki: np.ndarray
    integral_limit: np.ndarray

    def effort(
        self,
        M: np.ndarray,
        C: np.ndarray,
        g: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        ref: TrajectorySample,
        integral: np.ndarray,
    ) -> np.ndarray:
        """Joint effort (3,) for the measured state and the desired one."""

    def integral_effort(self, M: np.ndarray, integral: np.ndarray) -> np.ndarray:
        """The part of :meth:`effort` that the integral ``z`` gives (3,)."""

    def integral_change(self, M: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """The change of ``z`` that changes :meth:`integral_effort` by ``effort``."""


@dataclass(frozen=True)
class InverseDynamicsControl:
    """Eq. 13 (module docstring). Gains (3,), SI units; ``integral_limit`` bounds ``|z|``."""

    kp: np.ndarray
    kv: np.ndarray
    ki: np.ndarray
    integral_limit: np.ndarray
    gain_set: str = ""
    name: str = "idc"

    def effort(self, M, C, g, q, qd, ref: TrajectorySample, integral) -> np.ndarray:
        e = ref.q - q
        e_dot = ref.qd - qd
        return M @ (ref.qdd + self.kv * e_dot + self.kp * e + self.ki * integral) + C @ qd + g

    def integral_effort(self, M: np.ndarray, integral: np.ndarray) -> np.ndarray:
        """The integral's part of the effort, ``M (Ki z)`` (3,)."""
        return M @ (self.ki * integral)

    def integral_change(self, M: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """The change of ``z`` whose :meth:`integral_effort` is ``effort`` (0 where ``Ki = 0``)."""
        scaled = np.linalg.solve(M, effort)
        return np.divide(scaled, self.ki, out=np.zeros(3), where=self.ki > 0)


@dataclass(frozen=True)
class SlotineLi:
    """The follow-up study's robust law (module docstring); ``lam`` is ``L``."""

    kd: np.ndarray
    lam: np.ndarray
    ki: np.ndarray
    integral_limit: np.ndarray
    gain_set: str = ""
    name: str = "slotine_li"

    def effort(self, M, C, g, q, qd, ref: TrajectorySample, integral) -> np.ndarray:
        e = q - ref.q
        e_dot = qd - ref.qd
        qd_r = ref.qd - self.lam * e
        qdd_r = ref.qdd - self.lam * e_dot
        s = e_dot + self.lam * e
        return M @ qdd_r + C @ qd_r + g - self.kd * s + self.ki * integral

    def integral_effort(self, M: np.ndarray, integral: np.ndarray) -> np.ndarray:
        """The integral's part of the effort, ``Ki z`` (3,)."""
        return self.ki * integral

    def integral_change(self, M: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """The change of ``z`` whose :meth:`integral_effort` is ``effort`` (0 where ``Ki = 0``)."""
        return np.divide(effort, self.ki, out=np.zeros(3), where=self.ki > 0)


@dataclass(frozen=True)
class JointLossFeedForward:
    """``viscous * qd + coulomb * tanh(qd / velocity_epsilon) + elasticity * q`` (3,).

    Each term is scaled by its factor (0 switches it off). Units as ``joint_losses``.
    """

    viscous: np.ndarray
    coulomb: np.ndarray
    elasticity: np.ndarray
    velocity_epsilon: np.ndarray

    @classmethod
    def from_losses(
        cls,
        losses: JointLosses,
        *,
        velocity_epsilon,
        viscous: float = 1.0,
        coulomb: float = 1.0,
        elasticity: float = 1.0,
    ) -> "JointLossFeedForward":
        """Scale the identified losses; ``velocity_epsilon`` (3,) > 0 [rad/s, rad/s, m/s].

        Raises:
            ControlConfigError: a non-positive epsilon, or a factor outside [0, 1]
                (:func:`arash_dynamics.config.check_loss_factor`).
        """
        eps = np.asarray(velocity_epsilon, dtype=float)
        if eps.shape != (3,) or not np.all(np.isfinite(eps)) or np.any(eps <= 0):
            raise ControlConfigError(
                f"velocity_epsilon must be 3 numbers > 0, got {velocity_epsilon!r}"
            )
        for label, factor in (
            ("viscous", viscous),
            ("coulomb", coulomb),
            ("elasticity", elasticity),
        ):
            check_loss_factor(factor, f"feed-forward factor {label}", error=ControlConfigError)
        return cls(
            viscous=losses.viscous * viscous,
            coulomb=losses.coulomb * coulomb,
            elasticity=losses.elasticity * elasticity,
            velocity_epsilon=eps.copy(),
        )

    def effort(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return (
            self.viscous * qd
            + self.coulomb * np.tanh(qd / self.velocity_epsilon)
            + self.elasticity * q
        )


@dataclass(frozen=True)
class CoulombAdaptation:
    """The Coulomb level learned at reversals (``friction_feedforward.coulomb_adaptation`` of
    ``config/control.yaml``; the rule is the native controller's; its oracle is :mod:`arash_control.reference.controller`).

    Attributes:
        enabled: learn at all (with the feed-forward on, on the joints with ``Fc > 0`` and
            ``Ki > 0``).
        window: s after a reversal of the desired velocity over which the integral's change is
            read as the Coulomb mismatch.
        gain: the share of that estimate taken per reversal, in (0, 2) (1: all of it at once).
        limit: bound on the learned correction, a fraction of the model's ``Fc`` (>= 0).
        slope_span: s at the window's end over which the integral's trend is measured (its
            line, taken back to the reversal, gives the step); in (0, window).
        sign_speed: ``|qd_d|`` above ``sign_speed * velocity_epsilon`` is a sign (the
            feed-forward's smooth sign has switched: ``tanh(3)`` = 99.5 %); > 0.
    """

    enabled: bool
    window: float
    gain: float
    limit: float
    slope_span: float
    sign_speed: float

    @classmethod
    def from_config(cls, entry: Mapping[str, Any], where: str) -> "CoulombAdaptation":
        """Raises: ControlConfigError naming the bad key."""
        if not isinstance(entry, Mapping):
            raise ControlConfigError(f"{where} must be a mapping")
        enabled = entry.get("enabled")
        if not isinstance(enabled, bool):
            raise ControlConfigError(f"{where}: 'enabled' must be true or false, got {enabled!r}")

        def positive(key: str, upper: float = math.inf, *, zero: bool = False) -> float:
            value = entry.get(key)
            ok = (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
                and (value >= 0 if zero else value > 0)
                and value < upper
            )
            if not ok:
                bound = ">= 0" if zero else "> 0"
                raise ControlConfigError(
                    f"{where}: '{key}' must be a number {bound}"
                    + (f" and < {upper:g}" if math.isfinite(upper) else "")
                    + f", got {value!r}"
                )
            return float(value)

        window = positive("window")
        return cls(
            enabled=enabled,
            window=window,
            gain=positive("gain", 2.0),
            limit=positive("limit", zero=True),
            slope_span=positive("slope_span", window),
            sign_speed=positive("sign_speed"),
        )


def _gain_vector(
    entry: Mapping[str, Any], key: str, where: str, *, default: float | None = None
) -> np.ndarray:
    if key not in entry and default is not None:
        return np.full(3, default)
    try:
        return vector(entry, key, where, nonnegative=True)
    except ConfigError as exc:
        raise ControlConfigError(str(exc)) from exc


def gain_set_names(laws_config: Mapping[str, Any], law: str) -> list[str]:
    """The gain sets ``config/control.yaml`` lists for ``law``."""
    entry = laws_config.get(law)
    sets = entry.get("gain_sets") if isinstance(entry, Mapping) else None
    return sorted(sets) if isinstance(sets, Mapping) else []


def make_law(law: str, gain_set: str | None, *, laws_config: Mapping[str, Any]) -> ControlLaw:
    """A law with one of its gain sets.

    Args:
        law: ``idc`` or ``slotine_li``.
        gain_set: a name under ``laws.<law>.gain_sets``; ``None`` or ``""``: the law's
            ``default_gain_set``.
        laws_config: the ``laws`` mapping of ``config/control.yaml``.

    Raises:
        ControlConfigError: unknown law or gain set, or a malformed or negative gain.
    """
    if law not in LAW_NAMES:
        raise ControlConfigError(f"unknown control_law {law!r}: use one of {', '.join(LAW_NAMES)}")
    entry = laws_config.get(law)
    if not isinstance(entry, Mapping) or not isinstance(entry.get("gain_sets"), Mapping):
        raise ControlConfigError(f"control.yaml: laws.{law}.gain_sets is missing")
    chosen = gain_set or entry.get("default_gain_set")
    sets = entry["gain_sets"]
    if chosen not in sets:
        raise ControlConfigError(
            f"unknown gain set {chosen!r} for {law}: use one of {', '.join(sorted(sets))}"
        )
    where = f"control.yaml: laws.{law}.gain_sets.{chosen}"
    gains = sets[chosen]
    if not isinstance(gains, Mapping):
        raise ControlConfigError(f"{where} must be a mapping")
    ki = _gain_vector(gains, "ki", where, default=0.0)
    limit = _gain_vector(gains, "integral_limit", where, default=0.0)
    if np.any((ki > 0) & (limit <= 0)):
        raise ControlConfigError(f"{where}: integral_limit must be > 0 on the axes with ki > 0")
    if law == "idc":
        return InverseDynamicsControl(
            kp=_gain_vector(gains, "kp", where),
            kv=_gain_vector(gains, "kv", where),
            ki=ki,
            integral_limit=limit,
            gain_set=str(chosen),
        )
    return SlotineLi(
        kd=_gain_vector(gains, "kd", where),
        lam=_gain_vector(gains, "lambda", where),
        ki=ki,
        integral_limit=limit,
        gain_set=str(chosen),
    )
