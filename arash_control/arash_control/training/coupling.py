"""The dual-user coupling's configuration (``config/training.yaml`` ``coupling``). No rclpy.

:class:`CouplingConfig` holds the gains ``K``, ``B``, the clip ``force_limit``, the peer's
timeout, the feed-forward block and the authority's ramp and automatic schedule, checked against
the spec's rating; :func:`check_authority` checks an authority ``a`` in [0, 1]. The law itself
runs in the native controller (mode ``couple``, arash_driver/native/control/controller.cpp); its Python
oracle, with the law written out, is :mod:`arash_control.reference.coupling`.
Errors: :class:`CouplingError` (a ValueError) names the bad input; configuration errors are
:class:`~arash_dynamics.config.ConfigError` naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from arash_dynamics import console_spec
from arash_dynamics.config import (
    ConfigError,
    ConsoleConfig,
    check_loss_factor,
    check_number,
    config_dir,
    load_yaml,
    number,
    vector,
)

#: The two roles; ``w_trainer = 1 - a``, ``w_trainee = a``.
ROLES: tuple[str, ...] = ("trainer", "trainee")


class CouplingError(ValueError):
    """A bad argument of the coupling law (role, authority, state, ramp time); says which."""


def _section(raw: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = raw.get(key) if isinstance(raw, Mapping) else None
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: missing section '{key}'")
    return value


@dataclass(frozen=True)
class LossFeedForward:
    """The coupling's joint-loss feed-forward factors (``coupling.feedforward``).

    Attributes:
        velocity_epsilon: ``v_eps`` of the smooth sign ``tanh(v / v_eps)`` [rad/s, rad/s, m/s], > 0.
        viscous, coulomb, elasticity: ``f_v, f_c, f_e`` >= 0, factors on ``Fv, Fc, Ke``.
    """

    velocity_epsilon: np.ndarray
    viscous: float
    coulomb: float
    elasticity: float


@dataclass(frozen=True)
class AutomaticAuthority:
    """``authority.automatic`` (ref. 14's online adjustment; optional, run by the coupling node).

    Attributes:
        enabled: whether the coupling node adjusts ``a`` itself.
        deviation_start, deviation_full: tip distance [m] where ``a`` starts to rise / reaches 1.
        force_start, force_full: the coupling force at the trainer's grip [N] where ``a`` starts
            to rise / reaches 1 (a trainer who resists takes over).
        period: seconds between adjustments.
    """

    enabled: bool
    deviation_start: float
    deviation_full: float
    force_start: float
    force_full: float
    period: float


def _ramp_bounds(section: Mapping[str, Any], name: str, where: str) -> tuple[float, float]:
    """``<name>_start`` (>= 0) and ``<name>_full`` (> start) of an automatic-authority ramp.

    Raises:
        ConfigError: missing, negative, or ``full`` not above ``start`` (named).
    """
    start = check_number(
        section.get(f"{name}_start"), f"{where}: field '{name}_start'", nonnegative=True
    )
    full = number(section, f"{name}_full", where, positive=True)
    if full <= start:
        raise ConfigError(
            f"{where}: field '{name}_full' ({full!r}) must be > {name}_start ({start!r})"
        )
    return start, full


def _peer_timeout(coupling: Mapping[str, Any], where: str) -> float:
    """``peer_timeout`` (> 0), at most the board's watchdog time (protocol.md rule 4): a peer state
    older than that is followed no longer than the board holds a set-point.

    Raises:
        ConfigError: named.
    """
    value = number(coupling, "peer_timeout", where, positive=True)
    bound = console_spec.WATCHDOG_TICKS * console_spec.TICK_PERIOD
    if value > bound * (1 + 1e-12):
        raise ConfigError(
            f"{where}: field 'peer_timeout' {value!r} s exceeds the board's watchdog time {bound:g} s "
            "(docs/spec/protocol.md rule 4): a silent peer would go on pulling"
        )
    return value


@dataclass(frozen=True)
class CouplingConfig:
    """Typed view of ``config/training.yaml``'s ``coupling`` and ``authority`` blocks.

    Attributes:
        stiffness: ``K`` [N m/rad, N m/rad, N/m], >= 0.
        damping: ``B`` [N m s/rad, N m s/rad, N s/m], >= 0.
        force_limit: bound of ``|K e + B e_dot|`` per joint [N m, N m, N], > 0.
        catch_up_speed: the anchor's speed toward the peer [rad/s, rad/s, m/s], > 0
            (:class:`Anchor`).
        peer_timeout: an older peer state drops the coupling term [s], > 0.
        peer_future_tolerance: a peer state stamped more than this after the console's sample is
            from the future and rejected (:func:`peer_problem`) [s], > 0.
        feedforward: :class:`LossFeedForward`.
        authority_initial: ``a`` at start, in [0, 1].
        ramp_time: duration of any change of ``a`` [s], >= 0 (0: a step).
        automatic: :class:`AutomaticAuthority`.
        source: the file read.
    """

    stiffness: np.ndarray
    damping: np.ndarray
    force_limit: np.ndarray
    catch_up_speed: np.ndarray
    peer_timeout: float
    peer_future_tolerance: float
    feedforward: LossFeedForward
    authority_initial: float
    ramp_time: float
    automatic: AutomaticAuthority
    source: str

    @classmethod
    def load(cls, path: str | Path | None = None) -> "CouplingConfig":
        """Read ``config/training.yaml`` (default: the one of :func:`config_dir`).

        Raises:
            ConfigError: the file is missing, or a key is missing or out of range (named as
                ``<file>: coupling: field 'stiffness'`` and the like).
        """
        path = Path(path) if path is not None else config_dir() / "training.yaml"
        raw = load_yaml(path)
        return cls.from_mapping(raw, str(path))

    @classmethod
    def from_mapping(
        cls,
        raw: Mapping[str, Any],
        source: str = "training.yaml",
        *,
        console: ConsoleConfig | None = None,
    ) -> "CouplingConfig":
        """The same as :meth:`load` from an already parsed mapping (``source`` names it in errors).
        ``force_limit`` is checked against the rated effort of ``console`` (default:
        ``config/console.yaml``), the feed-forward factors by
        :func:`~arash_dynamics.config.check_loss_factor`, ``peer_timeout`` against the board's
        watchdog time (the peer's state is as stale as an effort the driver would not use).

        Raises:
            ConfigError: a key is missing or out of range (named).
        """
        coupling = _section(raw, "coupling", source)
        cw = f"{source}: coupling"
        ff = _section(coupling, "feedforward", cw)
        fw = f"{cw}: feedforward"
        eps = vector(ff, "velocity_epsilon", fw, nonnegative=True)
        if np.any(eps <= 0):
            raise ConfigError(f"{fw}: field 'velocity_epsilon' must be > 0, got {eps.tolist()}")
        force_limit = vector(coupling, "force_limit", cw, nonnegative=True)
        if np.any(force_limit <= 0):
            raise ConfigError(f"{cw}: field 'force_limit' must be > 0, got {force_limit.tolist()}")
        # the same rule as the driver's effort_limit: never above the console's rating
        (console or ConsoleConfig.load()).check_effort(force_limit, f"{cw}: field 'force_limit'")
        factors = {}
        for key in ("viscous", "coulomb", "elasticity"):
            factors[key] = check_loss_factor(ff.get(key), f"{fw}: field '{key}'")
        authority = _section(raw, "authority", source)
        aw = f"{source}: authority"
        initial = number(authority, "initial", aw)
        if not 0.0 <= initial <= 1.0:
            raise ConfigError(f"{aw}: field 'initial' must be in [0, 1], got {initial!r}")
        ramp_time = check_number(
            authority.get("ramp_time"), f"{aw}: field 'ramp_time'", nonnegative=True
        )
        auto = _section(authority, "automatic", aw)
        autow = f"{aw}: automatic"
        enabled = auto.get("enabled")
        if not isinstance(enabled, bool):
            raise ConfigError(f"{autow}: field 'enabled' must be true or false, got {enabled!r}")
        start, full = _ramp_bounds(auto, "deviation", autow)
        force_start, force_full = _ramp_bounds(auto, "force", autow)
        catch_up = vector(coupling, "catch_up_speed", cw, nonnegative=True)
        if np.any(catch_up <= 0):
            raise ConfigError(f"{cw}: field 'catch_up_speed' must be > 0, got {catch_up.tolist()}")
        return cls(
            stiffness=vector(coupling, "stiffness", cw, nonnegative=True),
            damping=vector(coupling, "damping", cw, nonnegative=True),
            force_limit=force_limit,
            catch_up_speed=catch_up,
            peer_timeout=_peer_timeout(coupling, cw),
            peer_future_tolerance=number(coupling, "peer_future_tolerance", cw, positive=True),
            feedforward=LossFeedForward(velocity_epsilon=eps, **factors),
            authority_initial=initial,
            ramp_time=ramp_time,
            automatic=AutomaticAuthority(
                enabled=enabled,
                deviation_start=start,
                deviation_full=full,
                force_start=force_start,
                force_full=force_full,
                period=number(auto, "period", autow, positive=True),
            ),
            source=source,
        )


def check_authority(authority: float, what: str = "authority") -> float:
    """``authority`` as a float in [0, 1].

    Raises:
        CouplingError: not a finite number in [0, 1] (the message gives the value).
    """
    a = check_number(authority, what, error=CouplingError)
    if not 0.0 <= a <= 1.0:
        raise CouplingError(f"{what} must be in [0, 1], got {authority!r}")
    return a
